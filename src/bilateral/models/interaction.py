"""Operator and environment contact, eq. (3), and the sign convention of eq. (1).

    f_h = f_h^r − (B_h ẋ_m + K_h (x_m − x_h⁰)),   f_e = f_e^r − (B_e ẋ_s + K_e (x_s − x_e⁰))

The paper writes the springs as ``K x`` (anchored at the base origin). Read
literally this drives both arms into their folded singular pose (NOTES item 1),
so the default anchor ``x⁰`` is each robot's initial end-effector position;
``"origin"`` keeps the literal reading.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bilateral.models.signals import Piecewise

ANCHORS = ("initial", "origin")

#: Contact-force sign conventions for eq. (1): the value is σ in
#: ``M q̈ + C q̇ + G + d + σ Jᵀ f = τ``.
#: ``"paper"`` is eq. (1) as printed (σ = +1); ``"applied"`` treats f as the force
#: applied *to* the robot (σ = −1). NOTES item 3.
CONTACT_SIGNS = {"paper": 1.0, "applied": -1.0}


@dataclass(frozen=True)
class Contact:
    """Mass-spring-damper contact of eq. (3) for one side (operator or environment).

    Parameters
    ----------
    damping_Ns_m : b (B = b I), N·s/m; ≥ 0.
    stiffness_N_m : k (K = k I), N/m; ≥ 0 (both 0 with f^r = 0: no contact, free motion).
    exogenous_force : profile of f^r(t), N, with analytic rate.
    anchor : ``"initial"`` (spring rests at the robot's initial end-effector
        position; default, NOTES item 1) or ``"origin"`` (the literal eq. (3)).
    """

    damping_Ns_m: float
    stiffness_N_m: float
    exogenous_force: Piecewise
    anchor: str = "initial"

    def __post_init__(self):
        for key in ("damping_Ns_m", "stiffness_N_m"):
            v = float(getattr(self, key))
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"contact: {key} must be ≥ 0 (got {v})")
            object.__setattr__(self, key, v)
        if self.anchor not in ANCHORS:
            raise ValueError(f"contact: anchor must be one of {ANCHORS} (got {self.anchor!r})")

    def anchor_point(self, x0: np.ndarray) -> np.ndarray:
        """Spring rest position given the robot's initial end-effector position x0."""
        return np.array(x0, dtype=float) if self.anchor == "initial" else np.zeros_like(x0, dtype=float)


def contact_force(fr, x, xd, b, k, anchor):
    """Contact force of eq. (3): ``f = f^r − (b ẋ + k (x − anchor))``."""
    return fr - (b * xd + k * (x - anchor))


def intended_force(f, x, xd, b, k, anchor):
    """The exogenous force recovered from a contact force, eq. (3) inverted: ``f^r = f + b ẋ + k (x − anchor)``."""
    return f + (b * xd + k * (x - anchor))
