"""Straight-line kernels generated from the equation functions, for the compiled engine.

The compiled engine of :mod:`bilateral.fast` compiles the equation functions as
written: every intermediate vector is a new small array, and one closed-loop
evaluation costs about 11 µs, almost all of it allocation (a generated kernel:
0.15-0.35 µs). This module removes
that cost without a second copy of any equation. It *traces* the very functions
the reference path runs (:func:`~bilateral.simulate.row_values`,
:func:`~bilateral.simulate.rk4_step`, :func:`~bilateral.simulate.controller_step`)
on symbolic inputs: every float parameter, state component and signal
coefficient becomes a symbol, numpy carries the symbols through its object-array
operations, and each arithmetic operation is recorded once (equal
sub-expressions are shared). The recorded graph is written out as a Python
module of scalar assignments, ``v12 = v3 * v7``, which numba compiles into
kernels that write into one output array and allocate nothing.

What is symbolic and what is fixed
    Floats and float arrays in the controller parameters and the plant (masses,
    lengths, gains, α, β, σ, contact impedances, anchors) are inputs of the
    kernel (the vector ``th``): a Monte Carlo draw changes ``th``, not the code.
    Integers, booleans, ``None`` and array shapes (n, r, which optional terms are
    present) fix the structure: each structure has its own generated module.
    Signals enter through the coefficient tables of their pieces, appended to
    ``th``; the piece that holds is chosen outside the kernels, at the
    segment's ``t_piece``, and passed as an offset.

What the tracer cannot follow
    A branch or a comparison on a traced value (``if x > 0``, ``max(x, 0)``) or
    ``float(x)`` raises :class:`TracingError`; the compiled engine then falls
    back to compiling the equation functions directly (:mod:`bilateral.fast`),
    with identical results. Linear solves are traced by Cramer's rule up to
    3 × 3 and by elimination without pivoting above (:func:`traced_solve`); the
    reference path uses LAPACK, and both agree to rounding for the
    well-conditioned matrices a run allows (a near-singular Jacobian stops it).

Robots without a traceable model (URDF models evaluated by Pinocchio)
    The controller law alone is generated (:class:`GeneratedLaw`): the robot
    terms become inputs, the loop stays on the reference path, and only the law
    runs compiled.

One controller tick
    :class:`GeneratedTick` traces :func:`~bilateral.simulate.controller_step`
    for a real loop, with the closed-form arms or URDF chains read by
    :mod:`bilateral.robots.chain` (whose dynamics are written in numpy, so they
    trace like everything else).

The loop itself (:func:`~bilateral.simulate.integrate`,
:func:`~bilateral.simulate.run_rows`) is not retyped either: its source is copied
into the generated module, where the names ``record_row``, ``rk4_step``,
``dopri5_step`` and ``derivative`` are bound to the kernel wrappers. Generated
modules live in the user cache directory (``~/.cache/bilateral/generated``),
named by a hash of the structure and of the package's source, so that an
edited equation is never served from a stale file.
"""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import math
import os
import struct
import sys
import textwrap
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ._jit import cache_root

FORMAT_VERSION = "1"   #: bump when the emitted code changes shape


class TracingError(TypeError):
    """A traced function did something the tracer cannot record (a branch on a traced value, ...)."""


# -- the recording ---------------------------------------------------------------------

