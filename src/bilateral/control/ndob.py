"""Nonlinear disturbance observer (NDOB) of eqs. (29)-(30), for one robot.

With ``p = −L_c M(q) q̇`` and ``L = [∂p/∂q, ∂p/∂q̇]`` the observer (30) reads::

    ż = −L [q̇ ; g_d (p + z) + g_u τ + F_n],   d̂ = z + p

and, with ``g_u = M⁻¹``, ``g_d = −M⁻¹``, ``F_n = −M⁻¹ (C q̇ + G + σ Jᵀ f)`` of
(29), it expands to the form implemented here::

    ż = L_c (Ṁ q̇ + τ − C q̇ − G − σ Jᵀ f − d̂)

whose estimation error obeys ``ė_d = −L_c e_d − ḋ``, eq. (32).
The initial state ``z(0) = d̂(0) − p(q(0), q̇(0))`` gives the chosen initial
estimate (zero by default, NOTES item 10).
"""

from __future__ import annotations

from bilateral.models.ops import mv


def ndob_p(L, terms, qd):
    """``p(q, q̇) = −L_c M(q) q̇`` of eq. (30)."""
    return -L * mv(terms.M, qd)


def ndob_estimate(z, L, terms, qd):
    """Disturbance estimate ``d̂ = z + p`` of eq. (30)."""
    return z + ndob_p(L, terms, qd)


def ndob_derivative(d_hat, L, terms, tau, f, sigma):
    """Observer state derivative ż of eq. (30) (expanded form, see module docstring)."""
    return L * (terms.Mdqd + tau - terms.Cqd - terms.G - sigma * mv(terms.J.T, f) - d_hat)


def ndob_init(L, terms, qd, d_hat0):
    """Initial observer state giving the estimate ``d̂(0) = d_hat0`` (NOTES item 10)."""
    return d_hat0 - ndob_p(L, terms, qd)
