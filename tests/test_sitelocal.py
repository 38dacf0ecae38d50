"""The site-local laws (bilateral.control.coupling) and their simulation (bilateral.control.sitelocal): each half
sees only its own robot and the packets that reached it, the passivity layer keeps the observed energy at zero or
above, the local NDOB finds its robot's disturbance, and every engine runs them alike."""

import numpy as np
import pytest

from bilateral.control import CONTROLLERS, is_site_local
from bilateral.control.passivity import PORT
from bilateral.models.settings import declared
from bilateral.sim.engine import simulate
from bilateral.studies.scenario import parse_scenario, read_scenario_data

LOCAL = [name for name, law in CONTROLLERS.items() if is_site_local(law)]
E_IN, E_OUT, DISSIPATED, DAMPING, W = (int(p) for p in PORT)


def scenario(duration=0.5, one_way_s=0.0, jitter_s=0.0, loss=0.0, name="paper", **over):
    data, source = read_scenario_data(name)
    data["simulation"].update(duration_s=duration, mode="sampled", rate_hz=1000.0)
    data["phases"] = [{"name": "all", "start_s": 0.0, "end_s": duration}]
    if one_way_s or jitter_s or loss:
        ch = {"delay_s": one_way_s, "jitter_bound_s": jitter_s, "loss_probability": loss}
        data["network"] = {"placement": "master", "measurements": dict(ch), "commands": dict(ch)}
    for k, v in over.items():
        node = data
        *path, last = k.split(".")
        for p in path:
            node = node.setdefault(p, {})
        node[last] = v
    return parse_scenario(data, source)


def run(name, sc, engine="auto"):
    return simulate(sc.system, sc.controller(name), sc.options, engine=engine, notify=lambda _: None)


def test_the_site_local_laws_are_registered_whole_and_not_in_the_default_run():
    assert set(LOCAL) >= {"pf", "pp", "pp-tdpa", "wave", "ndob-wave", "ndob-tdpa"}
    sc = scenario()
    for name in LOCAL:
        law = CONTROLLERS[name]
        assert law.style and all(spec.doc for _, _, spec in declared(law.settings)), name
        ctl = sc.controller(name)
        assert ctl.discrete and ctl.law is law and len(ctl.signal_names) == len(ctl.signal_sizes)
    data, source = read_scenario_data("device3d")
    data["controllers"].pop("run", None)
    assert not any(n in parse_scenario(data, source).run for n in LOCAL)


def test_a_site_local_law_in_continuous_mode_is_one_line():
    from bilateral.sim.options import SimulationError
    sc = parse_scenario(*read_scenario_data("paper"))
    with pytest.raises(SimulationError, match='site-local.*sampled mode only'):
        simulate(sc.system, sc.controller("wave"), sc.options)


@pytest.mark.parametrize("engine", [
    pytest.param("generated", marks=pytest.mark.skipif(not __import__("importlib").util.find_spec("numba"),
                                                       reason="needs the fast extra"))])
@pytest.mark.parametrize("name", ["pf", "wave", "ndob-tdpa"])
def test_every_engine_runs_a_site_local_law_alike_over_a_jittered_lossy_link(name, engine):
    sc = scenario(0.3, one_way_s=0.004, jitter_s=0.003, loss=0.05,
                  **{"controllers.wave.wave_filter_cutoff_hz": 20.0, "controllers.wave.drift_gain_1_s": 2.0,
                     "slave.sensors.force_noise_N": 0.1})
    ref, got = run(name, sc, "python"), run(name, sc, engine)
    assert ref.completed and got.completed and got.metadata["engine"] == engine
    for k in ref.signals:
        assert np.max(np.abs(got[k] - ref[k])) <= 1e-8 * max(1.0, np.abs(ref[k]).max()), (name, k)