class Tape:
    """Operations recorded while tracing; equal operations are recorded once."""

    def __init__(self):
        self.ops: list[tuple] = []       # (op, arg ids or value)
        self._index: dict = {}

    def _add(self, key) -> "Sym":
        i = self._index.get(key)
        if i is None:
            i = len(self.ops)
            self.ops.append(key)
            self._index[key] = i
        return Sym(self, i)

    def const(self, value: float) -> "Sym":
        value = float(value)
        return self._add(("const", struct.pack("<d", value)))

    def input(self, array: str, index: int) -> "Sym":
        return self._add(("in", array, index))

    def value_of(self, i):
        """The constant held by node i, or None."""
        op = self.ops[i]
        return struct.unpack("<d", op[1])[0] if op[0] == "const" else None

    def operand(self, x) -> int:
        if isinstance(x, Sym):
            if x.tape is not self:
                raise TracingError("symbols of two traces were mixed")
            return x.i
        if isinstance(x, (bool, np.bool_)):
            raise TracingError("a boolean entered traced arithmetic")
        if isinstance(x, (int, float, np.integer, np.floating)):
            return self.const(x).i
        raise TracingError(f"cannot trace an operation with a {type(x).__name__}")

    def binary(self, op, a, b) -> "Sym":
        ia, ib = self.operand(a), self.operand(b)
        va, vb = self.value_of(ia), self.value_of(ib)
        if va is not None and vb is not None:
            return self.const(_FOLD[op](va, vb))
        # identities that hold in IEEE arithmetic (up to the sign of a zero)
        if op == "+" and vb == 0.0:
            return Sym(self, ia)
        if op == "+" and va == 0.0:
            return Sym(self, ib)
        if op == "-" and vb == 0.0:
            return Sym(self, ia)
        if op == "-" and va == 0.0:
            return self.unary("neg", Sym(self, ib))
        if op == "*" and vb == 1.0 or op == "/" and vb == 1.0:
            return Sym(self, ia)
        if op == "*" and va == 1.0:
            return Sym(self, ib)
        if op in "+*" and ia > ib:          # commutative: one order, so a*b and b*a are shared
            ia, ib = ib, ia
        return self._add((op, ia, ib))

    def unary(self, op, a) -> "Sym":
        ia = self.operand(a)
        va = self.value_of(ia)
        if va is not None:
            return self.const(_UNARY_FOLD[op](va))
        if op == "neg" and self.ops[ia][0] == "neg":
            return Sym(self, self.ops[ia][1])
        return self._add((op, ia))


def _ieee(f):
    """A float operation with IEEE results (inf, nan) instead of Python's exceptions."""
    def g(*args):
        with np.errstate(all="ignore"):
            return float(f(*(np.float64(a) for a in args)))
    return g


_FOLD = {"+": _ieee(np.add), "-": _ieee(np.subtract), "*": _ieee(np.multiply), "/": _ieee(np.divide),
         "pow": _ieee(np.power)}
_UNARY_FOLD = {"neg": _ieee(np.negative), "sin": _ieee(np.sin), "cos": _ieee(np.cos), "sqrt": _ieee(np.sqrt),
               "exp": _ieee(np.exp), "log": _ieee(np.log), "tan": _ieee(np.tan), "abs": _ieee(np.abs)}


class Sym:
    """A traced scalar. numpy object arrays of these follow numpy's own operations."""

    __slots__ = ("tape", "i")

    def __init__(self, tape: Tape, i: int):
        self.tape, self.i = tape, i

    def _bin(self, op, other, reverse=False):
        if isinstance(other, np.ndarray):
            return NotImplemented            # let numpy broadcast the symbol over the array
        return self.tape.binary(op, other, self) if reverse else self.tape.binary(op, self, other)

    def __add__(self, o):
        return self._bin("+", o)

    def __radd__(self, o):
        return self._bin("+", o, True)

    def __sub__(self, o):
        return self._bin("-", o)

    def __rsub__(self, o):
        return self._bin("-", o, True)

    def __mul__(self, o):
        return self._bin("*", o)

    def __rmul__(self, o):
        return self._bin("*", o, True)

    def __truediv__(self, o):
        return self._bin("/", o)

    def __rtruediv__(self, o):
        return self._bin("/", o, True)

    def __pow__(self, o):
        if isinstance(o, (int, np.integer)) and 1 <= o <= 4:
            out = self
            for _ in range(int(o) - 1):
                out = out * self
            return out
        return self._bin("pow", o)

    def __neg__(self):
        return self.tape.unary("neg", self)

    def __pos__(self):
        return self

    def __abs__(self):
        return self.tape.unary("abs", self)

    def sin(self):
        return self.tape.unary("sin", self)

    def cos(self):
        return self.tape.unary("cos", self)

    def sqrt(self):
        return self.tape.unary("sqrt", self)

    def exp(self):
        return self.tape.unary("exp", self)

    def log(self):
        return self.tape.unary("log", self)

    def tan(self):
        return self.tape.unary("tan", self)

    def _no(self, *args):
        raise TracingError("a traced function branches on or compares a traced value")

    __bool__ = __lt__ = __le__ = __gt__ = __ge__ = __float__ = __int__ = __index__ = _no

    def __eq__(self, other):
        return self._no()

    __hash__ = object.__hash__


def is_traced(a) -> bool:
    """True for an object array (a traced value on its way through the equations)."""
    return isinstance(a, np.ndarray) and a.dtype == object


