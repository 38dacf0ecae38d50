"""The manipulator protocol shared by every robot model.

A robot is an n-DOF serial manipulator with an r-dimensional task space. The
controllers and the simulator only ever talk to a robot through the methods of
:class:`Robot` (named after the symbols of the paper's eqs. (1)-(2)), so a new
model (closed form, URDF, ...) only has to provide these.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np

from bilateral.models.numeric import symmetric_min_eigenvalue


class RobotTerms(NamedTuple):
    """Every model quantity the controllers need, evaluated at one state (q, q̇).

    Shapes: ``M`` (n, n), ``Cqd``, ``G``, ``Mdqd`` (n,), ``x``, ``Jdqd`` (r,),
    ``J`` (r, n).
    """

    M: np.ndarray     #: inertia matrix M(q), eq. (1)
    Cqd: np.ndarray   #: Coriolis/centrifugal vector C(q, q̇) q̇, eq. (1)
    G: np.ndarray     #: gravity vector G(q), eq. (1)
    x: np.ndarray     #: end-effector position h(q), eq. (2)
    J: np.ndarray     #: task Jacobian J(q) (r × n; the paper's "n × r" is a typo, NOTES item 5)
    Jdqd: np.ndarray  #: J̇(q, q̇) q̇, eq. (2)
    Mdqd: np.ndarray  #: Ṁ(q, q̇) q̇, needed by the NDOB (30)


@runtime_checkable
class Robot(Protocol):
    """n-DOF manipulator with an r-dimensional task space.

    Implementations are immutable parameter objects; all methods are pure.
    """

    name: str

    @property
    def n(self) -> int:
        """Number of joints."""

    @property
    def r(self) -> int:
        """Task-space dimension."""

    def M(self, q: np.ndarray) -> np.ndarray:
        """Inertia matrix M(q), (n, n)."""

    def Cqd(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Coriolis and centrifugal torques C(q, q̇) q̇, (n,)."""

    def G(self, q: np.ndarray) -> np.ndarray:
        """Gravity torques G(q), (n,)."""

    def h(self, q: np.ndarray) -> np.ndarray:
        """Forward kinematics x = h(q), (r,)."""

    def J(self, q: np.ndarray) -> np.ndarray:
        """Task Jacobian J(q) = ∂h/∂q, (r, n)."""

    def Jdqd(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """J̇(q, q̇) q̇, (r,)."""

    def Mdqd(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Ṁ(q, q̇) q̇, (n,)."""

    def terms(self, q: np.ndarray, qd: np.ndarray) -> RobotTerms:
        """All of the above at once (shares the trigonometry)."""


def smallest_singular_value(J, scratch=None):
    """Smallest singular value of a task Jacobian: the distance to a singular pose.

    ``sqrt(λ_min(J Jᵀ))``, in closed form for r = 2. ``scratch`` (r × r) is
    for the compiled loop, which gets its own implementation of this function
    (:mod:`bilateral.sim.native`); numpy ignores it.
    """
    J = np.asarray(J, dtype=float)
    if J.shape[0] == 2:
        a00, a11, a01 = J[0] @ J[0], J[1] @ J[1], J[0] @ J[1]
        h = 0.5 * (a00 - a11)
        lam = 0.5 * (a00 + a11) - np.sqrt(h * h + a01 * a01)
    else:
        lam = symmetric_min_eigenvalue(J @ J.T)
    return float(np.sqrt(max(lam, 0.0)))


#: Traceable robot models: parameter NamedTuple class → terms function (filled in by the model modules).
#: A robot object offers its parameters as ``traceable_model()``.
TRACEABLE_MODELS: dict = {}


def model_terms(model, q, qd) -> RobotTerms:
    """Terms of a robot ``model``: a :class:`Robot` object, or the parameters of a traceable model."""
    fn = TRACEABLE_MODELS.get(type(model))
    return fn(model, q, qd) if fn is not None else model.terms(q, qd)
