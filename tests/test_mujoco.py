"""MuJoCo as a device: agreement with the project's plant, contact of eq. (3), the device contract.

Skipped (with the reason) when the optional ``mujoco`` package is missing.
"""

import sys
from dataclasses import replace

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco", reason="the MuJoCo device needs the optional extra: pip install 'bilateral[mujoco]'")

from scipy.integrate import solve_ivp  # noqa: E402

from bilateral.models.robots import Planar2Link  # noqa: E402
from bilateral.models.robots.base import model_terms  # noqa: E402
from bilateral.models.sensors import Sensors  # noqa: E402
from bilateral.models.signals import Piecewise  # noqa: E402
from bilateral.realtime.devices import Device, TickClock, simulated_robot  # noqa: E402
from bilateral.realtime.mujoco_device import MujocoRobot, Obstacle, free_motion, mujoco_device, mujoco_xml  # noqa: E402
from bilateral.studies.scenario import load_scenario  # noqa: E402

ARMS = {"master": ((2.0, 1.0), (1.0, 1.0)), "slave": ((4.6, 2.3), (1.0, 1.0))}
Q0 = np.radians([60.0, -60.0])
K_E, B_E = 1000.0, 50.0          # the paper's environment, eq. (3)


def _arm(side):
    masses, lengths = ARMS[side]
    return Planar2Link(masses, lengths, 9.81)


def _reference(robot, q0, tau, t):
    """Eq. (1) without contact or disturbance, ``M q̈ + C q̇ + G = τ``, by DOP853 (independent of MuJoCo)."""
    n = robot.n

    def f(_, y):
        q, qd = y[:n], y[n:]
        return np.concatenate((qd, np.linalg.solve(robot.M(q), tau - robot.Cqd(q, qd) - robot.G(q))))

    sol = solve_ivp(f, (t[0], t[-1]), np.concatenate((q0, np.zeros(n))), method="DOP853", rtol=1e-12, atol=1e-13,
                    t_eval=t)
    return sol.y[:n].T


def _ik(x):
    """Elbow-down (q2 < 0) inverse kinematics of the unit-length arms."""
    q2 = -np.arccos((x @ x - 2.0) / 2.0)
    return np.array([np.arctan2(x[1], x[0]) - np.arctan2(np.sin(q2), 1.0 + np.cos(q2)), q2])


# -- free motion: MuJoCo's integration against the project's plant --------------------------------------------------

@pytest.mark.parametrize("side", sorted(ARMS))
@pytest.mark.parametrize("torque", ["zero", "constant"])
def test_free_motion_agrees_with_eq1(side, torque):
    """1 s from (60°, −60°) at a 1e-4 s step: RK4 agrees to ~5e-12 rad, Euler only to ~3e-4 rad.

    Measured (both arms alike: the same mass ratio gives the same motion): RK4
    5.0e-12 rad (zero torque, a swing of 3.3 rad) and 2.4e-12 rad (constant
    torque), a floor set by the reference's tolerance and the 1e-12 kg·m² point-mass
    inertia (doubling or halving the step changes nothing: RK4's truncation is
    below it; with rtol = 1e-11 the reference alone is off by 5e-11); MuJoCo's
    Euler 3.1e-4 and 1.8e-4 rad, first order. The bound 1e-9 leaves a factor 200
    over RK4's error and sits five decades below Euler's.
    """
    robot = _arm(side)
    tau = np.zeros(2) if torque == "zero" else np.array([20.0, 5.0]) * robot.masses_kg[0] / 2.0
    t, q, _ = free_motion(robot, Q0, None, lambda t, q, qd: tau, 1.0, 1e-4, "RK4")
    ref = _reference(robot, Q0, tau, t)
    err_rk4 = np.abs(q - ref).max()
    _, q_euler, _ = free_motion(robot, Q0, None, lambda t, q, qd: tau, 1.0, 1e-4, "Euler")
    err_euler = np.abs(q_euler - ref).max()
    assert np.ptp(q, axis=0).max() > 1.0           # it does move
    assert err_rk4 < 1e-9, err_rk4
    assert 1e-5 < err_euler < 1e-2, err_euler


