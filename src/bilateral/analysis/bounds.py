"""The ultimate bound (50) of Theorem 3/4 computed from a scenario's gains and disturbance bounds.

The proof of Theorem 3 writes the closed loop of the proposed controller as
(40)-(41) in ``w1 = [e_P, ė_P, e_F]`` and the observers' errors
``w2 = [e_dm, e_ds]``, picks ``Q_c, Q_o > 0`` with their Lyapunov solutions
``P_c, P_o`` (42) and a weight ε of (43), and arrives at the region (50):

    k1 ‖w1‖² + k2 ‖w2‖² ≤ k3 (k_dm² + k_ds²),
    k1 = λ_min(Q_c) / 2,   k2 = ε λ_min(Q_o) / 2 − 2 λ_Fx2 λ_max(P_c)² / λ_min(Q_c),
    k3 = 2 ε λ_max(P_o)² / λ_min(Q_o),

where ``λ_Fx2`` bounds ``λ_max(F_x(w1)ᵀ F_x(w1))`` over the configurations
(F_x of (40): ``f_1 = J_m M_m⁻¹``, ``f_2 = J_s M_s⁻¹``, B_h, B_e, α, β) and
``k_dm``, ``k_ds`` bound ‖ḋ_m‖, ‖ḋ_s‖ (Assumption 1).

What the paper leaves open (named parameters here)
    * ``Q_c``, ``Q_o``: the identity (:data:`Q_SCALE` times it);
    * ε: the theorem needs k2 > 0, and k3 grows with ε, so the tightest bound on
      ‖w1‖ the region gives is its limit as ε falls to ``ε* = 4 λ_Fx2 λ_max(P_c)² /
      (λ_min(Q_c) λ_min(Q_o))`` (k2 → 0): ``‖w1‖ ≤ sqrt(k3(ε*) (k_dm² + k_ds²) / k1)``
      (:attr:`Theorem4Bound.w1`). At ε = :data:`EPSILON_FACTOR` · ε* the region
      also bounds ‖w2‖ (:attr:`Theorem4Bound.w1_at`, :attr:`Theorem4Bound.w2_at`).
    * λ_Fx2: the largest value over :data:`CONFIGURATIONS` random joint
      configurations (uniform in ±π per joint, seeded) and the initial ones.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

#: Q_c = Q_o = Q_SCALE · I in (42) (the paper: any positive definite matrices)
Q_SCALE = 1.0
#: ε = EPSILON_FACTOR · ε* for the region that bounds both w1 and w2 (any factor > 1 is admissible)
EPSILON_FACTOR = 2.0
#: random joint configurations over which λ_Fx2 is maximised, and their seed
CONFIGURATIONS = 4096
SEED = 0


class Theorem4Bound(NamedTuple):
    """The constants of (49)-(50) and the bounds they give."""

    k1: float
    k3_per_epsilon: float      #: k3 / ε
    epsilon_star: float        #: the ε at which k2 = 0
    lambda_Fx2: float
    lambda_Pc2: float
    lambda_Po2: float
    w1: float                  #: sup ‖w1‖ on the region as ε ↓ ε* (the tightest of (50)), for the given k_dm, k_ds
    w1_at: float               #: at ε = EPSILON_FACTOR ε*
    w2_at: float               #: ‖w2‖ at that ε
    k_dm: float
    k_ds: float


def feedback_matrix_bound(master, slave, alpha: float, beta: float, b_h: float, b_e: float, *,
                          configurations: int = CONFIGURATIONS, seed: int = SEED, extra=()) -> float:
    """λ_Fx2: the largest ``λ_max(F_xᵀ F_x)`` of (40) over random configurations of both robots (and ``extra``:
    pairs (q_m, q_s) to include)."""
    rng = np.random.default_rng(seed)
    n_m, n_s, r = master.n, slave.n, master.r
    pairs = [(np.asarray(a, float), np.asarray(b, float)) for a, b in extra]
    pairs += [(rng.uniform(-np.pi, np.pi, n_m), rng.uniform(-np.pi, np.pi, n_s)) for _ in range(configurations)]
    best = 0.0
    for q_m, q_s in pairs:
        f1 = np.linalg.solve(np.asarray(master.M(q_m), float).T, np.asarray(master.J(q_m), float).T).T   # J M⁻¹
        f2 = np.linalg.solve(np.asarray(slave.M(q_s), float).T, np.asarray(slave.J(q_s), float).T).T
        Fx = np.zeros((3 * r, n_m + n_s))
        Fx[r:2 * r, :n_m], Fx[r:2 * r, n_m:] = f1, -alpha * f2
        Fx[2 * r:, :n_m], Fx[2 * r:, n_m:] = -b_h * f1, -beta * b_e * f2
        best = max(best, float(np.linalg.norm(Fx, 2) ** 2))
    return best


def theorem4_bound(k_PD: float, k_PP: float, k_F: float, L_m, L_s, lambda_Fx2: float, k_dm: float,
                   k_ds: float, r: int) -> Theorem4Bound:
    """The constants of (49) and the bounds of (50) (module docstring) for task dimension ``r``."""
    from scipy.linalg import solve_continuous_lyapunov
    I, Z = np.eye(r), np.zeros((r, r))
    A_c = np.block([[Z, I, Z], [-k_PP * I, -k_PD * I, Z], [Z, Z, -k_F * I]])       # (40)
    A_o = -np.diag(np.concatenate([np.asarray(L_m, float), np.asarray(L_s, float)]))  # (41)
    Q_c, Q_o = Q_SCALE * np.eye(3 * r), Q_SCALE * np.eye(A_o.shape[0])
    P_c = solve_continuous_lyapunov(A_c.T, -Q_c)                                      # (42)
    P_o = solve_continuous_lyapunov(A_o.T, -Q_o)
    lc1, lo1 = float(np.linalg.eigvalsh(Q_c).min()), float(np.linalg.eigvalsh(Q_o).min())
    pc2, po2 = float(np.linalg.eigvalsh(P_c).max()), float(np.linalg.eigvalsh(P_o).max())
    k1 = 0.5 * lc1
    k3e = 2.0 * po2 ** 2 / lo1
    eps_star = 4.0 * lambda_Fx2 * pc2 ** 2 / (lc1 * lo1)
    D2 = k_dm ** 2 + k_ds ** 2
    w1 = math.sqrt(k3e * eps_star * D2 / k1)
    eps = EPSILON_FACTOR * eps_star
    k2 = 0.5 * eps * lo1 - 2.0 * lambda_Fx2 * pc2 ** 2 / lc1
    w1_at = math.sqrt(k3e * eps * D2 / k1)
    w2_at = math.sqrt(k3e * eps * D2 / k2) if k2 > 0 else math.inf
    return Theorem4Bound(k1, k3e, eps_star, lambda_Fx2, pc2, po2, w1, w1_at, w2_at, float(k_dm), float(k_ds))


def derivative_bound(profile, start_s: float, end_s: float, samples: int = 20001) -> float:
    """sup ‖ḋ(t)‖ over (start_s, end_s] of a piecewise sinusoid (:class:`~bilateral.models.signals.Piecewise`):
    each piece's analytic rate ``a ω cos(ω t + φ)`` on a fine grid of its part of the window (a switching
    instant, where ḋ is not defined, is left out: Assumption 1 holds within a phase)."""
    starts = np.asarray(profile.starts_s, float)
    ends = np.append(starts[1:], math.inf)
    best = 0.0
    for i in range(starts.size):
        lo, hi = max(start_s, starts[i]), min(end_s, ends[i])
        if hi <= lo:
            continue
        t = np.linspace(lo, hi, samples)[:, None]
        rate = profile.amplitude[i] * profile.omega_rad_s[i] * np.cos(profile.omega_rad_s[i] * t + profile.phase_rad[i])
        best = max(best, float(np.linalg.norm(rate, axis=1).max()))
    return best


__all__ = ["Theorem4Bound", "feedback_matrix_bound", "theorem4_bound", "derivative_bound", "Q_SCALE",
           "EPSILON_FACTOR", "CONFIGURATIONS"]
