"""Closed-loop identities at random states: (27), (32), (39) and, for the peers, (14), (21).

Each check computes the controller's torques at a random state (random
observer states, random disturbances, both contact-sign conventions), the true
plant accelerations from (1), and compares the resulting error dynamics with
the paper's closed-loop equations.
"""

import numpy as np

from bilateral.control.base import BilateralModel
from bilateral.control.modal import modal_inertia_blocks, task_space_inertia
from bilateral.control.nfl import torque_map
from closed_loop_helpers import random_system, snapshots

TOL = dict(rtol=1e-8, atol=1e-8)


def test_torque_map_inverts_the_virtual_controls(rng):
    """(27) solves u_P = f1 τ_m − α f2 τ_s and u_F = −B_h f1 τ_m − β B_e f2 τ_s."""
    for system, ctl, s in snapshots(rng, "baseline", count=20):
        model = BilateralModel.of(system)
        u_P, u_F = rng.normal(0, 10, 2), rng.normal(0, 100, 2)
        tau_m, tau_s = torque_map(model, u_P, u_F, s.tm, s.ts, s.meas)
        np.testing.assert_allclose(s.f1 @ tau_m - model.alpha * s.f2 @ tau_s, u_P, **TOL)
        np.testing.assert_allclose(-model.b_h * s.f1 @ tau_m - model.beta * model.b_e * s.f2 @ tau_s, u_F, **TOL)


def test_proposed_closed_loop_is_eq39(rng):
    for system, ctl, s in snapshots(rng, "proposed"):
        d_hat_m, d_hat_s = s.signals
        e_dm, e_ds = d_hat_m - s.d_m, d_hat_s - s.d_s
        g, a, b = ctl.params.gains, system.alpha, system.beta
        b_h, b_e = system.operator.damping_Ns_m, system.environment.damping_Ns_m
        np.testing.assert_allclose(s.edd_P, -g.k_PD * s.ed_P - g.k_PP * s.e_P + s.f1 @ e_dm - a * s.f2 @ e_ds, **TOL)
        np.testing.assert_allclose(s.ed_F, -g.k_F * s.e_F - b_h * s.f1 @ e_dm - b * b_e * s.f2 @ e_ds, **TOL)


def test_baseline_closed_loop_leaves_the_lumped_disturbances(rng):
    """(28) in (25)-(26): ë_P = −K_PD ė_P − K_PP e_P + d_1, ė_F = −K_F e_F + d_2."""
    for system, ctl, s in snapshots(rng, "baseline"):
        g, a, b = ctl.params.gains, system.alpha, system.beta
        b_h, b_e = system.operator.damping_Ns_m, system.environment.damping_Ns_m
        d1 = -s.f1 @ s.d_m + a * s.f2 @ s.d_s
        d2 = b_h * s.f1 @ s.d_m + b * b_e * s.f2 @ s.d_s
        np.testing.assert_allclose(s.edd_P, -g.k_PD * s.ed_P - g.k_PP * s.e_P + d1, **TOL)
        np.testing.assert_allclose(s.ed_F, -g.k_F * s.e_F + d2, **TOL)


def test_ndob_estimate_obeys_eq32(rng):
    """d/dt d̂ = ż + ṗ with p = −L_c M q̇ equals −L_c (d̂ − d): eq. (32) for constant d."""
    for system, ctl, s in snapshots(rng, "proposed"):
        n = system.master.n
        for side, terms, qd, qdd, d, d_hat, zdot, L in (
                ("m", s.tm, s.meas.qd_m, s.qdd_m, s.d_m, s.signals[0], s.state_dot[:n], ctl.params.L_m),
                ("s", s.ts, s.meas.qd_s, s.qdd_s, s.d_s, s.signals[1], s.state_dot[n:], ctl.params.L_s)):
            p_dot = -L * (terms.Mdqd + terms.M @ qdd)
            np.testing.assert_allclose(zdot + p_dot, -L * (d_hat - d), **TOL)


def _wdob_true_fd(system, ctl, s):
    """f_dm, f_ds from their definition under (8)."""
    out = []
    for terms, qd, f, d, xdd, m_n in ((s.tm, s.meas.qd_m, s.meas.f_h, s.d_m, s.xdd_m, ctl.params.mn_m),
                                      (s.ts, s.meas.qd_s, s.meas.f_e, s.d_s, s.xdd_s, ctl.params.mn_s)):
        m = task_space_inertia(terms)
        tau_d = system.sigma * terms.J.T @ f + terms.Cqd + terms.G + d
        out.append(np.linalg.solve(terms.J.T, tau_d) - m @ terms.Jdqd + (m - np.diag(m_n)) @ xdd)
    return out


def test_wdob_closed_loop_is_eq14(rng):
    for system, ctl, s in snapshots(rng, "wdob"):
        a, b = system.alpha, system.beta
        g, b_h = ctl.params.gains, system.operator.damping_Ns_m
        f_dm, f_ds = _wdob_true_fd(system, ctl, s)
        fh_m, fh_s = s.signals
        e1 = (fh_m - f_dm) - a * (fh_s - f_ds)
        e2 = (fh_m - f_dm) + b * (fh_s - f_ds)
        m11, m12, m21, m22 = modal_inertia_blocks(a, b, ctl.params.mn_m, ctl.params.mn_s)
        M1, M2 = m11 - m12 * m21 / m22, m12 / m22
        xdd_X = s.edd_P
        xdd_F = s.xdd_m + b * s.xdd_s
        np.testing.assert_allclose(xdd_X, -g.k_PP * s.e_P - g.k_PD * s.ed_P + e1 / M1 - M2 * e2 / M1, **TOL)
        np.testing.assert_allclose(xdd_F, g.k_F * s.e_F / b_h - m21 * xdd_X / m22 + e2 / m22, **TOL)


