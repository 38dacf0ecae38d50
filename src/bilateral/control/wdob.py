"""Workspace-DOB composite bilateral controller (peer method): (9), (12), (13), ``τ = Jᵀ f``."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from bilateral.control.base import LAW_PARTS, BilateralModel, FeedbackGains, positive_vector
from bilateral.control.ldob import ldob_derivative, ldob_estimate, ldob_init
from bilateral.control.modal import from_modal, modal_inertia_blocks, task_space_inertia
from bilateral.control.nfl import task_force, task_force_torque, tracking_errors
from bilateral.control.settings import FeedbackSettings, setting
from bilateral.models.ops import mv
from bilateral.models.robots.base import Robot


def initial_task_inertia_diagonal(robot: Robot, q0) -> np.ndarray:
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


def wdob_law(p: WDOBParams, state, meas, tm, ts):
    """The WDOB composite controller at one instant: (9), (12), (13), ``τ = Jᵀ f``.

    Returns ``τ_m, τ_s, ẇ`` and the logged estimates ``[f̂_dm, f̂_ds]`` (flat).
    """
    tau_m, tau_s, u, sig = wdob_command(p, state, meas, tm, ts)
    return tau_m, tau_s, wdob_observe(p, state, meas, tm, ts, u, sig), sig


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


@dataclass(frozen=True)
class WDOBComposite:
    """WDOB-based composite bilateral controller.

    State: the LDOB filter states ``[w_m (r), w_s (r)]`` of (9).

    Parameters
    ----------
    nominal_masses_master, nominal_masses_slave : diagonals of m_mn, m_sn in (8), kg.
        :meth:`from_system` defaults them to diag(J⁻ᵀ M J⁻¹) at the initial pose
        (NOTES item 2; unit masses make the loop unstable).
    observer_gains_master, observer_gains_slave : g_m^i, g_s^i of (9) (Table 2: 100).
    initial_estimate_master, initial_estimate_slave : f̂_d(0), N (default 0).
    """

    master: Robot
    slave: Robot
    model: BilateralModel
    nominal_masses_master: object
    nominal_masses_slave: object
    gains: FeedbackGains = FeedbackGains()
    observer_gains_master: object = 100.0
    observer_gains_slave: object = 100.0
    initial_estimate_master: object = 0.0
    initial_estimate_slave: object = 0.0
    posture_master: object = None
    posture_slave: object = None
    name: str = "wdob"
    signal_names: tuple = ("f_hat_m", "f_hat_s")
    _blocks: tuple = field(init=False, repr=False)

    def __post_init__(self):
        self.gains.check()
        r = self.master.r
        for key in ("nominal_masses_master", "nominal_masses_slave",
                    "observer_gains_master", "observer_gains_slave"):
            object.__setattr__(self, key, positive_vector(key, getattr(self, key), r))
        for key in ("initial_estimate_master", "initial_estimate_slave"):
            object.__setattr__(self, key, np.broadcast_to(np.asarray(getattr(self, key), float), (r,)).copy())
        m11, m12, m21, m22 = modal_inertia_blocks(self.model.alpha, self.model.beta,
                                                  self.nominal_masses_master, self.nominal_masses_slave)
        # M_1 = m̃11 − m̃12 m̃22⁻¹ m̃21, M_2 = m̃12 m̃22⁻¹ (eq. (12)); all diagonal.
        object.__setattr__(self, "_blocks", (m11 - m12 * m21 / m22, m12 / m22, m22))

    @classmethod
    def from_system(cls, system, nominal_masses_master="initial", nominal_masses_slave="initial", **kw):
        if isinstance(nominal_masses_master, str):
            nominal_masses_master = initial_task_inertia_diagonal(system.master, system.q_m0)
        if isinstance(nominal_masses_slave, str):
            nominal_masses_slave = initial_task_inertia_diagonal(system.slave, system.q_s0)
        return cls(system.master, system.slave, BilateralModel.of(system),
                   nominal_masses_master, nominal_masses_slave, **kw)

    @property
    def state_size(self) -> int:
        return 2 * self.master.r

    @property
    def signal_sizes(self) -> tuple:
        return (self.master.r, self.master.r)

    def init(self, meas, tm, ts):
        return np.concatenate((
            ldob_init(self.observer_gains_master, self.nominal_masses_master, tm.J @ meas.qd_m,
                      self.initial_estimate_master),
            ldob_init(self.observer_gains_slave, self.nominal_masses_slave, ts.J @ meas.qd_s,
                      self.initial_estimate_slave)))

    law = staticmethod(wdob_law)
    command = staticmethod(wdob_command)
    observe = staticmethod(wdob_observe)
    observer_input = staticmethod(wdob_observer_input)
    Params = WDOBParams
    settings = WDOBSettings
    style = {"ls": ":", "color": "C2", "label": "WDOB"}          #: line style in the figures (the paper's)

    @property
    def params(self) -> WDOBParams:
        M1, M2, m22 = self._blocks
        return WDOBParams(self.model, self.gains, self.observer_gains_master, self.observer_gains_slave,
                          self.nominal_masses_master, self.nominal_masses_slave, M1, M2, m22, self.master.r,
                          self.posture_master, self.posture_slave)

    def evaluate(self, state, meas, tm, ts):
        return wdob_law(self.params, state, meas, tm, ts)


LAW_PARTS[WDOBParams] = WDOBComposite
