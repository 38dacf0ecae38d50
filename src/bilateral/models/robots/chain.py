"""A serial chain read from URDF, with its dynamics written out in numpy (no Pinocchio needed).

The same model as :class:`~bilateral.models.robots.urdf.URDFRobot` (which evaluates it
with Pinocchio), written as plain equation functions so that it can also be
traced into generated kernels (:mod:`bilateral.sim.kernels`). World-frame
quantities, per joint j and link i (the child of joint i):

- axis ``z_j`` and origin ``o_j`` of joint j, link frames by forward kinematics
  (URDF ``origin`` xyz/rpy, revolute rotations by Rodrigues' formula);
- the Jacobians of the link's centre of mass, ``J_v,i`` (columns ``z_j × (c_i − o_j)``,
  or ``z_j`` for a prismatic joint) and ``J_ω,i`` (columns ``z_j``);
- their time derivatives from ``ż_j = ω_{j−1} × z_j`` and ``ȯ_j`` (the velocity of
  ``o_j`` on link j − 1);

and then, with ``I_i`` the world-frame inertia about the centre of mass::

    M    = Σ m_i J_v,iᵀ J_v,i + J_ω,iᵀ I_i J_ω,i
    C q̇  = Σ m_i J_v,iᵀ J̇_v,i q̇ + J_ω,iᵀ (I_i J̇_ω,i q̇ + ω_i × I_i ω_i)
    G    = −Σ m_i J_v,iᵀ g
    Ṁ q̇  = Σ m_i (J̇_v,iᵀ v_i + J_v,iᵀ J̇_v,i q̇) + J̇_ω,iᵀ I_i ω_i + J_ω,iᵀ (ω_i × I_i ω_i + I_i J̇_ω,i q̇)

(İ_i ω_i = ω_i × I_i ω_i). The task point is the end-effector frame's origin:
``x = h(q)`` along the task axes, ``J`` its Jacobian and ``J̇ q̇`` its
acceleration at q̈ = 0. ``tests/test_chain.py`` checks every term against
Pinocchio at random states.

Supported: revolute, continuous and prismatic joints on the path from the
URDF's root to the end-effector frame; fixed joints on that path are folded
into the transforms, and a massive link behind a fixed joint is lumped into
its parent.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from typing import NamedTuple

import numpy as np

from bilateral.models.robots.base import TRACEABLE_MODELS, RobotTerms

REVOLUTE, PRISMATIC = 0, 1


class ChainParams(NamedTuple):
    """Parameters of :func:`chain_terms`: one entry per moving joint (n of them)."""

    joint_types: tuple        #: REVOLUTE or PRISMATIC per joint (structure)
    task_axes: tuple          #: indices into (x, y, z) of the task coordinates (structure)
    origin_R: np.ndarray      #: (n, 3, 3) rotation parent link → joint frame at q = 0
    origin_p: np.ndarray      #: (n, 3) position of the joint frame in the parent link frame
    axis: np.ndarray          #: (n, 3) unit joint axis in the joint frame
    mass: np.ndarray          #: (n,) link masses
    com: np.ndarray           #: (n, 3) centre of mass in the link frame
    inertia: np.ndarray       #: (n, 3, 3) inertia about the centre of mass, link frame
    ee_p: np.ndarray          #: (3,) end-effector point in the frame of the last link
    gravity: np.ndarray       #: (3,) gravity vector, world frame

    @property
    def n(self) -> int:
        """Number of joints."""
        return len(self.joint_types)


def _cross(a, b):
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _rodrigues(a, q):
    c, s = np.cos(q), np.sin(q)
    K = np.array([[0.0 * q, -a[2], a[1]], [a[2], 0.0 * q, -a[0]], [-a[1], a[0], 0.0 * q]])
    return c * np.eye(3) + s * K + (1.0 - c) * np.outer(a, a)


def chain_terms(p: ChainParams, q, qd) -> RobotTerms:
    """M, C q̇, G, h, J, J̇ q̇, Ṁ q̇ of the chain at (q, q̇) (see the module docstring)."""
    n = len(p.joint_types)
    R, pos = np.eye(3), np.zeros(3)
    w = np.zeros(3)                       # angular velocity of the current link
    z, o, zd, od = [], [], [], []         # joint axes, origins and their rates
    links = []                            # (R, pos, ω) of each link
    for j in range(n):
        Rj = R @ p.origin_R[j]
        oj = pos + R @ p.origin_p[j]
        zj = Rj @ p.axis[j]
        # velocity of the joint origin, a point of the parent link
        vj = np.zeros(3)
        for k in range(j):
            vj = vj + (_cross(z[k], oj - o[k]) if p.joint_types[k] == REVOLUTE else z[k]) * qd[k]
        z.append(zj)
        o.append(oj)
        zd.append(_cross(w, zj))
        od.append(vj)
        if p.joint_types[j] == REVOLUTE:
            R, pos = Rj @ _rodrigues(p.axis[j], q[j]), oj
            w = w + zj * qd[j]
        else:
            R, pos = Rj, oj + zj * q[j]
        links.append((R, pos, w))

    def point_jacobians(x, i):
        """J_v of a point x fixed on link i, its time derivative, and the point's velocity."""
        cols = [(_cross(z[j], x - o[j]) if p.joint_types[j] == REVOLUTE else z[j]) if j <= i else np.zeros(3)
                for j in range(n)]
        xd = np.zeros(3)
        for j in range(i + 1):
            xd = xd + cols[j] * qd[j]
        dcols = [(_cross(zd[j], x - o[j]) + _cross(z[j], xd - od[j]) if p.joint_types[j] == REVOLUTE else zd[j])
                 if j <= i else np.zeros(3) for j in range(n)]
        return np.array(cols).T, np.array(dcols).T, xd

    M = np.zeros((n, n))
    Cqd, G, Mdqd = np.zeros(n), np.zeros(n), np.zeros(n)
    for i in range(n):
        R, pos, w_i = links[i]
        c = pos + R @ p.com[i]
        I = R @ p.inertia[i] @ R.T
        Jv, Jvd, v = point_jacobians(c, i)
        Jw = np.array([z[j] if (j <= i and p.joint_types[j] == REVOLUTE) else np.zeros(3) for j in range(n)]).T
        Jwd = np.array([zd[j] if (j <= i and p.joint_types[j] == REVOLUTE) else np.zeros(3) for j in range(n)]).T
        m = p.mass[i]
        a_v = Jvd @ qd                                  # J̇_v q̇
        a_w = Jwd @ qd                                  # J̇_ω q̇
        Iw = I @ w_i
        gyro = _cross(w_i, Iw)
        M = M + m * (Jv.T @ Jv) + Jw.T @ (I @ Jw)
        Cqd = Cqd + m * (Jv.T @ a_v) + Jw.T @ (I @ a_w + gyro)
        G = G - m * (Jv.T @ p.gravity)
        Mdqd = Mdqd + m * (Jvd.T @ v + Jv.T @ a_v) + Jwd.T @ Iw + Jw.T @ (gyro + I @ a_w)
    R, pos, _ = links[n - 1]
    xe = pos + R @ p.ee_p
    Je, Jed, _ = point_jacobians(xe, n - 1)
    ax = list(p.task_axes)
    return RobotTerms(M, Cqd, G, xe[ax], Je[ax], (Jed @ qd)[ax], Mdqd)


