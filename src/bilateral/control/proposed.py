"""The proposed nonlinear composite bilateral controller: NDOB (30), (37), (38), then (27)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from bilateral.control.base import BilateralModel, FeedbackGains, Law, finite_vector, positive_vector, register
from bilateral.control.ndob import ndob_derivative, ndob_estimate, ndob_init
from bilateral.control.nfl import (
    baseline_virtual_controls,
    error_dynamics_terms,
    inverse_inertia_maps,
    torque_map,
    tracking_errors,
)
from bilateral.control.settings import FeedbackSettings, setting
from bilateral.models.ops import mv


def lumped_disturbance_estimates(model: BilateralModel, f1, f2, d_hat_m, d_hat_s):
    """Estimates of the lumped disturbances d_1, d_2 of (25)-(26), eq. (37).

    ``d̂_1 = −f1 d̂_m + α f2 d̂_s``, ``d̂_2 = B_h f1 d̂_m + β B_e f2 d̂_s``.
    """
    a_m, a_s = mv(f1, d_hat_m), mv(f2, d_hat_s)
    return -a_m + model.alpha * a_s, model.b_h * a_m + model.beta * model.b_e * a_s


def composite_virtual_controls(gains, F_P, F_F, e_P, ed_P, e_F, d1_hat, d2_hat):
    """Virtual controls of the proposed controller, eq. (38).

    ``u_P = −F_P − K_PD ė_P − K_PP e_P − d̂_1``, ``u_F = −F_F − K_F e_F − d̂_2``.
    """
    u_P, u_F = baseline_virtual_controls(gains, F_P, F_F, e_P, ed_P, e_F)
    return u_P - d1_hat, u_F - d2_hat


class ProposedParams(NamedTuple):
    """Per-tick parameters of the proposed law."""

    model: BilateralModel
    gains: FeedbackGains
    L_m: np.ndarray          #: diagonal of L_mc, eq. (30)
    L_s: np.ndarray          #: diagonal of L_sc
    d0_m: np.ndarray         #: d̂_m(0) (NOTES item 10)
    d0_s: np.ndarray         #: d̂_s(0)
    posture_master: object
    posture_slave: object


def proposed_command(p: ProposedParams, state, meas, tm, ts):
    """The torques of the proposed controller at one instant: NDOB estimates (30), then (37), (38), (27).

    Returns ``τ_m, τ_s``, the observers' input as commanded (the joint torques)
    and the logged estimates ``[d̂_m, d̂_s]`` as one flat array.
    """
    model = p.model
    n_m = p.L_m.shape[0]
    z_m, z_s = state[:n_m], state[n_m:]
    d_hat_m = ndob_estimate(z_m, p.L_m, tm, meas.qd_m)
    d_hat_s = ndob_estimate(z_s, p.L_s, ts, meas.qd_s)
    e_P, ed_P, e_F = tracking_errors(model, meas, tm, ts)
    f1, f2 = inverse_inertia_maps(tm, ts)
    F_P, F_F = error_dynamics_terms(model, meas, tm, ts, f1, f2)
    d1_hat, d2_hat = lumped_disturbance_estimates(model, f1, f2, d_hat_m, d_hat_s)
    u_P, u_F = composite_virtual_controls(p.gains, F_P, F_F, e_P, ed_P, e_F, d1_hat, d2_hat)
    tau_m, tau_s = torque_map(model, u_P, u_F, tm, ts, meas, p.posture_master, p.posture_slave, d_hat_m, d_hat_s)
    return tau_m, tau_s, (tau_m, tau_s), np.concatenate((d_hat_m, d_hat_s))


def proposed_observe(p: ProposedParams, state, meas, tm, ts, u, sig):
    """ż of the two NDOBs, eq. (30), for the torques ``u = (τ_m, τ_s)`` and the estimates ``sig`` = [d̂_m, d̂_s]."""
    n_m = p.L_m.shape[0]
    return np.concatenate((ndob_derivative(sig[:n_m], p.L_m, tm, u[0], meas.f_h, p.model.sigma),
                           ndob_derivative(sig[n_m:], p.L_s, ts, u[1], meas.f_e, p.model.sigma)))


@dataclass(frozen=True)
class ProposedSettings(FeedbackSettings):
    """Keys of ``[controllers.proposed]``."""

    observer_gains_master: object = setting(100.0, size="n_m", gt=0, unit="1/s",
                                            doc="diagonal of L_mc, eq. (30) (Table 2: 100)")
    observer_gains_slave: object = setting(100.0, size="n_s", gt=0, unit="1/s", doc="diagonal of L_sc")
    initial_estimate_master: object = setting(0.0, size="n_m", key="initial_estimate_master_Nm", unit="N·m",
                                              doc="d̂_m(0) (NOTES item 10)")
    initial_estimate_slave: object = setting(0.0, size="n_s", key="initial_estimate_slave_Nm", unit="N·m",
                                             doc="d̂_s(0)")


@register
class ProposedNDOB(Law):
    """NDOB-based nonlinear composite bilateral controller (the paper's proposal): (30), (37), (38), (27).

    State: the NDOB internal states ``[z_1 (n_m), z_2 (n_s)]`` of (30). Settings
    (:class:`ProposedSettings`): k_PD, k_PP, k_F (Table 2: 40, 400, 20); the
    diagonals of L_mc, L_sc (Table 2: 100; a scalar is broadcast); d̂(0), N·m
    (default 0, NOTES item 10).
    """

    name = "proposed"
    order = 0
    settings = ProposedSettings
    Params = ProposedParams
    style = {"ls": "-", "color": "C3", "label": "proposed"}      #: line style in the figures (the paper's)

    @staticmethod
    def params(s: ProposedSettings, system, postures) -> ProposedParams:
        n_m, n_s = system.master.n, system.slave.n
        return ProposedParams(BilateralModel.of(system), s.gains,
                              positive_vector("observer_gains_master", s.observer_gains_master, n_m),
                              positive_vector("observer_gains_slave", s.observer_gains_slave, n_s),
                              finite_vector("initial_estimate_master", s.initial_estimate_master, n_m),
                              finite_vector("initial_estimate_slave", s.initial_estimate_slave, n_s), *postures)

    @staticmethod
    def signals(p: ProposedParams) -> tuple:
        return (("d_hat_m", p.L_m.shape[0]), ("d_hat_s", p.L_s.shape[0]))

    @staticmethod
    def state_size(p: ProposedParams) -> int:
        return p.L_m.shape[0] + p.L_s.shape[0]

    @staticmethod
    def init(p: ProposedParams, meas, tm, ts):
        return np.concatenate((ndob_init(p.L_m, tm, meas.qd_m, p.d0_m), ndob_init(p.L_s, ts, meas.qd_s, p.d0_s)))

    command = staticmethod(proposed_command)
    observe = staticmethod(proposed_observe)
