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
package (about 13 s on a 2-core machine), not once per controller.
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
from bilateral.sim import cache, loop, options


class NativeKernels(NamedTuple):
    """The kernels of one run as the compiled loop takes them: addresses and scratch arrays."""

    row: int
    closed: int
    step_closed: int
    step_open: int
    adaptive: int
    tick: int            #: the fused row-and-step kernel of sampled mode (0: none, a continuous run)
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

for _f in (loop.run_rows, loop.integrate, loop.adaptive_advance, loop.step_error,
           loop.dense_output, loop.step_covers, loop.work_views, loop.copy_into, loop.select_pieces,
           loop.one_step_tick, signals.piece_index):
    register_jitable(_f)
# inlined into the loop in numba's IR: called as a function, its eleven arguments (four arrays) cost about 150 ns a
# row, 8 % of a paper-realistic run (measured)
register_jitable(inline="always")(loop.row_stops)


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
def _det_sign(A, scratch):
    def impl(A, scratch):   # Gaussian elimination with partial pivoting, in scratch
        n = A.shape[0]
        if n == 2:
            d = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
            return 1.0 if d > 0 else -1.0 if d < 0 else 0.0
        M = scratch
        for i in range(n):
            for j in range(n):
                M[i, j] = A[i, j]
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


@register_jitable
def _min_eigenvalue_in_place(M):
    """Smallest eigenvalue of the symmetric matrix M by cyclic Jacobi rotations (overwrites M)."""
    n = M.shape[0]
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


@overload(robot_base.smallest_singular_value)
def _smallest_singular_value(J, scratch):
    def impl(J, scratch):   # the entries of A = J Jᵀ summed in place; closed form for r = 2, else Jacobi in scratch
        r, n = J.shape
        if r == 2:
            a00 = a11 = a01 = 0.0
            for j in range(n):
                a00 += J[0, j] * J[0, j]
                a11 += J[1, j] * J[1, j]
                a01 += J[0, j] * J[1, j]
            h = 0.5 * (a00 - a11)
            lam = 0.5 * (a00 + a11) - math.sqrt(h * h + a01 * a01)
        else:
            for i in range(r):
                for k in range(r):
                    s = 0.0
                    for j in range(n):
                        s += J[i, j] * J[k, j]
                    scratch[i, k] = s
            lam = _min_eigenvalue_in_place(scratch)
        return math.sqrt(max(lam, 0.0))
    return impl


# -- the kernel calls ------------------------------------------------------------------

def _is_native(ev):
    return getattr(ev, "instance_class", None) is NativeKernels


@register_jitable(inline="always")
def _select(ev, lp, pl, tp):
    """:func:`~bilateral.sim.loop.select_pieces`, called only when ``tp`` leaves the interval of the pieces in ``lp``."""
    if not (ev.cur[4] < tp <= ev.cur[5]):
        loop.select_pieces(ev.cur, lp, pl, tp)


@overload(loop.eval_row, inline="always")
def _eval_row(ev, lp, pl, t, y, e, out):
    if not _is_native(ev):
        return None

    def impl(ev, lp, pl, t, y, e, out):
        _select(ev, lp, pl, t)
        ev.t1[0] = t
        call_kernel(ev.row, (lp, e, ev.t1, y), out, ev.w)
    return impl


@overload(loop.eval_derivative, inline="always")
def _eval_derivative(ev, lp, pl, t, tp, y, e, n_plant, out):
    if not _is_native(ev):
        return None

    def impl(ev, lp, pl, t, tp, y, e, n_plant, out):
        _select(ev, lp, pl, tp)
        ev.t1[0] = t
        call_kernel(ev.closed, (lp, e, ev.t1, y), out, ev.w)
    return impl


