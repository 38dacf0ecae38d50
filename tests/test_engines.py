"""Every engine runs the reference equations: all of them must give the same runs.

``generated`` (CasADi kernels compiled as C, loop compiled by numba) and
``casadi`` (the same kernels on CasADi's virtual machine, loop in Python) are
compared with the reference ``python`` engine, on the paper's scenario in both
modes, on the URDF pairs, on a model-mismatch case, and on a controller that
uses every non-smooth operation and an external input. Skipped (with the
reason) when the fast extra is missing; CI installs it.
"""

import warnings
from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("casadi", reason='the kernel engines need the optional extra: pip install "bilateral[fast]"')

from bilateral.sim.engine import EngineError, EngineWarning, simulate  # noqa: E402
from bilateral.sim.options import SimulationOptions  # noqa: E402
from bilateral.studies.scenario import load_scenario  # noqa: E402

HAVE_NUMBA = __import__("importlib").util.find_spec("numba") is not None
needs_numba = pytest.mark.skipif(not HAVE_NUMBA, reason='the generated engine needs numba: pip install "bilateral[fast]"')
FAST = ["casadi", pytest.param("generated", marks=needs_numba)]


def _max_diff(a, b):
    assert a.signals.keys() == b.signals.keys()
    assert a.t.shape == b.t.shape
    return max(float(np.abs(a[k] - b[k]).max()) for k in a.signals)


@needs_numba
@pytest.mark.parametrize("mode", ["continuous", "sampled"])
def test_generated_and_reference_agree_on_the_paper_scenario(paper, mode):
    # continuous: the whole study (its three phases and their switching times) with RK4 at 4 ms: the engines'
    # identity does not depend on the step, the reference path's cost does. Sampled: the paper's 1 kHz ticks
    # (at 250-500 Hz the wdob loop is so poorly damped that it amplifies rounding past 1e-10)
    options = (SimulationOptions(duration_s=6.0, max_step_s=4e-3, output_rate_hz=250.0) if mode == "continuous" else
               SimulationOptions(mode=mode, duration_s=3.0))
    for name in paper.run:
        ctl = paper.controller(name)
        fast = simulate(paper.system, ctl, options, engine="generated")
        ref = simulate(paper.system, ctl, options, engine="python")
        assert fast.metadata["engine"] == "generated" and ref.metadata["engine"] == "python"
        assert fast.completed and ref.completed
        assert _max_diff(fast, ref) < 1e-10, (name, mode, _max_diff(fast, ref))


@needs_numba
def test_dopri5_runs_alike_on_every_engine(paper):
    options = SimulationOptions(duration_s=2.5, integrator="dopri5", max_step_s=0.05)
    ctl = paper.controller("wdob")
    ref = simulate(paper.system, ctl, options, engine="python")
    for engine in ("generated", "casadi"):
        assert _max_diff(simulate(paper.system, ctl, options, engine=engine), ref) < 1e-10, engine


def test_the_virtual_machine_agrees_with_the_reference(paper):
    options = SimulationOptions(duration_s=1.0)
    for name in ("proposed", "mdob"):
        ctl = paper.controller(name)
        fast = simulate(paper.system, ctl, options, engine="casadi")
        assert fast.metadata["engine"] == "casadi"
        assert _max_diff(fast, simulate(paper.system, ctl, options, engine="python")) < 1e-10


@pytest.mark.parametrize("engine", FAST)
def test_engines_stop_alike_at_the_singularity(engine):
    sc = load_scenario("paper", {"operator.anchor": "origin", "environment.anchor": "origin"})
    options = replace(sc.options, duration_s=1.2)
    ctl = sc.controller("proposed")
    ref = simulate(sc.system, ctl, options, engine="python")
    assert "near-singular" in ref.stop_reason and ref.metadata["stop_code"] == "NEAR_SINGULAR"
    fast = simulate(sc.system, ctl, options, engine=engine)
    assert fast.stop_reason == ref.stop_reason
    assert _max_diff(fast, ref) < 1e-9


@needs_numba
@pytest.mark.parametrize("scenario", ["device3d", "redundant"])
def test_generated_and_reference_agree_on_urdf_scenarios(scenario):
    pytest.importorskip("pinocchio", reason="the reference run uses the Pinocchio model")
    sc = load_scenario(scenario)
    options = replace(sc.options, duration_s=0.3)
    for name in sc.run:
        ctl = sc.controller(name)
        fast = simulate(sc.system, ctl, options)              # auto: generated, through the chain model
        ref = simulate(sc.system, ctl, options, engine="python")
        assert fast.metadata["engine"] == "generated"
        assert fast.completed and ref.completed
        assert _max_diff(fast, ref) < 1e-10, (scenario, name, _max_diff(fast, ref))


