"""Tracing the equation functions into CasADi expression graphs.

The equations of the package are ordinary numpy functions. To make fast
kernels of them they are *run once on symbolic inputs*: every float parameter,
state component and signal coefficient becomes a :class:`Sym`, a thin scalar
wrapper around a CasADi ``SX`` expression, numpy carries these through its
object-array operations, and CasADi records every operation in its ``SX`` graph
(with its own constant folding and sub-expression sharing). The graph becomes
a ``casadi.Function``, evaluated by CasADi's virtual machine or written out as C
(:mod:`bilateral.sim.kernels`).

What is symbolic and what is fixed
    Floats and float arrays of the controller parameters and of the plant
    (masses, lengths, gains, α, β, σ, contact impedances, anchors) are inputs
    (the vector ``th``): a Monte Carlo draw changes ``th``, not the code.
    Integers, booleans, ``None``, strings and array shapes fix the *structure*.
    Each signal enters through the coefficients of the piece that holds, kept
    in slots at the end of ``th`` that the loop fills in.

What the tracer cannot follow
    A Python ``if`` on a traced value, ``float(x)``, or ``int(x)`` raises
    :class:`TracingError`. Comparisons give traced booleans; a choice between
    two values is :func:`bilateral.models.ops.select` (``if_else`` when traced), and
    ``minimum``, ``maximum``, ``clip``, ``absolute``, ``sign``, ``floor`` of
    :mod:`bilateral.models.ops` trace exactly. CasADi simplifies ``x·0 → 0``,
    ``x − x → 0`` and ``x/x → 1``, which is not exact for non-finite values: the
    loop checks the state and the outputs, it never relies on a NaN passing
    through a kernel.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np


class TracingError(TypeError):
    """A traced function did something the tracer cannot record (a branch on a traced value, ...)."""


class _Casadi:
    """CasADi, imported on first use: a warm run loads its compiled kernels without it (0.1 s saved)."""

    def __getattr__(self, name):
        global ca
        ca = require_casadi()
        return getattr(ca, name)


ca: Any = _Casadi()


def require_casadi():
    """CasADi, or a one-line error naming the extra that brings it."""
    try:
        import casadi
    except ImportError:  # the fast extra is missing
        raise TracingError('CasADi is not installed (pip install "bilateral[fast]")') from None
    return casadi


def _operand(x):
    if isinstance(x, Sym):
        return x.x
    if isinstance(x, (bool, np.bool_)):
        raise TracingError("a boolean entered traced arithmetic")
    if isinstance(x, (int, float, np.integer, np.floating)):
        return float(x)
    raise TracingError(f"cannot trace an operation with a {type(x).__name__}")


class Sym:
    """A traced scalar: one CasADi ``SX`` expression. numpy object arrays of these follow numpy's operations."""

    __slots__ = ("x",)

    def __init__(self, x):
        self.x = x

    def _bin(self, f, other, reverse=False):
        if isinstance(other, np.ndarray):
            return NotImplemented            # numpy broadcasts the symbol over the array
        a, b = self.x, _operand(other)
        return Sym(f(b, a) if reverse else f(a, b))

    def __add__(self, o):
        return self._bin(lambda a, b: a + b, o)

    def __radd__(self, o):
        return self._bin(lambda a, b: a + b, o, True)

    def __sub__(self, o):
        return self._bin(lambda a, b: a - b, o)

    def __rsub__(self, o):
        return self._bin(lambda a, b: a - b, o, True)

    def __mul__(self, o):
        return self._bin(lambda a, b: a * b, o)

    def __rmul__(self, o):
        return self._bin(lambda a, b: a * b, o, True)

    def __truediv__(self, o):
        return self._bin(lambda a, b: a / b, o)

    def __rtruediv__(self, o):
        return self._bin(lambda a, b: a / b, o, True)

    def __pow__(self, o):
        if isinstance(o, (int, np.integer)) and 1 <= o <= 4:     # as repeated products (exact, like numpy's)
            out = self
            for _ in range(int(o) - 1):
                out = out * self
            return out
        return self._bin(lambda a, b: a ** b, o)

    def __rpow__(self, o):
        return self._bin(lambda a, b: a ** b, o, True)

    def __neg__(self):
        return Sym(-self.x)

    def __pos__(self):
        return self

    def __abs__(self):
        return Sym(ca.fabs(self.x))

    # comparisons give traced booleans (1.0 / 0.0), for select(); a Python `if` on them raises
    def __lt__(self, o):
        return self._bin(lambda a, b: a < b, o)

    def __le__(self, o):
        return self._bin(lambda a, b: a <= b, o)

    def __gt__(self, o):
        return self._bin(lambda a, b: a > b, o)

    def __ge__(self, o):
        return self._bin(lambda a, b: a >= b, o)

    def __eq__(self, o):
        return self._bin(lambda a, b: a == b, o)

    def __ne__(self, o):
        return self._bin(lambda a, b: a != b, o)

    __hash__ = object.__hash__

    def _no(self, *args):
        raise TracingError("a traced function branches on or converts a traced value "
                           "(use bilateral.models.ops: select, less, greater, minimum, maximum, ...)")

    __bool__ = __float__ = __int__ = __index__ = _no

    # the methods numpy calls for its ufuncs on object arrays, and those of bilateral.models.ops
    def sin(self):
        return Sym(ca.sin(self.x))

    def cos(self):
        return Sym(ca.cos(self.x))

    def tan(self):
        return Sym(ca.tan(self.x))

    def arcsin(self):
        return Sym(ca.asin(self.x))

    def arccos(self):
        return Sym(ca.acos(self.x))

    def arctan(self):
        return Sym(ca.atan(self.x))

    def arctan2(self, o):
        return Sym(ca.atan2(self.x, _operand(o)))

    def tanh(self):
        return Sym(ca.tanh(self.x))

    def sqrt(self):
        return Sym(ca.sqrt(self.x))

    def exp(self):
        return Sym(ca.exp(self.x))

    def log(self):
        return Sym(ca.log(self.x))

    def floor(self):
        return Sym(ca.floor(self.x))

    def ceil(self):
        return Sym(ca.ceil(self.x))

    def sign(self):
        return Sym(ca.sign(self.x))

    def fmin(self, o):
        return Sym(ca.fmin(self.x, _operand(o)))

    def fmax(self, o):
        return Sym(ca.fmax(self.x, _operand(o)))

    def if_else(self, a, b):
        """``a`` where this traced boolean is true, else ``b``."""
        return Sym(ca.if_else(self.x, _operand(a), _operand(b)))


