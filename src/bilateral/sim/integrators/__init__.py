"""Explicit Runge-Kutta integrators, one file each, their Butcher tableau as data.

An integrator is a :class:`Tableau`: nodes ``c``, the stage matrix ``A``
(lower triangular, rows as tuples), weights ``b`` and, for an embedded pair,
the error weights ``e`` (higher minus lower order), the polynomial
coefficients of its continuous extension and the order that steers the step
size. :func:`rk_step` takes one step of any of them; the loop
(:mod:`bilateral.sim.loop`) uses fixed-step tableaus between rows (and between
ticks in sampled mode) and adaptive ones with error control and dense output.
Adding an integrator is a file here that defines ``TABLEAU``, and its name in
:data:`INTEGRATORS`.
"""

from bilateral.sim.integrators import dopri5, rk4
from bilateral.sim.integrators.tableau import Tableau, rk_step

#: name → :class:`Tableau` (the ``simulation.integrator`` key); a new integrator is its file and a line here
INTEGRATORS = {"rk4": rk4.TABLEAU, "dopri5": dopri5.TABLEAU}

__all__ = ["INTEGRATORS", "Tableau", "rk_step"]