@pytest.mark.parametrize("engine", FAST)
def test_model_mismatch_runs_on_every_engine(paper, engine):
    """A controller whose robot models differ from the plant's (here: 20 % heavier arms) on the kernels."""
    from bilateral.models.robots import Planar2Link
    m, s = paper.system.master, paper.system.slave
    heavy_m = Planar2Link(tuple(1.2 * v for v in m.masses_kg), m.lengths_m, m.gravity_m_s2)
    heavy_s = Planar2Link(tuple(1.2 * v for v in s.masses_kg), s.lengths_m, s.gravity_m_s2)
    ctl = replace(paper.controller("proposed"), master=heavy_m, slave=heavy_s)
    options = SimulationOptions(duration_s=1.0, mode="sampled")
    ref = simulate(paper.system, ctl, options, engine="python")
    fast = simulate(paper.system, ctl, options, engine=engine)
    assert fast.metadata["engine"] == engine
    assert _max_diff(fast, ref) < 1e-10
    exact = simulate(paper.system, paper.controller("proposed"), options, engine="python")
    assert _max_diff(ref, exact) > 1e-4        # the mismatch is really there


@pytest.fixture
def nonsmooth_scenario(monkeypatch):
    """The paper's scenario with a controller added as a user would: one module, one registry line."""
    from bilateral.control import register, unregister
    from bilateral.studies.scenario import parse_scenario, read_scenario_data
    from nonsmooth_controller import NonsmoothController
    register(NonsmoothController)
    data, source = read_scenario_data("paper")
    data["controllers"]["run"] = ["nonsmooth"]
    data["controllers"]["nonsmooth"] = {"torque_limit_Nm": 25.0, "dead_band_Nm": 3.0, "quantum_Nm": 0.5}
    yield parse_scenario(data, source)
    unregister("nonsmooth")


@pytest.mark.parametrize("engine", FAST)
def test_nonsmooth_operations_and_external_inputs_on_every_engine(nonsmooth_scenario, engine):
    """Saturation, dead zone, quantisation, sign, abs and select in a law, fed by a per-row external input."""
    sc = nonsmooth_scenario
    ctl = sc.controller("nonsmooth")
    options = SimulationOptions(duration_s=1.0, mode="sampled")
    rng = np.random.default_rng(7)
    E = rng.normal(0.0, 2.0, (options.row_count, 2))
    ref = simulate(sc.system, ctl, options, engine="python", external_inputs=E)
    fast = simulate(sc.system, ctl, options, engine=engine, external_inputs=E)
    assert fast.metadata["engine"] == engine
    assert fast.stop_reason == ref.stop_reason        # the saturated arms end near a singular pose
    assert ref.t.size > 100 and _max_diff(fast, ref) < 1e-10
    # the input reaches the law: another draw changes the run
    other = simulate(sc.system, ctl, options, engine=engine, external_inputs=rng.normal(0.0, 2.0, E.shape))
    assert _max_diff(other, fast) > 1e-6
    # and every branch of every operation was taken somewhere in the run
    flags = ref["branches"]
    assert flags.min(axis=0).tolist() == [0.0] * 6 and flags.max(axis=0).tolist() == [1.0] * 6


def test_an_added_controller_gets_its_scenario_keys_from_its_declaration(nonsmooth_scenario):
    from bilateral.studies.scenario import ScenarioError, parse_scenario, read_scenario_data
    assert nonsmooth_scenario.controller("nonsmooth").params.limit == 25.0
    data, source = read_scenario_data("paper")
    data["controllers"]["nonsmooth"] = {"torque_limit_Nm": -1.0}
    with pytest.raises(ScenarioError, match=r"controllers.nonsmooth.torque_limit_Nm must be > 0 \(got -1\)"):
        parse_scenario(data, source)
    data["controllers"]["nonsmooth"] = {"torque_limit": 30.0}
    with pytest.raises(ScenarioError, match="unknown key controllers.nonsmooth.torque_limit"):
        parse_scenario(data, source)


def test_named_engines_never_fall_back():
    pytest.importorskip("pinocchio", reason="needs a URDF robot")
    sc = load_scenario("redundant")
    ctl = sc.controller("proposed")

    class Opaque:                       # a controller with no registered law
        name, master, slave = "opaque", ctl.master, ctl.slave
        signal_names, signal_sizes, state_size = ctl.signal_names, ctl.signal_sizes, ctl.state_size
        init, evaluate = ctl.init, ctl.evaluate
    with pytest.raises(EngineError, match="has no registered law"):
        simulate(sc.system, Opaque(), sc.options, engine="casadi")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = simulate(sc.system, Opaque(), replace(sc.options, duration_s=0.01))
    assert res.metadata["engine"] == "python" and "no registered law" in res.metadata["engine_reason"]
    assert [w.category for w in caught] == [EngineWarning]
    with pytest.raises(EngineError, match="must be one of"):
        simulate(sc.system, ctl, sc.options, engine="fastest")