def test_each_half_reads_the_other_sites_packet_one_tick_late_at_the_least_and_the_delay_late_over_a_link():
    """``pf``: the master's torque at tick k is β f̃_e of the slave's packet of tick k − max(d, 1) (d the link's
    delay in ticks) with its own gravity, damping and contact terms, nothing of the slave's present."""
    for delay_ticks in (0, 7):
        sc = scenario(0.2, one_way_s=delay_ticks / 1000.0)
        res = run("pf", sc, "python")
        f_e, tau = res["f_e_meas"], res["tau_cmd_m"]
        ctl = sc.controller("pf")
        beta = ctl.inner.model.beta
        from bilateral.control.nfl import task_force
        from bilateral.models.robots.base import model_terms
        lag = max(1, delay_ticks)
        for k in (lag + 3, 60, 150):
            q, qd, f_h = res["q_m_meas"][k], res["qd_m_meas"][k], res["f_h_meas"][k]
            tm = model_terms(sc.system.master, q, qd)
            sigma = ctl.inner.model.sigma
            force = beta * f_e[k - lag] - 5.0 * (tm.J @ qd) + task_force(tm, tm.G) + (sigma + 1.0) * f_h
            assert np.allclose(tau[k], tm.J.T @ force, rtol=1e-9, atol=1e-9), (delay_ticks, k)
            other = beta * f_e[k - lag + 1] - 5.0 * (tm.J @ qd) + task_force(tm, tm.G) + (sigma + 1.0) * f_h
            assert not np.allclose(tau[k], tm.J.T @ other, rtol=1e-6, atol=1e-6)


def test_the_tdpa_lets_no_port_give_out_energy_it_does_not_have_unless_its_damping_is_at_its_cap():
    """``pp`` over a 2 × 60 ms link: without the passivity controllers the observers see the channel give out more
    than came in (W < 0, by a tenth of a joule and more); with them, a port's observed energy W never falls at a
    tick where it ends below zero unless that tick's damping was at its cap (the controller did all it may; the
    deficit is reported, not hidden), the deficit stays a tenth of the bare coupling's at most, and the energy
    their damping took is what they report."""
    sc = scenario(3.0, one_way_s=0.06)
    bare, held = run("pp", sc), run("pp-tdpa", sc)
    assert bare.completed and held.completed
    w_bare = min(bare["passivity_m"][:, W].min(), bare["passivity_s"][:, W].min())
    assert w_bare < -0.1
    cap = CONTROLLERS["pp-tdpa"].settings().tdpa_damping_max_Ns_m
    for port in ("passivity_m", "passivity_s"):
        p = held[port]
        fell = (np.diff(p[:, W]) < -1e-12) & (p[1:, W] < -1e-9)
        assert np.all(p[1:, DAMPING][fell] >= cap - 1e-9), port
        assert p[:, W].min() > 0.1 * w_bare
        assert np.all(p[:, DAMPING] >= 0) and np.all(p[:, DAMPING] <= cap)
        assert np.all(np.diff(p[:, DISSIPATED]) >= -1e-12) and np.all(np.diff(p[:, E_IN]) >= -1e-12)
        assert bare[port][:, DISSIPATED].max() == 0.0 and bare[port][:, DAMPING].max() == 0.0
    assert held["passivity_m"][-1, DISSIPATED] + held["passivity_s"][-1, DISSIPATED] > 0.1


def test_the_local_ndob_finds_its_robots_constant_disturbance():
    """Table 3's constant disturbances (10 N·m per master joint, 20 per slave joint, from t = 4 s): each site's NDOB
    (30), fed the torque its actuators applied, converges to its own robot's (ė_d = −L e_d at a constant d, eq. (32)),
    to within about 1 % (the observer is stepped at 1 kHz with the torque of the tick before); before the
    disturbances start, it stays near zero."""
    data, source = read_scenario_data("paper")
    data["simulation"].update(mode="sampled", rate_hz=1000.0)
    sc = parse_scenario(data, source)
    for name in ("ndob-wave", "ndob-tdpa"):
        res = run(name, sc)
        assert res.completed
        last = res.t > 5.5
        assert np.allclose(res["d_hat_m"][last], 10.0, atol=0.15), name
        assert np.allclose(res["d_hat_s"][last], 20.0, atol=0.15), name
        early = (res.t > 1.0) & (res.t < 2.0)
        assert np.abs(res["d_hat_m"][early]).max() < 0.15 and np.abs(res["d_hat_s"][early]).max() < 0.15, name


