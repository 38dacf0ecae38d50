"""Borrowed array views for compiled loops (numba only).

Inside compiled code every array variable carries a reference count, and numba
updates it (an atomic operation) whenever an array is passed to a function,
taken from a tuple or copied into a new variable. In the simulation loop that
was about ten updates per output row, a quarter of a generated run's time.

:func:`borrowed` returns a view of an array without a reference count (a null
"meminfo"): numba's updates then return at once. Such a view must not outlive
the array it borrows from, so it is only made by a compiled entry point for
arrays its caller holds for the whole call (``run_rows`` of
:mod:`bilateral.sim.native`), and nothing borrowed is returned.
"""

from __future__ import annotations

from numba.core import cgutils
from numba.extending import intrinsic


@intrinsic
def borrowed(typingctx, arr):
    """A view of ``arr`` (same type, same data) that is not reference-counted."""
    def codegen(context, builder, signature, args):
        aryty = signature.args[0]
        src = context.make_array(aryty)(context, builder, value=args[0])
        view = context.make_array(aryty)(context, builder)
        for field in ("nitems", "itemsize", "data", "shape", "strides"):
            setattr(view, field, getattr(src, field))
        view.meminfo = cgutils.get_null_value(view.meminfo.type)
        view.parent = cgutils.get_null_value(view.parent.type)
        return view._getvalue()
    return arr(arr), codegen
