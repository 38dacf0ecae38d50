"""The teleoperation system: master, slave, operator, environment, disturbances, scaling."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from bilateral.models.actuators import friction_torque
from bilateral.models.interaction import CONTACT_SIGNS, Contact
from bilateral.models.ops import mv, solve
from bilateral.models.robots.base import Robot
from bilateral.models.signals import Piecewise


@dataclass(frozen=True)
class TeleoperationSystem:
    """Everything that makes up the plant of eqs. (1)-(3) and the objectives (6).

    Parameters
    ----------
    master, slave : robot models (same task-space dimension r).
    operator, environment : contact models of eq. (3) on the master / slave side.
    disturbance_master, disturbance_slave : profiles of d_m(t), d_s(t) (N·m, n components).
    alpha, beta : position and force scaling of eq. (6) (α = α I, β = β I).
    contact_sign : ``"paper"`` (eq. (1) as printed) or ``"applied"``; see
        :data:`bilateral.models.interaction.CONTACT_SIGNS`. Shared by plant and controllers.
    q_m0, qd_m0, q_s0, qd_s0 : initial joint positions (rad) and speeds (rad/s).
    friction_master, friction_slave : joint friction of the plant
        (:class:`~bilateral.models.actuators.JointFriction`; None: none, the paper).
        It enters (1) as ``τ − τ_f``; no controller knows it.
    """

    master: Robot
    slave: Robot
    operator: Contact
    environment: Contact
    disturbance_master: Piecewise
    disturbance_slave: Piecewise
    q_m0: np.ndarray
    q_s0: np.ndarray
    qd_m0: np.ndarray | None = None
    qd_s0: np.ndarray | None = None
    alpha: float = 1.0
    beta: float = 1.0
    contact_sign: str = "paper"
    friction_master: object = None
    friction_slave: object = None
    anchor_h: np.ndarray = field(init=False, repr=False)
    anchor_e: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        m, s = self.master, self.slave
        if m.r != s.r:
            raise ValueError(f"master and slave task spaces differ (r = {m.r} and {s.r})")
        for side, robot in (("master", m), ("slave", s)):
            if robot.n < robot.r:
                raise ValueError(f"{side} has fewer joints ({robot.n}) than task dimensions ({robot.r})")
        for key in ("alpha", "beta"):
            v = float(getattr(self, key))
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{key} must be > 0 (got {v})")
            object.__setattr__(self, key, v)
        if self.contact_sign not in CONTACT_SIGNS:
            raise ValueError(f"contact_sign must be one of {sorted(CONTACT_SIGNS)} (got {self.contact_sign!r})")
        for key, robot in (("q_m0", m), ("qd_m0", m), ("q_s0", s), ("qd_s0", s)):
            v = getattr(self, key)
            v = np.zeros(robot.n) if v is None else np.array(v, dtype=float).reshape(-1)
            if v.size != robot.n or not np.all(np.isfinite(v)):
                raise ValueError(f"{key} must hold {robot.n} finite values")
            object.__setattr__(self, key, v)
        for key, prof, size in (("operator exogenous force", self.operator.exogenous_force, m.r),
                                ("environment exogenous force", self.environment.exogenous_force, s.r),
                                ("master disturbance", self.disturbance_master, m.n),
                                ("slave disturbance", self.disturbance_slave, s.n)):
            if prof.size != size:
                raise ValueError(f"{key} must have {size} components (got {prof.size})")
        object.__setattr__(self, "anchor_h", self.operator.anchor_point(m.h(self.q_m0)))
        object.__setattr__(self, "anchor_e", self.environment.anchor_point(s.h(self.q_s0)))

    @property
    def sigma(self) -> float:
        """σ of ``M q̈ + C q̇ + G + d + σ Jᵀ f = τ``."""
        return CONTACT_SIGNS[self.contact_sign]

    @property
    def breakpoints(self) -> np.ndarray:
        """All switching times of the exogenous forces and disturbances."""
        return np.unique(np.concatenate([p.breakpoints for p in (
            self.operator.exogenous_force, self.environment.exogenous_force,
            self.disturbance_master, self.disturbance_slave)]))


def controller_view(system: TeleoperationSystem, master=None, slave=None, operator=None,
                    environment=None) -> TeleoperationSystem:
    """The system as a controller believes it to be: its own robot models and assumed contact impedances
    (model mismatch), the plant's where not given. No friction: no controller models it."""
    return replace(system, master=master or system.master, slave=slave or system.slave,
                   operator=operator or system.operator, environment=environment or system.environment,
                   friction_master=None, friction_slave=None)


def joint_acceleration(terms, tau, d, f, sigma):
    """Forward dynamics of eq. (1): ``q̈ = M⁻¹ (τ − C q̇ − G − d − σ Jᵀ f)``."""
    return solve(terms.M, tau - terms.Cqd - terms.G - d - sigma * mv(terms.J.T, f))


def robot_acceleration(terms, tau, d, f, sigma, friction, qd):
    """One robot of the plant: eq. (1) with its joints' friction, ``q̈ = M⁻¹ (τ − τ_f(q̇) − C q̇ − G − d − σ Jᵀ f)``
    (``friction``: a :class:`~bilateral.models.actuators.JointFriction`, or None: none, the paper)."""
    if friction is not None:
        tau = tau - friction_torque(friction, qd)
    return joint_acceleration(terms, tau, d, f, sigma)