def test_the_reaction_force_observer_reads_the_contact_force_and_counts_a_disturbance_as_contact():
    """``4ch-rfob`` on the paper's arms with physical contacts (``contact_sign = "applied"``): each site's f̂ from
    its NDOB's lumped estimate. Disturbance-free (0.5-2 s) it equals the measured contact force within the
    observer's lag (1.5 % of the largest force); under Table 3's constant disturbances (from 4 s) it is off by exactly what
    the RFOB cannot tell from contact, ``σ J⁻ᵀ(q) d``, within the same lag."""
    sc = scenario(5.0, **{"system.contact_sign": "applied"})
    res = run("4ch-rfob", sc)
    assert res.completed, res.stop_reason
    sigma = sc.system.sigma
    for site, robot, q, f, d in (("s", sc.system.slave, res["q_s"], res["f_e"], 20.0),
                                 ("m", sc.system.master, res["q_m"], res["f_h"], 10.0)):
        err = res[f"f_hat_{site}"] - f
        free = (res.t > 0.5) & (res.t <= 2.0)
        lag = 0.015 * np.abs(f).max()
        assert np.abs(err[free]).max() < lag, site
        late = res.t > 4.5
        offset = np.array([sigma * np.linalg.solve(robot.J(x).T, np.full(2, d)) for x in q[late]])
        assert np.abs(offset).min() > 5.0
        assert np.abs(err[late] - offset).max() < lag, site


@pytest.mark.parametrize("name", ["wave", "ndob-tdpa"])
def test_the_passive_laws_hold_a_one_second_round_trip_on_the_papers_scenario(name):
    """500 ms each way with the paper's contacts and operator, the time-varying disturbances from 2 s: the run
    completes (no runaway), the arms stay within 0.2 m of each other and the forces within 100 N of the goal."""
    data, source = read_scenario_data("paper")
    data["simulation"].update(mode="sampled", rate_hz=1000.0, duration_s=3.5)
    data["phases"] = [{"name": "all", "start_s": 0.0, "end_s": 3.5}]
    data["network"] = {"placement": "master", "measurements": {"delay_s": 0.5}, "commands": {"delay_s": 0.5}}
    sc = parse_scenario(data, source)
    res = run(name, sc)
    assert res.completed, res.stop_reason
    assert np.linalg.norm(res["e_P"], axis=1).max() < 0.2 and np.linalg.norm(res["e_F"], axis=1).max() < 100.0


def test_a_workspace_wall_pushes_only_inward_beyond_its_radius_and_gives_back_no_more_than_it_stored():
    """:func:`~bilateral.control.coupling.workspace_force` at random states: zero inside the ball; outside, along
    the inward normal with magnitude ``k δ + clip(d n·ẋ, −k δ, k δ)`` (continuous: zero at the wall); and along a
    path that leaves the ball and comes back, the work it does on the robot is never positive (passive)."""
    from bilateral.control.coupling import Wall, workspace_force
    rng = np.random.default_rng(7)
    wall = Wall(np.array([0.2, 0.0, 0.1]), 0.04, 1000.0, 5.0)
    for _ in range(200):
        e = rng.normal(size=3)
        e *= rng.uniform(0.0, 0.08) / np.linalg.norm(e)
        xd = rng.normal(scale=0.3, size=3)
        f = workspace_force(wall, wall.centre + e, xd)
        rho = np.linalg.norm(e)
        if rho <= wall.radius:
            assert np.all(f == 0.0)
            continue
        n = e / rho
        spring = wall.k * (rho - wall.radius)
        push = spring + min(max(wall.d * (n @ xd), -spring), spring)
        assert np.allclose(f, -push * n, rtol=1e-12, atol=1e-15) and 0.0 <= push <= 2 * spring
    t = np.linspace(0.0, 1.0, 20001)
    for direction in rng.normal(size=(10, 3)):
        direction /= np.linalg.norm(direction)
        depth = rng.uniform(0.001, 0.02)
        path = wall.centre + np.outer((wall.radius + depth) * np.sin(np.pi * t) ** 2, direction)
        speed = np.gradient(path, t, axis=0)
        power = np.array([workspace_force(wall, x, v) @ v for x, v in zip(path, speed)])
        assert np.trapezoid(power, t) <= 1e-9 and power.min() < 0.0


