"""Modal-space-DOB composite bilateral controller (peer method): (13), (19), (20), ``τ = Jᵀ f``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from bilateral.control.base import BilateralModel, FeedbackGains, Law, finite_vector, positive_vector, register
from bilateral.control.ldob import ldob_derivative, ldob_estimate, ldob_init
from bilateral.control.modal import from_modal, modal_inertia_blocks, task_space_inertia, to_modal
from bilateral.control.nfl import task_force, task_force_torque, tracking_errors
from bilateral.control.settings import FeedbackSettings, setting
from bilateral.models.ops import mv


def initial_modal_inertia_diagonals(system):
    """Default nominal masses of the MDOB (NOTES item 2).

    The diagonals of the modal blocks m̄_11, m̄_22 of (17) at the initial poses.
    """
    tm = system.master.terms(system.q_m0, np.zeros(system.master.n))
    ts = system.slave.terms(system.q_s0, np.zeros(system.slave.n))
    m11, _, _, m22 = modal_inertia_blocks(system.alpha, system.beta, task_space_inertia(tm), task_space_inertia(ts))
    return np.diag(m11).copy(), np.diag(m22).copy()


def mdob_modal_forces(gains: FeedbackGains, b_h, m_Xn, m_Fn, e_P, ed_P, e_F, fd_hat_X, fd_hat_F):
    """Modal forces of the MDOB law, eq. (20) with C_P, C_F of eq. (13).

    ``v_X = m̄_Xn C_P(s) x̃_X + f̂_dX``, ``v_F = m̄_Fn B_h⁻¹ K_F f̃_F + f̂_dF``;
    then ``[f_m; f_s] = J_t⁻¹ [v_X; v_F]``.
    """
    v_X = m_Xn * (-gains.k_PP * e_P - gains.k_PD * ed_P) + fd_hat_X
    v_F = m_Fn * (gains.k_F * e_F) / b_h + fd_hat_F
    return v_X, v_F


class MDOBParams(NamedTuple):
    """Per-tick parameters of the MDOB law."""

    model: BilateralModel
    gains: FeedbackGains
    g: np.ndarray        #: ḡ_1 … ḡ_2r of (19)
    m_n: np.ndarray      #: diag[m̄_Xn, m̄_Fn] of (19), as a vector
    f0: np.ndarray       #: [f̂_dX(0), f̂_dF(0)] (NOTES item 10)
    r: int
    posture_master: object
    posture_slave: object


def _modal_velocity(p: MDOBParams, meas, tm, ts):
    """``[ẋ_X; ẋ_F] = J_t [J_m q̇_m; J_s q̇_s]``, eq. (10)."""
    xd_X, xd_F = to_modal(p.model.alpha, p.model.beta, mv(tm.J, meas.qd_m), mv(ts.J, meas.qd_s))
    return np.concatenate((xd_X, xd_F))


def mdob_command(p: MDOBParams, state, meas, tm, ts):
    """The torques of the MDOB composite controller at one instant: (13), (19), (20), ``τ = Jᵀ f``.

    Returns ``τ_m, τ_s``, the observer's input as commanded (the modal forces
    ``[v_X; v_F]``) and the logged estimates ``[f̂_dX, f̂_dF]`` (flat).
    """
    model, r = p.model, p.r
    fd_hat = ldob_estimate(state, p.g, p.m_n, _modal_velocity(p, meas, tm, ts))
    e_P, ed_P, e_F = tracking_errors(model, meas, tm, ts)
    v_X, v_F = mdob_modal_forces(p.gains, model.b_h, p.m_n[:r], p.m_n[r:], e_P, ed_P, e_F, fd_hat[:r], fd_hat[r:])
    f_m, f_s = from_modal(model.alpha, model.beta, v_X, v_F)
    tau_m = task_force_torque(tm, f_m, meas.q_m, meas.qd_m, p.posture_master)
    tau_s = task_force_torque(ts, f_s, meas.q_s, meas.qd_s, p.posture_slave)
    return tau_m, tau_s, np.concatenate((v_X, v_F)), fd_hat


def mdob_observer_input(p: MDOBParams, meas, tm, ts, tau_m, tau_s):
    """The modal forces ``J_t [f_m; f_s]`` that joint torques τ_m, τ_s exert (:func:`~bilateral.control.nfl.task_force`)."""
    return np.concatenate(to_modal(p.model.alpha, p.model.beta, task_force(tm, tau_m), task_force(ts, tau_s)))


def mdob_observe(p: MDOBParams, state, meas, tm, ts, u, sig):
    """ẇ of the modal LDOB, eq. (19), for the modal forces ``u``."""
    return ldob_derivative(state, p.g, p.m_n, _modal_velocity(p, meas, tm, ts), u)


@dataclass(frozen=True)
class MDOBSettings(FeedbackSettings):
    """Keys of ``[controllers.mdob]``."""

    observer_gains: object = setting(100.0, size="2r", gt=0, unit="1/s", doc="ḡ_1 … ḡ_2r of (19) (Table 2: 100)")
    nominal_masses_X: object = setting("initial", size="r", gt=0, key="nominal_masses_X_kg", initial=True, unit="kg",
                                       doc="m̄_Xn of (19); \"initial\": the diagonal of m̄_11 at the initial pose "
                                           "(NOTES item 2)")
    nominal_masses_F: object = setting("initial", size="r", gt=0, key="nominal_masses_F_kg", initial=True, unit="kg",
                                       doc="m̄_Fn of (19); \"initial\": the diagonal of m̄_22 there")
    initial_estimate: object = setting(0.0, size="2r", key="initial_estimate_N", unit="N",
                                       doc="[f̂_dX(0), f̂_dF(0)] (NOTES item 10)")


@register
class MDOBComposite(Law):
    """MDOB-based composite bilateral controller: (13), (19), (20), ``τ = Jᵀ f``.

    State: the modal LDOB filter states ``w (2r)`` of (19), X channel first.
    Settings (:class:`MDOBSettings`): the diagonals of m̄_Xn, m̄_Fn in (18), kg
    ("initial": the diagonals of m̄_11, m̄_22 at the initial poses, NOTES item 2);
    ḡ_1 … ḡ_2r of (19) (Table 2: 100; a scalar is broadcast); [f̂_dX(0); f̂_dF(0)], N
    (default 0).
    """

    name = "mdob"
    order = 1
    settings = MDOBSettings
    Params = MDOBParams
    style = {"ls": "--", "color": "C0", "label": "MDOB"}         #: line style in the figures (the paper's)

    @staticmethod
    def params(s: MDOBSettings, system, postures) -> MDOBParams:
        r = system.master.r
        m_X, m_F = s.nominal_masses_X, s.nominal_masses_F
        if isinstance(m_X, str) or isinstance(m_F, str):
            dX, dF = initial_modal_inertia_diagonals(system)
            m_X = dX if isinstance(m_X, str) else m_X
            m_F = dF if isinstance(m_F, str) else m_F
        m_n = np.concatenate([positive_vector("nominal_masses_X", m_X, r), positive_vector("nominal_masses_F", m_F, r)])
        return MDOBParams(BilateralModel.of(system), s.gains, positive_vector("observer_gains", s.observer_gains, 2 * r),
                          m_n, finite_vector("initial_estimate", s.initial_estimate, 2 * r), r, *postures)

    @staticmethod
    def signals(p: MDOBParams) -> tuple:
        return (("f_hat_X", p.r), ("f_hat_F", p.r))

    @staticmethod
    def state_size(p: MDOBParams) -> int:
        return 2 * p.r

    @staticmethod
    def init(p: MDOBParams, meas, tm, ts):
        return ldob_init(p.g, p.m_n, _modal_velocity(p, meas, tm, ts), p.f0)

    command = staticmethod(mdob_command)
    observe = staticmethod(mdob_observe)
    observer_input = staticmethod(mdob_observer_input)