def traced_solve(A, B):
    """``A X = B`` on traced arrays, with no pivoting decisions to trace.

    Cramer's rule for n ≤ 3 (any invertible A). For n > 3, Gaussian elimination
    without pivoting, which is stable for the symmetric positive definite
    matrices this package solves with more than three rows (the inertia M); the
    reference path's LAPACK solve pivots, and the two agree to rounding there.
    """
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


# -- parameters: the same walk for symbols and for numbers -----------------------------

def _walk(obj, leaf, describe, copy=True):
    """Copy ``obj`` replacing every float (and float-array element) by ``leaf(value)``.

    ``describe`` collects the structure: types, integers, booleans, shapes. With
    ``copy=False`` only ``leaf`` and ``describe`` see the values (no copy is built:
    what every run pays to read its parameters).
    """
    if type(obj) is float:                # the common case first: this walk runs once per simulation
        describe.append("f")
        return leaf(obj)
    if obj is None or isinstance(obj, (bool, np.bool_, str)):
        describe.append(repr(obj))
        return obj
    if isinstance(obj, (int, np.integer)):
        describe.append(f"i{int(obj)}")
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        describe.append("f")
        return leaf(float(obj))
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind not in "fiu":
            raise TracingError(f"cannot trace an array of dtype {obj.dtype}")
        describe.append(f"a{obj.shape}")
        flat = [leaf(float(v)) for v in obj.ravel().tolist()]
        if not copy:
            return None
        out = np.empty(obj.size, dtype=object)
        out[:] = flat
        return out.reshape(obj.shape)
    if isinstance(obj, tuple):
        describe.append(f"{type(obj).__module__}.{type(obj).__qualname__}(")
        items = [_walk(v, leaf, describe, copy) for v in obj]
        describe.append(")")
        if not copy:
            return None
        return type(obj)(*items) if hasattr(obj, "_fields") else tuple(items)
    raise TracingError(f"cannot trace a parameter of type {type(obj).__name__}")


class LoopPlant(NamedTuple):
    """What the generated loop needs of the plant besides ``th``: sizes, piece start times, switching times.

    Passing this instead of the whole :class:`~bilateral.simulate.Plant` keeps the
    per-call cost of the loop's functions low (fewer arrays to pass and count).
    """

    n_m: int
    n_s: int
    r: int
    fr_h: tuple     #: (starts_s,) of f_h^r; likewise below
    fr_e: tuple
    d_m: tuple
    d_s: tuple
    breaks: np.ndarray


def loop_plant(pl) -> LoopPlant:
    return LoopPlant(pl.n_m, pl.n_s, pl.r, (pl.fr_h[0],), (pl.fr_e[0],), (pl.d_m[0],), (pl.d_s[0],), pl.breaks)


def _plant_without_signals(pl):
    """The plant tuple with what the kernels do not take as ``th`` set aside (signals, switching times)."""
    return pl._replace(fr_h=None, fr_e=None, d_m=None, d_s=None, breaks=None)


def parameters_and_structure(lp, pl):
    """``th`` of the generated kernels and the structure key of (law, plant), from one walk.

    ``th`` holds every float of the law's and the plant's parameters, in walk
    order, then the coefficient table of each signal (f_h^r, f_e^r, d_m, d_s):
    per piece, its offset, amplitude, ω and φ rows (``4 k`` numbers). The kernels
    read the piece that holds at offset ``o<s>`` (``signal_offsets`` in the
    generated module). The key names the law, the integers, booleans, ``None``
    and shapes of the parameters and the signal sizes: what the code depends on.
    """
    desc: list[str] = [type(lp).__module__, type(lp).__qualname__, "|"]
    values = _parameter_values((lp, _plant_without_signals(pl)), desc)
    tables = [np.concatenate(prof[1:5], axis=1).ravel() for prof in (pl.fr_h, pl.fr_e, pl.d_m, pl.d_s)]
    desc.append(f"|signals{_signal_sizes(pl)}")
    return np.concatenate([np.array(values, dtype=float)] + tables), "".join(desc)


def _signal_sizes(pl):
    return tuple(int(s[1].shape[1]) for s in (pl.fr_h, pl.fr_e, pl.d_m, pl.d_s))


# -- tracing the loop's functions -----------------------------------------------------

