"""Numerical checks of the simulation loop (not equations of the paper).

numpy implementations; the compiled loop (:mod:`bilateral.sim.native`) gets
loop-based implementations of the same functions, which compute the same
quantities (results agree to rounding) and allocate nothing: they work in the
``scratch`` array the loop passes (numpy ignores it).
"""

from __future__ import annotations

import numpy as np


def det_sign(A, scratch=None):
    """Sign of det A (+1.0 or −1.0; 0.0 for an exactly singular A); ``scratch``: as large as A."""
    return float(np.sign(np.linalg.det(A)))


def all_finite(a):
    """True when every element of the array ``a`` is finite."""
    return bool(np.all(np.isfinite(a)))


def max_abs(a):
    """Largest absolute value of the elements of ``a`` (0 for an empty array)."""
    return float(np.max(np.abs(a))) if a.size else 0.0


def symmetric_min_eigenvalue(A):
    """Smallest eigenvalue of a symmetric matrix."""
    return float(np.linalg.eigvalsh(A)[0])
