"""The numpy URDF chain model (robots/chain.py) against Pinocchio, finite differences, and its generated tick."""

import numpy as np
import pytest

from bilateral.models.robots.chain import chain_from_urdf, chain_terms
from bilateral.models.robots.urdf import resolve_urdf

MODELS = [("arm7", "ee", "xyz", (0.0, 0.0, -9.81)), ("device3_master", "ee", "xyz", (0.0, 0.0, -9.81)),
          ("planar3link", "ee", "xy", (0.0, -9.81, 0.0)), ("planar2link_master", "ee", "xy", (0.0, -9.81, 0.0))]


@pytest.mark.parametrize("name,ee,axes,g", MODELS)
def test_chain_terms_match_pinocchio(name, ee, axes, g):
    pytest.importorskip("pinocchio", reason='the cross-check needs the optional extra: pip install "bilateral[pinocchio]"')
    from bilateral.models.robots.urdf import URDFRobot
    rob = URDFRobot(name, ee, axes, gravity_m_s2=list(g))
    p = chain_from_urdf(resolve_urdf(name), ee, axes, g)
    rng = np.random.default_rng(3)
    for _ in range(25):
        q, qd = rng.uniform(-2.5, 2.5, rob.n), rng.uniform(-2, 2, rob.n)
        ours, ref = chain_terms(p, q, qd), rob.terms(q, qd)
        for field, a, b in zip(ours._fields, ours, ref):
            scale = max(1.0, float(np.abs(b).max()))
            assert np.abs(np.asarray(a) - np.asarray(b)).max() < 1e-11 * scale, (name, field)


@pytest.mark.parametrize("name,ee,axes,g", MODELS)
def test_mass_scale_and_payload_agree_between_pinocchio_and_the_chain(name, ee, axes, g):
    """Model error of a URDF robot: every mass and inertia × 1.3 and 0.7 kg at the end effector, both models."""
    pytest.importorskip("pinocchio", reason='the cross-check needs the optional extra: pip install "bilateral[pinocchio]"')
    from bilateral.models.robots.urdf import URDFRobot
    plain = URDFRobot(name, ee, axes, gravity_m_s2=list(g))
    rob = URDFRobot(name, ee, axes, gravity_m_s2=list(g), mass_scale=1.3, payload_kg=0.7)
    p = rob.traceable_model()
    rng = np.random.default_rng(4)
    for _ in range(10):
        q, qd = rng.uniform(-2.5, 2.5, rob.n), rng.uniform(-2, 2, rob.n)
        ours, ref = chain_terms(p, q, qd), rob.terms(q, qd)
        for field, a, b in zip(ours._fields, ours, ref):
            scale = max(1.0, float(np.abs(b).max()))
            assert np.abs(np.asarray(a) - np.asarray(b)).max() < 1e-11 * scale, (name, field)
        # the payload is a point mass at x: its inertia is m Jᵀ J on top of the scaled robot's, its weight −m Jᵀ g
        scaled = URDFRobot(name, ee, axes, gravity_m_s2=list(g), mass_scale=1.3).terms(q, qd)
        J = plain.terms(q, qd).J
        Jfull = plain._pin.computeFrameJacobian(plain.model, plain.data, q, plain.frame_id, plain._rf)[:3]
        assert np.allclose(ref.M - scaled.M, 0.7 * Jfull.T @ Jfull, atol=1e-10)
        assert np.allclose(scaled.M, 1.3 * plain.terms(q, qd).M, rtol=1e-12, atol=1e-12)
        assert J.shape[0] == len(axes)