def test_kernels_are_cached_by_their_code_outside_the_package(paper, tmp_path, monkeypatch):
    pytest.importorskip("numba")
    from bilateral.sim import cache, kernels
    monkeypatch.setenv("BILATERAL_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(kernels, "_LOADED", {})
    lines = []
    options = SimulationOptions(duration_s=0.1)
    simulate(paper.system, paper.controller("baseline"), options, engine="generated", notify=lines.append)
    assert any("compiling the baseline kernels" in m for m in lines)
    libs = cache.libraries()             # the two kernels of a fixed-step continuous run: row and step_closed
    assert len(libs) == 2 and all(tmp_path in lib.parents for lib in libs)
    # a new process (here: a cleared memory) finds the library through the index, and compiles nothing
    monkeypatch.setattr(kernels, "_LOADED", {})
    lines.clear()
    simulate(paper.system, paper.controller("baseline"), options, engine="generated", notify=lines.append)
    assert not any("compil" in m for m in lines) and cache.libraries() == libs
    assert cache.info()["kernel_libraries"] == 2
    # a sampled run compiles only what it adds (the fused tick and the open-loop step) and shares the row
    lines.clear()
    simulate(paper.system, paper.controller("baseline"), replace(options, mode="sampled"), engine="generated",
             notify=lines.append)
    assert any("(tick, step_open:" in m for m in lines) and cache.info()["kernel_libraries"] == 4
    # bounded: past the limit the least recently used library goes
    libs = cache.libraries()
    assert sorted(cache.evict(limit=0)) == libs and cache.libraries() == []
    assert cache.clear() >= 1 and not tmp_path.joinpath("kernels").exists()


def test_processes_that_start_cold_at_once_compile_a_kernel_once(tmp_path):
    """Two processes asking for the same kernels in an empty cache: one compiles, the other waits and loads."""
    import subprocess
    import sys

    from bilateral.sim.kernels import c_compiler
    if c_compiler() is None:
        pytest.skip("no C compiler")
    script = (
        "import sys\n"
        "from bilateral.studies.scenario import load_scenario\n"
        "from bilateral.sim import kernels, engine\n"
        "sc = load_scenario('paper'); ctl = sc.controller('baseline')\n"
        "pl = engine.build_plant(sc.system, sc.options, ctl, traceable=True)\n"
        "ks = kernels.kernel_set(ctl.params, pl, ctl.state_size, 0, names=('row', 'step_closed'), compiled=True,\n"
        "                        label='k', notify=print)\n"
        "print('library', sorted(lib.path.name for lib in ks.libraries.values()))\n")
    env = dict(__import__("os").environ, BILATERAL_CACHE_DIR=str(tmp_path))
    procs = [subprocess.Popen([sys.executable, "-c", script], env=env, stdout=subprocess.PIPE, text=True)
             for _ in range(2)]
    outs = [p.communicate(timeout=300)[0] for p in procs]
    assert all(p.returncode == 0 for p in procs)
    # each kernel compiled by one of them (which one is a race: one may take row, the other step_closed)
    built = [name for o in outs for line in o.splitlines() if line.startswith("compiled k in")
             for name in line.split(": ", 1)[1].split(";")[0].split(", ")]
    assert sorted(built) == ["row", "step_closed"], outs
    libs = {line for o in outs for line in o.splitlines() if line.startswith("library")}
    assert len(libs) == 1


def test_auto_steps_down_with_one_warning_and_a_named_engine_fails_in_one_line(paper, monkeypatch):
    """No C compiler: auto runs the casadi engine and says why; engine="generated" refuses with the reason."""
    from bilateral.sim import engine, kernels
    monkeypatch.setattr(kernels, "c_compiler", lambda: None)
    options = SimulationOptions(duration_s=0.05)
    ctl = paper.controller("baseline")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = simulate(paper.system, ctl, options)
    assert res.metadata["engine"] == "casadi" and "no C compiler" in res.metadata["engine_reason"]
    assert len(caught) == 1 and "running on the casadi engine" in str(caught[0].message)
    with pytest.raises(EngineError, match="generated engine cannot run this system: no C compiler"):
        simulate(paper.system, ctl, options, engine="generated")
    # and without CasADi at all: the reference path, again with the reason
    monkeypatch.setitem(engine._FOUND, "casadi", False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = simulate(paper.system, ctl, options)
    assert res.metadata["engine"] == "python" and "CasADi is not installed" in res.metadata["engine_reason"]
