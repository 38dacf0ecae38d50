"""Small dense linear algebra used per tick.

``solve(A, B)``, ``mv(A, x)`` (``A x``) and ``mm(A, B)`` (``A B``) are numpy's own
operations on the reference path. Inside compiled kernels they are plain loops
(Gaussian elimination with partial pivoting for ``solve``), several times faster
than BLAS/LAPACK calls for the 2-7 dimensional systems of this package, and free
of the library pointers that would keep numba from caching the kernels. Both
compute the same quantities; results agree to rounding.
"""

from __future__ import annotations

import numpy as np

from ._jit import HAVE_NUMBA


def solve(A, B):
    """Solve ``A X = B`` for a square A; B is a vector (n,) or a matrix (n, k).

    Traced (object) arrays, see :mod:`bilateral.codegen`, are solved by
    :func:`bilateral.codegen.traced_solve`.
    """
    if A.dtype == object or np.asarray(B).dtype == object:
        from .codegen import traced_solve
        return traced_solve(A, B)
    return np.linalg.solve(A, B)


def mv(A, x):
    """Matrix-vector product ``A x``."""
    return A @ x


def mm(A, B):
    """Matrix product ``A B``."""
    return A @ B


def det_sign(A):
    """Sign of det A (+1.0 or −1.0; 0.0 for an exactly singular A)."""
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

    @overload(all_finite)
    def _all_finite_overload(a):
        def impl(a):
            for v in a.flat:
                if not np.isfinite(v):
                    return False
            return True
        return impl

    @overload(max_abs)
    def _max_abs_overload(a):
        def impl(a):
            m = 0.0
            for v in a.flat:
                m = max(m, abs(v))
            return m
        return impl

    @overload(det_sign)
    def _det_sign_overload(A):
        def impl(A):
            n = A.shape[0]
            if n == 2:
                d = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
                return 1.0 if d > 0 else -1.0 if d < 0 else 0.0
            M = A.copy()
            sign = 1.0
            for k in range(n):
                p = k
                for i in range(k + 1, n):
                    if abs(M[i, k]) > abs(M[p, k]):
                        p = i
                if M[p, k] == 0.0:
                    return 0.0
                if p != k:
                    sign = -sign
                    for j in range(n):
                        tmp = M[k, j]
                        M[k, j] = M[p, j]
                        M[p, j] = tmp
                if M[k, k] < 0:
                    sign = -sign
                for i in range(k + 1, n):
                    f = M[i, k] / M[k, k]
                    for j in range(k, n):
                        M[i, j] -= f * M[k, j]
            return sign
        return impl

    @overload(symmetric_min_eigenvalue)
    def _sym_min_overload(A):
        def impl(A):   # cyclic Jacobi rotations until the off-diagonal part vanishes
            n = A.shape[0]
            M = A.copy()
            for sweep in range(50):
                off = 0.0
                for i in range(n):
                    for j in range(i + 1, n):
                        off += M[i, j] * M[i, j]
                if off < 1e-30:
                    break
                for p in range(n):
                    for q in range(p + 1, n):
                        if M[p, q] == 0.0:
                            continue
                        theta = 0.5 * (M[q, q] - M[p, p]) / M[p, q]
                        t = (1.0 if theta >= 0 else -1.0) / (abs(theta) + np.sqrt(theta * theta + 1.0))
                        c = 1.0 / np.sqrt(t * t + 1.0)
                        s = t * c
                        for k in range(n):
                            mkp, mkq = M[k, p], M[k, q]
                            M[k, p] = c * mkp - s * mkq
                            M[k, q] = s * mkp + c * mkq
                        for k in range(n):
                            mpk, mqk = M[p, k], M[q, k]
                            M[p, k] = c * mpk - s * mqk
                            M[q, k] = s * mpk + c * mqk
            lam = M[0, 0]
            for i in range(1, n):
                lam = min(lam, M[i, i])
            return lam
        return impl

    @overload(mv)
    def _mv_overload(A, x):
        def impl(A, x):
            n, k = A.shape
            out = np.zeros(n)
            for i in range(n):
                s = 0.0
                for j in range(k):
                    s += A[i, j] * x[j]
                out[i] = s
            return out
        return impl

    @overload(mm)
    def _mm_overload(A, B):
        def impl(A, B):
            n, k = A.shape
            m = B.shape[1]
            out = np.zeros((n, m))
            for i in range(n):
                for j in range(m):
                    s = 0.0
                    for l in range(k):
                        s += A[i, l] * B[l, j]
                    out[i, j] = s
            return out
        return impl
