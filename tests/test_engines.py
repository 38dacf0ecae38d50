"""The compiled engine is the reference loop compiled: both must give the same runs.

Skipped (with the reason) when numba is missing; CI installs the ``fast`` extra.
"""

import numpy as np
import pytest

pytest.importorskip("numba", reason='the compiled engine needs the optional extra: pip install "bilateral[fast]"')

from bilateral.scenario import load_scenario  # noqa: E402
from bilateral.simulate import SimulationOptions, simulate  # noqa: E402


def _max_diff(a, b):
    assert a.signals.keys() == b.signals.keys()
    assert a.t.shape == b.t.shape
    return max(float(np.abs(a[k] - b[k]).max()) for k in a.signals)


@pytest.mark.parametrize("mode", ["continuous", "sampled"])
def test_compiled_and_reference_agree_on_the_paper_scenario(paper, mode):
    options = SimulationOptions(mode=mode, duration_s=6.0 if mode == "continuous" else 3.0)
    for name in paper.run:
        ctl = paper.controller(name)
        fast = simulate(paper.system, ctl, options, engine="compiled")
        ref = simulate(paper.system, ctl, options, engine="python")
        assert fast.metadata["engine"] == "compiled" and ref.metadata["engine"] == "python"
        assert fast.completed and ref.completed
        assert _max_diff(fast, ref) < 1e-10, (name, mode, _max_diff(fast, ref))


def test_both_engines_stop_alike_at_the_singularity():
    sc = load_scenario("paper", {"operator.anchor": "origin", "environment.anchor": "origin"})
    for name in ("proposed", "wdob"):
        ctl = sc.controller(name)
        fast = simulate(sc.system, ctl, sc.options, engine="compiled")
        ref = simulate(sc.system, ctl, sc.options, engine="python")
        assert fast.stop_reason == ref.stop_reason and "near-singular" in fast.stop_reason
        assert _max_diff(fast, ref) < 1e-9


def test_compiled_engine_refuses_what_it_cannot_run(paper):
    pytest.importorskip("pinocchio", reason="needs a URDF robot")
    sc = load_scenario("redundant")
    with pytest.raises(ValueError, match="a robot has no compiled model"):
        simulate(sc.system, sc.controller("proposed"), sc.options, engine="compiled")
    res = simulate(sc.system, sc.controller("proposed"), SimulationOptions(duration_s=0.05))
    assert res.metadata["engine"] == "python" and res.completed
