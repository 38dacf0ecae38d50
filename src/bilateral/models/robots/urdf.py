"""Generic serial-chain robots from URDF files, through Pinocchio (optional extra).

Install with ``pip install "bilateral[pinocchio]"`` (the ``pin`` package). The
model provides the :class:`~bilateral.models.robots.Robot` protocol:

- ``M``: CRBA (upper triangle filled in to a symmetric matrix);
- ``C q̇ + G``: the non-linear effects of RNEA, ``G``: generalised gravity;
- ``h``, ``J``, ``J̇ q̇``: position, frame Jacobian in the world-aligned frame
  (``LOCAL_WORLD_ALIGNED``) and the classical acceleration of the end-effector
  frame at zero joint acceleration, restricted to the task axes (``terms``
  computes it as J̇ q̇ from the time variation of the frame Jacobian, the same
  quantity);
- ``Ṁ q̇ = (C + Cᵀ) q̇`` with Pinocchio's Christoffel-consistent Coriolis matrix.

The task space is the end-effector position along ``task_axes``: ``"xyz"``
(r = 3) or two of them for a planar task (r = 2).
"""

from __future__ import annotations

import os
import sys
import tempfile
import threading
from contextlib import contextmanager
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from bilateral.models.robots.base import RobotTerms
from bilateral.models.settings import SettingError, setting

AXIS_INDEX = {"x": 0, "y": 1, "z": 2}
TASK_AXES = ("xy", "xz", "yz", "xyz")


@dataclass(frozen=True)
class URDFSettings:
    """Keys of a ``[master]`` / ``[slave]`` table with ``model = "urdf"``."""

    urdf: str = setting(text=True, doc="a URDF file (relative to the scenario file) or a shipped model's name")
    end_effector_frame: str = setting("ee", text=True, doc="a link or joint frame of the file: the task point")
    task_axes: str = setting("xyz", choices=TASK_AXES, doc="world axes of the task space (r = 2 or 3)")
    gravity_m_s2: tuple = setting((0.0, 0.0, -9.81), size=3, unit="m/s²", doc="gravity vector, world frame")
    mass_scale: float = setting(1.0, gt=0, doc="factor on every link's mass and inertia (model error: "
                                               "[<side>.controller_model])")
    payload_kg: float = setting(0.0, ge=0, unit="kg", doc="a point mass at the end-effector frame")


class MissingExtra(ImportError):
    """An optional dependency is missing; the message says which extra to install."""


def _pinocchio():
    try:
        import pinocchio
    except ImportError:
        raise MissingExtra("URDF robots need Pinocchio: pip install \"bilateral[pinocchio]\"") from None
    return pinocchio


def shipped_models() -> list[str]:
    """File names of the URDF models installed with the package."""
    return sorted(p.name for p in resources.files("bilateral.models.robots").joinpath("models").iterdir()
                  if p.name.endswith(".urdf"))


def resolve_urdf(name_or_path, base_dir=None) -> Path:
    """A shipped model's name (``"planar3link"`` or ``"planar3link.urdf"``) or a path (relative to ``base_dir``)."""
    p = Path(name_or_path)
    if not p.is_absolute() and base_dir is not None and (Path(base_dir) / p).exists():
        return Path(base_dir) / p
    if p.exists():
        return p
    fname = p.name if p.suffix == ".urdf" else p.name + ".urdf"
    if str(p.parent) in ("", ".") and fname in shipped_models():
        return Path(str(resources.files("bilateral.models.robots").joinpath("models", fname)))
    raise FileNotFoundError(f"no URDF file {str(name_or_path)!r} (shipped models: {', '.join(shipped_models())})")


_STDERR = threading.Lock()


@contextmanager
def _captured_stderr():
    """Collect what C/C++ code writes to file descriptor 2 during the block (a list of lines, filled at the end),
    instead of letting it reach the terminal.

    File descriptor 2 belongs to the process: captures are serialised by a lock
    (threads that parse URDF files at once take turns), and what other threads
    write to standard error during one (a few milliseconds) is captured too.
    """
    lines: list[str] = []
    with _STDERR:
        try:
            saved = os.dup(2)
        except OSError:                  # no file descriptor 2: nothing to capture
            yield lines
            return
        yield from _redirect_stderr(saved, lines)


def _redirect_stderr(saved: int, lines: list):
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        sys.stderr.flush()
        os.dup2(tmp.fileno(), 2)
        try:
            yield lines
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            lines.extend(tmp.read().decode(errors="replace").splitlines())