def _symbolic_inputs(tape, lp, pl):
    """Symbolic copies of the law and plant parameters, and the signal coefficients."""
    (lp_s, pl_s), n_th = _symbolic_parameters(tape, (lp, _plant_without_signals(pl)))

    def piece(s, k):
        # one piece starting at 0 whose offset, amplitude, ω, φ (each (1, k)) are the
        # coefficients of the piece that holds, read by the kernel at th[o<s> + (a - 1) k + j]
        arrays = []
        for a in range(1, 5):
            arr = np.empty((1, k), dtype=object)
            for j in range(k):
                arr[0, j] = tape.input("sig", (s, (a - 1) * k + j))
            arrays.append(arr)
        return (np.zeros(1),) + tuple(arrays)
    sizes = _signal_sizes(pl)
    pl_s = pl_s._replace(fr_h=piece(0, sizes[0]), fr_e=piece(1, sizes[1]), d_m=piece(2, sizes[2]),
                         d_s=piece(3, sizes[3]), breaks=np.zeros(0))
    return lp_s, pl_s, n_th


#: kernel arguments that locate the coefficients of the piece holding, for f_h^r, f_e^r, d_m, d_s, in th
_SIGNAL_ARGS = ("o0", "o1", "o2", "o3")


def _vector(tape, name, n):
    v = np.empty(n, dtype=object)
    for i in range(n):
        v[i] = tape.input(name, i)
    return v


def _symbolic_parameters(tape, obj):
    """A copy of ``obj`` with every float replaced by ``th[i]``, in walk order; returns it and the count."""
    count = [0]

    def leaf(_):
        x = tape.input("th", count[0])
        count[0] += 1
        return x
    return _walk(obj, leaf, []), count[0]


def _parameter_values(obj, desc: list):
    """The floats of ``obj`` in walk order (the numbers behind :func:`_symbolic_parameters`); fills ``desc``."""
    values: list[float] = []

    _walk(obj, values.append, desc, copy=False)
    return values


def measurement_vector(meas) -> np.ndarray:
    """A :class:`~bilateral.controllers.base.Measurement` as the flat input ``u`` of the generated kernels:
    ``[t, q_m, q̇_m, q_s, q̇_s, f_h, f_e, ḟ_h^r, ḟ_e^r]``."""
    return np.concatenate(([meas.t], meas.q_m, meas.qd_m, meas.q_s, meas.qd_s, meas.f_h, meas.f_e,
                           meas.dfr_h, meas.dfr_e))


def _symbolic_measurement(tape, n_m, n_s, r):
    """A Measurement whose entries are ``u[i]`` in the order of :func:`measurement_vector`."""
    from .controllers.base import Measurement
    it = iter(range(1 + 2 * n_m + 2 * n_s + 4 * r))

    def take(k):
        return np.array([tape.input("u", next(it)) for _ in range(k)], dtype=object)
    return Measurement(tape.input("u", next(it)), take(n_m), take(n_m), take(n_s), take(n_s), take(r), take(r),
                       take(r), take(r))


def _flat(parts):
    return [x for p in parts for x in np.asarray(p, dtype=object).ravel()]


def trace_kernels(lp, pl, state_size: int):
    """Trace the functions of the loop (row, RK4 and Dormand-Prince steps, ẏ); returns kernels and sizes.

    A real-loop controller tick is :class:`GeneratedTick`.
    """
    from .simulate import derivative, dopri5_step, rk4_step, row_values

    n_m, n_s = pl.n_m, pl.n_s
    n_plant = 2 * (n_m + n_s)
    kernels = {}
    # row: everything recorded and checked at a row time
    tape = Tape()
    lp_s, pl_s, n_th = _symbolic_inputs(tape, lp, pl)
    t = tape.input("t", 0)
    y = _vector(tape, "y", n_plant + state_size)
    row, cdot, tau_m, tau_s, J_m, J_s = row_values(lp_s, pl_s, t, 0.0, y)
    sizes = {"th": n_th, "y": n_plant + state_size}
    kernels["k_row"] = (tape, ("th", "t", "y") + _SIGNAL_ARGS, _flat((row, cdot, tau_m, tau_s, J_m, J_s)))
    # one RK4 step of the closed loop
    tape = Tape()
    lp_s, pl_s, _ = _symbolic_inputs(tape, lp, pl)
    t, h = tape.input("t", 0), tape.input("h", 0)
    y = _vector(tape, "y", n_plant + state_size)
    zero = np.zeros(n_m)
    kernels["k_step_closed"] = (tape, ("th", "t", "h", "y") + _SIGNAL_ARGS,
                                _flat((rk4_step(lp_s, pl_s, t, 0.0, h, y, n_plant, True, zero, zero),)))
    # one Dormand-Prince step of the closed loop, and the closed-loop ẏ (its first stage)
    tape = Tape()
    lp_s, pl_s, _ = _symbolic_inputs(tape, lp, pl)
    t, h = tape.input("t", 0), tape.input("h", 0)
    y = _vector(tape, "y", n_plant + state_size)
    k1 = _vector(tape, "k1", n_plant + state_size)
    kernels["k_dopri5"] = (tape, ("th", "t", "h", "y", "k1") + _SIGNAL_ARGS,
                           _flat((dopri5_step(lp_s, pl_s, t, 0.0, h, y, k1, n_plant),)))
    tape = Tape()
    lp_s, pl_s, _ = _symbolic_inputs(tape, lp, pl)
    t = tape.input("t", 0)
    y = _vector(tape, "y", n_plant + state_size)
    kernels["k_closed"] = (tape, ("th", "t", "y") + _SIGNAL_ARGS,
                           _flat((derivative(lp_s, pl_s, t, 0.0, y, n_plant, True, zero, zero),)))
    # one RK4 step of the plant under held torques
    tape = Tape()
    lp_s, pl_s, _ = _symbolic_inputs(tape, lp, pl)
    t, h = tape.input("t", 0), tape.input("h", 0)
    y = _vector(tape, "y", n_plant)
    tau_m, tau_s = _vector(tape, "tau_m", n_m), _vector(tape, "tau_s", n_s)
    kernels["k_step_open"] = (tape, ("th", "t", "h", "y", "tau_m", "tau_s") + _SIGNAL_ARGS,
                              _flat((rk4_step(lp_s, pl_s, t, 0.0, h, y, n_plant, False, tau_m, tau_s),)))
    return kernels, sizes


