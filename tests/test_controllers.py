"""Every registered controller honours the one contract (:class:`bilateral.control.base.Law`): the same checks run
over each, and over the suite's own example controller (``nonsmooth_controller.py``, added as a user would).

For each: its scenario keys come from its settings; it runs in continuous and sampled mode and inside the
realistic wrapper (sensors, actuators, a network) on every engine, the engines agreeing; and a lock-step
teleoperation of its two sites equals its sampled simulation with those effects on.
"""

from __future__ import annotations

import numpy as np
import pytest

from bilateral.control import CONTROLLERS, centralised, register, unregister
from bilateral.control.base import Law
from bilateral.models.settings import declared
from bilateral.realtime.lockstep import run_lockstep
from bilateral.sim.engine import simulate
from bilateral.studies.scenario import parse_scenario, read_scenario_data

FAST = [pytest.param("casadi", marks=pytest.mark.skipif(not __import__("importlib").util.find_spec("casadi"),
                                                        reason="needs the fast extra")),
        pytest.param("generated", marks=pytest.mark.skipif(not __import__("importlib").util.find_spec("numba"),
                                                           reason="needs the fast extra"))]

#: effects the linear DOBs survive (tests/test_teleop.py holds every effect on the four); no encoder quantisation
#: here: with quantised angles a one-ulp difference between numpy's and the C kernels' rounding can move a reading
#: by a whole count, which the filtered velocity of a linear DOB turns into a jump of 0.1 rad/s
EFFECTS = {
    "network": {"placement": "master", "measurements": {"delay_s": 0.002, "loss_probability": 0.02},
                "commands": {"delay_s": 0.001, "jitter_bound_s": 0.001}},
    "master.sensors": {"velocity": "filtered", "velocity_cutoff_rad_s": 1000.0, "force_bias_N": 0.02},
    "slave.sensors": {"force_noise_N": 0.05, "force_cutoff_rad_s": 1000.0},
    "slave.actuator": {"torque_limit_Nm": [1000.0, 1000.0], "lag_time_constant_s": 0.0002},
    "simulation.exogenous_force_rate": "reconstructed",     # ḟ^r from the readings, with the assumed impedances
}

ALL = centralised() + ["nonsmooth"]     # the site-local laws: tests/test_sitelocal.py


@pytest.fixture(scope="module", autouse=True)
def example():
    """The suite's example controller, registered with its one line for this module's tests."""
    from nonsmooth_controller import NonsmoothController
    register(NonsmoothController)
    yield NonsmoothController
    unregister("nonsmooth")


def scenario(name, duration=0.3, **over):
    data, source = read_scenario_data("paper")
    data["simulation"]["duration_s"] = duration
    data["phases"] = [{"name": "all", "start_s": 0.0, "end_s": duration}]
    data["controllers"]["run"] = [name]
    for k, v in over.items():
        node = data
        *path, last = k.split(".")
        for p in path:
            node = node.setdefault(p, {})
        node[last] = v
    return parse_scenario(data, source)


def _diff(a, b):
    return max(float(np.max(np.abs(a[k] - b[k])) / max(1.0, np.max(np.abs(b[k])))) for k in b.signals)


@pytest.mark.parametrize("name", ALL)
def test_the_contract_is_whole(name):
    law = CONTROLLERS[name]
    assert issubclass(law, Law) and law.name == name and law.style
    sc = scenario(name)
    ctl = sc.controller(name)
    assert ctl.law is law and isinstance(ctl.params, law.Params)
    assert len(ctl.signal_names) == len(ctl.signal_sizes) and ctl.state_size >= 0
    # every scenario key is a field of the settings, with a documentation line
    for field, _, spec in declared(law.settings):
        assert spec.doc, field
    # the gains come from the settings: a key changed in the scenario changes the parameters
    other = scenario(name, **{f"controllers.{name}.k_F": 7.5})
    assert other.controller(name).params != ctl.params


@pytest.mark.parametrize("engine", FAST)
@pytest.mark.parametrize("mode", ["continuous", "sampled", "realistic"])
@pytest.mark.parametrize("name", ALL)
def test_every_engine_runs_it_alike_in_every_mode(name, mode, engine):
    over = {"simulation.mode": "continuous" if mode == "continuous" else "sampled"}
    if mode == "realistic":
        over.update(EFFECTS)
    sc = scenario(name, **over)
    ctl = sc.controller(name)
    assert (mode == "realistic") == bool(getattr(ctl, "discrete", False))
    ref = simulate(sc.system, ctl, sc.options, engine="python")
    got = simulate(sc.system, ctl, sc.options, engine=engine, notify=lambda _: None)
    assert got.metadata["engine"] == engine and got.completed == ref.completed and len(got.t) == len(ref.t) > 100
    assert _diff(got, ref) < 1e-8, (name, mode, engine)


@pytest.mark.parametrize("effects", [False, True], ids=["ideal", "with effects"])
@pytest.mark.parametrize("name", ALL)
def test_its_lockstep_teleoperation_equals_its_sampled_simulation(name, effects):
    # (0.2 s: the example's saturated slave runs away at 0.25 s)
    sc = scenario(name, 0.2, **{"simulation.mode": "sampled", **(EFFECTS if effects else {})})
    res, _ = run_lockstep(sc, name)
    ref = simulate(sc.system, sc.controller(name), sc.options, engine="python")
    assert res.completed and ref.completed
    assert set(ref.signals) <= set(res.signals)
    for k in ref.signals:
        assert np.max(np.abs(res[k] - ref[k])) <= 1e-9 * max(1.0, np.abs(ref[k]).max()), (name, k)


def test_a_law_without_its_parts_is_refused_at_registration():
    class Half(Law):
        name = "half"

    with pytest.raises(TypeError, match="is not a complete controller"):
        register(Half)
    assert "half" not in CONTROLLERS
