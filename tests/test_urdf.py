"""URDF robots through Pinocchio: agreement with the closed form, identities, analytic closed loops.

Skipped (with the reason) when the optional ``pin`` package is missing; CI installs it.
"""

import numpy as np
import pytest

pin = pytest.importorskip("pinocchio", reason='URDF robots need the optional extra: pip install "bilateral[pinocchio]"')

from bilateral.control.nfl import task_acceleration_torque, task_force_torque  # noqa: E402
from bilateral.models.robots import Planar2Link, Robot  # noqa: E402
from bilateral.models.robots.urdf import URDFRobot, shipped_models  # noqa: E402
from bilateral.sim.engine import simulate  # noqa: E402
from bilateral.sim.options import SimulationOptions  # noqa: E402
from bilateral.studies.claims import closed_loop_deviation, ndob_deviation  # noqa: E402
from bilateral.studies.scenario import load_scenario  # noqa: E402
from helpers import christoffel_vector, fd_directional, fd_jacobian, rk4_step  # noqa: E402

TASK = {"planar2link_master.urdf": ("xy", (0, -9.81, 0)), "planar2link_slave.urdf": ("xy", (0, -9.81, 0)),
        "planar3link.urdf": ("xy", (0, -9.81, 0)), "device3_master.urdf": ("xyz", (0, 0, -9.81)),
        "device3_slave.urdf": ("xyz", (0, 0, -9.81)), "arm7.urdf": ("xyz", (0, 0, -9.81))}


def test_every_shipped_model_is_covered():
    assert sorted(TASK) == shipped_models()


@pytest.mark.parametrize("fname, masses", [("planar2link_master", (2.0, 1.0)), ("planar2link_slave", (4.6, 2.3))])
def test_urdf_2link_agrees_with_the_closed_form_to_1e12(fname, masses, rng):
    u = URDFRobot(fname, "ee", "xy", (0.0, -9.81, 0.0))
    c = Planar2Link(masses, (1.0, 1.0))
    worst = 0.0
    for _ in range(200):
        q, qd = rng.uniform(-np.pi, np.pi, 2), rng.uniform(-4, 4, 2)
        a, b = u.terms(q, qd), c.terms(q, qd)
        for k in a._fields:
            scale = max(1.0, np.abs(getattr(b, k)).max())
            worst = max(worst, np.abs(getattr(a, k) - getattr(b, k)).max() / scale)
    assert worst < 1e-12, worst


@pytest.fixture(params=sorted(TASK), ids=lambda f: f.removesuffix(".urdf"))
def urdf_robot(request):
    axes, g = TASK[request.param]
    return URDFRobot(request.param, "ee", axes, g)


def _state(robot, rng):
    return rng.uniform(-np.pi, np.pi, robot.n), rng.uniform(-2, 2, robot.n)