def symbols(name: str, n: int):
    """A CasADi input vector of n symbols and its entries as an object array of :class:`Sym`."""
    require_casadi()
    v = ca.SX.sym(name, n)
    arr = np.empty(n, dtype=object)
    for i in range(n):
        arr[i] = Sym(v[i])
    return v, arr


def expression(values) -> ca.SX:
    """A column of the traced (or constant) values, in order."""
    out = []
    for x in values:
        if isinstance(x, Sym):
            out.append(x.x)
        elif isinstance(x, (bool, np.bool_)):
            raise TracingError("a traced function returned a boolean")
        else:
            out.append(ca.SX(float(x)))
    return ca.vertcat(*out) if out else ca.SX(0, 1)


def flat(parts) -> list:
    """The entries of several arrays (traced or not), flattened in order."""
    return [x for p in parts for x in np.asarray(p, dtype=object).ravel()]


def tree_leaves(obj) -> list:
    """The arrays and numbers of a nest of tuples, named tuples and dicts (sorted keys), in order: what one
    kernel hands another (:func:`tree_like` rebuilds the nest)."""
    if isinstance(obj, dict):
        return [x for k in sorted(obj) for x in tree_leaves(obj[k])]
    if isinstance(obj, tuple):
        return [x for v in obj for x in tree_leaves(v)]
    return [obj]


def tree_like(template, values, start: int = 0):
    """A nest shaped as ``template`` (:func:`tree_leaves`) holding ``values[start:]`` in order (numbers or
    traced values); returns it and the next index."""
    if isinstance(template, dict):
        out = {}
        for k in sorted(template):
            out[k], start = tree_like(template[k], values, start)
        return out, start
    if isinstance(template, tuple):
        items = []
        for v in template:
            x, start = tree_like(v, values, start)
            items.append(x)
        return (type(template)(*items) if hasattr(template, "_fields") else tuple(items)), start
    a = np.asarray(template, dtype=object)
    if a.ndim == 0:
        return values[start], start + 1
    return np.asarray(values[start:start + a.size], dtype=object).reshape(a.shape), start + a.size


# -- parameters: the same walk for symbols and for numbers -----------------------------

def walk(obj, leaf, describe, copy=True):
    """Copy ``obj`` replacing every float (and float-array element) by ``leaf(value)``.

    ``describe`` collects the structure: types, integers, booleans, strings,
    shapes. With ``copy=False`` only ``leaf`` and ``describe`` see the values (no
    copy is built: what every run pays to read its parameters).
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
        flat_values = [leaf(float(v)) for v in obj.ravel().tolist()]
        if not copy:
            return None
        out = np.empty(obj.size, dtype=object)
        out[:] = flat_values
        return out.reshape(obj.shape)
    if isinstance(obj, tuple):
        describe.append(f"{type(obj).__module__}.{type(obj).__qualname__}(")
        items = [walk(v, leaf, describe, copy) for v in obj]
        describe.append(")")
        if not copy:
            return None
        return type(obj)(*items) if hasattr(obj, "_fields") else tuple(items)
    raise TracingError(f"cannot trace a parameter of type {type(obj).__name__}")


def parameter_values(obj, describe: list) -> list:
    """The floats of ``obj`` in walk order (the numbers behind :func:`symbolic_copy`); fills ``describe``."""
    values: list[float] = []
    walk(obj, values.append, describe, copy=False)
    return values


def symbolic_copy(obj, th_entries):
    """A copy of ``obj`` with its floats replaced by ``th_entries[0], th_entries[1], …`` in walk order.

    Returns the copy and the number of entries used.
    """
    count = [0]

    def leaf(_):
        x = th_entries[count[0]]
        count[0] += 1
        return x
    return walk(obj, leaf, []), count[0]


class Traced(NamedTuple):
    """A traced function: its CasADi inputs (in call order), their names, and its one output column."""

    inputs: list
    names: tuple
    output: object

    def function(self, name: str):
        """The ``casadi.Function`` of this trace, equal sub-expressions merged (``casadi.cse``)."""
        return ca.Function(name, self.inputs, [ca.cse(self.output)], list(self.names), ["out"])
