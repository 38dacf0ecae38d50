"""The tableau of an explicit Runge-Kutta method, and one step of it."""


from __future__ import annotations

from typing import NamedTuple


class Tableau(NamedTuple):
    """An explicit Runge-Kutta method (embedded pair where ``e`` is given)."""

    name: str
    c: tuple
    A: tuple                  #: row i: the coefficients of k_0 … k_{i−1} in stage i
    b: tuple
    e: tuple | None = None    #: error weights (b − b̂): the estimate is h Σ e_i k_i; None: fixed step
    dense: tuple | None = None  #: per stage, coefficients of θ, θ², θ³, θ⁴ of its continuous extension
    order: int = 4            #: the order the step-size controller uses (error ∝ h^(order+1))
    fsal: bool = False        #: the last stage is ẏ at the new point (first same as last)

    @property
    def adaptive(self) -> bool:
        return self.e is not None

    @property
    def stages(self) -> int:
        return len(self.c)


def _combine(y, h, coefficients, ks):
    """``y + h Σ a_j k_j`` over the non-zero a_j, in order (zeros are skipped, so traced kernels carry no 0·k)."""
    acc = None
    for a, k in zip(coefficients, ks):
        if a == 0.0:
            continue
        term = a * k
        acc = term if acc is None else acc + term
    return y if acc is None else y + h * acc


def rk_step(tab: Tableau, f, t, h, y, k1=None):
    """One step of ``tab`` for ``ẏ = f(t, y)`` from (t, y); ``k1 = f(t, y)`` may be given.

    Returns ``y(t + h)`` and, for an embedded pair, the error estimate
    ``h Σ e_i k_i`` and the stages (k_1 … k_s), else ``None, stages``.
    """
    ks = [f(t, y) if k1 is None else k1]
    for i in range(1, tab.stages):
        if tab.fsal and i == tab.stages - 1:
            y1 = _combine(y, h, tab.b, ks)
            ks.append(f(t + h, y1))
            break
        ks.append(f(t + tab.c[i] * h, _combine(y, h, tab.A[i], ks)))
    else:
        y1 = _combine(y, h, tab.b, ks)
    if tab.e is None:
        return y1, None, ks
    return y1, _combine(0.0 * y, h, tab.e, ks), ks