def test_the_wave_law_on_device3d_holds_a_one_second_round_trip_inside_the_masters_workspace():
    """device3d at 500 ms each way: the operator pushes the light master out before the slave's first wave
    returns; without a workspace the arm reaches its stretched (singular) pose just after 1 s and the run stops,
    within the shipped 4 cm workspace it completes and never comes within 0.01 of singular."""
    bare = scenario(1.5, one_way_s=0.5, name="device3d", **{"controllers.wave.workspace_radius_master_m": 0.0})
    walled = scenario(1.5, one_way_s=0.5, name="device3d")
    assert walled.controller_options["wave"]["settings"].workspace_radius_master_m == 0.04
    res = run("wave", bare)
    assert not res.completed and "master Jacobian near-singular" in res.stop_reason
    assert 1.0 < float(res.metadata["stop_time_s"]) < 1.5
    res = run("wave", walled)
    assert res.completed, res.stop_reason
    reach = np.linalg.norm(res["x_m"] - res["x_m"][0], axis=1)
    assert 0.035 < reach.max() < 0.045 and res["sv_min_m"].min() > 0.02


LINK = {"slave.sensors.force_noise_N": 0.05, "master.sensors.velocity": "filtered",
        "master.sensors.velocity_cutoff_rad_s": 1000.0, "slave.actuator.torque_limit_Nm": [1000.0, 1000.0],
        "slave.actuator.lag_time_constant_s": 0.0002}


@pytest.mark.parametrize("name", LOCAL)
def test_its_two_sites_in_lockstep_equal_its_sampled_simulation_over_a_jittered_lossy_link(name):
    """The two sites of ``bilateral teleop`` (each running its half on its own readings, the payloads in packets of
    kind "local" through the lock-step link) take the simulator's numbers exactly: readings, torques, the halves'
    signals and the ports' energies."""
    from bilateral.realtime.lockstep import run_lockstep
    sc = scenario(0.25, one_way_s=0.006, jitter_s=0.004, loss=0.05, **LINK)
    res, sites = run_lockstep(sc, name)
    ref = run(name, sc, "python")
    assert res.completed and ref.completed and len(res.t) == len(ref.t) == 251
    assert all(s.is_local for s in sites.values()) and res.metadata["packets_lost"]["slave"] > 0
    for k in ref.signals:
        assert np.max(np.abs(res[k] - ref[k])) <= 1e-12 * max(1.0, np.abs(ref[k]).max()), (name, k)