def _symbolic_terms(tape, name, n, r):
    from .robots.base import RobotTerms
    it = iter(range(n * n + 3 * n + 2 * r + r * n))
    take = lambda shape: np.array([tape.input(name, next(it)) for _ in range(int(np.prod(shape)))],  # noqa: E731
                                  dtype=object).reshape(shape)
    return RobotTerms(take((n, n)), take((n,)), take((n,)), take((r,)), take((r, n)), take((r,)), take((n,)))


def pack_terms(terms) -> np.ndarray:
    """Robot terms as the flat input of a law kernel (the order of :func:`_symbolic_terms`)."""
    return np.concatenate((terms.M.ravel(), terms.Cqd, terms.G, terms.x, terms.J.ravel(), terms.Jdqd, terms.Mdqd))


def trace_law(lp, n_m: int, n_s: int, r: int, state_size: int):
    """Trace the law of ``lp`` with the robot terms as inputs: ``(state, meas, tm, ts) → τ_m, τ_s, ċ, logged``."""
    from .dispatch import call_law

    tape = Tape()
    lp_s, _ = _symbolic_parameters(tape, lp)
    meas = _symbolic_measurement(tape, n_m, n_s, r)
    state = _vector(tape, "state", state_size)
    tm, ts = _symbolic_terms(tape, "tm", n_m, r), _symbolic_terms(tape, "ts", n_s, r)
    tau_m, tau_s, cdot, sig = call_law(lp_s, state, meas, tm, ts)
    return tape, _flat((tau_m, tau_s, cdot, sig)), len(sig)


# -- writing the module ----------------------------------------------------------------

_PY = {"+": "{} + {}", "-": "{} - {}", "*": "{} * {}", "/": "{} / {}", "pow": "{} ** {}"}
_FN = {"neg": "-{}", "sin": "math.sin({})", "cos": "math.cos({})", "sqrt": "math.sqrt({})", "exp": "math.exp({})",
       "log": "math.log({})", "tan": "math.tan({})", "abs": "abs({})"}


