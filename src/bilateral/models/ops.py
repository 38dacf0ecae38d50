"""Array operations of the equations, valid for numbers and for traced values alike.

The equation functions use these instead of a few numpy calls that do not
follow traced (object) arrays (:mod:`bilateral.sim.trace`): a linear solve, and the
non-smooth operations that torque limits, quantisation or dead zones need. On
floats they are numpy's own operations; on traced values they record the same
operation in the expression graph (``fmin``, ``fmax``, ``if_else``, ...), so a
kernel computes exactly what the reference path computes.
"""

from __future__ import annotations

import numpy as np


def is_traced(a) -> bool:
    """True for an object array or a traced scalar (a traced value on its way through the equations)."""
    if isinstance(a, np.ndarray):
        return a.dtype == object
    return hasattr(a, "if_else")


def _traced(*args) -> bool:
    return any(is_traced(a) for a in args)


def solve(A, B):
    """Solve ``A X = B`` for a square A; B is a vector (n,) or a matrix (n, k).

    Numbers: LAPACK (``numpy.linalg.solve``). Traced values: Cramer's rule for
    n ≤ 3 (any invertible A) and Gaussian elimination without pivoting above,
    which is stable for the symmetric positive definite matrices this package
    solves with more than three rows (the inertia M); both agree with LAPACK to
    rounding for the well-conditioned matrices a run allows (a near-singular
    Jacobian stops it).
    """
    if not _traced(A, B):
        return np.linalg.solve(A, B)
    n = A.shape[0]
    if n > 3:
        M = np.array(A, dtype=object)
        X = np.array(B, dtype=object).reshape(n, -1)
        for k in range(n):
            for i in range(k + 1, n):
                f = M[i, k] / M[k, k]
                M[i, k:] = M[i, k:] - f * M[k, k:]
                X[i] = X[i] - f * X[k]
        for k in range(n - 1, -1, -1):
            X[k] = (X[k] - M[k, k + 1:] @ X[k + 1:]) / M[k, k]
        return X.reshape(np.shape(B))
    if n == 1:
        adj = np.array([[1.0]], dtype=object)
        det = A[0, 0]
    elif n == 2:
        adj = np.array([[A[1, 1], -A[0, 1]], [-A[1, 0], A[0, 0]]], dtype=object)
        det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    else:
        adj = np.empty((3, 3), dtype=object)
        for i in range(3):
            for j in range(3):
                r = [k for k in range(3) if k != j]
                c = [k for k in range(3) if k != i]
                minor = A[r[0], c[0]] * A[r[1], c[1]] - A[r[0], c[1]] * A[r[1], c[0]]
                adj[i, j] = minor if (i + j) % 2 == 0 else -minor
        det = A[0, 0] * adj[0, 0] + A[0, 1] * adj[1, 0] + A[0, 2] * adj[2, 0]
    return (adj @ B) / det


def mv(A, x):
    """Matrix-vector product ``A x``."""
    return A @ x


def mm(A, B):
    """Matrix product ``A B``."""
    return A @ B


def _elementwise(f, *args):
    """``f`` applied to the broadcast elements of ``args`` (traced path)."""
    arrays = np.broadcast_arrays(*(np.asarray(a, dtype=object) for a in args))
    out = np.empty(arrays[0].shape, dtype=object)
    for idx in np.ndindex(out.shape):
        out[idx] = f(*(a[idx] for a in arrays))
    return out if out.shape else out[()]


def less(a, b):
    """Elementwise ``a < b`` (a traced boolean where traced: the operator ``<`` on arrays would force a bool)."""
    return np.less(a, b, dtype=object) if _traced(a, b) else np.less(a, b)


def greater(a, b):
    """Elementwise ``a > b`` (see :func:`less`)."""
    return np.greater(a, b, dtype=object) if _traced(a, b) else np.greater(a, b)


def equal(a, b):
    """Elementwise ``a == b`` (see :func:`less`)."""
    return np.equal(a, b, dtype=object) if _traced(a, b) else np.equal(a, b)


def not_equal(a, b):
    """Elementwise ``a != b`` (see :func:`less`)."""
    return np.not_equal(a, b, dtype=object) if _traced(a, b) else np.not_equal(a, b)


def select(cond, a, b):
    """``a`` where ``cond`` holds, else ``b``, elementwise (``numpy.where``; ``if_else`` when traced)."""
    if not _traced(cond, a, b):
        return np.where(cond, a, b)

    def pick(c, x, y):
        if is_traced(c):
            return c.if_else(x, y)
        return x if c else y
    return _elementwise(pick, cond, a, b)


def minimum(a, b):
    """Elementwise minimum (``numpy.minimum``; ``fmin`` when traced)."""
    if not _traced(a, b):
        return np.minimum(a, b)
    return _elementwise(lambda x, y: x.fmin(y) if is_traced(x) else y.fmin(x) if is_traced(y) else min(x, y), a, b)


def maximum(a, b):
    """Elementwise maximum (``numpy.maximum``; ``fmax`` when traced)."""
    if not _traced(a, b):
        return np.maximum(a, b)
    return _elementwise(lambda x, y: x.fmax(y) if is_traced(x) else y.fmax(x) if is_traced(y) else max(x, y), a, b)


def clip(a, lo, hi):
    """``a`` limited to [lo, hi] elementwise (``numpy.clip``)."""
    if not _traced(a, lo, hi):
        return np.clip(a, lo, hi)
    return minimum(maximum(a, lo), hi)


def absolute(a):
    """Elementwise abs(a)."""
    return np.abs(a) if not _traced(a) else _elementwise(abs, a)


def sign(a):
    """Elementwise sign: −1, 0 or +1 (``numpy.sign``)."""
    return np.sign(a) if not _traced(a) else _elementwise(lambda x: x.sign() if is_traced(x) else float(np.sign(x)), a)


def floor(a):
    """Elementwise floor (``numpy.floor``)."""
    return np.floor(a) if not _traced(a) else _elementwise(
        lambda x: x.floor() if is_traced(x) else float(np.floor(x)), a)
