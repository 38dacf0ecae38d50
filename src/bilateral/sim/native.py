"""The compiled simulation loop (numba), calling C kernels by address.

:func:`bilateral.sim.loop.run_rows` is compiled once, by numba, for every
controller and robot pair: what differs between them is in the kernels
(:mod:`bilateral.sim.kernels`), which the loop receives as data — the addresses of
C functions that share CasADi's one signature — together with their parameter
vector. The loop's helpers (the row checks, the Dormand-Prince error and dense
output, the signal pieces) are the package's ordinary functions, compiled as
written; only the kernel calls (``eval_row``, ``eval_step``, ...) get a compiled
implementation here, which calls the kernel through :func:`call_kernel`.

The compiled loop is cached in the kernel cache's ``loop/`` folder, keyed on
the source of the loop's modules, so it compiles once per version of the
package (about 20 s on a 2-core machine), not once per controller.
"""

from __future__ import annotations

import hashlib
import math
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.core.errors import TypingError
from numba.extending import intrinsic, overload, register_jitable

from bilateral.models import numeric, signals
from bilateral.models.robots import base as robot_base
from bilateral.sim import _borrow, cache
from bilateral.sim import loop as simulate
from bilateral.sim._borrow import borrowed


class NativeKernels(NamedTuple):
    """The kernels of one run as the compiled loop takes them: addresses and scratch arrays."""

    row: int
    closed: int
    step_closed: int
    step_open: int
    adaptive: int
    adaptive_size: int   #: length of the adaptive kernel's output: (stages + 1) × state size
    w: np.ndarray        #: CasADi work vector (the largest any kernel needs)
    cur: np.ndarray      #: index of the piece whose coefficients are in th, per signal (−1: none yet)
    t1: np.ndarray       #: scratch for the scalar inputs t and h
    h1: np.ndarray


@intrinsic
def call_kernel(typingctx, addr, inputs, out, w):
    """Call the C kernel at ``addr``: ``f(inputs, {out}, NULL, w, 0)`` (CasADi's signature).

    ``inputs`` is a tuple of contiguous float64 arrays, in the kernel's input
    order; ``out`` and ``w`` are contiguous float64 arrays.
    """
    arrays = list(inputs.types) + [out, w]
    for a in arrays:
        if not (isinstance(a, types.Array) and a.dtype == types.float64 and a.layout == "C"):
            raise TypingError(f"call_kernel takes contiguous float64 arrays, got {a}")
    sig = types.int32(addr, inputs, out, w)

    def codegen(context, builder, signature, args):
        addr_v, inputs_v, out_v, w_v = args
        dptr = ir.DoubleType().as_pointer()
        i64 = ir.IntType(64)

        def data(aty, v):
            return builder.bitcast(context.make_array(aty)(context, builder, value=v).data, dptr)
        n = len(signature.args[1].types)
        arg = cgutils.alloca_once(builder, dptr, size=max(n, 1))
        for i, (aty, v) in enumerate(zip(signature.args[1].types, cgutils.unpack_tuple(builder, inputs_v, n))):
            builder.store(data(aty, v), builder.gep(arg, [ir.Constant(ir.IntType(32), i)]))
        res = cgutils.alloca_once(builder, dptr, size=1)
        builder.store(data(signature.args[2], out_v), res)
        fnty = ir.FunctionType(ir.IntType(32), [dptr.as_pointer(), dptr.as_pointer(), i64.as_pointer(), dptr,
                                                ir.IntType(32)])
        fn = builder.inttoptr(addr_v, fnty.as_pointer())
        return builder.call(fn, [arg, res, ir.Constant(i64.as_pointer(), None), data(signature.args[3], w_v),
                                 ir.Constant(ir.IntType(32), 0)])
    return sig, codegen


# -- the loop's helpers, compiled as written -------------------------------------------

for _f in (simulate.run_rows, simulate.integrate, simulate.adaptive_advance, simulate.step_error,
           simulate.dense_output, simulate.step_covers, simulate.select_pieces, signals.piece_index,
           robot_base.smallest_singular_value):
    register_jitable(_f)


@overload(numeric.all_finite)
def _all_finite(a):
    def impl(a):
        for v in a.flat:
            if not np.isfinite(v):
                return False
        return True
    return impl


@overload(numeric.max_abs)
def _max_abs(a):
    def impl(a):
        m = 0.0
        for v in a.flat:
            m = max(m, abs(v))
        return m
    return impl


@overload(numeric.det_sign)
def _det_sign(A):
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