def test_mdob_closed_loop_is_eq21_with_restored_factors(rng):
    """(21) with the m̄_Xn⁻¹, m̄_Fn⁻¹ factors that the printed equation lacks (NOTES item 6)."""
    for system, ctl, s in snapshots(rng, "mdob"):
        a, b = system.alpha, system.beta
        g, b_h = ctl.params.gains, system.operator.damping_Ns_m
        mm, ms = task_space_inertia(s.tm), task_space_inertia(s.ts)
        m11, m12, m21, m22 = modal_inertia_blocks(a, b, mm, ms)
        xdd_X, xdd_F = s.edd_P, s.xdd_m + b * s.xdd_s
        w = []
        for terms, f, d, m in ((s.tm, s.meas.f_h, s.d_m, mm), (s.ts, s.meas.f_e, s.d_s, ms)):
            tau_d = system.sigma * terms.J.T @ f + terms.Cqd + terms.G + d
            w.append(-np.linalg.solve(terms.J.T, tau_d) + m @ terms.Jdqd)
        wX, wF = w[0] - a * w[1], w[0] + b * w[1]
        f_dX = (m11 - np.diag(ctl.params.m_n[:2])) @ xdd_X + m12 @ xdd_F - wX
        f_dF = (m22 - np.diag(ctl.params.m_n[2:])) @ xdd_F + m21 @ xdd_X - wF
        fh_X, fh_F = s.signals
        np.testing.assert_allclose(xdd_X, -g.k_PP * s.e_P - g.k_PD * s.ed_P + (fh_X - f_dX) / ctl.params.m_n[:2],
                                   **TOL)
        np.testing.assert_allclose(xdd_F, g.k_F * s.e_F / b_h + (fh_F - f_dF) / ctl.params.m_n[2:], **TOL)


def test_ldob_estimate_is_first_order_filter_of_the_disturbance():
    """Nominal plant m ẍ = f − f_d with constant f_d: f̂_d(t) = f_d (1 − e^{−g t}) (eq. (23))."""
    from bilateral.control.ldob import ldob_derivative, ldob_estimate, ldob_init
    from helpers import rk4_step
    m, g, fd = 2.5, 40.0, 3.0

    def force(t):
        return 5 * np.sin(3 * t)

    def f(t, y):
        x, xd, w = y
        return np.array([xd, (force(t) - fd) / m, ldob_derivative(w, g, m, xd, force(t))])

    y = np.array([0.0, 0.7, ldob_init(g, m, 0.7, 0.0)])
    h = 1e-4
    for k in range(5000):
        y = rk4_step(f, k * h, y, h)
        t = (k + 1) * h
        if k % 500 == 499:
            assert abs(ldob_estimate(y[2], g, m, y[1]) - fd * (1 - np.exp(-g * t))) < 1e-9


def test_default_nominal_masses_follow_notes_item2(rng):
    from bilateral.control import build_controller
    system = random_system(rng)
    w = build_controller("wdob", system)
    tm = system.master.terms(system.q_m0, system.qd_m0)
    np.testing.assert_allclose(w.params.mn_m, np.diag(task_space_inertia(tm)))
    md = build_controller("mdob", system)
    ts = system.slave.terms(system.q_s0, system.qd_s0)
    m11, _, _, m22 = modal_inertia_blocks(system.alpha, system.beta, task_space_inertia(tm), task_space_inertia(ts))
    np.testing.assert_allclose(md.params.m_n[:2], np.diag(m11))
    np.testing.assert_allclose(md.params.m_n[2:], np.diag(m22))


def test_wdob_and_mdob_coincide_with_equal_nominal_masses(rng):
    """Two independent codes, one law: with all nominal masses equal (m̃ = m I, M_2 = 0) and equal
    observer gains, (12) and (20) are the same controller, the MDOB state being J_t times the WDOB's."""
    from bilateral.control import build_controller
    from bilateral.control.modal import to_modal
    for _ in range(20):
        system = random_system(rng, rng.choice(["paper", "applied"]))
        m, g = rng.uniform(0.5, 5), rng.uniform(20, 200)
        w = build_controller("wdob", system, nominal_masses_master=m, nominal_masses_slave=m,
                             observer_gains_master=g, observer_gains_slave=g)
        md = build_controller("mdob", system, nominal_masses_X=m, nominal_masses_F=m, observer_gains=g)
        from closed_loop_helpers import Snapshot
        s = Snapshot(system, w, rng)
        w_m, w_s = s.state[:2], s.state[2:]
        state_md = np.concatenate(to_modal(system.alpha, system.beta, w_m, w_s))
        tau_m, tau_s, sdot, _ = md.evaluate(state_md, s.meas, s.tm, s.ts)
        np.testing.assert_allclose(tau_m, s.tau_m, **TOL)
        np.testing.assert_allclose(tau_s, s.tau_s, **TOL)
        np.testing.assert_allclose(sdot, np.concatenate(to_modal(system.alpha, system.beta, s.state_dot[:2],
                                                                  s.state_dot[2:])), **TOL)