def test_device_reads_follow_the_free_motion():
    """The device advances by whole steps to the clock: its reads are free_motion's samples."""
    robot = _arm("master")
    clock = TickClock(1000.0)
    dev = MujocoRobot(robot, clock, q0=Q0)
    assert isinstance(dev, Device)
    t, q, qd = free_motion(robot, Q0, None, lambda t, q, qd: np.zeros(2), 0.05, 1e-4)
    for tick in (0, 1, 7, 50):
        clock.tick = tick
        rd = dev.read()
        assert rd.time_s == tick / 1000.0 and dev.time_s == pytest.approx(tick / 1000.0)
        np.testing.assert_array_equal(rd.q, q[10 * tick])
        np.testing.assert_array_equal(rd.qd, qd[10 * tick])
        np.testing.assert_array_equal(rd.force, np.zeros(2))
        assert rd.force_rate is None


def test_disturbance_enters_eq1_on_the_left():
    """With ``τ = G(q0) + d`` (d constant) the arm holds still; a sinusoidal d moves it as eq. (1) says."""
    robot = _arm("slave")
    d0 = np.array([3.0, -2.0])
    clock = TickClock(1000.0)
    dev = MujocoRobot(robot, clock, q0=Q0, disturbance=Piecewise.constant(d0))
    dev.enable()
    dev.write(robot.G(Q0) + d0)
    clock.tick = 200
    q, qd = dev.true_state()
    np.testing.assert_allclose(dev.read().q, Q0, atol=1e-10)
    np.testing.assert_array_equal(dev.true_disturbance(0.1), d0)

    w = 2 * np.pi * 2.0
    dist = Piecewise([0.0], [[0.0, 0.0]], [[4.0, 1.0]], [[w, w]], [[0.0, 0.5]])
    clock = TickClock(1000.0)
    dev = MujocoRobot(robot, clock, q0=Q0, disturbance=dist)
    dev.enable()
    tau = robot.G(Q0)
    dev.write(tau)
    clock.tick = 300
    q_mj = dev.read().q

    def f(t, y):
        q, qd = y[:2], y[2:]
        return np.concatenate((qd, np.linalg.solve(robot.M(q), tau - dist.value(t) - robot.Cqd(q, qd) - robot.G(q))))

    sol = solve_ivp(f, (0.0, 0.3), np.concatenate((Q0, np.zeros(2))), method="DOP853", rtol=1e-12, atol=1e-13)
    assert np.abs(q_mj - Q0).max() > 1e-3
    np.testing.assert_allclose(q_mj, sol.y[:2, -1], atol=1e-8)     # d held at each step's middle: O(h²)


# -- the URDF robots: MuJoCo's reading of the file against Pinocchio's ----------------------------------------------

URDF = {"planar2link_master.urdf": ("xy", (0, -9.81, 0)), "planar3link.urdf": ("xy", (0, -9.81, 0)),
        "device3_slave.urdf": ("xyz", (0, 0, -9.81)), "arm7.urdf": ("xyz", (0, 0, -9.81))}


