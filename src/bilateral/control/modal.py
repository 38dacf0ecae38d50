"""Modal-space transformation of eq. (10) and the modal inertia blocks of (11), (17).

``J_t = [[I, −α], [I, β]]`` maps master/slave task quantities to the modal pair
(X: position channel, F: force channel). With scalar scaling (α = α I, β = β I)
its inverse is ``J_t⁻¹ = [[β, α], [−1, 1]] / (α + β)``.
"""

from __future__ import annotations

import numpy as np


def to_modal(alpha, beta, a_m, a_s):
    """``[a_X; a_F] = J_t [a_m; a_s]``, eq. (10)."""
    return a_m - alpha * a_s, a_m + beta * a_s


def from_modal(alpha, beta, a_X, a_F):
    """``[a_m; a_s] = J_t⁻¹ [a_X; a_F]``."""
    s = alpha + beta
    return (beta * a_X + alpha * a_F) / s, (a_F - a_X) / s


def modal_inertia_blocks(alpha, beta, A, B):
    """Blocks ``(11, 12, 21, 22)`` of ``J_t diag(A, B) J_t⁻¹`` (m̃ of (11), m̄ of (17)).

    Works for diagonal vectors and for full r × r matrices alike.
    """
    s = alpha + beta
    return (beta * A + alpha * B) / s, alpha * (A - B) / s, beta * (A - B) / s, (alpha * A + beta * B) / s


def task_space_inertia(terms):
    """Task-space inertia ``m = J⁻ᵀ M J⁻¹`` of eq. (7), computed as ``Λ = (J M⁻¹ Jᵀ)⁻¹``.

    The two are equal for n = r; Λ is the task inertia of a redundant robot too.
    """
    return np.linalg.inv(terms.J @ np.linalg.solve(terms.M, terms.J.T))   # set-up only, not per tick
