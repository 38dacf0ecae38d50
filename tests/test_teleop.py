"""The two-site loop: the lock-step run reproduces the sampled simulation, the watchdog, safe state and ramped
re-engagement behave as documented, losses are survived and counted, limits hold in the device layer."""

import dataclasses
import math

import numpy as np
import pytest

from bilateral.models.actuators import Actuator
from bilateral.models.robots.base import model_terms
from bilateral.realtime.devices import DeviceLimits, TickClock, clip_torque, simulated_robot
from bilateral.realtime.lockstep import run_lockstep
from bilateral.realtime.recording import SiteLog, read_log
from bilateral.realtime.settings import TeleopSettings
from bilateral.realtime.site import safe_torque
from bilateral.realtime.tick import MODES
from bilateral.sim.engine import simulate
from bilateral.studies.scenario import load_scenario

ENGAGED, SAFE, RAMP = MODES.index("engaged"), MODES.index("safe"), MODES.index("ramp")


def sampled_paper(**over):
    data = {"simulation.mode": "sampled"}
    data.update(over)
    return load_scenario("paper", data)


@pytest.mark.parametrize("controller, duration", [("proposed", 0.8), ("baseline", 0.3), ("wdob", 0.3), ("mdob", 0.3)])
def test_lockstep_run_with_no_delay_equals_the_sampled_simulation(controller, duration):
    """Same ticks, same torques: the sites run the simulator's controller tick and plant steps (the compiled
    sites are checked through the switch of the disturbances at 2 s below)."""
    sc = sampled_paper()
    ticks = round(duration * sc.options.rate_hz) + 1
    res, sites = run_lockstep(sc, controller, ticks=ticks)
    ref = simulate(sc.system, sc.controller(controller), dataclasses.replace(sc.options, duration_s=duration),
                   engine="python")
    assert res.metadata["status"] == "completed" and len(res.t) == ticks == len(ref.t)
    assert np.array_equal(res.t, ref.t)
    for key in ("q_m", "qd_m", "q_s", "qd_s", "f_h", "f_e"):
        assert np.max(np.abs(res[key] - ref[key])) < 1e-9, key
    for key in ("tau_m", "tau_s"):                    # torques of 10-300 N·m
        assert np.max(np.abs(res[key] - ref[key])) < 1e-9 * max(1.0, np.max(np.abs(ref[key]))), key
    for name in sc.controller(controller).signal_names:
        assert np.max(np.abs(res[name] - ref[name])) < 1e-8, name


#: every real-world effect of the chain and the network on the paper's arms: quantisation, filtered velocities, a
#: biased, noisy, filtered force sensor, a measurement delay, torque limits, lag, friction, model mismatch, the
#: reconstructed force channel, a network with delay, jitter and loss (limits the linear DOBs survive: they
#: clip in the paper-realistic case below)
EVERY_EFFECT = {
    "simulation.mode": "sampled", "simulation.exogenous_force_rate": "reconstructed",
    "network": {"placement": "master",
                "measurements": {"delay_s": 0.002, "jitter_bound_s": 0.001, "loss_probability": 0.02},
                "commands": {"delay_s": 0.002, "jitter_bound_s": 0.001, "loss_probability": 0.02}},
    "master.sensors": {"encoder_counts": 65536, "velocity": "filtered", "velocity_cutoff_rad_s": 1000.0,
                       "force_noise_N": 0.05, "force_bias_N": 0.02, "force_cutoff_rad_s": 1000.0},
    "slave.sensors": {"encoder_counts": 65536, "velocity": "filtered", "velocity_cutoff_rad_s": 1000.0,
                      "force_noise_N": 0.05, "force_bias_N": 0.02, "force_cutoff_rad_s": 1000.0, "delay_ticks": 1},
    "master.actuator": {"torque_limit_Nm": [1000.0, 1000.0], "lag_time_constant_s": 0.0002,
                        "viscous_friction_Nms_rad": 0.1, "coulomb_friction_Nm": 0.2},
    "slave.actuator": {"torque_limit_Nm": [1000.0, 1000.0], "lag_time_constant_s": 0.0002,
                       "viscous_friction_Nms_rad": 0.1, "coulomb_friction_Nm": 0.2},
    "master.controller_model": {"mass_scale": 0.98},
    "controllers.model": {"operator_damping_Ns_m": 118.0, "environment_stiffness_N_m": 1010.0},
}