@overload(loop.eval_step, inline="always")
def _eval_step(ev, lp, pl, t, tp, h, y, e, n_plant, closed, tau_m, tau_s, out):
    if not _is_native(ev):
        return None

    def impl(ev, lp, pl, t, tp, h, y, e, n_plant, closed, tau_m, tau_s, out):
        _select(ev, lp, pl, tp)
        ev.t1[0] = t
        ev.h1[0] = h
        if closed:
            call_kernel(ev.step_closed, (lp, e, ev.t1, ev.h1, y), out, ev.w)
        else:
            call_kernel(ev.step_open, (lp, e, ev.t1, ev.h1, y, tau_m, tau_s), out, ev.w)
    return impl


@overload(loop.eval_tick, inline="always")
def _eval_tick(ev, lp, pl, t, tp, h, y, e, out):
    if not _is_native(ev):
        return None

    def impl(ev, lp, pl, t, tp, h, y, e, out):
        _select(ev, lp, pl, t)              # the loop calls it where the same pieces hold over the tick
        ev.t1[0] = t
        ev.h1[0] = h
        call_kernel(ev.tick, (lp, e, ev.t1, ev.h1, y), out, ev.w)
    return impl


@overload(loop.eval_adaptive, inline="always")
def _eval_adaptive(ev, lp, pl, t, tp, h, y, e, k1, n_plant, out):
    if not _is_native(ev):
        return None

    def impl(ev, lp, pl, t, tp, h, y, e, k1, n_plant, out):
        _select(ev, lp, pl, tp)
        ev.t1[0] = t
        ev.h1[0] = h
        call_kernel(ev.adaptive, (lp, e, ev.t1, ev.h1, y, k1), out, ev.w)
    return impl


# -- where the compiled loop is cached ---------------------------------------------------

#: modules whose source the compiled loop depends on (this one too)
LOOP_MODULES = (loop, numeric, signals, robot_base, options)   # options: the stop codes


def loop_stamp() -> str:
    h = hashlib.sha256()
    for m in LOOP_MODULES + (sys.modules[__name__],):
        h.update(Path(m.__file__).read_bytes())
    return h.hexdigest()


def _file_digest(path) -> str:
    """The hash of a source file (16 hex digits; empty when it cannot be read)."""
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]
    except OSError:
        return ""


def module_digest(module) -> str:
    """The hash of a compiled module beyond :data:`LOOP_MODULES` (the compiled site): its source and that of the
    modules it names in ``COMPILED_DEPENDS`` (whose constants its compiled code holds)."""
    if module is None:
        return ""
    files = [module.__file__] + [m.__file__ for m in getattr(module, "COMPILED_DEPENDS", ())]
    return "".join(_file_digest(f) for f in files)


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
            self._stamp = _STAMP if py_file in _STAMPED else _STAMP + module_digest(sys.modules.get(py_func.__module__))

        def get_cache_path(self):
            return str(cache.loop_dir())

        def get_source_stamp(self):
            return self._stamp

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
_STAMPED = {str(Path(m.__file__)) for m in LOOP_MODULES + (sys.modules[__name__],)}
CACHED = _install_locator()

#: :func:`bilateral.sim.loop.run_rows`, compiled without numba's runtime (``_nrt=False``): the loop
#: allocates nothing, so no array carries a reference count and none is updated (an atomic operation
#: each time an array is passed on, dozens per step otherwise). Allocating code in the loop is a
#: compile error ("NRT required but not enabled"), which keeps it allocation-free.
run_rows = njit(cache=CACHED, _nrt=False)(loop.run_rows)


@njit(cache=CACHED)
def tick(addr, th, state, u, period, out, w):
    """One call of a traced kernel (:class:`bilateral.sim.kernels.TracedKernel`) into ``out``. Returns nothing:
    handing an array back to Python would double the cost of the call. The last entry of ``w`` (beyond what the
    kernel uses) holds the scalar input."""
    p = w[w.shape[0] - 1:]
    p[0] = period
    call_kernel(addr, (th, state, u, p), out, w)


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
        run_rows(*args)
        return
    if not CACHED:
        run_rows(*args)
    else:
        with cache.lock(f"loop-{_STAMP[:16]}"):
            run_rows(*args)
            if not _marker().exists():
                _marker().touch()
    _CALLED[0] = True