@pytest.mark.skipif(not __import__("importlib").util.find_spec("numba"), reason="needs the fast extra")
@pytest.mark.parametrize("name", ["wave", "ndob-tdpa", "4ch-rfob"])
def test_its_compiled_sites_take_the_same_numbers(name):
    """Each site's half compiled (its kernels traced from the same half tick, inside the compiled site) on
    compiled devices: the simulator's numbers to rounding, the workspace walls too (a 1 mm ball: they act)."""
    from bilateral.realtime.lockstep import run_lockstep
    walls = {f"controllers.{name}.workspace_radius_{site}_m": 0.001 for site in ("master", "slave")}
    sc = scenario(0.25, one_way_s=0.006, jitter_s=0.004, loss=0.05, **LINK, **walls)
    res, sites = run_lockstep(sc, name, compiled=True)
    ref = run(name, sc, "python")
    assert set(res.metadata["ran"].values()) == {"compiled site, compiled device"}
    assert res.completed and len(res.t) == len(ref.t)
    assert np.linalg.norm(ref["x_m"] - ref["x_m"][0], axis=1).max() > 0.002      # beyond the master's wall
    for k in ref.signals:
        assert np.max(np.abs(res[k] - ref[k])) <= 1e-9 * max(1.0, np.abs(ref[k]).max()), (name, k)


@pytest.mark.parametrize("name", ["ndob-tdpa"])
def test_two_site_processes_through_the_link_emulator_at_50_ms_each_way_with_2_percent_loss(tmp_path, name):
    """``bilateral link`` (its own process: 50 ms each way, 2 % of the packets lost, seeded) between the two site
    processes of ``bilateral teleop`` over UDP: each site runs its half on what reaches it, the run completes on
    both sites without a tick in the safe state, the round trip the sites measure is the link's, and the merged
    run tracks as the simulation over the same link says it should (within a few millimetres) and its ports'
    observed energy stays bounded (W above −1 J). The watchdog is 20 ms and the overrun 100 ticks: a loaded
    2-core machine delays a packet beyond the default 5 ms and stalls a site for 10 ticks now and then (the link's
    own losses leave gaps of a few ms at most)."""
    import json
    import signal
    import subprocess
    import sys
    link = subprocess.Popen([sys.executable, "-m", "bilateral.cli", "link", "--master", "127.0.0.1:47501", "--slave",
                             "127.0.0.1:47502", "--to-slave", "127.0.0.1:47503", "--to-master", "127.0.0.1:47504",
                             "--delay-ms", "50", "--loss", "0.02", "--seed", "3"], stdout=subprocess.PIPE, text=True)
    try:
        p = subprocess.run([sys.executable, "-m", "bilateral.cli", "teleop", "paper", "--controller", name,
                            "--transport", "udp", "--duration", "2.0", "--no-figures", "--out", str(tmp_path),
                            "--set", "teleop.watchdog_s=0.02", "--set", "teleop.overrun_ticks=100",
                            "--set", 'teleop.master_udp="127.0.0.1:47501"', "--set",
                            'teleop.slave_udp="127.0.0.1:47502"', "--set", 'teleop.udp_to_slave="127.0.0.1:47503"',
                            "--set", 'teleop.udp_to_master="127.0.0.1:47504"'],
                           capture_output=True, text=True, timeout=240)
    finally:
        link.send_signal(signal.SIGINT)
        counts = link.communicate(timeout=30)[0]
    assert p.returncode in (0, 8), (p.stdout[-1500:], p.stderr[-1500:])
    for site in ("master", "slave"):
        s = json.loads((tmp_path / f"{site}.timing.json").read_text())
        assert s["outcome"] in ("completed", "ticks skipped") and "safe" not in s.get("detail", ""), s
        assert 0.100 <= s["round_trip"]["p50_us"] * 1e-6 <= 0.110, s["round_trip"]
        assert 0.050 <= s["one_way"]["p50_us"] * 1e-6 <= 0.055, s["one_way"]       # each packet's, as measured
    assert "lost" in counts
    m = json.loads((tmp_path / "metrics.json").read_text())
    c = m["controllers"][name]                # (a loaded machine may skip a tick: no tick in the safe state)
    assert c["status"] == "completed" or c["stop_reason"].startswith("ticks not run"), c["stop_reason"]
    rms = m["controllers"][name]["phases"]["disturbance-free"]["e_P_rms"]
    data, source = read_scenario_data("paper")
    data["simulation"].update(mode="sampled", duration_s=2.0)
    data["phases"] = [{"name": "disturbance-free", "start_s": 0.0, "end_s": 2.0}]
    ch = {"delay_s": 0.05, "loss_probability": 0.02}
    data["network"] = {"placement": "master", "measurements": dict(ch), "commands": dict(ch)}
    sim = run(name, parse_scenario(data, source))
    first = sim.t <= 2.0
    sim_rms = float(np.sqrt(np.mean(np.sum(sim["e_P"][first] ** 2, axis=1))))
    assert sim.completed and abs(rms - sim_rms) < 0.005, (rms, sim_rms)
    from bilateral.sim.result import Result
    merged = Result.load(tmp_path / name)
    assert min(merged["passivity_m"][:, W].min(), merged["passivity_s"][:, W].min()) > -1.0


