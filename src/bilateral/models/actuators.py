"""Actuators of one robot: torque limits, a first-order lag, and the joint friction of the plant.

Per tick of period T the actuator receives a torque command τ_c and applies

    τ_a,k = a τ_a,k−1 + (1 − a) sat(τ_c,k),   a = exp(−T / T_lag)   (a = 0 without lag)

held over the tick (zero-order hold), with ``sat`` clipping each joint to
``±torque_limit_Nm`` (0: unlimited). The lag is the exact discretisation of
``T_lag τ̇_a + τ_a = sat(τ_c)`` for a command held over the tick, evaluated at
the ticks. The applied torque is what moves the plant and what the disturbance
observers are fed.

The plant's joints also have friction, unknown to every controller (their
observers see it as part of the disturbance)::

    τ_f = b q̇ + c tanh(q̇ / w)

viscous b (N·m·s/rad) plus a smooth Coulomb term of level c (N·m) whose sign
change is spread over ``w = coulomb_width_rad_s`` (tanh reaches 76 % of c at
abs(q̇) = w). It enters eq. (1) as ``M q̈ + C q̇ + G + d + τ_f + σ Jᵀ f = τ``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from bilateral.models.ops import absolute, clip, greater, select
from bilateral.models.sensors import filter_factor, lowpass_step
from bilateral.models.settings import setting

#: default width of the smooth Coulomb friction, rad/s
COULOMB_WIDTH_RAD_S = 0.01


@dataclass(frozen=True)
class ActuatorSettings:
    """Keys of ``[master.actuator]`` / ``[slave.actuator]`` (every default: the paper's ideal actuator)."""

    torque_limit_Nm: object = setting(0.0, size="n", ge=0, unit="N·m", doc="|τ| limit per joint (0: unlimited)")
    lag_time_constant_s: float = setting(0.0, ge=0, unit="s", doc="first-order actuator lag T_lag (0: none)")
    viscous_friction_Nms_rad: object = setting(0.0, size="n", ge=0, unit="N·m·s/rad",
                                               doc="plant joint viscous friction b (unknown to the controllers)")
    coulomb_friction_Nm: object = setting(0.0, size="n", ge=0, unit="N·m",
                                          doc="plant joint Coulomb friction level c (smooth, tanh)")
    coulomb_width_rad_s: float = setting(COULOMB_WIDTH_RAD_S, gt=0, unit="rad/s",
                                         doc="speed w over which the Coulomb friction changes sign")


@dataclass(frozen=True)
class Actuator:
    """Torque limits and lag of one robot's actuators (see the module docstring)."""

    torque_limit_Nm: np.ndarray
    lag_time_constant_s: float = 0.0

    def __post_init__(self):
        lim = np.array(self.torque_limit_Nm, dtype=float).reshape(-1)
        if not np.all(np.isfinite(lim) & (lim >= 0)):
            raise ValueError("torque_limit_Nm must be >= 0 and finite (0: unlimited)")
        object.__setattr__(self, "torque_limit_Nm", lim)
        if not (math.isfinite(self.lag_time_constant_s) and self.lag_time_constant_s >= 0):
            raise ValueError(f"lag_time_constant_s must be >= 0 (got {self.lag_time_constant_s})")

    @classmethod
    def ideal(cls, n: int) -> Actuator:
        return cls(np.zeros(n))

    @property
    def is_ideal(self) -> bool:
        return not np.any(self.torque_limit_Nm) and self.lag_time_constant_s == 0

    def limited(self, n: int) -> tuple:
        """Per joint: is its torque limited (a structural flag)."""
        return tuple(bool(x > 0) for x in np.broadcast_to(self.torque_limit_Nm, (n,)))

    def params(self, n: int, rate_hz: float) -> ActuatorParams:
        """The actuators of a robot of n joints as :func:`apply_actuators` takes them, at the tick rate ``rate_hz``."""
        return ActuatorParams(n, np.broadcast_to(self.torque_limit_Nm, (n,)).astype(float), self.limited(n),
                              self.lag_time_constant_s > 0, self.lag_factor(1.0 / rate_hz))

    def lag_factor(self, period_s: float) -> float:
        """``a = exp(−T / T_lag)`` (0 without lag): the lag is the first-order low-pass of cutoff 1 / T_lag,
        one tick of which is :func:`~bilateral.models.sensors.lowpass_step`."""
        return filter_factor(1.0 / self.lag_time_constant_s, period_s) if self.lag_time_constant_s > 0 else 0.0


class ActuatorParams(NamedTuple):
    """A robot's actuators as :func:`apply_actuators` takes them (the flags are structure)."""

    n: int
    limit: np.ndarray         #: torque limits (0 where unlimited)
    limited: tuple            #: per joint: is its torque limited
    lagged: bool
    a_lag: float              #: pole of the actuator lag

    @property
    def ideal(self) -> bool:
        return not any(self.limited) and not self.lagged


def apply_actuators(p: ActuatorParams, applied, tau_c):
    """One tick of the actuators (module docstring): the torque applied ``τ_a`` (``applied``: the last tick's, the
    lag's state) and, per joint, 1.0 where the command was clipped (else 0.0)."""
    sat = saturate(tau_c, p.limit, p.limited)
    tau_a = lowpass_step(applied, sat, p.a_lag) if p.lagged else sat
    over = select(greater(absolute(tau_c), p.limit), np.ones(p.n), np.zeros(p.n))
    flags = np.array([over[i] if p.limited[i] else 0.0 for i in range(p.n)], dtype=over.dtype)
    return tau_a, flags


def saturate(tau, limit, limited):
    """``τ`` clipped to ``±limit`` on the joints marked in ``limited`` (a tuple of flags)."""
    if not any(limited):
        return tau
    return np.array([clip(tau[i], -limit[i], limit[i]) if limited[i] else tau[i] for i in range(len(limited))],
                    dtype=tau.dtype)


class JointFriction(NamedTuple):
    """Viscous and smooth Coulomb friction of a robot's joints (plant only): ``τ_f = b q̇ + c tanh(q̇ / w)``."""

    viscous: np.ndarray | None   #: b per joint, N·m·s/rad (None: none)
    coulomb: np.ndarray | None   #: c per joint, N·m (None: none)
    width: float                 #: w, rad/s

    @classmethod
    def of(cls, n: int, viscous=0.0, coulomb=0.0, width=COULOMB_WIDTH_RAD_S):
        """Friction of n joints, or None when there is none (the paper's plant)."""
        b = np.broadcast_to(np.asarray(viscous, dtype=float), (n,)).copy()
        c = np.broadcast_to(np.asarray(coulomb, dtype=float), (n,)).copy()
        if not (np.all(np.isfinite(b) & (b >= 0)) and np.all(np.isfinite(c) & (c >= 0))):
            raise ValueError("friction coefficients must be >= 0 and finite")
        if not (math.isfinite(width) and width > 0):
            raise ValueError(f"coulomb_width_rad_s must be > 0 (got {width})")
        if not (np.any(b) or np.any(c)):
            return None
        return cls(b if np.any(b) else None, c if np.any(c) else None, float(width))


def friction_torque(fr: JointFriction, qd):
    """Joint friction torque ``τ_f = b q̇ + c tanh(q̇ / w)``, tanh written as ``1 − 2 / (exp(2x) + 1)``.

    The same function (it saturates to ±1 without overflow trouble: exp → ∞ gives 1, exp → 0 gives −1), and
    in the generated kernels a third of the cost of the C library's tanh, which a plant step evaluates
    four times per joint.
    """
    tau = np.zeros_like(qd) if fr.viscous is None else fr.viscous * qd
    if fr.coulomb is None:
        return tau
    with np.errstate(over="ignore"):
        return tau + fr.coulomb * (1.0 - 2.0 / (np.exp(2.0 * qd / fr.width) + 1.0))