#: the linear DOBs with every effect on are chaotic: a rounding difference (numpy's against the C kernels') grows
#: about tenfold every 30 ms (measured), so on the compiled sites they are held to their first 150 ticks; the Python
#: sites compute what the simulator computes and are held to every tick
CHAOTIC = {"mdob", "wdob"}


def _equal_to_the_simulation(sc, controller, duration, compiled, cap=None):
    ticks = round(duration * sc.options.rate_hz) + 1
    res, sites = run_lockstep(sc, controller, ticks=ticks, compiled=compiled, notify=lambda _: None)
    assert all(s.compiled == compiled for s in sites.values())
    ref = simulate(sc.system, sc.controller(controller), dataclasses.replace(sc.options, duration_s=duration),
                   engine="python")
    # compare while the simulated run goes on and both sites are engaged (a linear DOB that runs away is
    # stopped by the simulator and put in its safe state by the sites: from there on they differ by design)
    engaged = (res["mode_m"][:, 0] == ENGAGED) & (res["mode_s"][:, 0] == ENGAGED)
    rows = min(len(ref.t) - (0 if ref.completed else 1), int(np.argmin(engaged)) if not engaged.all() else len(res.t))
    assert rows >= 150, (controller, rows)
    rows = min(rows, cap or rows)
    assert set(ref.signals) <= set(res.signals)
    for key in ref.signals:
        a, b = res[key][:rows], ref[key][:rows]
        scale = 1.0 if key in ("q_m", "q_s", "x_m", "x_s", "e_P", "q_m_meas", "q_s_meas") else max(1.0, np.abs(b).max())
        assert np.max(np.abs(a - b)) <= 1e-9 * scale, (key, np.max(np.abs(a - b)))
    return res, ref


@pytest.mark.parametrize("compiled", [False, True], ids=["python sites", "compiled sites"])
@pytest.mark.parametrize("controller", ["proposed", "mdob", "wdob", "baseline"])
def test_a_lockstep_run_with_every_effect_equals_the_sampled_simulation(controller, compiled):
    """The two sites (devices with the scenario's sensors and actuators, the network through the in-process
    link) reproduce the sampled simulation: true state, forces and torques, the controller's readings, its
    commands and estimates, tick for tick."""
    if compiled:
        pytest.importorskip("numba", reason="the compiled sites need the fast extra")
        pytest.importorskip("casadi", reason="the compiled sites need the fast extra")
    sc = load_scenario("paper", EVERY_EFFECT)
    res, _ = _equal_to_the_simulation(sc, controller, 0.3, compiled, 150 if compiled and controller in CHAOTIC else None)
    assert res.metadata["packets_lost"]["master"] > 0 and res.metadata["packets_lost"]["slave"] > 0


@pytest.mark.parametrize("compiled", [False, True], ids=["python sites", "compiled sites"])
@pytest.mark.parametrize("controller", ["proposed", "baseline"])
def test_paper_realistic_in_lockstep_equals_its_sampled_simulation(controller, compiled):
    """paper-realistic as shipped: its torque limits clip, its network delays 5-6 ticks."""
    if compiled:
        pytest.importorskip("numba", reason="the compiled sites need the fast extra")
        pytest.importorskip("casadi", reason="the compiled sites need the fast extra")
    sc = load_scenario("paper-realistic")
    res, ref = _equal_to_the_simulation(sc, controller, 0.4, compiled)
    assert ref["saturated_m"].any() or ref["saturated_s"].any()


@pytest.mark.parametrize("compiled", [False, True], ids=["python sites", "compiled sites"])
def test_a_redundant_pair_of_different_joint_counts_runs_in_lockstep_as_simulated(compiled):
    """A 2-DOF master and a 3-DOF slave: the packets carry the remote robot's joints both ways, and the run is
    the sampled simulation's."""
    if compiled:
        pytest.importorskip("numba", reason="the compiled sites need the fast extra")
        pytest.importorskip("casadi", reason="the compiled sites need the fast extra")
    sc = load_scenario("redundant", {"simulation.mode": "sampled"})
    assert (sc.system.master.n, sc.system.slave.n) == (2, 3)
    _equal_to_the_simulation(sc, "proposed", 0.3, compiled)