def test_protocol_and_identities_at_random_states(urdf_robot, rng):
    rob = urdf_robot
    assert isinstance(rob, Robot) and rob.n >= rob.r
    for _ in range(25):
        q, qd = _state(rob, rng)
        M = rob.M(q)
        np.testing.assert_allclose(M, M.T, atol=1e-13)
        assert np.linalg.eigvalsh(M).min() > 0
        np.testing.assert_allclose(rob.Cqd(q, qd), christoffel_vector(rob, q, qd), rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(rob.J(q), fd_jacobian(rob.h, q), atol=1e-8)
        np.testing.assert_allclose(rob.Jdqd(q, qd), fd_directional(rob.J, q, qd) @ qd, atol=1e-7)
        np.testing.assert_allclose(rob.Mdqd(q, qd), fd_directional(rob.M, q, qd) @ qd, atol=1e-7)
        np.testing.assert_allclose(rob.G(q), fd_jacobian(lambda v: np.atleast_1d(rob.potential_energy(v)), q)[0],
                                   atol=1e-6)
        S = fd_directional(rob.M, q, qd) - 2 * rob.C(q, qd)
        np.testing.assert_allclose(S, -S.T, atol=1e-7)
        t = rob.terms(q, qd)
        for got, want in ((t.M, M), (t.Cqd, rob.Cqd(q, qd)), (t.G, rob.G(q)), (t.x, rob.h(q)), (t.J, rob.J(q)),
                          (t.Jdqd, rob.Jdqd(q, qd)), (t.Mdqd, rob.Mdqd(q, qd))):
            np.testing.assert_allclose(got, want, atol=1e-12)


def test_free_urdf_robot_conserves_energy(urdf_robot, rng):
    rob = urdf_robot

    def f(t, y):
        q, qd = y[:rob.n], y[rob.n:]
        return np.concatenate([qd, np.linalg.solve(rob.M(q), -rob.Cqd(q, qd) - rob.G(q))])

    y = np.concatenate(_state(rob, rng))
    def energy(y):
        return rob.kinetic_energy(y[:rob.n], y[rob.n:]) + rob.potential_energy(y[:rob.n])
    e0 = energy(y)
    for k in range(500):
        y = rk4_step(f, k * 1e-4, y, 1e-4)
    assert abs(energy(y) - e0) < 1e-6 * max(1.0, abs(e0))


def test_redundant_torque_map_gives_the_task_acceleration_exactly(rng):
    from bilateral.control.base import NullSpacePosture
    rob = URDFRobot("arm7", "ee", "xyz")
    posture = NullSpacePosture(25.0, 10.0, np.zeros(7))
    for _ in range(20):
        q, qd = _state(rob, rng)
        t = rob.terms(q, qd)
        a, f = rng.normal(0, 5, 3), rng.normal(0, 5, 3)
        tau = task_acceleration_torque(t, a, q, qd, posture)
        np.testing.assert_allclose(t.J @ np.linalg.solve(t.M, tau), a, atol=1e-9)
        # the posture torque has no task-space effect: τ = Jᵀ f + null-space part gives J M⁻¹ τ = J M⁻¹ Jᵀ f
        tau_f = task_force_torque(t, f, q, qd, posture)
        np.testing.assert_allclose(t.J @ np.linalg.solve(t.M, tau_f), t.J @ np.linalg.solve(t.M, t.J.T @ f), atol=1e-9)
        assert np.abs(tau_f - t.J.T @ f).max() > 1e-6          # it does act in the null space


_RUNS = {}


def proposed_run(name):
    """The proposed controller on a shipped scenario, simulated once per test session."""
    if name not in _RUNS:
        sc = load_scenario(name, {"simulation.max_step_s": 1e-3})   # the proposed loop is not stiff here
        _RUNS[name] = sc, simulate(sc.system, sc.controller("proposed"), sc.options)
    return _RUNS[name]


@pytest.fixture(params=["device3d", "redundant"])
def spatial_run(request):
    return proposed_run(request.param)


def test_disturbance_free_closed_loop_is_analytic(spatial_run):
    """No disturbance, continuous: e_F = e_F(0) e^{−k_F t}, ë_P + k_PD ė_P + k_PP e_P = 0."""
    sc, res = spatial_run
    assert res.completed, res.stop_reason
    assert np.abs(res["e_P"][0]).max() > 1e-3 and np.abs(res["e_F"][0]).max() > 0.1
    dP, dF = closed_loop_deviation(sc, res, sc.phases[0])
    assert dP < 1e-8 and dF < 1e-6, (dP, dF)


def test_ndob_error_obeys_eq32_with_constant_disturbances(spatial_run):
    sc, res = spatial_run
    dev, end_m, end_s = ndob_deviation(sc, res, sc.phases[2])
    assert dev < 1e-5 and max(end_m, end_s) < 1e-6, (dev, end_m, end_s)
    d = res["d_hat_s"] - res["d_s"]
    assert np.abs(d[np.searchsorted(res.t, sc.phases[2].start_s + 1e-9)]).max() > 0.1   # a real jump was observed


def test_redundant_self_motion_stays_bounded():
    sc, res = proposed_run("redundant")
    assert np.degrees(np.abs(res["q_s"] - res["q_s"][0]).max()) < 30
    assert np.abs(res["qd_s"]).max() < 2.0


def test_all_four_controllers_run_on_the_redundant_pair():
    sc = load_scenario("redundant", {"simulation.duration_s": 1.0, "phases": []})
    for name in sc.run:
        res = simulate(sc.system, sc.controller(name), sc.options)
        assert res.completed, (name, res.stop_reason)
        assert res["tau_s"].shape[1] == 3 and res["tau_m"].shape[1] == 2


def test_heterogeneous_pair_of_different_dimension_is_refused_when_task_spaces_differ():
    from bilateral.models.interaction import Contact
    from bilateral.models.signals import Piecewise
    from bilateral.models.system import TeleoperationSystem
    m, s = Planar2Link(), URDFRobot("device3_slave", "ee", "xyz")
    c = Contact(10.0, 100.0, Piecewise.constant([0.0, 0.0]))
    with pytest.raises(ValueError, match="task spaces differ"):
        TeleoperationSystem(m, s, c, c, Piecewise.constant([0, 0]), Piecewise.constant([0, 0, 0]),
                            q_m0=[1, -1], q_s0=[0, 0.5, -1])


def test_missing_pinocchio_is_a_one_line_scenario_error(monkeypatch):
    import sys

    from bilateral.studies.scenario import ScenarioError
    monkeypatch.setitem(sys.modules, "pinocchio", None)
    with pytest.raises(ScenarioError, match=r'pip install "bilateral\[pinocchio\]"'):
        load_scenario("device3d")


def test_bad_urdf_inputs_name_the_problem(tmp_path):
    from bilateral.studies.scenario import ScenarioError
    with pytest.raises(ScenarioError, match="slave.urdf: no URDF file 'nothere.urdf'"):
        load_scenario("redundant", {"slave.urdf": "nothere.urdf"})
    with pytest.raises(ScenarioError, match="no frame 'tool'"):
        load_scenario("redundant", {"slave.end_effector_frame": "tool"})
    with pytest.raises(ScenarioError, match="slave.initial_joint_angles_deg must have 3 values"):
        load_scenario("redundant", {"slave.initial_joint_angles_deg": [1.0, 2.0]})


def test_device3d_step_is_converged_for_every_controller():
    """The shipped step (0.25 ms): halving it changes the trajectories by < 1e-7 m (first 0.5 s)."""
    sc = load_scenario("device3d", {"simulation.duration_s": 0.5, "phases": []})
    for name in sc.run:
        ctl = sc.controller(name)
        a = simulate(sc.system, ctl, sc.options)
        b = simulate(sc.system, ctl, SimulationOptions(duration_s=0.5, max_step_s=sc.options.max_step_s / 2))
        assert a.completed and b.completed, (name, a.stop_reason, b.stop_reason)
        assert max(np.abs(a[k] - b[k]).max() for k in ("x_m", "x_s")) < 1e-7, name


def test_a_urdf_chain_is_drawn_through_its_joints_to_its_end_effector(urdf_robot, rng):
    """``joint_positions`` (the arm in a recording's 3-D scene): it starts at the base, ends at the end-effector
    frame, whose task coordinates are h(q), and its segments keep their lengths whatever the pose."""
    q1, q2 = (rng.uniform(-1.0, 1.0, urdf_robot.n) for _ in range(2))
    p1, p2 = urdf_robot.joint_positions(q1), urdf_robot.joint_positions(q2)
    assert np.allclose(p1[0], 0) and p1.shape[1] == 3
    assert np.allclose(p1[-1][urdf_robot.axes], urdf_robot.h(q1), atol=1e-12)
    assert np.allclose(np.linalg.norm(np.diff(p1, axis=0), axis=1), np.linalg.norm(np.diff(p2, axis=0), axis=1))
