"""The proposed nonlinear composite bilateral controller: NDOB (30), (37), (38), then (27)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from bilateral.control.base import LAW_PARTS, BilateralModel, FeedbackGains, positive_vector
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
from bilateral.models.robots.base import Robot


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
    n_m: int
    posture_master: object
    posture_slave: object


def proposed_command(p: ProposedParams, state, meas, tm, ts):
    """The torques of the proposed controller at one instant: NDOB estimates (30), then (37), (38), (27).

    Returns ``τ_m, τ_s``, the observers' input as commanded (the joint torques)
    and the logged estimates ``[d̂_m, d̂_s]`` as one flat array.
    """
    model = p.model
    z_m, z_s = state[:p.n_m], state[p.n_m:]
    d_hat_m = ndob_estimate(z_m, p.L_m, tm, meas.qd_m)
    d_hat_s = ndob_estimate(z_s, p.L_s, ts, meas.qd_s)
    e_P, ed_P, e_F = tracking_errors(model, meas, tm, ts)
    f1, f2 = inverse_inertia_maps(tm, ts)
    F_P, F_F = error_dynamics_terms(model, meas, tm, ts, f1, f2)
    d1_hat, d2_hat = lumped_disturbance_estimates(model, f1, f2, d_hat_m, d_hat_s)
    u_P, u_F = composite_virtual_controls(p.gains, F_P, F_F, e_P, ed_P, e_F, d1_hat, d2_hat)
    tau_m, tau_s = torque_map(model, u_P, u_F, tm, ts, meas, p.posture_master, p.posture_slave, d_hat_m, d_hat_s)
    return tau_m, tau_s, (tau_m, tau_s), np.concatenate((d_hat_m, d_hat_s))


def proposed_observer_input(p: ProposedParams, meas, tm, ts, tau_m, tau_s):
    """What the NDOBs (30) take as control input for joint torques τ_m, τ_s: the torques themselves."""
    return tau_m, tau_s


def proposed_observe(p: ProposedParams, state, meas, tm, ts, u, sig):
    """ż of the two NDOBs, eq. (30), for the torques ``u = (τ_m, τ_s)`` and the estimates ``sig`` = [d̂_m, d̂_s]."""
    return np.concatenate((ndob_derivative(sig[:p.n_m], p.L_m, tm, u[0], meas.f_h, p.model.sigma),
                           ndob_derivative(sig[p.n_m:], p.L_s, ts, u[1], meas.f_e, p.model.sigma)))


def proposed_law(p: ProposedParams, state, meas, tm, ts):
    """The proposed controller at one instant: NDOB (30), (37), (38), then (27).

    Returns ``τ_m, τ_s, ż`` (the NDOB state derivative, the observers fed the
    commanded torques) and the logged estimates ``[d̂_m, d̂_s]`` as one flat array.
    """
    tau_m, tau_s, u, sig = proposed_command(p, state, meas, tm, ts)
    return tau_m, tau_s, proposed_observe(p, state, meas, tm, ts, u, sig), sig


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


@dataclass(frozen=True)
class ProposedNDOB:
    """NDOB-based nonlinear composite bilateral controller (the paper's proposal).

    State: the NDOB internal states ``[z_1 (n_m), z_2 (n_s)]`` of (30).

    Parameters
    ----------
    master, slave : the robot models the controller assumes.
    model : scaling, contact impedances and contact sign.
    gains : k_PD, k_PP, k_F (Table 2: 40, 400, 20).
    observer_gains_master, observer_gains_slave : diagonals of L_mc, L_sc
        (Table 2: 100); a scalar is broadcast.
    initial_estimate_master, initial_estimate_slave : d̂(0), N·m (default 0,
        NOTES item 10).
    posture_master, posture_slave : null-space posture controllers of redundant
        robots (:class:`~bilateral.control.base.NullSpacePosture`; None for n = r).
    """

    master: Robot
    slave: Robot
    model: BilateralModel
    gains: FeedbackGains = FeedbackGains()
    observer_gains_master: object = 100.0
    observer_gains_slave: object = 100.0
    initial_estimate_master: object = 0.0
    initial_estimate_slave: object = 0.0
    posture_master: object = None
    posture_slave: object = None
    name: str = "proposed"
    signal_names: tuple = ("d_hat_m", "d_hat_s")
    n_m: int = field(init=False, repr=False)

    def __post_init__(self):
        self.gains.check()
        n_m, n_s = self.master.n, self.slave.n
        object.__setattr__(self, "n_m", n_m)
        object.__setattr__(self, "observer_gains_master",
                           positive_vector("observer_gains_master", self.observer_gains_master, n_m))
        object.__setattr__(self, "observer_gains_slave",
                           positive_vector("observer_gains_slave", self.observer_gains_slave, n_s))
        for key, n in (("initial_estimate_master", n_m), ("initial_estimate_slave", n_s)):
            v = np.broadcast_to(np.asarray(getattr(self, key), dtype=float), (n,)).copy()
            if not np.all(np.isfinite(v)):
                raise ValueError(f"{key} must be finite")
            object.__setattr__(self, key, v)

    @property
    def state_size(self) -> int:
        return self.master.n + self.slave.n

    @property
    def signal_sizes(self) -> tuple:
        return (self.master.n, self.slave.n)

    def init(self, meas, tm, ts):
        return np.concatenate((
            ndob_init(self.observer_gains_master, tm, meas.qd_m, self.initial_estimate_master),
            ndob_init(self.observer_gains_slave, ts, meas.qd_s, self.initial_estimate_slave)))

    law = staticmethod(proposed_law)
    command = staticmethod(proposed_command)
    observe = staticmethod(proposed_observe)
    observer_input = staticmethod(proposed_observer_input)
    Params = ProposedParams
    settings = ProposedSettings
    style = {"ls": "-", "color": "C3", "label": "proposed"}      #: line style in the figures (the paper's)

    @property
    def params(self) -> ProposedParams:
        return ProposedParams(self.model, self.gains, self.observer_gains_master, self.observer_gains_slave,
                              self.n_m, self.posture_master, self.posture_slave)

    def evaluate(self, state, meas, tm, ts):
        return proposed_law(self.params, state, meas, tm, ts)


LAW_PARTS[ProposedParams] = ProposedNDOB