@pytest.mark.parametrize("fname", sorted(URDF))
@pytest.mark.parametrize("extra", [{}, {"mass_scale": 0.8, "payload_kg": 0.4}], ids=["plain", "scaled+payload"])
def test_urdf_model_agrees_with_pinocchio(fname, extra, rng):
    """M, G, the end-effector point and its Jacobian at random states (measured: M ≤ 5e-12, G ≤ 3e-14, h, J ≤ 7e-16).

    MuJoCo's URDF parser reads the file, Pinocchio its own: they agree up to the
    1e-12 kg·m² of rotational inertia MuJoCo needs on a point mass.
    """
    pytest.importorskip("pinocchio", reason='URDF robots need the optional extra: pip install "bilateral[pinocchio]"')
    from bilateral.models.robots.urdf import URDFRobot

    axes, g = URDF[fname]
    robot = URDFRobot(fname, "ee", axes, g, **extra)
    dev = MujocoRobot(robot, TickClock(1000.0), q0=np.zeros(robot.n))
    m, d = dev.model, dev.data
    worst = dict.fromkeys(("M", "G", "h", "J"), 0.0)
    for _ in range(10):
        q = rng.uniform(-np.pi, np.pi, robot.n)
        d.qpos[dev.plant._qadr], d.qvel[:] = q, 0.0
        mujoco.mj_forward(m, d)
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        jac = np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jac, None, m.site("ee").id)
        idx = dev.plant._dadr
        worst["M"] = max(worst["M"], np.abs(M[np.ix_(idx, idx)] - robot.M(q)).max())
        worst["G"] = max(worst["G"], np.abs(d.qfrc_bias[idx] - robot.G(q)).max())      # q̇ = 0: bias = gravity
        worst["h"] = max(worst["h"], np.abs(dev.end_effector() - robot.h(q)).max())
        worst["J"] = max(worst["J"], np.abs(jac[robot.axes][:, idx] - robot.J(q)).max())
    assert worst["M"] < 1e-10 and worst["G"] < 1e-10 and worst["h"] < 1e-12 and worst["J"] < 1e-12, worst


# -- contact: the wall as eq. (3) -----------------------------------------------------------------------------------

def _push(side, sigma=1.0, obstacle=None, seconds=1.5, probe=None):
    """The arm pushed up against the ceiling y = −0.5 (free side below) by 10 N at x = 1.3.

    The torque is ``τ_c = G(q*) + Jᵀ(q*) (0, 10)``, constant, with q* the pose whose
    end effector is F/K_e = 1 cm past the face, plus a PD term about q* that
    vanishes at rest (it only settles the arm quickly; the wall is frictionless).
    If the wall is eq. (3)'s spring, the rest is q* itself with f = (0, 10) N (σ = +1).
    """
    robot = _arm(side)
    F = 10.0
    wall = obstacle or Obstacle.wall(1, -0.5, -1.0, stiffness_N_m=K_E, damping_Ns_m=B_E)
    qs = _ik(np.array([1.3, -0.5 + F / K_E]))
    tau_c = robot.G(qs) + robot.J(qs).T @ np.array([0.0, F])
    s = robot.masses_kg[1]
    clock = TickClock(1000.0)
    dev = MujocoRobot(robot, clock, q0=_ik(np.array([1.3, -0.52])), obstacle=wall, sigma=sigma)
    first = dev.read()
    dev.enable()
    for _ in range(int(seconds * 1000)):
        rd = dev.read()
        dev.write(tau_c + 1000.0 * s * (qs - rd.q) - 60.0 * s * rd.qd)
        if probe is not None:
            probe(dev, dev.read())
        clock.tick += 1
    return robot, dev, dev.read(), first, qs, tau_c


@pytest.mark.parametrize("side", sorted(ARMS))
def test_pushed_into_the_wall_the_arm_rests_where_eq3_says(side):
    """At rest ``τ = G(q) + σ Jᵀ f``, the rest is q* and f = K_e × penetration = 10 N.

    Measured after 1.5 s: |q̇| 4e-11 (master) / 6e-9 (slave) rad/s, the balance
    3e-9 / 1e-6 N·m, |q − q*| 5e-12 / 6e-10 rad, |f − 10 N| 4e-10 / 4e-7 N.
    """
    robot, dev, rd, first, qs, tau_c = _push(side)
    np.testing.assert_array_equal(first.force, np.zeros(2))          # 2 cm below the face: no contact
    assert np.abs(rd.qd).max() < 1e-5
    balance = dev.applied - robot.G(rd.q) - dev.sigma * robot.J(rd.q).T @ rd.force
    assert np.abs(balance).max() < 1e-4, balance
    assert np.abs(dev.applied - tau_c).max() < 1e-3
    assert np.abs(rd.q - qs).max() < 1e-7
    pen = robot.h(rd.q)[1] + 0.5
    assert rd.force[0] == 0.0 and abs(rd.force[1] - 10.0) < 1e-4, rd.force
    assert rd.force[1] / pen == pytest.approx(K_E, rel=1e-6)