@overload(numeric.symmetric_min_eigenvalue)
def _sym_min(A):
    def impl(A):   # cyclic Jacobi rotations until the off-diagonal part vanishes
        n = A.shape[0]
        M = A.copy()
        for _sweep in range(50):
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
                    t = (1.0 if theta >= 0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
                    c = 1.0 / math.sqrt(t * t + 1.0)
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


# -- the kernel calls ------------------------------------------------------------------

def _is_native(ev):
    return getattr(ev, "instance_class", None) is NativeKernels


@overload(simulate.eval_row, inline="always")
def _eval_row(ev, lp, pl, t, y, e, out):
    if not _is_native(ev):
        return None

    def impl(ev, lp, pl, t, y, e, out):
        simulate.select_pieces(ev.cur, lp, pl, t)
        ev.t1[0] = t
        call_kernel(ev.row, (lp, e, ev.t1, y), out, ev.w)
    return impl


@overload(simulate.eval_derivative, inline="always")
def _eval_derivative(ev, lp, pl, t, tp, y, e, n_plant):
    if not _is_native(ev):
        return None

    def impl(ev, lp, pl, t, tp, y, e, n_plant):
        simulate.select_pieces(ev.cur, lp, pl, tp)
        ev.t1[0] = t
        out = np.empty(y.shape[0])
        call_kernel(ev.closed, (lp, e, ev.t1, y), out, ev.w)
        return out
    return impl


@overload(simulate.eval_step, inline="always")
def _eval_step(ev, lp, pl, t, tp, h, y, e, n_plant, closed, tau_m, tau_s):
    if not _is_native(ev):
        return None

    def impl(ev, lp, pl, t, tp, h, y, e, n_plant, closed, tau_m, tau_s):
        simulate.select_pieces(ev.cur, lp, pl, tp)
        ev.t1[0] = t
        ev.h1[0] = h
        if closed:
            out = np.empty(y.shape[0])
            call_kernel(ev.step_closed, (lp, e, ev.t1, ev.h1, y), out, ev.w)
        else:
            out = np.empty(n_plant)
            call_kernel(ev.step_open, (lp, e, ev.t1, ev.h1, y, tau_m, tau_s), out, ev.w)
        return out
    return impl


@overload(simulate.eval_adaptive, inline="always")
def _eval_adaptive(ev, lp, pl, t, tp, h, y, e, k1, n_plant):
    if not _is_native(ev):
        return None

    def impl(ev, lp, pl, t, tp, h, y, e, k1, n_plant):
        simulate.select_pieces(ev.cur, lp, pl, tp)
        ev.t1[0] = t
        ev.h1[0] = h
        out = np.empty(ev.adaptive_size)
        call_kernel(ev.adaptive, (lp, e, ev.t1, ev.h1, y, k1), out, ev.w)
        return out
    return impl


# -- where the compiled loop is cached ---------------------------------------------------

#: modules whose source the compiled loop depends on (this one too)
LOOP_MODULES = (simulate, numeric, signals, robot_base, _borrow)


def loop_stamp() -> str:
    h = hashlib.sha256()
    for m in LOOP_MODULES + (sys.modules[__name__],):
        h.update(Path(m.__file__).read_bytes())
    return h.hexdigest()


def _install_locator() -> bool:
    """Cache the package's compiled functions in the kernel cache, stamped with :func:`loop_stamp`."""
    try:
        from numba.core import caching
        impl = getattr(caching, "CacheImpl", None) or caching._CacheImpl
        base = caching._CacheLocator
    except (ImportError, AttributeError):  # pragma: no cover - a numba without this interface: no caching
        return False

    class LoopCacheLocator(base):
        def __init__(self, py_func, py_file):
            self._lineno = py_func.__code__.co_firstlineno

        def get_cache_path(self):
            return str(cache.loop_dir())

        def get_source_stamp(self):
            return _STAMP

        def get_disambiguator(self):
            return str(self._lineno)

        @classmethod
        def from_function(cls, py_func, py_file):
            if not getattr(py_func, "__module__", "").startswith("bilateral."):
                return None
            self = cls(py_func, py_file)
            try:
                self.ensure_cache_path()
            except OSError:
                return None
            return self

    if not any(c.__name__ == "LoopCacheLocator" for c in impl._locator_classes):
        impl._locator_classes.insert(0, LoopCacheLocator)
    return True


_STAMP = loop_stamp()
CACHED = _install_locator()

_run_rows = njit(cache=CACHED)(simulate.run_rows)


@njit(cache=CACHED)
def run_rows(ev, lp, pl, opt, y, k0, k1, T, D, E, info, work):
    """:func:`bilateral.sim.loop.run_rows` on borrowed views of its arrays (:mod:`bilateral.sim._borrow`).

    Inside the loop numba would update the reference count of every array it
    passes on (an atomic operation each time); borrowed views skip that. They
    live only during this call, and the state returned is a copy.
    """
    evb = NativeKernels(ev.row, ev.closed, ev.step_closed, ev.step_open, ev.adaptive, ev.adaptive_size, borrowed(ev.w),
                        borrowed(ev.cur), borrowed(ev.t1), borrowed(ev.h1))
    plb = simulate.LoopPlant(pl.n_m, pl.n_s, pl.r, borrowed(pl.breaks),
                             (borrowed(pl.starts[0]), borrowed(pl.starts[1]), borrowed(pl.starts[2]),
                              borrowed(pl.starts[3])),
                             (borrowed(pl.tables[0]), borrowed(pl.tables[1]), borrowed(pl.tables[2]),
                              borrowed(pl.tables[3])), pl.slot)
    y_end = _run_rows(evb, borrowed(lp), plb, opt, borrowed(y), k0, k1, borrowed(T), borrowed(D), borrowed(E),
                      borrowed(info), borrowed(work))
    return y_end.copy()


@njit(cache=CACHED)
def tick(addr, th, state, u, period, out, w):
    """One generated controller tick (:class:`bilateral.sim.kernels.TickKernel`): ``out = [τ_m, τ_s, next state]``."""
    p = np.empty(1)
    p[0] = period
    call_kernel(addr, (th, state, u, p), out, w)
    return out


def _marker():
    return cache.loop_dir() / f"compiled-{_STAMP[:16]}"


_CALLED = [False]


def loop_compiled() -> bool:
    """True when this version of the loop is compiled (in this process, or in the cache)."""
    return _CALLED[0] or _marker().exists()


def run_rows_marked(*args):
    """:data:`run_rows`; its first call holds a lock, so that processes starting cold compile the loop once.

    The first process compiles and saves the loop in the cache; the others wait
    for the lock and then load it. A marker in the cache says that this version
    of the loop is compiled.
    """
    if _CALLED[0]:
        return run_rows(*args)
    if not CACHED:
        y = run_rows(*args)
    else:
        with cache.lock(f"loop-{_STAMP[:16]}"):
            y = run_rows(*args)
            if not _marker().exists():
                _marker().touch()
    _CALLED[0] = True
    return y