TRACEABLE_MODELS[ChainParams] = chain_terms


# -- reading URDF ------------------------------------------------------------------------

def _rpy(r, p_, y):
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p_), math.sin(p_), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def _origin(el):
    o = el.find("origin") if el is not None else None
    xyz = [float(v) for v in (o.get("xyz", "0 0 0") if o is not None else "0 0 0").split()]
    rpy = [float(v) for v in (o.get("rpy", "0 0 0") if o is not None else "0 0 0").split()]
    return _rpy(*rpy), np.array(xyz)


def _inertial(link):
    """(mass, com, inertia about the com) of a link in its own frame."""
    el = link.find("inertial")
    if el is None:
        return 0.0, np.zeros(3), np.zeros((3, 3))
    R, c = _origin(el)
    m = float(el.find("mass").get("value"))
    i = el.find("inertia")
    g = {k: float(i.get(k, 0.0)) for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
    Ic = np.array([[g["ixx"], g["ixy"], g["ixz"]], [g["ixy"], g["iyy"], g["iyz"]], [g["ixz"], g["iyz"], g["izz"]]])
    return m, c, R @ Ic @ R.T


def _lump(a, b):
    """Two rigid bodies (mass, com, inertia about com) in one frame, as one."""
    (ma, ca, Ia), (mb, cb, Ib) = a, b
    m = ma + mb
    if m == 0.0:
        return a
    c = (ma * ca + mb * cb) / m

    def shift(mass, r):
        return mass * (np.dot(r, r) * np.eye(3) - np.outer(r, r))
    return m, c, Ia + shift(ma, ca - c) + Ib + shift(mb, cb - c)


def chain_from_urdf(path, end_effector_frame: str, task_axes: str = "xyz", gravity=(0.0, 0.0, -9.81),
                    mass_scale: float = 1.0, payload_kg: float = 0.0) -> ChainParams:
    """The chain from the URDF's root to ``end_effector_frame`` (a link, or a joint's child link).

    ``mass_scale`` multiplies every link's mass and inertia; ``payload_kg`` is a
    point mass at the end effector (model error, as :class:`~bilateral.models.robots.urdf.URDFRobot` takes them).
    """
    root = ET.parse(path).getroot()
    links = {l.get("name"): l for l in root.findall("link")}
    joints = root.findall("joint")
    by_child = {j.find("child").get("link"): j for j in joints}
    by_joint = {j.get("name"): j for j in joints}
    target = end_effector_frame
    if target not in links:
        if target not in by_joint:
            raise ValueError(f"{path}: no link or joint named {end_effector_frame!r}")
        target = by_joint[target].find("child").get("link")
    path_joints = []
    link = target
    while link in by_child:
        j = by_child[link]
        path_joints.append(j)
        link = j.find("parent").get("link")
    path_joints.reverse()
    types, Rs, ps, axes, bodies = [], [], [], [], []
    R_acc, p_acc = np.eye(3), np.zeros(3)          # fixed transform since the last moving link
    for j in path_joints:
        kind = j.get("type")
        Rj, pj = _origin(j)
        R_new, p_new = R_acc @ Rj, p_acc + R_acc @ pj
        child = links[j.find("child").get("link")]
        if kind == "fixed":
            R_acc, p_acc = R_new, p_new
            if bodies:                              # a body behind a fixed joint moves with the last link
                m, c, I = _inertial(child)
                bodies[-1] = _lump(bodies[-1], (m, R_new @ c + p_new, R_new @ I @ R_new.T))
            continue
        if kind not in ("revolute", "continuous", "prismatic"):
            raise ValueError(f"{path}: joint {j.get('name')!r} of type {kind!r} is not supported")
        a = np.array([float(v) for v in (j.find("axis").get("xyz") if j.find("axis") is not None
                                           else "1 0 0").split()])
        types.append(PRISMATIC if kind == "prismatic" else REVOLUTE)
        Rs.append(R_new)
        ps.append(p_new)
        axes.append(a / np.linalg.norm(a))
        bodies.append(_inertial(child))
        R_acc, p_acc = np.eye(3), np.zeros(3)
    if not types:
        raise ValueError(f"{path}: no moving joint between the root and {end_effector_frame!r}")
    bodies = [(m * mass_scale, c, I * mass_scale) for m, c, I in bodies]
    if payload_kg > 0:
        bodies[-1] = _lump(bodies[-1], (float(payload_kg), p_acc.copy(), np.zeros((3, 3))))
    ix = tuple("xyz".index(c) for c in task_axes)
    return ChainParams(tuple(types), ix, np.array(Rs), np.array(ps), np.array(axes),
                       np.array([b[0] for b in bodies]), np.array([b[1] for b in bodies]),
                       np.array([b[2] for b in bodies]), p_acc.copy(), np.asarray(gravity, dtype=float))