class URDFRobot:
    """A serial manipulator loaded from URDF, with an end-effector frame and task axes.

    Parameters
    ----------
    urdf : path of the URDF file (or the name of a shipped model).
    end_effector_frame : name of the frame (link or joint) whose origin is the end effector.
    task_axes : ``"xyz"`` (r = 3) or ``"xy"``, ``"xz"``, ``"yz"`` (r = 2), world axes.
    gravity_m_s2 : gravity vector in the world frame (default (0, 0, −9.81)).
    name : label used in messages and plots.

    Immutable after construction; the Pinocchio ``Data`` buffer is scratch space.
    """

    def __init__(self, urdf, end_effector_frame="ee", task_axes="xyz", gravity_m_s2=(0.0, 0.0, -9.81),
                 name=None, mass_scale=1.0, payload_kg=0.0):
        pin = _pinocchio()
        self._pin = pin
        path = resolve_urdf(urdf)
        self.urdf = str(path)
        with _captured_stderr() as said:      # the C++ parser writes its diagnostics to standard error
            try:
                model = pin.buildModelFromUrdf(str(path))
                err = None
            except Exception as e:    # Pinocchio raises bare exceptions for malformed files
                err = e
        if err is not None:
            detail = next((ln.strip() for ln in said if ln.strip()), "")
            raise ValueError(f"cannot read URDF {path}: {err}" + (f" (parser: {detail})" if detail else "")) from None
        if model.nq != model.nv:
            raise ValueError(f"{path.name}: only revolute/prismatic joints are supported (nq = {model.nq}, "
                             f"nv = {model.nv}; a 'continuous' joint has nq = 2)")
        if task_axes not in TASK_AXES:
            raise ValueError(f"task_axes must be one of {', '.join(TASK_AXES)} (got {task_axes!r})")
        if not model.existFrame(end_effector_frame):
            frames = [f.name for f in model.frames][1:]
            raise ValueError(f"{path.name}: no frame {end_effector_frame!r} (frames: {', '.join(frames)})")
        g = np.asarray(gravity_m_s2, dtype=float).reshape(-1)
        if g.size != 3 or not np.all(np.isfinite(g)):
            raise ValueError("gravity_m_s2 must be 3 finite numbers")
        model.gravity.linear = g
        if not (np.isfinite(mass_scale) and mass_scale > 0):
            raise ValueError(f"mass_scale must be > 0 (got {mass_scale})")
        if not (np.isfinite(payload_kg) and payload_kg >= 0):
            raise ValueError(f"payload_kg must be >= 0 (got {payload_kg})")
        for i in range(1, model.njoints):
            body = model.inertias[i]
            model.inertias[i] = pin.Inertia(body.mass * mass_scale, body.lever, body.inertia * mass_scale)
        if payload_kg > 0:                    # a point mass at the end effector, on the joint that carries it
            frame = model.frames[model.getFrameId(end_effector_frame)]
            joint = frame.parentJoint if hasattr(frame, "parentJoint") else frame.parent
            model.inertias[joint] = model.inertias[joint] + pin.Inertia(float(payload_kg), frame.placement.translation,
                                                                        np.zeros((3, 3)))
        self.mass_scale, self.payload_kg = float(mass_scale), float(payload_kg)
        masses = [model.inertias[i].mass for i in range(1, model.njoints)]
        if sum(masses) <= 0:
            raise ValueError(f"{path.name}: the moving links have no mass")
        self.model, self.data = model, model.createData()
        self.frame_id = model.getFrameId(end_effector_frame)
        self.end_effector_frame = end_effector_frame
        self.task_axes = task_axes
        self.axes = np.array([AXIS_INDEX[a] for a in task_axes])
        self.gravity_m_s2 = g
        self.name = name or model.name
        self._rf = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        self._zero = np.zeros(model.nv)
        self._lower = np.tril_indices(model.nv, -1)

    settings = URDFSettings

    @classmethod
    def from_settings(cls, name, base_dir, urdf, end_effector_frame, task_axes, gravity_m_s2, mass_scale=1.0,
                      payload_kg=0.0):
        """The robot of a scenario table (:class:`URDFSettings`)."""
        try:
            path = resolve_urdf(urdf, base_dir)
        except FileNotFoundError as err:
            raise SettingError("urdf", str(err)) from None
        return cls(path, end_effector_frame, task_axes, gravity_m_s2, name=name, mass_scale=mass_scale,
                   payload_kg=payload_kg)

    def __repr__(self):
        return (f"URDFRobot({Path(self.urdf).name!r}, end_effector_frame={self.end_effector_frame!r}, "
                f"task_axes={self.task_axes!r}, n={self.n})")

    @property
    def n(self) -> int:
        return self.model.nv

    def traceable_model(self):
        """The same chain as parameters of :func:`~bilateral.models.robots.chain.chain_terms` (numpy, traceable)."""
        params = self.__dict__.get("_chain")
        if params is None:
            from bilateral.models.robots.chain import chain_from_urdf
            params = chain_from_urdf(self.urdf, self.end_effector_frame, self.task_axes, self.gravity_m_s2,
                                     self.mass_scale, self.payload_kg)
            self.__dict__["_chain"] = params
        return params

    @property
    def r(self) -> int:
        return self.axes.size

    @property
    def joint_names(self) -> list[str]:
        return list(self.model.names)[1:]

    # -- protocol -----------------------------------------------------------------

    def M(self, q):
        """Joint-space inertia (CRBA)."""
        M = self._pin.crba(self.model, self.data, np.asarray(q, float))
        return np.triu(M) + np.triu(M, 1).T

    def G(self, q):
        """Generalised gravity."""
        return self._pin.computeGeneralizedGravity(self.model, self.data, np.asarray(q, float)).copy()

    def Cqd(self, q, qd):
        """C(q, q̇) q̇ = RNEA non-linear effects − G."""
        q, qd = np.asarray(q, float), np.asarray(qd, float)
        return (self._pin.nonLinearEffects(self.model, self.data, q, qd).copy() - self.G(q))

    def C(self, q, qd):
        """Christoffel-consistent Coriolis matrix (Ṁ − 2C skew-symmetric)."""
        return self._pin.computeCoriolisMatrix(self.model, self.data, np.asarray(q, float),
                                               np.asarray(qd, float)).copy()

    def h(self, q):
        pin = self._pin
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, float))
        return self.data.oMf[self.frame_id].translation[self.axes].copy()

    def joint_positions(self, q):
        """The origin of every joint in the base frame, then the end-effector frame's, (k, 3): the chain as
        drawn (its links as straight segments between joints)."""
        pin = self._pin
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, float))
        pts = [np.zeros(3)] + [np.asarray(self.data.oMi[i].translation, float) for i in range(1, self.model.njoints)]
        return np.array(pts + [np.asarray(self.data.oMf[self.frame_id].translation, float)])

    def J(self, q):
        pin = self._pin
        Jf = pin.computeFrameJacobian(self.model, self.data, np.asarray(q, float), self.frame_id, self._rf)
        return Jf[self.axes].copy()

    def Jdqd(self, q, qd):
        pin = self._pin
        pin.forwardKinematics(self.model, self.data, np.asarray(q, float), np.asarray(qd, float), self._zero)
        acc = pin.getFrameClassicalAcceleration(self.model, self.data, self.frame_id, self._rf)
        return np.asarray(acc.linear)[self.axes].copy()

    def Mdqd(self, q, qd):
        qd = np.asarray(qd, float)
        C = self.C(q, qd)
        return (C + C.T) @ qd

    def terms(self, q, qd):
        """All model terms at (q, q̇) in six Pinocchio calls (this runs at every evaluation)."""
        pin, model, data, fid, rf = self._pin, self.model, self.data, self.frame_id, self._rf
        q, qd = np.asarray(q, float), np.asarray(qd, float)
        pin.computeAllTerms(model, data, q, qd)     # kinematics, M (upper triangle), nle, g, joint Jacobians
        M = data.M.copy()
        M[self._lower] = M.T[self._lower]
        G = data.g.copy()
        Cqd = data.nle - G
        pin.updateFramePlacement(model, data, fid)
        x = data.oMf[fid].translation[self.axes]
        J = pin.getFrameJacobian(model, data, fid, rf)[self.axes]
        pin.computeJointJacobiansTimeVariation(model, data, q, qd)
        Jdqd = pin.getFrameJacobianTimeVariation(model, data, fid, rf)[self.axes] @ qd   # = classical acc. at q̈ = 0
        C = pin.computeCoriolisMatrix(model, data, q, qd)
        Mdqd = C @ qd + qd @ C                          # (C + Cᵀ) q̇ = Ṁ q̇
        return RobotTerms(M, Cqd, G, x, J, Jdqd, Mdqd)

    def kinetic_energy(self, q, qd):
        return 0.5 * float(qd @ self.M(q) @ qd)

    def potential_energy(self, q):
        return float(self._pin.computePotentialEnergy(self.model, self.data, np.asarray(q, float)))