@pytest.mark.parametrize("name", ["pp-tdpa", "ndob-tdpa", "4ch-tdpa"])
def test_the_ports_energies_are_the_sum_of_their_logged_powers_and_the_damping_acts_only_when_w_would_fall(name):
    """From the logged readings and coupling forces alone (not the law's code): each port's E_in and E_out are the
    sums of T max(±P, 0) of its power P = −scale F_c·J(q̃) v (scale 1/(α β) at the master); the damping γ of a tick
    is positive exactly when the uncontrolled force F_c + γ ẋ would have left W = E_in(peer) − E_out below zero,
    and a positive γ below its cap leaves W at zero (or, after a capped tick left a deficit, lets nothing out)."""
    sc = scenario(2.0, one_way_s=0.03)
    res = run(name, sc)
    assert res.completed
    T = 1.0 / sc.options.rate_hz
    cap = CONTROLLERS[name].settings().tdpa_damping_max_Ns_m
    alpha, beta = sc.system.alpha, sc.system.beta
    acted = 0
    for tag, robot, scale in (("m", sc.system.master, 1.0 / (alpha * beta)), ("s", sc.system.slave, 1.0)):
        port = res[f"passivity_{tag}"]
        q, v, f = res[f"q_{tag}_meas"], res[f"qd_{tag}_meas"], res[f"coupling_{tag}"]
        xd = np.array([robot.J(qk) @ vk for qk, vk in zip(q, v)])
        p = -scale * np.sum(f * xd, axis=1)
        assert np.allclose(port[:, E_IN], np.cumsum(np.maximum(p, 0)) * T, rtol=1e-9, atol=1e-12), tag
        assert np.allclose(port[:, E_OUT], np.cumsum(np.maximum(-p, 0)) * T, rtol=1e-9, atol=1e-12), tag
        gamma = port[:, DAMPING]
        p_free = -scale * np.sum((f + gamma[:, None] * xd) * xd, axis=1)        # the force before the damping
        peer = port[:, W] + port[:, E_OUT]                                       # the peer's E_in it used
        e_out_before = np.concatenate(([0.0], port[:-1, E_OUT]))
        w_free = peer - e_out_before - np.maximum(-p_free, 0) * T
        assert np.all(gamma[w_free >= 0] == 0.0), tag
        moving = np.sum(xd * xd, axis=1) > 1e-12
        assert np.all(gamma[(w_free < -1e-12) & moving] > 0), tag
        below = (gamma > 0) & (gamma < cap - 1e-9)
        # within its cap it leaves W at zero, or, where a deficit was left before (W < 0 already), lets no energy out
        held = np.isclose(port[:, W], 0.0, atol=1e-9) | (port[:, E_OUT] - e_out_before <= 1e-15)
        assert np.all(held[below]), tag
        acted += int(np.sum(gamma > 0))
    assert acted > 10