def emit_kernel(name, tape: Tape, args, outputs) -> str:
    """Python source of one kernel: scalar assignments, then ``out[i] = ...``."""
    ids = [tape.operand(o) for o in outputs]
    live = set()
    stack = list(ids)
    while stack:
        i = stack.pop()
        if i in live:
            continue
        live.add(i)
        op = tape.ops[i]
        if op[0] not in ("const", "in"):
            stack.extend(op[1:])
    uses: dict = {}
    for i in live:
        op = tape.ops[i]
        if op[0] not in ("const", "in"):
            for a in op[1:]:
                uses[a] = uses.get(a, 0) + 1
    # a sine or cosine used once, as a factor of a product (the ``amplitude · sin(ω t + φ)`` of a
    # signal), is evaluated only when the other factor is non-zero: constant pieces cost no trigonometry
    guarded = {}
    for i in live:
        op = tape.ops[i]
        if op[0] == "*":
            for a, b in ((op[1], op[2]), (op[2], op[1])):
                if tape.ops[b][0] in ("sin", "cos") and uses.get(b) == 1 and tape.value_of(a) is None:
                    guarded[i] = (a, b)
                    break
    skip = {b for _, b in guarded.values()}
    lines = [f"def {name}({', '.join(args)}, out):"]
    ref = {}
    for i in sorted(live):
        op = tape.ops[i]
        if i in skip:
            continue
        if i in guarded:
            a, b = guarded[i]
            trig = _FN[tape.ops[b][0]].format(ref[tape.ops[b][1]])
            lines.append(f"    v{i} = {ref[a]} * {trig} if {ref[a]} != 0.0 else {ref[a]} * 0.0")
            ref[i] = f"v{i}"
            continue
        if op[0] == "const":
            v = tape.value_of(i)
            ref[i] = (repr(v) if math.isfinite(v) else "math.nan" if math.isnan(v)
                      else "math.inf" if v > 0 else "(-math.inf)")
            if v < 0:
                ref[i] = f"({ref[i]})"
            continue
        if op[0] == "in" and op[1] == "sig":
            sig, j = op[2]
            src = f"th[o{sig} + {j}]"
        elif op[0] == "in":
            src = op[1] if op[1] in ("t", "h", "period") else f"{op[1]}[{op[2]}]"
        elif op[0] in _PY:
            src = _PY[op[0]].format(ref[op[1]], ref[op[2]])
        else:
            src = _FN[op[0]].format(ref[op[1]])
        lines.append(f"    v{i} = {src}")
        ref[i] = f"v{i}"
    for k, i in enumerate(ids):
        lines.append(f"    out[{k}] = {ref[i]}")
    lines.append("    return out")
    return "\n".join(lines)


# the wrappers are inlined into the loop (numba IR level): 12 % off a sampled run
_WRAPPERS = '''
@register_jitable(inline='always')
def signal_offsets(pl, tp):
    """Where in th the coefficients of the piece holding at tp start, for f_h^r, f_e^r, d_m, d_s."""
    o0 = N_TH + piece_index(pl.fr_h[0], tp) * 4 * K0
    base = N_TH + pl.fr_h[0].shape[0] * 4 * K0
    o1 = base + piece_index(pl.fr_e[0], tp) * 4 * K1
    base += pl.fr_e[0].shape[0] * 4 * K1
    o2 = base + piece_index(pl.d_m[0], tp) * 4 * K2
    base += pl.d_m[0].shape[0] * 4 * K2
    o3 = base + piece_index(pl.d_s[0], tp) * 4 * K3
    return o0, o1, o2, o3


@register_jitable(inline='always')
def record_row(lp, pl, t, y, out):
    o0, o1, o2, o3 = signal_offsets(pl, t)
    k_row(lp, t, y, o0, o1, o2, o3, out)     # the layout of simulate.record_row: row, cdot, tau_m, tau_s, J_m, J_s


@register_jitable(inline='always')
def derivative(lp, pl, t, tp, y, n_plant, closed, tau_m, tau_s):
    o0, o1, o2, o3 = signal_offsets(pl, tp)
    return k_closed(lp, t, y, o0, o1, o2, o3, np.empty(N_Y))     # closed loop only: what dopri5 needs


@register_jitable(inline='always')
def dopri5_step(lp, pl, t, tp, h, y, k1, n_plant):
    o0, o1, o2, o3 = signal_offsets(pl, tp)
    return k_dopri5(lp, t, h, y, k1, o0, o1, o2, o3, np.empty(8 * N_Y))


@register_jitable(inline='always')
def rk4_step(lp, pl, t, tp, h, y, n_plant, closed, tau_m, tau_s):
    o0, o1, o2, o3 = signal_offsets(pl, tp)
    if closed:
        return k_step_closed(lp, t, h, y, o0, o1, o2, o3, np.empty(N_Y))
    return k_step_open(lp, t, h, y, tau_m, tau_s, o0, o1, o2, o3, np.empty(n_plant))
'''


