"""The paper's planar two-link arm (Section 5.1).

Point masses ``m1``, ``m2`` at the ends of links of lengths ``l1``, ``l2``;
revolute joints about the z axis; gravity along −y; the task space is the
end-effector position in the x-y plane (r = n = 2).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from bilateral.models.robots.base import TRACEABLE_MODELS, RobotTerms
from bilateral.models.settings import setting


class Planar2LinkParams(NamedTuple):
    """The parameters of :func:`planar2link_terms`."""

    m1: float
    m2: float
    l1: float
    l2: float
    g: float

    @property
    def n(self) -> int:
        """Number of joints."""
        return 2


def planar2link_terms(p, q, qd):
    """M, C q̇, G, h, J, J̇ q̇, Ṁ q̇ of Section 5.1 at (q, q̇); ``p = (m1, m2, l1, l2, g)``.

    The same expressions as the single methods of :class:`Planar2Link`, with the
    trigonometry shared; this is the function the compiled kernels call.
    """
    m1, m2, l1, l2, g = p
    s1, c1 = np.sin(q[0]), np.cos(q[0])
    s2, c2 = np.sin(q[1]), np.cos(q[1])
    q12 = q[0] + q[1]
    s12, c12 = np.sin(q12), np.cos(q12)
    a = l1 * l2 * m2
    m12 = l2 * l2 * m2 + a * c2
    M = np.array([[l2 * l2 * m2 + 2 * a * c2 + l1 * l1 * (m1 + m2), m12], [m12, l2 * l2 * m2]])
    k = a * s2
    Cqd = np.array([-k * (2 * qd[0] * qd[1] + qd[1] * qd[1]), k * qd[0] * qd[0]])
    G = np.array([m2 * l2 * g * c12 + (m1 + m2) * l1 * g * c1, m2 * l2 * g * c12])
    x = np.array([l1 * c1 + l2 * c12, l1 * s1 + l2 * s12])
    J = np.array([[-l1 * s1 - l2 * s12, -l2 * s12], [l1 * c1 + l2 * c12, l2 * c12]])
    w1, w12 = qd[0] * qd[0], (qd[0] + qd[1]) ** 2
    Jdqd = np.array([-l1 * c1 * w1 - l2 * c12 * w12, -l1 * s1 * w1 - l2 * s12 * w12])
    kd = -k * qd[1]
    Mdqd = np.array([kd * (2 * qd[0] + qd[1]), kd * qd[0]])
    return RobotTerms(M, Cqd, G, x, J, Jdqd, Mdqd)


@dataclass(frozen=True)
class Planar2LinkSettings:
    """Keys of a ``[master]`` / ``[slave]`` table with ``model = "planar2link"``."""

    masses_kg: list = setting(size=2, gt=0, unit="kg", doc="point masses m1, m2 at the link ends")
    lengths_m: list = setting(size=2, gt=0, unit="m", doc="link lengths l1, l2")
    gravity_m_s2: float = setting(9.81, ge=0, unit="m/s²", doc="magnitude of gravity, along −y")


@dataclass(frozen=True)
class Planar2Link:
    """Planar 2-link arm with point masses at the link ends (paper, Section 5.1).

    Parameters
    ----------
    masses_kg : (m1, m2), point masses at the ends of link 1 and link 2.
    lengths_m : (l1, l2), link lengths.
    gravity_m_s2 : magnitude g of gravity, acting along −y.
    name : label used in messages and plots.
    """

    masses_kg: tuple[float, float] = (2.0, 1.0)
    lengths_m: tuple[float, float] = (1.0, 1.0)
    gravity_m_s2: float = 9.81
    name: str = "planar2link"

    def __post_init__(self):
        m = tuple(float(v) for v in self.masses_kg)
        l = tuple(float(v) for v in self.lengths_m)
        if len(m) != 2 or len(l) != 2:
            raise ValueError(f"{self.name}: a planar 2-link arm needs 2 masses and 2 lengths")
        for i, v in enumerate(m):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{self.name}: masses_kg[{i}] must be > 0 (got {v})")
        for i, v in enumerate(l):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{self.name}: lengths_m[{i}] must be > 0 (got {v})")
        if not (np.isfinite(self.gravity_m_s2) and self.gravity_m_s2 >= 0):
            raise ValueError(f"{self.name}: gravity_m_s2 must be >= 0 (got {self.gravity_m_s2})")
        object.__setattr__(self, "masses_kg", m)
        object.__setattr__(self, "lengths_m", l)
        object.__setattr__(self, "gravity_m_s2", float(self.gravity_m_s2))

    n = 2
    r = 2
    settings = Planar2LinkSettings

    @classmethod
    def from_settings(cls, name, base_dir, masses_kg, lengths_m, gravity_m_s2):
        """The arm of a scenario table (:class:`Planar2LinkSettings`)."""
        return cls(tuple(masses_kg), tuple(lengths_m), gravity_m_s2, name=name)

    # -- the closed-form model of Section 5.1 ---------------------------------

    def M(self, q):
        """Inertia matrix M(q) of Section 5.1."""
        m1, m2 = self.masses_kg
        l1, l2 = self.lengths_m
        c2 = np.cos(q[1])
        m12 = l2 * l2 * m2 + l1 * l2 * m2 * c2
        return np.array([[l2 * l2 * m2 + 2 * l1 * l2 * m2 * c2 + l1 * l1 * (m1 + m2), m12],
                         [m12, l2 * l2 * m2]])

    def Cqd(self, q, qd):
        """C(q, q̇) q̇ with the C matrix of Section 5.1 (equal to the Christoffel vector)."""
        m2 = self.masses_kg[1]
        l1, l2 = self.lengths_m
        k = l1 * l2 * m2 * np.sin(q[1])
        return np.array([-k * (2 * qd[0] * qd[1] + qd[1] * qd[1]), k * qd[0] * qd[0]])

    def C(self, q, qd):
        """The C matrix as printed in Section 5.1 (not the Christoffel form; NOTES item 7)."""
        m2 = self.masses_kg[1]
        l1, l2 = self.lengths_m
        k = l1 * l2 * m2 * np.sin(q[1])
        return np.array([[-2 * k * qd[1], -k * qd[1]], [k * qd[0], 0.0]])

    def C_christoffel(self, q, qd):
        """Christoffel-form C(q, q̇), for which Ṁ − 2C is skew-symmetric."""
        m2 = self.masses_kg[1]
        l1, l2 = self.lengths_m
        k = -l1 * l2 * m2 * np.sin(q[1])
        return np.array([[k * qd[1], k * (qd[0] + qd[1])], [-k * qd[0], 0.0]])

    def G(self, q):
        """Gravity vector G(q) of Section 5.1 (gravity along −y)."""
        m1, m2 = self.masses_kg
        l1, l2 = self.lengths_m
        g = self.gravity_m_s2
        c12 = np.cos(q[0] + q[1])
        return np.array([m2 * l2 * g * c12 + (m1 + m2) * l1 * g * np.cos(q[0]), m2 * l2 * g * c12])

    def h(self, q):
        """End-effector position h(q) of Section 5.1."""
        l1, l2 = self.lengths_m
        q12 = q[0] + q[1]
        return np.array([l1 * np.cos(q[0]) + l2 * np.cos(q12), l1 * np.sin(q[0]) + l2 * np.sin(q12)])

    def joint_positions(self, q):
        """The base, the elbow and the end effector in the plane (z = 0), (3, 3): the arm as drawn."""
        l1 = self.lengths_m[0]
        tip = self.h(q)
        return np.array([[0.0, 0.0, 0.0], [l1 * np.cos(q[0]), l1 * np.sin(q[0]), 0.0], [tip[0], tip[1], 0.0]])

    def J(self, q):
        """Jacobian J(q) of Section 5.1."""
        l1, l2 = self.lengths_m
        s1, c1 = np.sin(q[0]), np.cos(q[0])
        s12, c12 = np.sin(q[0] + q[1]), np.cos(q[0] + q[1])
        return np.array([[-l1 * s1 - l2 * s12, -l2 * s12], [l1 * c1 + l2 * c12, l2 * c12]])

    def Jdqd(self, q, qd):
        """J̇(q, q̇) q̇ (time derivative of the Section 5.1 Jacobian, times q̇)."""
        l1, l2 = self.lengths_m
        w1, w12 = qd[0] * qd[0], (qd[0] + qd[1]) ** 2
        q12 = q[0] + q[1]
        return np.array([-l1 * np.cos(q[0]) * w1 - l2 * np.cos(q12) * w12,
                         -l1 * np.sin(q[0]) * w1 - l2 * np.sin(q12) * w12])

    def Mdqd(self, q, qd):
        """Ṁ(q, q̇) q̇: M depends on q2 only, so Ṁ = (∂M/∂q2) q̇2."""
        m2 = self.masses_kg[1]
        l1, l2 = self.lengths_m
        k = -l1 * l2 * m2 * np.sin(q[1]) * qd[1]
        return np.array([k * (2 * qd[0] + qd[1]), k * qd[0]])

    @property
    def params(self) -> Planar2LinkParams:
        """The parameters of :func:`planar2link_terms` (what compiled kernels take as the model)."""
        return Planar2LinkParams(self.masses_kg[0], self.masses_kg[1], self.lengths_m[0], self.lengths_m[1],
                                 self.gravity_m_s2)

    def traceable_model(self) -> Planar2LinkParams:
        """The model as parameters of :func:`planar2link_terms` (what the kernels are traced from)."""
        return self.params

    def terms(self, q, qd):
        """All model terms at (q, q̇) in one pass (shared trigonometry)."""
        return planar2link_terms(self.params, q, qd)

    def kinetic_energy(self, q, qd):
        """½ q̇ᵀ M q̇."""
        return 0.5 * float(qd @ self.M(q) @ qd)

    def potential_energy(self, q):
        """g Σ m_i y_i of the two point masses."""
        m1, m2 = self.masses_kg
        l1, l2 = self.lengths_m
        y1 = l1 * np.sin(q[0])
        y2 = y1 + l2 * np.sin(q[0] + q[1])
        return self.gravity_m_s2 * (m1 * y1 + m2 * y2)


TRACEABLE_MODELS[Planar2LinkParams] = planar2link_terms
