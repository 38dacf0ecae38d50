"""The classical fourth-order Runge-Kutta method (fixed step)."""

from bilateral.sim.integrators.tableau import Tableau

TABLEAU = Tableau(
    name="rk4",
    c=(0.0, 0.5, 0.5, 1.0),
    A=((), (0.5,), (0.0, 0.5), (0.0, 0.0, 1.0)),
    b=(1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0),
    order=4,
)