_BORROWED_ENTRY = '''
@njit(cache=True)
def run_rows_compiled(lp, pl, opt, y, k0, k1, T, D, info, work):
    """run_rows on borrowed views of its arrays (bilateral._borrow): no reference counting in the rows."""
    pb = LoopPlant(pl.n_m, pl.n_s, pl.r, (borrowed(pl.fr_h[0]),), (borrowed(pl.fr_e[0]),), (borrowed(pl.d_m[0]),),
                   (borrowed(pl.d_s[0]),), borrowed(pl.breaks))
    y_end = run_rows(borrowed(lp), pb, opt, borrowed(y), k0, k1, borrowed(T), borrowed(D), borrowed(info),
                     borrowed(work))
    return y_end.copy()          # never return a borrowed view
'''


def _loop_source() -> str:
    simulate = importlib.import_module("bilateral.simulate")   # the module, not the function of that name
    return "\n\n".join(textwrap.dedent(inspect.getsource(f))
                       for f in (simulate.integrate, simulate.dopri5_error, simulate.dopri5_dense, simulate.dopri5_covers,
                                 simulate.dopri5_advance, simulate.run_rows))


def module_source(lp, pl, state_size: int, key: str) -> str:
    kernels, sizes = trace_kernels(lp, pl, state_size)
    head = f'''"""Generated by bilateral.codegen; do not edit. Structure: {key!r}"""
import math

import numpy as np
from numba import njit
from numba.extending import register_jitable

from bilateral.linalg import all_finite, det_sign, max_abs
from bilateral.robots.base import smallest_singular_value
from bilateral.signals import piece_index
from bilateral._borrow import borrowed
from bilateral.codegen import LoopPlant
from bilateral.simulate import DP_P

jitable = register_jitable
N_TH = {sizes["th"]}
N_Y = {sizes["y"]}
K0, K1, K2, K3 = {_signal_sizes(pl)}
'''
    parts = [head]
    for name, (tape, args, outputs) in kernels.items():
        # error_model="numpy": a division by zero gives inf/nan as on the (numpy) reference path
        parts.append("@njit(cache=True, error_model='numpy')\n" + emit_kernel(name, tape, args, outputs))
    parts.append(_WRAPPERS)
    parts.append(_loop_source())
    parts.append(_BORROWED_ENTRY)
    return "\n\n".join(parts)


# -- finding or writing the module for a run ------------------------------------------

_SOURCE_HASH = None
_LOADED: dict = {}
_DIGESTS: dict = {}     #: (structure key, state size) → module digest, within this process


def _package_hash() -> str:
    """Hash of the package's own source files: a change to any equation changes every module name."""
    global _SOURCE_HASH
    if _SOURCE_HASH is None:
        h = hashlib.sha256(FORMAT_VERSION.encode())
        root = Path(__file__).resolve().parent
        for p in sorted(root.rglob("*.py")):
            h.update(p.relative_to(root).as_posix().encode())
            h.update(p.read_bytes())
        _SOURCE_HASH = h.hexdigest()
    return _SOURCE_HASH


def generated_dir() -> Path:
    return Path(cache_root()) / "generated"


def _load(digest: str, make_source):
    mod = _LOADED.get(digest)
    if mod is not None:
        return mod
    d = generated_dir()
    path = d / f"bilateral_gen_{digest}.py"
    if not path.exists():
        src = make_source()
        d.mkdir(parents=True, exist_ok=True)
        tmp = d / f".{path.name}.{os.getpid()}.tmp"
        tmp.write_text(src)
        os.replace(tmp, path)                 # atomic: parallel workers never see half a file
    name = path.stem
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    try:
        spec.loader.exec_module(mod)
    except Exception:
        # e.g. the package's files changed while this process ran: never leave a broken module in the cache
        sys.modules.pop(name, None)
        path.unlink(missing_ok=True)
        raise
    _LOADED[digest] = mod
    return mod