def test_compiled_sites_agree_with_the_generated_engine():
    pytest.importorskip("casadi", reason="the compiled kernels need the fast extra")
    pytest.importorskip("numba", reason="the compiled kernels need the fast extra")
    sc = sampled_paper()
    res, _ = run_lockstep(sc, "proposed", ticks=2201, compiled=True)     # through the switch at 2 s
    ref = simulate(sc.system, sc.controller("proposed"), dataclasses.replace(sc.options, duration_s=2.2),
                   engine="generated", notify=lambda _: None)
    assert np.max(np.abs(res["q_s"] - ref["q_s"])) < 1e-9
    assert np.max(np.abs(res["tau_s"] - ref["tau_s"])) < 1e-9 * np.max(np.abs(ref["tau_s"]))


def test_a_100_ms_delay_spike_trips_the_watchdog_then_reengages_with_a_bounded_ramp():
    sc = sampled_paper()
    settings = TeleopSettings(transport="inprocess")
    rate = sc.options.rate_hz
    res, sites = run_lockstep(sc, "proposed", ticks=2501, spike=(1.0, 0.1, 0.1), settings=settings,
                              compiled=True)      # (the Python steps where the kernels cannot be built)
    bound = settings.reengage_torque_rate_Nm_s / rate
    for name, site in sites.items():
        modes = [(e["to"], e["tick"], e["cause"]) for e in site.events]
        to_safe = [m for m in modes if m[0] == "safe"]
        assert len(to_safe) == 1
        # the last packet before the spike left at tick 999; the watchdog of 5 ms expires at tick 1004
        assert to_safe[0][1] == 999 + round(settings.watchdog_s * rate) and "watchdog" in to_safe[0][2]
        assert [m[0] for m in modes] == ["engaged", "safe", "resync", "ramp", "engaged"]
        sfx = "m" if name == "master" else "s"
        tau, mode = res[f"tau_{sfx}"], res[f"mode_{sfx}"][:, 0]
        q, qd, f = res[f"q_{sfx}"], res[f"qd_{sfx}"], res["f_h" if name == "master" else "f_e"]
        robot = sc.system.master if name == "master" else sc.system.slave
        free = DeviceLimits(np.full(robot.n, np.inf))

        def hold(k):
            return safe_torque(robot, q[k], qd[k], f[k], sc.system.sigma, settings.safe_damping_Nms_rad, free)
        ramp = np.nonzero(mode == RAMP)[0]
        assert ramp.size > 10 and np.all(np.diff(ramp) == 1)
        # the torque is the hold plus at most A = (ticks into the ramp) × bound: re-engagement adds ≤ bound per tick
        for i, k in enumerate(ramp):
            assert np.max(np.abs(tau[k] - hold(k))) <= (i + 1) * bound + 1e-9
        assert mode[-1] == ENGAGED
        held = np.nonzero(mode == SAFE)[0]             # the safe state's torque is the hold of safe_torque
        assert np.allclose(tau[held[len(held) // 2]], hold(held[len(held) // 2]), rtol=1e-12, atol=1e-12)
    assert sites["master"].receiver.dropped["replayed"] > 0   # the delayed packets arrive after newer ones: dropped
    # tracking is back after the re-engagement: the last 0.5 s as tight as before the spike
    e = np.linalg.norm(res["e_P"], axis=1)
    assert np.max(e[-500:]) < 2e-3 and np.isfinite(res["q_s"]).all()


def test_ten_percent_packet_loss_is_survived_and_counted():
    sc = sampled_paper(**{"network.placement": "master", "network.measurements.loss_probability": 0.1,
                          "network.commands.loss_probability": 0.1})
    res, sites = run_lockstep(sc, "proposed", ticks=3001, compiled=True)
    assert len(res.t) == 3001
    sent = 3001
    lost = res.metadata["packets_lost"]
    for k in ("master", "slave"):
        assert 0.08 * sent < lost[k] < 0.12 * sent
    for name, site in sites.items():                   # every packet that was not lost was accepted
        peer = "slave" if name == "master" else "master"
        assert site.receiver.accepted == sent - lost[name] and site.receiver.dropped_total == 0, peer
    e = np.linalg.norm(res["e_P"], axis=1)
    assert np.isfinite(e).all() and np.max(e[-1000:]) < 5e-3


def test_torque_limits_are_enforced_by_the_device_whatever_is_asked():
    sc = sampled_paper()
    clock = TickClock(1000.0)
    dev = simulated_robot(sc.system, "slave", clock, actuator=Actuator(np.array([50.0, 20.0])))
    dev.enable()
    assert np.array_equal(dev.write(np.array([1e9, -1e9])), [50.0, -20.0])
    assert np.array_equal(dev.write(np.array([math.nan, 3.0])), [0.0, 3.0])
    dev.disable()
    assert np.array_equal(dev.write(np.array([10.0, 10.0])), [0.0, 0.0])
    lim = DeviceLimits(np.array([1.0, np.inf]))
    assert np.array_equal(clip_torque(np.array([-3.0, -1e300]), lim), [-1.0, -1e300])


def test_safe_torque_is_gravity_and_contact_compensation_with_damping():
    sc = sampled_paper()
    robot = sc.system.slave
    rng = np.random.default_rng(3)
    for _ in range(20):
        q, qd, f = rng.normal(size=2), rng.normal(size=2), rng.normal(size=2) * 10
        tt = model_terms(robot, q, qd)
        got = safe_torque(robot, q, qd, f, 1.0, 5.0, DeviceLimits(np.full(2, np.inf)))
        assert np.allclose(got, tt.G + tt.J.T @ f - 5.0 * qd, rtol=1e-13, atol=1e-12)
        lim = DeviceLimits(np.array([1.0, 2.0]))
        assert np.all(np.abs(safe_torque(robot, q, qd, f, 1.0, 5.0, lim)) <= lim.torque_Nm)


def test_a_site_log_cut_mid_row_loses_only_that_row(tmp_path):
    log = SiteLog(tmp_path / "m.log", {"site": "master"}, [("a", 1), ("b", 2)], flush_s=0.0)
    for i in range(5):
        log.row(np.array([i, 2.0 * i, 3.0 * i]))
    log.close()
    raw = (tmp_path / "m.log").read_bytes()
    (tmp_path / "m.log").write_bytes(raw[:-12])       # a crash in the middle of the last row
    _, cols = read_log(tmp_path / "m.log")
    assert cols["a"][:, 0].tolist() == [0, 1, 2, 3] and cols["b"].shape == (4, 2)


@pytest.mark.parametrize("compiled", [False, True], ids=["python device", "compiled device"])
def test_a_device_warm_up_with_a_noisy_sensor_leaves_the_device_as_it_was(compiled):
    """The warm-up before a real-time run (its first calls load the compiled read and write) at a tick the noise
    covers, on a copy of the state."""
    if compiled:
        pytest.importorskip("numba", reason="the compiled device needs the fast extra")
        pytest.importorskip("casadi", reason="the compiled device needs the fast extra")
    from bilateral.realtime.build import make_device
    sc = load_scenario("paper-realistic")
    dev = make_device(sc, "slave", lambda: 0.0, compiled=compiled, notify=lambda _: None)
    assert dev.chain.noisy and dev.compiled == compiled
    before = [a.copy() for a in dev.ds]
    dev.warm_up()
    assert all(np.array_equal(a, b, equal_nan=True) for a, b in zip(before, dev.ds))
    assert np.all(np.isfinite(dev.read().q))


def _rewrite_log(path, keep):
    """The site log at ``path`` with only the rows ``keep`` (a boolean mask over its rows) left."""
    head, _ = read_log(path)
    raw = path.read_bytes()
    at = raw.index(b"\n") + 1
    rows = np.frombuffer(raw[at:], dtype="<f8").reshape(-1, head["width"])
    path.write_bytes(raw[:at] + rows[keep].tobytes())


@pytest.mark.parametrize("cut", ["short", "gap"])
def test_a_run_missing_ticks_of_its_plan_is_not_called_completed(tmp_path, cut):
    """A site log that ends early (a site that crashed) or skips ticks (a late loop): the merged run is stopped,
    and says which ticks are missing."""
    from bilateral.realtime.merge import merge_logs
    sc = sampled_paper()
    res, _ = run_lockstep(sc, "baseline", ticks=300, out_dir=tmp_path)
    assert res.completed and res.metadata["teleop"]["planned_ticks"] == 300
    keep = np.arange(300) < 200 if cut == "short" else (np.arange(300) < 100) | (np.arange(300) >= 110)
    _rewrite_log(tmp_path / "slave.log", keep)
    again = merge_logs(tmp_path / "master.log", tmp_path / "slave.log", sc, sc.controller("baseline"))
    assert not again.completed and again.metadata["status"] == "stopped"
    missing, first = (100, 200) if cut == "short" else (10, 100)
    assert f"ticks not run by both sites: {missing} of the 300 planned" in again.stop_reason
    assert f"the first: tick {first})" in again.stop_reason


def test_a_site_run_is_completed_only_when_every_tick_ran_engaged():
    from bilateral.realtime.process import EXIT, final_outcome
    assert final_outcome("completed", 1001, 1001, 0, "") == ("completed", "")
    out, why = final_outcome("completed", 1001, 998, 0, "")
    assert out == "ticks skipped" and why == "3 of 1001 ticks not run (missed deadlines)" and EXIT[out] != 0
    out, why = final_outcome("completed", 6001, 6001, 4470, "peer gone")
    assert out == "safe state" and why == "in the safe state for 74.5 % of the run (4470 ticks; last cause: peer gone)"
    assert final_outcome("completed", 6001, 5990, 10, "watchdog")[1].endswith("11 of 6001 ticks not run (missed "
                                                                              "deadlines)")
    assert final_outcome("SIGINT", 6001, 1806, 0, "") == ("SIGINT", "")
    assert len(set(EXIT.values())) == len(EXIT) and EXIT["completed"] == 0


class _Silent:
    """A transport that carries nothing."""

    peer_gone = None

    def send(self, data):
        pass

    def receive(self):
        return []

    def close(self):
        pass


def test_a_python_site_warms_up_at_a_singular_zero_pose_and_is_left_as_it_was():
    """The warm-up runs the phases on a copy at the zeroed state, where the paper's arm is stretched (singular):
    the command fails, the observers' step (which needs it) is skipped, nothing is raised (the Python site's
    warm-up raised AttributeError here: `bilateral teleop` without numba stopped at once; the compiled site's
    warm-up runs in every process test)."""
    from bilateral.realtime.build import build_site, controller_tick, make_device, rest_state
    compiled = False
    sc = sampled_paper()
    tick, ctl = controller_tick(sc, "proposed")
    rest = rest_state(sc, ctl)
    clock = TickClock(sc.options.rate_hz)
    dev = make_device(sc, "master", clock, compiled=compiled, rest_torque=rest["master"][1])
    site = build_site(sc, "master", dev, _Silent(), TeleopSettings(transport="udp"), placement="master", tick=tick,
                      rest=rest, clock=clock, compiled=compiled, initial=False)
    before = [a.copy() for a in site.s]
    site.warm_up()
    assert all(np.array_equal(a, b, equal_nan=True) for a, b in zip(before, site.s))


def test_a_teleop_run_writes_its_merged_trajectory_as_mat_too(tmp_path):
    from scipy.io import loadmat

    from bilateral.cli import main
    from bilateral.sim.result import Result
    assert main(["teleop", "paper", "--transport", "inprocess", "--duration", "0.05", "--format", "mat",
                 "--no-figures", "--out", str(tmp_path)]) in (0, 8)
    res = Result.load(tmp_path / "proposed")
    m = loadmat(tmp_path / "proposed" / "trajectory.mat")
    assert np.array_equal(m["tau_m"], res["tau_m"]) and m["t"].shape == (res.t.size, 1)