@pytest.mark.parametrize("sigma", [1.0, -1.0])
def test_contact_force_sign_and_its_spring_damper_law(sigma):
    """In contact, MuJoCo's generalised contact force is ``−σ Jᵀ f`` (eq. (1)), and
    ``f_n = K_e p + B_e ṗ + μ n·(J q̈)`` (the Obstacle docstring) at every read.

    Measured: the first 1e-14 N·m, the second 5e-13 N; the added-inertia term μ n·(J q̈)
    alone is at most 0.03 N of the 10 N during the approach.
    """
    worst = {"qfrc": 0.0, "law": 0.0, "reads": 0}

    def probe(dev, rd):
        robot = dev.robot
        sign = -dev.sigma * robot.J(rd.q).T @ rd.force
        worst["qfrc"] = max(worst["qfrc"], np.abs(dev.data.qfrc_constraint - sign).max())
        p = robot.h(rd.q)[1] + 0.5
        if p > 0:
            worst["reads"] += 1
            inv_mass = dev.model.body_invweight0[dev.model.body("link2").id, 0]
            d = dev.obstacle.impedance
            mu = d / ((1.0 - d) * inv_mass)
            J = robot.J(rd.q)
            law = K_E * p + B_E * (J @ rd.qd)[1] + mu * (J @ dev.data.qacc)[1]
            worst["law"] = max(worst["law"], abs(sigma * rd.force[1] - law))

    _, _, rd, _, _, _ = _push("slave", sigma=sigma, seconds=0.3, probe=probe)
    assert worst["reads"] > 100
    assert sigma * rd.force[1] > 5.0                   # σ = +1: the force on the environment (up, into the wall)
    assert worst["qfrc"] < 1e-10 and worst["law"] < 1e-9, worst


def test_raw_direct_solref_with_high_impedance_is_far_stiffer_than_eq3():
    """``solref = (−K_e, −B_e)`` with d = 0.99 is mass-normalised: static stiffness K_e/((1 − d) A₀), 690 000 N/m."""
    d = 0.99
    wall = Obstacle.wall(1, -0.5, -1.0, solref=(-K_E, -B_E), solimp=(d, d, 0.001, 0.5, 2.0))
    robot, dev, rd, _, _, _ = _push("slave", obstacle=wall, seconds=1.0)
    inv_mass = dev.model.body_invweight0[dev.model.body("link2").id, 0]
    pen = robot.h(rd.q)[1] + 0.5
    assert np.abs(rd.qd).max() < 1e-5
    assert rd.force[1] / pen == pytest.approx(K_E / ((1 - d) * inv_mass), rel=1e-5)
    assert rd.force[1] / pen > 500 * K_E


def test_urdf_arm_on_a_box():
    """A 3-DOF URDF arm pressing 5 N down on a box's top: ``−σ Jᵀ f`` is MuJoCo's generalised force
    at every read in contact, and the rest is eq. (3)'s, f = (0, 0, −5) N at a 2.5 mm penetration."""
    pytest.importorskip("pinocchio", reason='URDF robots need the optional extra: pip install "bilateral[pinocchio]"')
    from bilateral.models.robots.urdf import URDFRobot

    robot = URDFRobot("device3_slave.urdf", "ee", "xyz", (0.0, 0.0, -9.81))
    q0 = np.zeros(3)                                   # end effector at (0.8, 0, 0.3), the arm horizontal
    box = Obstacle.box((0.8, 0.0, 0.1), (0.1, 0.1, 0.15), stiffness_N_m=2000.0, damping_Ns_m=100.0)
    clock = TickClock(1000.0)
    dev = MujocoRobot(robot, clock, q0=q0, obstacle=box)
    assert np.all(dev.read().force == 0.0)
    dev.enable()
    touched = 0
    push = np.array([0.0, 0.0, -5.0])                  # the force to apply on the box (σ = +1)
    for _ in range(800):
        rd = dev.read()
        dev.write(robot.G(rd.q) + robot.J(rd.q).T @ push - 5.0 * rd.qd)
        clock.tick += 1
        if np.any(rd.force):
            touched += 1
            np.testing.assert_allclose(dev.data.qfrc_constraint, -robot.J(rd.q).T @ rd.force, atol=1e-10)
    rd = dev.read()
    assert touched > 600
    np.testing.assert_allclose(rd.force, push, atol=5e-6)                # measured 4e-7 N
    assert robot.h(rd.q)[2] == pytest.approx(0.25 - 5.0 / 2000.0, abs=1e-8)  # measured 9e-10 m
    assert "<pair" in mujoco_xml(robot, obstacle=box)


