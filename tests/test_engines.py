"""The fast engines run the reference equations: all of them must give the same runs.

``generated`` (kernels traced from the equation functions), ``compiled`` (the
equation functions compiled as written) and, for URDF robots, ``generated-law``
(reference loop, generated law) are compared with the reference ``python``
engine. Skipped (with the reason) when numba is missing; CI installs the
``fast`` extra.
"""

from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("numba", reason='the fast engines need the optional extra: pip install "bilateral[fast]"')

from bilateral import codegen  # noqa: E402
from bilateral.scenario import load_scenario  # noqa: E402
from bilateral.simulate import SimulationOptions, simulate  # noqa: E402


def _max_diff(a, b):
    assert a.signals.keys() == b.signals.keys()
    assert a.t.shape == b.t.shape
    return max(float(np.abs(a[k] - b[k]).max()) for k in a.signals)


@pytest.mark.parametrize("mode", ["continuous", "sampled"])
def test_generated_and_reference_agree_on_the_paper_scenario(paper, mode):
    options = SimulationOptions(mode=mode, duration_s=6.0 if mode == "continuous" else 3.0)
    for name in paper.run:
        ctl = paper.controller(name)
        fast = simulate(paper.system, ctl, options, engine="generated")
        ref = simulate(paper.system, ctl, options, engine="python")
        assert fast.metadata["engine"] == "generated" and ref.metadata["engine"] == "python"
        assert fast.completed and ref.completed
        assert _max_diff(fast, ref) < 1e-10, (name, mode, _max_diff(fast, ref))


def test_compiled_and_reference_agree_on_the_paper_scenario(paper):
    options = SimulationOptions(duration_s=3.0)
    for name in ("proposed", "mdob"):
        ctl = paper.controller(name)
        fast = simulate(paper.system, ctl, options, engine="compiled")
        ref = simulate(paper.system, ctl, options, engine="python")
        assert fast.metadata["engine"] == "compiled"
        assert _max_diff(fast, ref) < 1e-10, (name, _max_diff(fast, ref))


def test_fast_engines_stop_alike_at_the_singularity():
    sc = load_scenario("paper", {"operator.anchor": "origin", "environment.anchor": "origin"})
    for name in ("proposed", "wdob"):
        ctl = sc.controller(name)
        ref = simulate(sc.system, ctl, sc.options, engine="python")
        assert "near-singular" in ref.stop_reason
        for engine in ("generated", "compiled"):
            fast = simulate(sc.system, ctl, sc.options, engine=engine)
            assert fast.stop_reason == ref.stop_reason, engine
            assert _max_diff(fast, ref) < 1e-9


@pytest.mark.parametrize("scenario", ["device3d", "redundant"])
def test_generated_law_and_reference_agree_on_urdf_scenarios(scenario):
    pytest.importorskip("pinocchio", reason="needs the URDF robots")
    sc = load_scenario(scenario)
    options = replace(sc.options, duration_s=0.6)
    for name in sc.run:
        ctl = sc.controller(name)
        fast = simulate(sc.system, ctl, options)              # auto: the law is generated
        ref = simulate(sc.system, ctl, options, engine="python")
        assert fast.metadata["engine"] == "generated-law"
        assert fast.completed and ref.completed
        assert _max_diff(fast, ref) < 1e-10, (scenario, name, _max_diff(fast, ref))


def test_compiled_engine_refuses_what_it_cannot_run():
    pytest.importorskip("pinocchio", reason="needs a URDF robot")
    sc = load_scenario("redundant")
    with pytest.raises(ValueError, match="a robot has no compiled model"):
        simulate(sc.system, sc.controller("proposed"), sc.options, engine="compiled")


