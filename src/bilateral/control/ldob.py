"""Linear disturbance observer (LDOB) used by the WDOB (9) and the MDOB (19).

For a nominal model ``m_n ẍ = f − f_d`` with diagonal ``m_n``, the observer

    f̂_d = G_1(s) [f + G_2 m_n ẋ] − G_2 m_n ẋ,   G_1 = g/(s + g),  G_2 = g

equals ``G_1(s) f_d`` (eq. (23)). It is realised per axis with one filter state w::

    ẇ = g (f + g m_n ẋ − w),   f̂_d = w − g m_n ẋ

and ``w(0) = f̂_d(0) + g m_n ẋ(0)`` sets the initial estimate (0 by default,
NOTES item 10). All arguments are per-axis vectors.
"""

from __future__ import annotations


def ldob_estimate(w, g, m_n, xd):
    """Disturbance estimate f̂_d of eq. (9) / (19) from the filter state."""
    return w - g * m_n * xd


def ldob_derivative(w, g, m_n, xd, f):
    """Filter-state derivative ẇ for the commanded (virtual) force f."""
    return g * (f + g * m_n * xd - w)


def ldob_init(g, m_n, xd0, f_hat0):
    """Filter state giving the initial estimate ``f̂_d(0) = f_hat0``."""
    return f_hat0 + g * m_n * xd0