# -- a scenario's site on MuJoCo's plant (simulation.plant = "mujoco") -------------------------------------------------

def _against_the_project(scenario, site, ticks=300):
    """The site's device on MuJoCo and on the project's plant (RK4, 1e-3 s), each under the same feedback law
    ``τ = G + σ Jᵀ f − 20 q̇ + 30 sin(3t + j)`` from its own readings; the worst differences (q, q̇, f, ḟ^r, τ)."""
    c1, c2 = TickClock(1000.0), TickClock(1000.0)
    rw = scenario.realism
    sim = simulated_robot(scenario.system, site, c1, actuator=None if rw is None else getattr(rw, "actuator_" + site))
    mj = mujoco_device(scenario, site, c2)
    robot, sigma = getattr(scenario.system, site), scenario.system.sigma
    worst = np.zeros(5)
    sim.enable()
    mj.enable()
    for k in range(ticks):
        c1.tick = c2.tick = k
        out = []
        for dev in (sim, mj):
            rd = dev.read()
            tt = model_terms(robot, rd.q, rd.qd)
            tau = tt.G + sigma * tt.J.T @ rd.force - 20.0 * rd.qd + 30.0 * np.sin(3e-3 * k + np.arange(robot.n))
            out.append((rd, dev.write(tau)))
        (a, ta), (b, tb) = out
        worst = np.maximum(worst, [np.abs(a.q - b.q).max(), np.abs(a.qd - b.qd).max(), np.abs(a.force - b.force).max(),
                                   np.abs(a.force_rate - b.force_rate).max(), np.abs(ta - tb).max()])
    return worst


@pytest.mark.parametrize("site", ["master", "slave"])
def test_a_site_of_the_paper_on_mujoco_follows_the_project_plant(site):
    """The paper's robots with eq. (3) (MuJoCo actuators on the end-effector site) and σ = +1.

    Measured over 0.3 s: master |Δq| 6e-7 rad, |Δf| 2e-3 N (of forces of hundreds of N:
    the paper's σ = +1 makes (3) a negative spring, which the law's σ Jᵀ f offsets);
    slave 3e-9 rad, 4e-6 N. The project's RK4 at 1e-3 s is most of it (with 1e-4 s,
    over 2.5 s, the master's |Δq| falls from 1e-6 to 1.4e-7, then set by MuJoCo's f^r
    held at each step's middle); ḟ^r is the profile's, identical.
    """
    dq, dqd, df, dfr, dtau = _against_the_project(load_scenario("paper"), site)
    assert dq < 1e-5 and dqd < 5e-5 and df < 5e-2 and dtau < 0.1, (dq, dqd, df, dtau)
    assert dfr == 0.0


