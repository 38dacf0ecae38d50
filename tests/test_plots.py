"""Figures: drawn in one or two processes, the same files either way; nothing lost when the helper fails."""

import os

import numpy as np
import pytest
from matplotlib.image import imread

from bilateral.studies import plots


@pytest.fixture(scope="module")
def short_results(paper):
    from dataclasses import replace

    from bilateral.sim.engine import simulate
    opt = replace(paper.options, duration_s=0.5)
    return {n: simulate(paper.system, paper.controller(n), opt, scenario=paper.data) for n in ("proposed", "wdob")}


def _two_processes_possible():
    return hasattr(os, "fork") and os.uname().sysname == "Linux"


def test_one_and_two_processes_write_every_figure(short_results, paper, tmp_path):
    one = plots.plot_all(short_results, paper.phases, tmp_path / "one", processes=1)
    two = plots.plot_all(short_results, paper.phases, tmp_path / "two", processes=2)
    assert [p.name for p in one] == [p.name for p in two] == list(plots.FIGURES)
    for a, b in zip(one, two):            # the same pixels, whichever process drew them
        assert a.stat().st_size > 10_000
        assert np.array_equal(imread(a), imread(b)), a.name


@pytest.mark.skipif(not _two_processes_possible(), reason="figures are drawn in two processes on Linux only")
def test_figures_of_a_failed_helper_are_drawn_by_the_parent(short_results, paper, tmp_path, monkeypatch):
    parent = os.getpid()
    name = plots.SECOND_PROCESS[0]
    real = plots.FIGURES[name]

    def fails_in_the_child(results, phases, path):
        if os.getpid() != parent:
            raise RuntimeError("the helper process fails")
        return real(results, phases, path)
    monkeypatch.setitem(plots.FIGURES, name, fails_in_the_child)
    paths = plots.plot_all(short_results, paper.phases, tmp_path, processes=2)
    assert (tmp_path / name) in paths and (tmp_path / name).stat().st_size > 10_000
