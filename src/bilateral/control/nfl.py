"""Error dynamics of the proposed design, the torque map and the baseline NFL controller.

Eqs. (24)-(28) of the paper. Everything here is shared by the baseline and the
proposed (NDOB composite) controller.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from bilateral.control.base import BilateralModel, FeedbackGains, Law, Measurement, posture_torque, register
from bilateral.control.settings import FeedbackSettings  # noqa: I001
from bilateral.models.ops import mm, mv, solve


def tracking_errors(model: BilateralModel, meas: Measurement, tm, ts):
    """Position and force tracking errors, eq. (24), and ė_P of eq. (25).

    Returns ``e_P = x_m − α x_s``, ``ė_P = J_m q̇_m − α J_s q̇_s``, ``e_F = f_h + β f_e``.
    """
    e_P = tm.x - model.alpha * ts.x
    ed_P = mv(tm.J, meas.qd_m) - model.alpha * mv(ts.J, meas.qd_s)
    e_F = meas.f_h + model.beta * meas.f_e
    return e_P, ed_P, e_F


def inverse_inertia_maps(tm, ts):
    """``f1 = J_m M_m⁻¹`` and ``f2 = J_s M_s⁻¹`` of eq. (37) (r × n each)."""
    f1 = solve(tm.M, tm.J.T).T   # M symmetric: (M⁻¹ Jᵀ)ᵀ = J M⁻¹
    f2 = solve(ts.M, ts.J.T).T
    return f1, f2


def error_dynamics_terms(model: BilateralModel, meas: Measurement, tm, ts, f1, f2):
    """The known nonlinear terms ``F_P`` of eq. (25) and ``F_F`` of eq. (26).

    With ``b = σ Jᵀ f + C q̇ + G`` for each robot (σ = +1 is eq. (1) as printed)::

        F_P = −f1 b_m + J̇_m q̇_m + α (f2 b_s − J̇_s q̇_s)
        F_F = B_h (f1 b_m − J̇_m q̇_m) + β B_e (f2 b_s − J̇_s q̇_s)
              + ḟ_h^r + β ḟ_e^r − K_h J_m q̇_m − β K_e J_s q̇_s
    """
    a, b = model.alpha, model.beta
    free_m = mv(f1, model.sigma * mv(tm.J.T, meas.f_h) + tm.Cqd + tm.G) - tm.Jdqd
    free_s = mv(f2, model.sigma * mv(ts.J.T, meas.f_e) + ts.Cqd + ts.G) - ts.Jdqd
    F_P = -free_m + a * free_s
    F_F = (model.b_h * free_m + b * model.b_e * free_s + meas.dfr_h + b * meas.dfr_e
           - model.k_h * mv(tm.J, meas.qd_m) - b * model.k_e * mv(ts.J, meas.qd_s))
    return F_P, F_F


def null_space_torque(terms, Minv_JT, q, qd, posture, d_hat=None):
    """``(I − Jᵀ J̄ᵀ) τ₀`` with ``J̄ = M⁻¹ Jᵀ Λ``: a torque with no task-space effect (``J M⁻¹ τ = 0``).

    ``Minv_JT`` is ``M⁻¹ Jᵀ``; ``J̄ᵀ τ₀ = Λ J M⁻¹ τ₀`` is obtained by one solve with ``J M⁻¹ Jᵀ``.
    """
    if posture is None:
        return np.zeros(terms.M.shape[0])
    tau0 = posture_torque(posture, terms, q, qd, d_hat)
    return tau0 - mv(terms.J.T, solve(mm(terms.J, Minv_JT), mv(Minv_JT.T, tau0)))


def task_acceleration_torque(terms, a, q=None, qd=None, posture=None, d_hat=None):
    """Joint torque τ whose task-space effect ``J M⁻¹ τ`` equals ``a``: the inner part of eq. (27).

    For ``n = r`` this is the paper's ``τ = M J⁻¹ a`` (invertible J, NOTES item 5).
    For a redundant robot (n > r) it is the generalisation
    ``τ = Jᵀ Λ a + (I − Jᵀ J̄ᵀ) τ₀`` with ``Λ = (J M⁻¹ Jᵀ)⁻¹``, ``J̄ = M⁻¹ Jᵀ Λ`` and
    the null-space posture torque τ₀ of ``posture``; it still gives exactly
    ``J M⁻¹ τ = a``, so (25)-(26) and the closed loop (39) hold in task space.
    ``d_hat`` (the NDOB estimate, if any) is passed on to the posture controller.
    """
    J = terms.J
    if J.shape[0] == J.shape[1]:
        return mv(terms.M, solve(J, a))
    Minv_JT = solve(terms.M, J.T)
    Lam_a = solve(mm(J, Minv_JT), a)
    return mv(J.T, Lam_a) + null_space_torque(terms, Minv_JT, q, qd, posture, d_hat)


def task_force_torque(terms, f, q=None, qd=None, posture=None):
    """``τ = Jᵀ f`` of the linear-DOB controllers, plus the null-space posture torque when n > r."""
    tau = mv(terms.J.T, f)
    if posture is None or terms.J.shape[0] == terms.J.shape[1]:
        return tau
    return tau + null_space_torque(terms, solve(terms.M, terms.J.T), q, qd, posture)


def task_force(terms, tau):
    """The task force a joint torque exerts, the inverse of ``τ = Jᵀ f``: ``f = Λ J M⁻¹ τ`` (``J⁻ᵀ τ`` for n = r).

    For a redundant robot the null-space part of τ exerts no task force and drops out.
    What the linear DOBs see of a torque the actuators applied (saturated, lagged).
    """
    J = terms.J
    if J.shape[0] == J.shape[1]:
        return solve(J.T, tau)
    Minv_JT = solve(terms.M, J.T)
    return solve(mm(J, Minv_JT), mv(Minv_JT.T, tau))


def torque_map(model: BilateralModel, u_P, u_F, tm, ts, meas, posture_master=None, posture_slave=None,
               d_hat_m=None, d_hat_s=None):
    """Real torques from the virtual controls, eq. (27).

    Solves ``u_P = f1 τ_m − α f2 τ_s`` and ``u_F = −B_h f1 τ_m − β B_e f2 τ_s``::

        τ_m = −M_m J_m⁻¹ (β B_e + α B_h)⁻¹ (α u_F − β B_e u_P)
        τ_s = −M_s J_s⁻¹ (β B_e + α B_h)⁻¹ (B_h u_P + u_F)
    """
    a, b = model.alpha, model.beta
    c = b * model.b_e + a * model.b_h
    tau_m = task_acceleration_torque(tm, -(a * u_F - b * model.b_e * u_P) / c, meas.q_m, meas.qd_m,
                                     posture_master, d_hat_m)
    tau_s = task_acceleration_torque(ts, -(model.b_h * u_P + u_F) / c, meas.q_s, meas.qd_s,
                                     posture_slave, d_hat_s)
    return tau_m, tau_s


def baseline_virtual_controls(gains: FeedbackGains, F_P, F_F, e_P, ed_P, e_F):
    """Baseline NFL virtual controls, eq. (28).

    ``u_P0 = −F_P − K_PD ė_P − K_PP e_P``, ``u_F0 = −F_F − K_F e_F``.
    """
    u_P = -F_P - gains.k_PD * ed_P - gains.k_PP * e_P
    u_F = -F_F - gains.k_F * e_F
    return u_P, u_F


class BaselineParams(NamedTuple):
    """Per-tick parameters of the baseline NFL law."""

    model: BilateralModel
    gains: FeedbackGains
    posture_master: object
    posture_slave: object


def baseline_command(p: BaselineParams, state, meas, tm, ts):
    """Baseline NFL torques: (24)-(26), (28), then (27). No observer, no logged estimates."""
    e_P, ed_P, e_F = tracking_errors(p.model, meas, tm, ts)
    f1, f2 = inverse_inertia_maps(tm, ts)
    F_P, F_F = error_dynamics_terms(p.model, meas, tm, ts, f1, f2)
    u_P, u_F = baseline_virtual_controls(p.gains, F_P, F_F, e_P, ed_P, e_F)
    tau_m, tau_s = torque_map(p.model, u_P, u_F, tm, ts, meas, p.posture_master, p.posture_slave)
    return tau_m, tau_s, (), np.zeros(0)


@register
class BaselineNFL(Law):
    """Baseline nonlinear feedback-linearising bilateral controller: (28) then (27).

    Stateless. Parameters: the bilateral model (scaling, contact impedances,
    contact sign) and the gains of Table 2.
    """

    name = "baseline"
    order = 3
    settings = FeedbackSettings
    Params = BaselineParams
    style = {"ls": "-.", "color": "k", "label": "baseline NFL"}  #: line style in the figures (the paper's)

    @staticmethod
    def params(s: FeedbackSettings, system, postures) -> BaselineParams:
        return BaselineParams(BilateralModel.of(system), s.gains, *postures)

    command = staticmethod(baseline_command)

    @staticmethod
    def observer_input(p, meas, tm, ts, tau_m, tau_s):
        return ()