def test_eq3_on_mujoco_is_eq3():
    """The reported force is eq. (3) at MuJoCo's state, ``f^r − B ẋ − K (x − x⁰)`` (to 1e-12 N), with ḟ^r."""
    sc = load_scenario("paper")
    clock = TickClock(1000.0)
    dev = mujoco_device(sc, "master", clock)
    op, robot = sc.system.operator, sc.system.master
    dev.enable()
    for k in range(251):
        clock.tick = k
        rd = dev.read()
        t = k / 1000.0
        f = op.exogenous_force.value(t) - op.damping_Ns_m * robot.J(rd.q) @ rd.qd \
            - op.stiffness_N_m * (robot.h(rd.q) - sc.system.anchor_h)
        np.testing.assert_allclose(rd.force, f, rtol=1e-13, atol=1e-12)
        np.testing.assert_array_equal(rd.force_rate, op.exogenous_force.rate(t))
        np.testing.assert_allclose(dev.data.qfrc_actuator, -sc.system.sigma * robot.J(rd.q).T @ rd.force, atol=1e-11)
        dev.write(robot.G(rd.q) + sc.system.sigma * robot.J(rd.q).T @ rd.force - 20.0 * rd.qd + np.array([5.0, -3.0]))
    assert np.abs(rd.force).max() > 1.0
    assert "<general" in mujoco_xml(robot, contact=op, anchor_m=sc.system.anchor_h)


def test_friction_and_lag_on_mujoco():
    """paper-realistic's slave (torque limits, 0.5 ms lag, viscous and Coulomb friction) with ideal sensors.

    Measured over 0.3 s: |Δq| 7e-7 rad, |Δq̇| 1.2e-5 rad/s, |Δf| 3e-4 N, |Δτ| 5e-4 N·m: the Coulomb
    friction (tanh of q̇ over 0.01 rad/s) is held over each MuJoCo step, and the project's RK4 at 1e-3 s
    resolves it no better (over 0.5 s, |Δq̇| reaches 7e-4 rad/s).
    """
    sc = load_scenario("paper-realistic")
    sc = replace(sc, realism=replace(sc.realism, sensors_master=Sensors.ideal(2), sensors_slave=Sensors.ideal(2)))
    dev = mujoco_device(sc, "slave", TickClock(1000.0))
    np.testing.assert_array_equal(dev.limits.torque_Nm, sc.realism.actuator_slave.torque_limit_Nm)
    np.testing.assert_array_equal(dev.model.dof_damping, sc.system.friction_slave.viscous)
    dq, dqd, df, dfr, dtau = _against_the_project(sc, "slave")
    assert dq < 1e-5 and dqd < 5e-4 and df < 1e-2 and dtau < 1e-2, (dq, dqd, df, dtau)


def test_a_mujoco_device_reads_through_the_scenarios_sensors():
    """The sensor chain is the project's (:mod:`bilateral.models.chain`), whatever the plant: quantised angles, the
    sensor's bias, the same noise samples as the project's device of the same seed."""
    sc = load_scenario("paper-realistic")
    c1, c2 = TickClock(1000.0), TickClock(1000.0)
    mj = mujoco_device(sc, "slave", c2)
    own = simulated_robot(sc.system, "slave", c1, sensors=sc.realism.sensors_slave, seed=sc.options.seed)
    a, b = mj.read(), own.read()
    step = 2 * np.pi / 65536
    assert np.allclose(a.q / step, np.round(a.q / step), atol=1e-6)
    np.testing.assert_allclose(a.q, b.q, atol=1e-12)
    np.testing.assert_allclose(a.force, b.force, atol=1e-9)        # same bias, same noise, same filter at rest
    assert not np.allclose(a.force, mj.true_force())

    mj.warm_up()                                # before a real-time run: MuJoCo's time and state stay where they are
    assert mj.time_s == 0.0 and mj.read().time_s == a.time_s


# -- the device contract --------------------------------------------------------------------------------------------

