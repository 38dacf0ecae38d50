"""The compiled simulation loop (numba).

Nothing here restates an equation: :data:`run_rows_compiled` is
:func:`bilateral.simulate.run_rows` compiled by numba, together with the robot
model and the controller law it dispatches to statically (:mod:`bilateral.dispatch`),
all of which are the package's ordinary functions. Compiled code is cached in the
user cache directory (see :mod:`bilateral._jit`); the first call for a
controller in a fresh environment compiles it.
"""

from __future__ import annotations

from numba import njit

from .dispatch import call_law
from .simulate import controller_step, run_rows

run_rows_compiled = njit(cache=True)(run_rows)
controller_step_compiled = njit(cache=True)(controller_step)


@njit(cache=True)
def call_law_compiled(params, state, meas, tm, ts):
    """A controller law, compiled, for model terms computed elsewhere (e.g. by Pinocchio)."""
    return call_law(params, state, meas, tm, ts)