@pytest.mark.parametrize("name,ee,axes,g", MODELS[:2])
def test_chain_terms_are_consistent_derivatives(name, ee, axes, g):
    """J = ∂h/∂q, J̇q̇ and Ṁq̇ as directional derivatives along q̇, M symmetric positive definite (no Pinocchio)."""
    p = chain_from_urdf(resolve_urdf(name), ee, axes, g)
    n = len(p.joint_types)
    rng = np.random.default_rng(4)
    eps = 1e-6
    for _ in range(10):
        q, qd = rng.uniform(-2, 2, n), rng.uniform(-1, 1, n)
        t = chain_terms(p, q, qd)
        plus, minus = chain_terms(p, q + eps * qd, qd), chain_terms(p, q - eps * qd, qd)
        np.testing.assert_allclose(t.J @ qd, (plus.x - minus.x) / (2 * eps), atol=1e-8)
        np.testing.assert_allclose(t.Jdqd, (plus.J - minus.J) @ qd / (2 * eps), atol=1e-7)
        np.testing.assert_allclose(t.Mdqd, (plus.M - minus.M) @ qd / (2 * eps), atol=1e-7)
        np.testing.assert_allclose(t.M, t.M.T, atol=1e-14)
        assert np.linalg.eigvalsh(t.M)[0] > 0


def test_chain_from_urdf_reports_what_it_cannot_read(tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text('<robot name="r"><link name="a"/><link name="b"/>'
                   '<joint name="j" type="floating"><parent link="a"/><child link="b"/></joint></robot>')
    with pytest.raises(ValueError, match="type 'floating' is not supported"):
        chain_from_urdf(bad, "b")
    with pytest.raises(ValueError, match="no link or joint named 'tool'"):
        chain_from_urdf(bad, "tool")


def test_generated_tick_of_a_urdf_pair_matches_the_reference_tick():
    """The controller site's kernels (traced with the chain models) give the torques and the next state of the
    controller's tick computed with the Pinocchio models."""
    pytest.importorskip("casadi", reason='needs the optional extra: pip install "bilateral[fast]"')
    pytest.importorskip("numba", reason='needs the optional extra: pip install "bilateral[fast]"')
    pytest.importorskip("pinocchio", reason="the reference tick uses the Pinocchio model")
    from bilateral.control.tick import Readings, tick_command, tick_observe, tick_params
    from bilateral.realtime.native import _tick_kernels
    from bilateral.studies.scenario import load_scenario
    sc = load_scenario("device3d")
    s, rng = sc.system, np.random.default_rng(5)
    models = [chain_from_urdf(resolve_urdf(f"device3_{side}"), "ee", "xyz") for side in ("master", "slave")]
    for name in ("proposed", "baseline"):
        ctl = sc.controller(name)
        ref = tick_params(ctl, rate_hz=1000.0, force_channel="analytic")
        traced = ref._replace(ctl_m=models[0], ctl_s=models[1])
        _, command, step, handed = _tick_kernels(traced, 3, 3, None)
        for _ in range(5):
            reads = Readings(s.q_m0 + rng.normal(0, 0.1, 3), rng.normal(0, 0.5, 3), rng.normal(0, 2, 3),
                             s.q_s0 + rng.normal(0, 0.1, 3), rng.normal(0, 0.5, 3), rng.normal(0, 2, 3))
            dfr = (rng.normal(0, 1, 3), rng.normal(0, 1, 3))
            obs = rng.normal(0, 20, 6)
            u = np.concatenate(reads + dfr)
            state = rng.normal(0, 1, ctl.state_size)
            tau_m, tau_s, aux = tick_command(ref, state, 0.3, reads, dfr)
            out = command._out(state, u, 0.3)
            want = np.concatenate((tau_m, tau_s, aux.sig))
            got, tail = out[:want.size], out[want.size:]
            assert tail.size == handed and np.abs(got - want).max() < 1e-9 * max(1.0, np.abs(want).max()), name
            for flag in (0.0, 1.0):
                got = step._out(state, np.concatenate((u, tail, obs, [flag])), 0.3)
                want = tick_observe(ref, aux, obs[:3], obs[3:], flag) if flag else tick_observe(ref, aux)
                if want.size:                               # the baseline has no state
                    assert np.abs(got - want).max() < 1e-9 * max(1.0, np.abs(want).max()), name