def test_write_enforces_the_limits_and_disable_gives_zero_torque():
    robot = _arm("master")
    clock = TickClock(1000.0)
    dev = MujocoRobot(robot, clock, q0=Q0, torque_limit_Nm=(5.0, 3.0))
    np.testing.assert_array_equal(dev.limits.torque_Nm, [5.0, 3.0])
    np.testing.assert_array_equal(dev.write(np.array([1.0, 1.0])), [0.0, 0.0])        # not enabled yet
    dev.enable()
    np.testing.assert_array_equal(dev.write(np.array([100.0, -100.0])), [5.0, -3.0])
    np.testing.assert_array_equal(dev.write(np.array([np.nan, 2.0])), [0.0, 2.0])      # non-finite: zero
    np.testing.assert_array_equal(dev.write(np.array([-np.inf, 1.0])), [0.0, 1.0])
    np.testing.assert_array_equal(dev.write(np.array([-4.0, 2.0])), [-4.0, 2.0])
    clock.tick = 1
    dev.read()
    np.testing.assert_array_equal(dev.data.qfrc_applied[dev.plant._dadr], [-4.0, 2.0])
    dev.disable()
    assert not dev.enabled
    np.testing.assert_array_equal(dev.applied, [0.0, 0.0])
    np.testing.assert_array_equal(dev.write(np.array([1.0, 1.0])), [0.0, 0.0])
    clock.tick = 2
    dev.read()
    np.testing.assert_array_equal(dev.data.qfrc_applied, [0.0, 0.0])
    unlimited = MujocoRobot(robot, clock, q0=Q0, torque_limit_Nm=None)
    assert np.all(np.isinf(unlimited.limits.torque_Nm))


def test_mjcf_of_the_planar_arm():
    xml = mujoco_xml(_arm("slave"), obstacle=Obstacle.wall(0, 1.6))
    assert 'gravity="0 -9.81 0"' in xml and 'integrator="RK4"' in xml and 'mass="4.6"' in xml
    assert 'limited="false"' in xml and '<site name="ee"' in xml and 'geom2="probe"' in xml
    assert 'contype="1"' not in xml
    with pytest.raises(ValueError, match="integrator"):
        mujoco_xml(_arm("slave"), integrator="leapfrog")
    with pytest.raises(ValueError, match="normal"):
        Obstacle.wall(0, 1.6, normal=0.5)


def test_missing_extra_says_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco", None)
    with pytest.raises(ImportError, match=r"pip install 'bilateral\[mujoco\]'"):
        MujocoRobot(_arm("master"), TickClock(1000.0), q0=Q0)
    with pytest.raises(ImportError, match=r"pip install 'bilateral\[mujoco\]'"):
        mujoco_xml(_arm("master"))


def test_the_paper_on_mujoco_as_the_plant_follows_the_project_plant():
    """``simulation.plant = "mujoco"``: the sites' loop against MuJoCo (RK4 at 0.1 ms) reproduces the project's
    plant (RK4 at 1 ms) under the proposed controller: positions to 1e-7 m over 0.8 s (through the operator's
    force profile; the run's metrics agree to 4 digits over 6 s, README)."""
    from bilateral.realtime.lockstep import run_lockstep
    from bilateral.studies.scenario import load_scenario
    sc = load_scenario("paper", {"simulation.mode": "sampled", "simulation.plant": "mujoco"})
    res, _ = run_lockstep(sc, "proposed", ticks=801)
    ref, _ = run_lockstep(load_scenario("paper", {"simulation.mode": "sampled"}), "proposed", ticks=801)
    assert res.metadata["plant"] == "mujoco" and res.metadata["status"] == "completed"
    assert np.max(np.abs(res["x_s"] - ref["x_s"])) < 1e-7
    assert np.max(np.abs(res["x_m"] - ref["x_m"])) < 1e-7
    assert np.max(np.abs(res["f_e"] - ref["f_e"])) < 1e-3


def test_the_slave_against_a_mujoco_wall_is_stable_and_feels_it():
    from bilateral.realtime.lockstep import run_lockstep
    from bilateral.studies.scenario import load_scenario
    sc = load_scenario("paper-mujoco-wall")
    res, _ = run_lockstep(sc, "proposed", ticks=601)
    assert res.metadata["status"] == "completed"
    f = res["f_e"]
    assert np.max(np.abs(f[:, 0])) > 1.0 and np.all(f[:, 1] == 0.0)     # the wall pushes along x only
    assert np.max(np.linalg.norm(res["e_P"][-200:], axis=1)) < 1e-3