def test_generated_engine_falls_back_when_a_law_cannot_be_traced(paper, monkeypatch):
    def refuse(*args, **kwargs):
        raise codegen.TracingError("a traced function branches on or compares a traced value")
    monkeypatch.setattr(codegen, "load_module", refuse)
    options = SimulationOptions(duration_s=0.5)
    ctl = paper.controller("proposed")
    res = simulate(paper.system, ctl, options)
    assert res.metadata["engine"] == "compiled"
    assert _max_diff(res, simulate(paper.system, ctl, options, engine="python")) < 1e-10


def test_generated_modules_live_in_the_user_cache(paper):
    from bilateral.simulate import build_plant, compiled_models
    ctl = paper.controller("proposed")
    pl = build_plant(paper.system, SimulationOptions(), compiled_models(paper.system))
    mod = codegen.load_module(ctl.params, pl, ctl.state_size)
    path = codegen.generated_dir().resolve()
    assert path in type(path)(mod.__file__).resolve().parents
    package = type(path)(codegen.__file__).resolve().parent
    assert package not in path.parents and path != package


def test_generated_engine_by_name_generates_urdf_robots_through_their_chain_model():
    """engine="generated" on a URDF pair: whole-run kernels from robots/chain.py, equal to the Pinocchio reference."""
    pytest.importorskip("pinocchio", reason="the reference run uses the Pinocchio model")
    from bilateral.scenario import parse_scenario, read_scenario_data
    data, source = read_scenario_data("paper")
    for side in ("master", "slave"):
        t = data[side]
        for key in ("masses_kg", "lengths_m"):
            t.pop(key)
        t.update(model="urdf", urdf=f"planar2link_{side}", task_axes="xy", gravity_m_s2=[0.0, -9.81, 0.0])
    sc = parse_scenario(data, source)
    options = replace(sc.options, duration_s=2.5)
    ctl = sc.controller("baseline")
    fast = simulate(sc.system, ctl, options, engine="generated")
    ref = simulate(sc.system, ctl, options, engine="python")
    assert fast.metadata["engine"] == "generated" and simulate(sc.system, ctl, replace(options, duration_s=0.01)
                                                                ).metadata["engine"] == "generated-law"
    assert _max_diff(fast, ref) < 1e-10, _max_diff(fast, ref)


def test_borrowed_views_read_the_same_data_and_are_never_returned(paper):
    """The generated loop runs on views without reference counts; what it returns must own its data."""
    from numba import njit

    from bilateral._borrow import borrowed
    from bilateral.simulate import build_plant, loop_options, loop_work, measure, signal_layout

    @njit
    def total(a):
        b = borrowed(a)
        b[0] = 5.0                        # the same memory
        return b.sum()

    a = np.arange(4.0)
    assert total(a) == 11.0 and a[0] == 5.0

    # a whole generated run from row 0 to 10; the state it returns is not a view of `work`
    ctl = paper.controller("proposed")
    options = replace(paper.options, integrator="dopri5")
    pl = build_plant(paper.system, options)
    y = np.concatenate([paper.system.q_m0, paper.system.qd_m0, paper.system.q_s0, paper.system.qd_s0])
    tm, ts, meas = measure(pl, 0.0, 0.0, y)
    y = np.concatenate([y, ctl.init(meas, tm, ts)])
    from bilateral.simulate import _compiled_loop, _engine_for
    used, models = _engine_for(paper.system, ctl, "generated")
    used, run, lp, lpl = _compiled_loop(used, paper.system, ctl, models, pl)
    assert used == "generated"
    width = sum(signal_layout(paper.system, ctl).values())
    T, D, info = np.zeros(11), np.zeros((11, width)), np.zeros(7)
    work = loop_work(lpl, y.size, width)
    work[2] = 1e-3
    work[3 + y.size:3 + 2 * y.size] = y
    y10 = run(lp, lpl, loop_options(replace(options, duration_s=0.01)), y, 0, 11, T, D, info, work)
    assert info[0] == 0 and info[6] == 11
    before = y10.copy()
    work[:] = np.nan
    assert not np.shares_memory(y10, work) and np.array_equal(y10, before)
