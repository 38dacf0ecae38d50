"""Workspace-DOB composite bilateral controller (peer method): (9), (12), (13), ``τ = Jᵀ f``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from bilateral.control.base import BilateralModel, FeedbackGains, Law, finite_vector, positive_vector, register
from bilateral.control.ldob import ldob_derivative, ldob_estimate, ldob_init
from bilateral.control.modal import from_modal, modal_inertia_blocks, task_space_inertia
from bilateral.control.nfl import task_force, task_force_torque, tracking_errors
from bilateral.control.settings import FeedbackSettings, setting
from bilateral.models.ops import mv


def initial_task_inertia_diagonal(robot, q0) -> np.ndarray:
    """Default nominal masses of the WDOB (NOTES item 2): diag(J⁻ᵀ M J⁻¹) at q(0) (Λ for n > r)."""
    return np.diag(task_space_inertia(robot.terms(np.asarray(q0, float), np.zeros(robot.n)))).copy()


def wdob_modal_forces(gains: FeedbackGains, b_h, M1, M2, m22, e_P, ed_P, e_F):
    """Modal forces of the WDOB law, eq. (12) with C_P, C_F of eq. (13).

    ``v_F = m̃_22 B_h⁻¹ K_F f̃_F`` and ``v_X = M_1 C_P(s) x̃_X + M_2 v_F`` where
    ``x̃_X = e_P``, ``f̃_F = e_F`` and ``C_P(s) x̃_X = −K_PP x̃_X − K_PD ẋ̃_X``.
    Then ``[f_m; f_s] = J_t⁻¹ [v_X; v_F] + [f̂_dm; f̂_ds]``.
    """
    v_F = m22 * (gains.k_F * e_F) / b_h
    v_X = M1 * (-gains.k_PP * e_P - gains.k_PD * ed_P) + M2 * v_F
    return v_X, v_F


class WDOBParams(NamedTuple):
    """Per-tick parameters of the WDOB law."""

    model: BilateralModel
    gains: FeedbackGains
    g_m: np.ndarray      #: observer gains g_m^i of (9)
    g_s: np.ndarray
    mn_m: np.ndarray     #: nominal masses m_mn (diagonal) of (8)
    mn_s: np.ndarray
    M1: np.ndarray       #: M_1 of (12) (diagonal)
    M2: np.ndarray       #: M_2 of (12) (diagonal)
    m22: np.ndarray      #: m̃_22 of (11) (diagonal)
    f0_m: np.ndarray     #: f̂_dm(0) (NOTES item 10)
    f0_s: np.ndarray     #: f̂_ds(0)
    r: int
    posture_master: object
    posture_slave: object


def wdob_command(p: WDOBParams, state, meas, tm, ts):
    """The torques of the WDOB composite controller at one instant: (9), (12), (13), ``τ = Jᵀ f``.

    Returns ``τ_m, τ_s``, the observers' input as commanded (the task forces
    ``(f_m, f_s)``) and the logged estimates ``[f̂_dm, f̂_ds]`` (flat).
    """
    model = p.model
    w_m, w_s = state[:p.r], state[p.r:]
    fd_hat_m = ldob_estimate(w_m, p.g_m, p.mn_m, mv(tm.J, meas.qd_m))
    fd_hat_s = ldob_estimate(w_s, p.g_s, p.mn_s, mv(ts.J, meas.qd_s))
    e_P, ed_P, e_F = tracking_errors(model, meas, tm, ts)
    v_X, v_F = wdob_modal_forces(p.gains, model.b_h, p.M1, p.M2, p.m22, e_P, ed_P, e_F)
    f_m, f_s = from_modal(model.alpha, model.beta, v_X, v_F)
    f_m, f_s = f_m + fd_hat_m, f_s + fd_hat_s
    tau_m = task_force_torque(tm, f_m, meas.q_m, meas.qd_m, p.posture_master)
    tau_s = task_force_torque(ts, f_s, meas.q_s, meas.qd_s, p.posture_slave)
    return tau_m, tau_s, (f_m, f_s), np.concatenate((fd_hat_m, fd_hat_s))


def wdob_observer_input(p: WDOBParams, meas, tm, ts, tau_m, tau_s):
    """The task forces that joint torques τ_m, τ_s exert (:func:`~bilateral.control.nfl.task_force`)."""
    return task_force(tm, tau_m), task_force(ts, tau_s)


def wdob_observe(p: WDOBParams, state, meas, tm, ts, u, sig):
    """ẇ of the two workspace LDOBs, eq. (9), for the task forces ``u = (f_m, f_s)``."""
    return np.concatenate((ldob_derivative(state[:p.r], p.g_m, p.mn_m, mv(tm.J, meas.qd_m), u[0]),
                           ldob_derivative(state[p.r:], p.g_s, p.mn_s, mv(ts.J, meas.qd_s), u[1])))


@dataclass(frozen=True)
class WDOBSettings(FeedbackSettings):
    """Keys of ``[controllers.wdob]``."""

    observer_gains_master: object = setting(100.0, size="r", gt=0, unit="1/s", doc="g_m^i of (9) (Table 2: 100)")
    observer_gains_slave: object = setting(100.0, size="r", gt=0, unit="1/s", doc="g_s^i of (9)")
    nominal_masses_master: object = setting("initial", size="r", gt=0, key="nominal_masses_master_kg", initial=True,
                                            unit="kg", doc="diagonal of m_mn in (8); \"initial\": "
                                                           "diag(J⁻ᵀ M J⁻¹) at the initial pose (NOTES item 2)")
    nominal_masses_slave: object = setting("initial", size="r", gt=0, key="nominal_masses_slave_kg", initial=True,
                                           unit="kg", doc="diagonal of m_sn in (8)")
    initial_estimate_master: object = setting(0.0, size="r", key="initial_estimate_master_N", unit="N",
                                              doc="f̂_dm(0) (NOTES item 10)")
    initial_estimate_slave: object = setting(0.0, size="r", key="initial_estimate_slave_N", unit="N", doc="f̂_ds(0)")


@register
class WDOBComposite(Law):
    """WDOB-based composite bilateral controller: (9), (12), (13), ``τ = Jᵀ f``.

    State: the LDOB filter states ``[w_m (r), w_s (r)]`` of (9). Settings
    (:class:`WDOBSettings`): the diagonals of m_mn, m_sn in (8), kg ("initial":
    diag(J⁻ᵀ M J⁻¹) at the initial pose, NOTES item 2; unit masses make the loop
    unstable); g_m^i, g_s^i of (9) (Table 2: 100); f̂_d(0), N (default 0).
    """

    name = "wdob"
    order = 2
    settings = WDOBSettings
    Params = WDOBParams
    style = {"ls": ":", "color": "C2", "label": "WDOB"}          #: line style in the figures (the paper's)

    @staticmethod
    def params(s: WDOBSettings, system, postures) -> WDOBParams:
        r = system.master.r
        m_m, m_s = s.nominal_masses_master, s.nominal_masses_slave
        if isinstance(m_m, str):
            m_m = initial_task_inertia_diagonal(system.master, system.q_m0)
        if isinstance(m_s, str):
            m_s = initial_task_inertia_diagonal(system.slave, system.q_s0)
        mn_m, mn_s = positive_vector("nominal_masses_master", m_m, r), positive_vector("nominal_masses_slave", m_s, r)
        model = BilateralModel.of(system)
        m11, m12, m21, m22 = modal_inertia_blocks(model.alpha, model.beta, mn_m, mn_s)
        # M_1 = m̃11 − m̃12 m̃22⁻¹ m̃21, M_2 = m̃12 m̃22⁻¹ (eq. (12)); all diagonal.
        return WDOBParams(model, s.gains, positive_vector("observer_gains_master", s.observer_gains_master, r),
                          positive_vector("observer_gains_slave", s.observer_gains_slave, r), mn_m, mn_s,
                          m11 - m12 * m21 / m22, m12 / m22, m22,
                          finite_vector("initial_estimate_master", s.initial_estimate_master, r),
                          finite_vector("initial_estimate_slave", s.initial_estimate_slave, r), r, *postures)

    @staticmethod
    def signals(p: WDOBParams) -> tuple:
        return (("f_hat_m", p.r), ("f_hat_s", p.r))

    @staticmethod
    def state_size(p: WDOBParams) -> int:
        return 2 * p.r

    @staticmethod
    def init(p: WDOBParams, meas, tm, ts):
        return np.concatenate((ldob_init(p.g_m, p.mn_m, mv(tm.J, meas.qd_m), p.f0_m),
                               ldob_init(p.g_s, p.mn_s, mv(ts.J, meas.qd_s), p.f0_s)))

    command = staticmethod(wdob_command)
    observe = staticmethod(wdob_observe)
    observer_input = staticmethod(wdob_observer_input)