class GeneratedLaw:
    """A controller law as one generated kernel, called from Python with the robot terms as inputs.

    ``GeneratedLaw(lp, n_m, n_s, r, state_size)(state, meas, tm, ts)`` returns what
    the law of ``lp`` returns (``τ_m, τ_s, ċ, logged``). Used where the robot
    models cannot be traced (URDF robots through Pinocchio): the reference loop
    runs with this law in place of the Python one (``engine="generated"``).
    """

    def __init__(self, lp, n_m: int, n_s: int, r: int, state_size: int):
        desc: list[str] = [type(lp).__module__, type(lp).__qualname__, "|"]
        values = _parameter_values(lp, desc)
        key = f"law|{''.join(desc)}|{n_m},{n_s},{r},{state_size}"
        digest = hashlib.sha256(f"{key}|{_package_hash()}".encode()).hexdigest()[:20]

        def source():
            tape, outputs, n_sig = trace_law(lp, n_m, n_s, r, state_size)
            return (f'"""Generated by bilateral.codegen; do not edit. Structure: {key!r}"""\n'
                    "import math\n\nimport numpy as np\nfrom numba import njit\n\n"
                    f"N_SIG = {n_sig}\nN_OUT = {len(outputs)}\n\n\n"
                    "@njit(cache=True, error_model='numpy')\n"
                    + emit_kernel("k_law", tape, ("th", "u", "state", "tm", "ts"), outputs) + "\n")
        self.module = _load(digest, source)
        self.th = np.array(values, dtype=float)
        self.sizes = (n_m, n_s, state_size)
        self._kernel = self.module.k_law

    def __call__(self, state, meas, tm, ts):
        n_m, n_s, n_c = self.sizes
        out = self._kernel(self.th, measurement_vector(meas), np.asarray(state, dtype=float), pack_terms(tm), pack_terms(ts),
                           np.empty(self.module.N_OUT))
        a, b = n_m, n_m + n_s
        return out[:a], out[a:b], out[b:b + n_c], out[b + n_c:]


class GeneratedTick:
    """One controller tick of a real loop as one generated kernel: measurements in, torques and next state out.

    ``GeneratedTick(lp, model_m, model_s, state_size)`` traces
    :func:`~bilateral.simulate.controller_step` with the robot models of the
    compiled kind (:class:`~bilateral.robots.planar2link.Planar2LinkParams`,
    :class:`~bilateral.robots.chain.ChainParams` for a URDF chain). Calling it
    with ``(state, u, period)``, ``u = [t, q_m, q̇_m, q_s, q̇_s, f_h, f_e, ḟ_h^r, ḟ_e^r]``,
    returns ``τ_m, τ_s`` and the next controller state.
    """

    def __init__(self, lp, model_m, model_s, state_size: int):
        from .robots.base import COMPILED_MODELS, model_terms
        for m in (model_m, model_s):
            if type(m) not in COMPILED_MODELS:
                raise TracingError(f"{type(m).__name__} is not a model that can be traced")
        desc: list[str] = [type(lp).__module__, type(lp).__qualname__, "|"]
        values = _parameter_values((lp, model_m, model_s), desc)
        n_m, n_s = model_m.n, model_s.n
        r = len(model_terms(model_m, np.zeros(n_m), np.zeros(n_m)).x)
        key = f"tick|{''.join(desc)}|{n_m},{n_s},{r},{state_size}"
        digest = hashlib.sha256(f"{key}|{_package_hash()}".encode()).hexdigest()[:20]

        def source():
            from .simulate import controller_step
            tape = Tape()
            (lp_s, mm_s, ms_s), _ = _symbolic_parameters(tape, (lp, model_m, model_s))
            meas = _symbolic_measurement(tape, n_m, n_s, r)
            state = _vector(tape, "state", state_size)
            tau_m, tau_s, nxt = controller_step(lp_s, mm_s, ms_s, state, meas, tape.input("period", 0))
            outputs = _flat((tau_m, tau_s, nxt))
            return (f'"""Generated by bilateral.codegen; do not edit. Structure: {key!r}"""\n'
                    "import math\n\nimport numpy as np\nfrom numba import njit\n\n"
                    f"N_OUT = {len(outputs)}\n\n\n@njit(cache=True, error_model='numpy')\n"
                    + emit_kernel("k_tick", tape, ("th", "state", "u", "period"), outputs) + "\n")
        self.module = _load(digest, source)
        self.th = np.array(values, dtype=float)
        self.sizes = (n_m, n_s)
        self._kernel = self.module.k_tick

    def __call__(self, state, u, period):
        n_m, n_s = self.sizes
        out = self._kernel(self.th, state, u, period, np.empty(self.module.N_OUT))
        return out[:n_m], out[n_m:n_m + n_s], out[n_m + n_s:]


def load_module(lp, pl, state_size: int, key: str | None = None):
    """The generated module for this structure: loaded, or traced, written and loaded.

    ``key`` is the structure key of :func:`parameters_and_structure` (computed if not given).
    """
    key = parameters_and_structure(lp, pl)[1] if key is None else key
    digest = _DIGESTS.get((key, state_size))
    if digest is None:
        digest = hashlib.sha256(f"{key}|{state_size}|{_package_hash()}".encode()).hexdigest()[:20]
        _DIGESTS[(key, state_size)] = digest
    return _load(digest, lambda: module_source(lp, pl, state_size, key))
