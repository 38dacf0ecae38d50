import numpy as np
import pytest

from bilateral.studies.scenario import load_scenario
from bilateral.studies.study import run_study


@pytest.fixture(scope="session")
def paper():
    """The shipped paper scenario (continuous mode)."""
    return load_scenario("paper")


@pytest.fixture(scope="session")
def paper_study(paper):
    """All four controllers on the paper scenario, continuous mode, no files."""
    return run_study(paper, figures=False, claims=True, progress=False)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
