"""Small dense linear algebra used per tick.

``solve(A, B)`` is ``numpy.linalg.solve`` on the reference path; inside compiled
kernels it is Gaussian elimination with partial pivoting (:func:`gauss_solve`),
several times faster than a LAPACK call for the 2-7 dimensional systems here.
Both solve the same equations; results agree to rounding.
"""

from __future__ import annotations

import numpy as np

from ._jit import HAVE_NUMBA


def solve(A, B):
    """Solve ``A X = B`` for a square A; B is a vector (n,) or a matrix (n, k)."""
    return np.linalg.solve(A, B)


def gauss_solve(A, B):
    """Gaussian elimination with partial pivoting for ``A X = B``, B of shape (n, k)."""
    n = A.shape[0]
    M = A.copy()
    X = B.copy()
    k_cols = X.shape[1]
    for k in range(n):
        p = k
        for i in range(k + 1, n):
            if abs(M[i, k]) > abs(M[p, k]):
                p = i
        if p != k:
            for j in range(n):
                tmp = M[k, j]
                M[k, j] = M[p, j]
                M[p, j] = tmp
            for j in range(k_cols):
                tmp = X[k, j]
                X[k, j] = X[p, j]
                X[p, j] = tmp
        piv = M[k, k]
        for i in range(k + 1, n):
            f = M[i, k] / piv
            for j in range(k, n):
                M[i, j] -= f * M[k, j]
            for j in range(k_cols):
                X[i, j] -= f * X[k, j]
    for k in range(n - 1, -1, -1):
        for j in range(k_cols):
            s = X[k, j]
            for i in range(k + 1, n):
                s -= M[k, i] * X[i, j]
            X[k, j] = s / M[k, k]
    return X


if HAVE_NUMBA:  # pragma: no cover - compiled path
    from numba import njit

    from ._jit import overload

    _gauss = njit(gauss_solve)

    @overload(solve)
    def _solve_overload(A, B):
        if B.ndim == 1:
            def impl(A, B):
                return _gauss(np.ascontiguousarray(A), np.ascontiguousarray(B).reshape(B.shape[0], 1))[:, 0]
            return impl

        def impl2(A, B):
            return _gauss(np.ascontiguousarray(A), np.ascontiguousarray(B))
        return impl2