def test_the_admittance_port_never_gives_out_energy_it_lacks_and_its_drift_is_pulled_back_by_the_compensation():
    """``pp-tdpa`` with the slave's passivity controller of admittance causality (it damps the reference velocity
    the slave follows) over 2 × 60 ms: the slave port's W stays at zero or above to rounding at every tick; the
    damped reference leaves the slave's position drifting from the master's (several centimetres), and the drift
    compensation (within the port's energy) brings the error back to the impedance form's."""
    def last_rms(res):
        e = np.linalg.norm(res["e_P"], axis=1)
        return float(np.sqrt(np.mean(e[res.t > res.t[-1] - 1.0] ** 2)))
    base = {"controllers.pp-tdpa.slave_causality": "admittance"}
    impedance = run("pp-tdpa", scenario(3.0, one_way_s=0.06))
    drifting = run("pp-tdpa", scenario(3.0, one_way_s=0.06, **base))
    held = run("pp-tdpa", scenario(3.0, one_way_s=0.06, **base, **{"controllers.pp-tdpa.drift_gain_1_s": 5.0}))
    assert impedance.completed and drifting.completed and held.completed
    for res in (drifting, held):
        assert res["passivity_s"][:, W].min() >= -1e-12
        assert res["passivity_s"][:, DAMPING].max() > 0
    assert last_rms(drifting) > 2 * last_rms(impedance)
    assert last_rms(held) < 1.2 * last_rms(impedance)


def test_plain_teleop_paper_through_the_emulator_at_5_ms_each_way_no_longer_diverges(tmp_path):
    """``bilateral teleop paper`` with nothing declared in ``[network]`` (the proposed controller at the master's
    site), through ``bilateral link`` at 5 ms each way: its observers take the torques the devices applied, and the
    run stays bounded (the version before diverged within 0.2 s, |τ_s| to 32,700 N·m). The watchdog is set to
    20 ms and the overrun to 100 ticks here: a loaded 2-core machine delays packets beyond the default 5 ms and
    stalls a site for 10 ticks now and then (seen once: held at tick 64, braked, 97 % of the run lost)."""
    import json
    import signal
    import subprocess
    import sys

    from bilateral.sim.result import Result
    link = subprocess.Popen([sys.executable, "-m", "bilateral.cli", "link", "--master", "127.0.0.1:47511", "--slave",
                             "127.0.0.1:47512", "--to-slave", "127.0.0.1:47513", "--to-master", "127.0.0.1:47514",
                             "--delay-ms", "5", "--seed", "2"], stdout=subprocess.PIPE, text=True)
    try:
        p = subprocess.run([sys.executable, "-m", "bilateral.cli", "teleop", "paper", "--transport", "udp",
                            "--duration", "2.0", "--no-figures", "--out", str(tmp_path), "--set",
                            "teleop.watchdog_s=0.02", "--set", "teleop.overrun_ticks=100",
                            "--set", 'teleop.master_udp="127.0.0.1:47511"', "--set",
                            'teleop.slave_udp="127.0.0.1:47512"', "--set", 'teleop.udp_to_slave="127.0.0.1:47513"',
                            "--set", 'teleop.udp_to_master="127.0.0.1:47514"'],
                           capture_output=True, text=True, timeout=240)
    finally:
        link.send_signal(signal.SIGINT)
        link.communicate(timeout=30)
    assert p.returncode in (0, 8), (p.stdout[-1500:], p.stderr[-1500:])
    for site in ("master", "slave"):
        s = json.loads((tmp_path / f"{site}.timing.json").read_text())
        assert s["outcome"] in ("completed", "ticks skipped") and 0.010 <= s["round_trip"]["p50_us"] * 1e-6 < 0.014 \
            if site == "slave" else s["outcome"] in ("completed", "ticks skipped"), s
    res = Result.load(tmp_path / "proposed")
    assert res.completed or res.stop_reason.startswith("ticks not run"), res.stop_reason   # (a skipped tick)
    assert np.abs(res["tau_s"]).max() < 500.0 and np.abs(res["tau_m"]).max() < 200.0
    assert np.linalg.norm(res["e_P"], axis=1).max() < 0.1
