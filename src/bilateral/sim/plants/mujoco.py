"""MuJoCo as the plant of one robot (optional extra ``bilateral[mujoco]``).

:class:`MujocoPlant` is one robot of the project simulated by MuJoCo instead of
the project's own integration of eq. (1). The simulator steps two of them in
sampled mode (``simulation.plant = "mujoco"``) and a site's MuJoCo device steps
one (:mod:`bilateral.realtime.mujoco_device`). Its environment is either or both of

- the contact of eq. (3), ``f = f^r − (B ẋ + K (x − x⁰))`` (the operator on a
  master, the environment on a slave): one MuJoCo ``<general>`` actuator per task
  axis on the end-effector site, measured from a world site at the rest point x⁰
  (``refsite``), with gain ``−σ`` on ``ctrl = f^r(t)`` and the affine bias
  ``σ (K·length + B·velocity)``: the generalised force ``−σ Jᵀ f`` of eq. (1),
  evaluated by MuJoCo at every stage of its integrator (``f^r`` held at each
  step's middle). :func:`robot_plant` builds it from a system's robot
  (``simulation.plant = "mujoco"``);
- an :class:`Obstacle` (a wall or a box) that the end effector touches through
  MuJoCo's soft contact, with parameters chosen so that, in contact, it acts as
  the spring-damper of eq. (3) (a unilateral one: it only pushes).

The model (:func:`mujoco_xml`)
    - :class:`~bilateral.models.robots.planar2link.Planar2Link`: MJCF written from
      its masses and lengths: hinge joints about z, point masses at the link ends
      (explicit inertials of negligible rotational inertia, 1e-12 kg·m²), gravity
      ``(0, −g, 0)``;
    - :class:`~bilateral.models.robots.urdf.URDFRobot`: its URDF file read by
      MuJoCo's own URDF parser (an independent reading of the file from
      Pinocchio's), static bodies kept (not fused), the URDF's geometry dropped,
      masses scaled by ``mass_scale``, ``payload_kg`` added at the end effector,
      gravity the robot's ``gravity_m_s2``.

    In both: no joint damping (but the plant's viscous friction, when given),
    armature, friction loss or springs, joint limits
    and actuator force limits disabled (the actuators' model enforces torque limits,
    :mod:`bilateral.models.chain`), inertia from the explicit
    inertials only (never from geoms), an end-effector site ``ee`` at the robot's
    task point, and no collision except the probe–obstacle pair.

Applied torque
    ``data.qfrc_applied = τ − d(t)``: the torque held over the step (:meth:`MujocoPlant.advance`)
    minus the disturbance of eq. (1) (it enters (1) on the left, ``… + d = τ``),
    written straight into the joints' generalised forces (no actuator model, no
    gains; MuJoCo's actuators are eq. (3) only). ``d`` is evaluated at the middle
    of each MuJoCo step. Joint friction, when given: the viscous part is MuJoCo's
    joint damping, the smooth Coulomb part is subtracted from ``qfrc_applied``,
    held over each step.

Contact sign
    The project writes the contact in eq. (1) as ``M q̈ + C q̇ + G + d + σ Jᵀ f = τ``
    (:data:`bilateral.models.interaction.CONTACT_SIGNS`): the generalised force the
    contact exerts on the joints is ``−σ Jᵀ f``. MuJoCo computes the physical force
    ``F`` the obstacle exerts on the robot, whose generalised force is ``Jᵀ F``;
    the device therefore reports ``f = −σ F`` in the task axes: for σ = +1 (the
    paper) the force the robot applies to the environment, for σ = −1 (``"applied"``)
    the force applied to the robot. Either way ``−σ Jᵀ f`` is exactly MuJoCo's
    ``qfrc_constraint`` (with a frictionless contact whose line of action passes
    through the end-effector point, and a task space holding every axis the force
    has). The eq. (3) actuators produce ``−σ Jᵀ f`` by construction
    (``qfrc_actuator``); the reading is the sum of both forces.

    A physical wall always pushes the robot out; eq. (3) read with σ = +1 pushes
    it in (a negative spring and damper, NOTES item 3). So with σ = +1 the wall's
    reported ``f`` points into the wall, ``+K_e p`` along its inward normal, where
    eq. (3)'s ``−K (x − x⁰)`` would give the opposite sign; with σ = −1 the two agree.

MuJoCo and the project's integrator
    With ``integrator="RK4"`` (the default) and a 1e-4 s step, a free swing of the
    paper's arms over 1 s agrees with an independent DOP853 integration of
    eq. (1) to 5e-12 rad; MuJoCo's default (semi-implicit) Euler at the same step
    is first order and agrees only to 3e-4 rad. A site of the paper on MuJoCo
    (:func:`~bilateral.realtime.mujoco_device.mujoco_device`) follows the project's plant
    to 6e-7 rad over 0.3 s under the same feedback law, most of it the latter's
    RK4 at 1e-3 s (``tests/test_mujoco.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple
from xml.sax.saxutils import quoteattr

import numpy as np

from bilateral.models.actuators import friction_torque
from bilateral.models.settings import setting
from bilateral.models.signals import Piecewise

#: rotational inertia (kg·m², each principal axis) given to point masses: MuJoCo refuses moving bodies without any
TINY_INERTIA = 1e-12

INTEGRATOR_NAMES = ("RK4", "Euler", "implicit", "implicitfast")

_MISSING = "MuJoCo as the plant needs MuJoCo: pip install 'bilateral[mujoco]'"


def _mujoco():
    try:
        import mujoco
    except ImportError:
        raise ImportError(_MISSING) from None
    return mujoco


# -- the obstacle --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Obstacle:
    """The environment of a :class:`MujocoPlant`: a wall or a box the end effector touches.

    Geometry
        ``kind="wall"``: the plane ``x[axis] = position_m`` of the task space (``axis``
        indexes the robot's task axes: 0 is x for a planar arm), solid on one side;
        ``normal`` (+1 or −1) is the direction, along that axis, of the free side.
        ``kind="box"``: the box of centre ``centre_m`` and half sizes ``half_sizes_m``
        (world frame, 3 values each).

        The end effector carries a sphere of radius ``probe_radius_m`` (the
        probe); the obstacle's geometry is moved in by that radius (the wall
        shifted, the box shrunk), so that contact begins when the end-effector
        *point* reaches the given face. The penetration is then the distance the
        end-effector point has gone past the face. The contact is frictionless
        (``condim = 1``), as eq. (3).

    Contact parameters (MuJoCo's soft contact)
        MuJoCo treats a contact as a soft constraint on its distance ``r`` (< 0 in
        penetration) and normal speed ``v``. ``solref`` sets the *reference
        acceleration* ``a_ref = −b v − k·d·r``: either ``(timeconst, dampratio)``
        (positive values: a mass-normalised spring, ``b = 2/(dmax·timeconst)``,
        ``k = 1/(dmax²·timeconst²·dampratio²)``) or, the *direct* form,
        ``(−stiffness, −damping)`` (``k = stiffness/dmax²``, ``b = damping/dmax``).
        ``solimp = (dmin, dmax, width, midpoint, power)`` is the impedance
        ``d(r) ∈ (0, 1)``, rising from ``dmin`` at zero penetration to ``dmax`` at a
        penetration of ``width`` (a sigmoid with that midpoint and power). The
        solver gives the contact a regulariser ``R = (1 − d)/d · A₀``, where ``A₀`` is
        MuJoCo's fixed approximation of the inverse effective mass (``efc_diagA``,
        from the probe body's ``body_invweight0``: a constant of the model, as long
        as the ``diagexact`` flag stays off), and the normal force is
        ``f_n = (a_ref − a)/R`` with ``a = n·(J q̈)`` the constraint's acceleration.

        With ``dmin = dmax = d`` and the direct form ``(−s, −c)`` this is
        ``f_n = (s·p + c·ṗ)/((1 − d) A₀) + d/((1 − d) A₀) · n·(J q̈)`` for a
        penetration ``p = −r``: a spring-damper of stiffness ``s/((1 − d) A₀)`` N/m and
        damping ``c/((1 − d) A₀)`` N·s/m, plus an added inertia ``μ = d/((1 − d) A₀)`` kg
        along the normal (the tests check this identity to 1e-12 N). The defaults
        (``solref=None``, ``solimp=None``) therefore take ``d = impedance`` (1e-3)
        and ``solref = (−K_e (1 − d) A₀, −B_e (1 − d) A₀)``, with ``A₀`` read from the
        compiled model: the wall is eq. (3)'s spring-damper, ``f_n = K_e p + B_e ṗ``
        (exact at rest, ``stiffness_N_m`` and ``damping_Ns_m`` being eq. (3)'s K_e and
        B_e), up to the added inertia ``μ``, about 0.1 % of ``1/A₀`` (7 g on the paper's
        slave). A smaller ``d`` would shrink it further, to MuJoCo's floor of 1e-4.
        (With the ``"discrete"`` integrator MuJoCo rescales ``R`` by the step: it is not
        offered here.)

        Why not ``solref = (−K_e, −B_e)`` with ``d`` close to 1: MuJoCo's reference
        acceleration is mass-normalised, so these numbers are not N/m and N·s/m
        but 1/s² and 1/s, and a ``d`` near 1 makes the contact nearly rigid: its
        static stiffness ``K_e/((1 − d) A₀)`` is then about 100 K_e × the effective
        mass (d = 0.99), several hundred times eq. (3)'s for the paper's slave, and
        its added inertia ``d/(1 − d)`` ≈ 99 effective masses.

        Explicit ``solref``/``solimp`` (MuJoCo's raw values) override all of this (an
        explicit ``solimp`` alone must keep ``dmin = dmax``: the default ``solref`` is
        then computed with that ``d``).
    """

    kind: str = "wall"
    axis: int = 0
    position_m: float = 0.0
    normal: float = -1.0
    centre_m: tuple | None = None
    half_sizes_m: tuple | None = None
    stiffness_N_m: float = 1000.0
    damping_Ns_m: float = 50.0
    impedance: float = 1e-3
    probe_radius_m: float = 0.01
    solref: tuple | None = None
    solimp: tuple | None = None

    def __post_init__(self):
        if self.kind not in ("wall", "box"):
            raise ValueError(f"obstacle: kind must be 'wall' or 'box' (got {self.kind!r})")
        if self.kind == "wall":
            if self.normal not in (1, -1, 1.0, -1.0):
                raise ValueError(f"obstacle: normal must be +1 or -1 (got {self.normal})")
            if not math.isfinite(self.position_m):
                raise ValueError("obstacle: position_m must be finite")
        else:
            for key in ("centre_m", "half_sizes_m"):
                v = getattr(self, key)
                if v is None or len(v) != 3 or not all(math.isfinite(x) for x in v):
                    raise ValueError(f"obstacle: a box needs {key} as 3 finite numbers (world frame)")
                object.__setattr__(self, key, tuple(float(x) for x in v))
            if min(self.half_sizes_m) <= self.probe_radius_m:
                raise ValueError("obstacle: a box's half sizes must exceed probe_radius_m")
        for key in ("stiffness_N_m", "damping_Ns_m", "probe_radius_m"):
            v = float(getattr(self, key))
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"obstacle: {key} must be > 0 (got {v})")
        if not (1e-4 <= self.impedance <= 0.9999):
            raise ValueError(f"obstacle: impedance must be within [1e-4, 0.9999] (MuJoCo's range; got {self.impedance})")
        if self.solref is not None and len(self.solref) != 2:
            raise ValueError("obstacle: solref must hold 2 numbers")
        if self.solimp is not None and len(self.solimp) != 5:
            raise ValueError("obstacle: solimp must hold 5 numbers")
        if self.solref is None and self.solimp is not None and self.solimp[0] != self.solimp[1]:
            raise ValueError("obstacle: the default solref needs a constant impedance (solimp with dmin = dmax); "
                             "give solref too")

    @classmethod
    def wall(cls, axis: int, position_m: float, normal: float = -1.0, **kw) -> Obstacle:
        """The wall ``x[axis] = position_m`` with its free side towards ``normal`` (see the class docstring)."""
        return cls("wall", axis, position_m, normal, **kw)

    @classmethod
    def box(cls, centre_m, half_sizes_m, **kw) -> Obstacle:
        """The box of centre ``centre_m`` and half sizes ``half_sizes_m`` (world frame, m)."""
        return cls("box", centre_m=tuple(centre_m), half_sizes_m=tuple(half_sizes_m), **kw)

    def default_solref(self, inv_mass: float) -> tuple:
        """The direct-form solref that makes the contact eq. (3)'s spring-damper, given MuJoCo's ``A₀`` (1/kg)."""
        d = self.impedance if self.solimp is None else float(self.solimp[0])
        s = (1.0 - d) * inv_mass
        return (-self.stiffness_N_m * s, -self.damping_Ns_m * s)

    def default_solimp(self) -> tuple:
        """Constant impedance ``d``: ``dmin = dmax = impedance`` (width, midpoint and power then play no part)."""
        return (self.impedance, self.impedance, 0.001, 0.5, 2.0)


# -- the model -----------------------------------------------------------------------------------------------------


def _task_axes(robot) -> np.ndarray:
    """World axes (0, 1, 2 for x, y, z) of the robot's task space."""
    axes = getattr(robot, "axes", None)
    return np.array([0, 1]) if axes is None else np.asarray(axes, dtype=int)


def _is_urdf(robot) -> bool:
    return hasattr(robot, "urdf") and hasattr(robot, "end_effector_frame")


def _planar2link_mjcf(robot) -> str:
    """MJCF of a :class:`Planar2Link` (full precision: ``repr`` of every number)."""
    (m1, m2), (l1, l2), g = robot.masses_kg, robot.lengths_m, robot.gravity_m_s2
    ti = f"{TINY_INERTIA!r} {TINY_INERTIA!r} {TINY_INERTIA!r}"
    look = 'contype="0" conaffinity="0" group="1"'
    return f"""<mujoco model={quoteattr(str(robot.name))}>
  <compiler angle="radian" inertiafromgeom="false"/>
  <option gravity="0 {-g!r} 0"/>
  <worldbody>
    <body name="link1">
      <joint name="joint1" type="hinge" axis="0 0 1" limited="false"/>
      <inertial pos="{l1!r} 0 0" mass="{m1!r}" diaginertia="{ti}"/>
      <geom type="capsule" fromto="0 0 0 {l1!r} 0 0" size="{0.02 * l1!r}" {look}/>
      <geom type="sphere" pos="{l1!r} 0 0" size="{0.05 * l1!r}" {look}/>
      <body name="link2" pos="{l1!r} 0 0">
        <joint name="joint2" type="hinge" axis="0 0 1" limited="false"/>
        <inertial pos="{l2!r} 0 0" mass="{m2!r}" diaginertia="{ti}"/>
        <geom type="capsule" fromto="0 0 0 {l2!r} 0 0" size="{0.02 * l2!r}" {look}/>
        <geom type="sphere" pos="{l2!r} 0 0" size="{0.05 * l2!r}" {look}/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


class _Layout(NamedTuple):
    """Where the robot's parts are in the compiled model."""

    joints: list      # MuJoCo joint names, in the robot's joint order
    ee_body: str      # the body that carries the end effector
    ee_pos: np.ndarray  # the end effector in that body's frame


def _urdf_spec(mujoco, robot):
    """A URDFRobot's file read by MuJoCo, edited to the robot's masses, payload and gravity."""
    spec = mujoco.MjSpec.from_file(str(robot.urdf))
    spec.compiler.fusestatic = False
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    for geom in list(spec.geoms):
        spec.delete(geom)
    for mesh in list(spec.meshes):
        spec.delete(mesh)
    scale = float(getattr(robot, "mass_scale", 1.0))
    if scale != 1.0:
        for body in spec.bodies:
            body.mass = body.mass * scale
            body.inertia = np.asarray(body.inertia) * scale
            full = np.asarray(body.fullinertia)
            if np.all(np.isfinite(full)):
                body.fullinertia = full * scale
    pmodel = robot.model
    frame = pmodel.frames[robot.frame_id]
    joint = frame.parentJoint if hasattr(frame, "parentJoint") else frame.parent
    if joint == 0:
        raise ValueError(f"{robot.name}: the end-effector frame is fixed to the base")
    jname = pmodel.names[joint]
    ee_body = spec.joint(jname).parent.name
    ee_pos = np.array(frame.placement.translation, dtype=float)
    payload = float(getattr(robot, "payload_kg", 0.0))
    if payload > 0:
        spec.body(ee_body).add_body(name="payload", pos=ee_pos, mass=payload, ipos=[0.0, 0.0, 0.0],
                                    inertia=[TINY_INERTIA] * 3, explicitinertial=True)
    spec.option.gravity = np.asarray(robot.gravity_m_s2, dtype=float)
    return spec, _Layout(list(robot.joint_names), ee_body, ee_pos)


def _planar_spec(mujoco, robot):
    spec = mujoco.MjSpec.from_string(_planar2link_mjcf(robot))
    return spec, _Layout(["joint1", "joint2"], "link2", np.array([robot.lengths_m[1], 0.0, 0.0]))


def _integrator(mujoco, name: str):
    for key in INTEGRATOR_NAMES:
        if key.lower() == str(name).lower():
            return getattr(mujoco.mjtIntegrator, "mjINT_" + key.upper())
    raise ValueError(f"integrator must be one of {', '.join(INTEGRATOR_NAMES)} (got {name!r})")


def _build(robot, timestep_s, obstacle, integrator, *, spring=None, sigma=1.0, viscous=None):
    """(spec, compiled model, layout) of the robot, its probe and obstacle, its eq. (3) contact and joint damping.

    ``spring``: ``(contact, anchor)``, a :class:`~bilateral.models.interaction.Contact` and its rest point
    (task axes), or None. ``viscous``: the joints' viscous friction b (N·m·s/rad), or None.
    """
    mujoco = _mujoco()
    if not (math.isfinite(timestep_s) and timestep_s > 0):
        raise ValueError(f"timestep_s must be > 0 (got {timestep_s})")
    if _is_urdf(robot):
        spec, lay = _urdf_spec(mujoco, robot)
    elif hasattr(robot, "masses_kg") and hasattr(robot, "lengths_m") and robot.n == 2:
        spec, lay = _planar_spec(mujoco, robot)
    else:
        raise TypeError(f"no MuJoCo model for {type(robot).__name__} (a Planar2Link or a URDFRobot)")
    spec.compiler.boundinertia = TINY_INERTIA
    spec.option.timestep = float(timestep_s)
    spec.option.integrator = _integrator(mujoco, integrator)
    for j in spec.joints:
        j.limited = mujoco.mjtLimited.mjLIMITED_FALSE
        j.actfrclimited = mujoco.mjtLimited.mjLIMITED_FALSE
        j.damping = np.zeros_like(np.asarray(j.damping))
        j.stiffness = np.zeros_like(np.asarray(j.stiffness))
        j.armature = 0.0
        j.frictionloss = 0.0
    if viscous is not None:
        for name, b in zip(lay.joints, np.broadcast_to(np.asarray(viscous, dtype=float), (len(lay.joints),))):
            damping = np.zeros_like(np.asarray(spec.joint(name).damping))
            damping[0] = b
            spec.joint(name).damping = damping
    for g in spec.geoms:
        g.contype, g.conaffinity = 0, 0
    body = spec.body(lay.ee_body)
    body.add_site(name="ee", pos=lay.ee_pos, size=[0.01, 0.01, 0.01])
    if obstacle is not None:
        _add_obstacle(mujoco, spec, robot, body, lay, obstacle)
    if spring is not None:
        _add_spring(mujoco, spec, robot, spring, sigma)
    model = spec.compile()
    if obstacle is not None and obstacle.solref is None:
        # A₀ of the probe–world contact: the translational invweight0 of the probe's body (the world's is 0)
        inv_mass = float(model.body_invweight0[model.body(lay.ee_body).id, 0])
        spec.pair("contact").solref = obstacle.default_solref(inv_mass)
        model = spec.compile()
    return spec, model, lay


def _add_spring(mujoco, spec, robot, spring, sigma):
    """Eq. (3) as one actuator per task axis: force on the robot ``−σ (u − B ẋ − K (x − x⁰))`` with ``u = f^r``."""
    contact, anchor = spring
    axes = _task_axes(robot)
    pos = np.zeros(3)
    pos[axes] = np.asarray(anchor, dtype=float)
    spec.worldbody.add_site(name="anchor", pos=pos, size=[0.01, 0.01, 0.01])
    k, b = float(contact.stiffness_N_m), float(contact.damping_Ns_m)
    for ax in axes:
        gear = np.zeros(6)
        gear[ax] = 1.0
        act = spec.add_actuator(name="contact_" + "xyz"[ax], trntype=mujoco.mjtTrn.mjTRN_SITE, target="ee",
                                refsite="anchor", gear=gear, gaintype=mujoco.mjtGain.mjGAIN_FIXED,
                                biastype=mujoco.mjtBias.mjBIAS_AFFINE)
        act.gainprm[0] = -sigma
        act.biasprm[:3] = [0.0, sigma * k, sigma * b]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_FALSE


def _add_obstacle(mujoco, spec, robot, body, lay, obs):
    r = obs.probe_radius_m
    body.add_geom(name="probe", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[r, 0, 0], pos=lay.ee_pos,
                  contype=0, conaffinity=0, condim=1, rgba=[0.9, 0.3, 0.2, 1])
    if obs.kind == "wall":
        axes = _task_axes(robot)
        if not 0 <= obs.axis < axes.size:
            raise ValueError(f"obstacle: axis must index the task axes (0 to {axes.size - 1}; got {obs.axis})")
        e = np.zeros(3)
        e[axes[obs.axis]] = 1.0
        n = float(obs.normal) * e                                # towards the free side
        spec.worldbody.add_geom(name="obstacle", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 1],
                                pos=(obs.position_m - float(obs.normal) * r) * e, zaxis=n,
                                contype=0, conaffinity=0, condim=1, rgba=[0.5, 0.5, 0.6, 0.5])
    else:
        spec.worldbody.add_geom(name="obstacle", type=mujoco.mjtGeom.mjGEOM_BOX, pos=list(obs.centre_m),
                                size=[h - r for h in obs.half_sizes_m], contype=0, conaffinity=0, condim=1,
                                rgba=[0.5, 0.5, 0.6, 0.5])
    solimp = obs.solimp if obs.solimp is not None else obs.default_solimp()
    solref = obs.solref if obs.solref is not None else (-obs.stiffness_N_m, -obs.damping_Ns_m)   # set after compiling
    spec.add_pair(name="contact", geomname1="obstacle", geomname2="probe", condim=1, solref=list(solref),
                  solimp=list(solimp), margin=0.0, gap=0.0)


def mujoco_xml(robot, *, timestep_s: float = 1e-4, obstacle: Obstacle | None = None, integrator: str = "RK4",
               contact=None, anchor_m=None, sigma: float = 1.0) -> str:
    """MJCF of the robot (module docstring), with an end-effector site ``ee`` and, if given, the obstacle
    and the eq. (3) ``contact`` (a :class:`~bilateral.models.interaction.Contact`) resting at ``anchor_m``.

    The obstacle's contact is an explicit ``<pair>`` obstacle–probe carrying its
    ``solref``/``solimp`` exactly; every geom has ``contype = conaffinity = 0`` (no
    other collision). Eq. (3) is one ``<general>`` actuator per task axis.

    MuJoCo's XML writer prints six significant digits: a model reloaded from this
    text differs from the robot by about 1e-6 (relative) where its numbers need
    more. :class:`MujocoPlant` compiles the model itself, at full precision.
    """
    spring = None if contact is None else (contact, np.asarray(anchor_m, dtype=float))
    return _build(robot, timestep_s, obstacle, integrator, spring=spring, sigma=sigma)[0].to_xml()


# -- the plant -----------------------------------------------------------------------------------------------------


def _constant(p: Piecewise | None) -> bool:
    return p is None or (not np.any(p.amplitude) and p.breakpoints.size == 0)


def mujoco_timestep(rate_hz: float, max_step_s: float = 1e-4) -> float:
    """The largest step of at most ``max_step_s`` that divides the loop's period into whole steps."""
    return 1.0 / (rate_hz * math.ceil(1.0 / (rate_hz * max_step_s) - 1e-9))


@dataclass(frozen=True)
class MujocoSettings:
    """Keys of a scenario's ``[mujoco]`` table (``simulation.plant = "mujoco"``)."""

    timestep_s: float = setting(1e-4, gt=0, unit="s", doc="MuJoCo's largest step (rounded down to divide the tick)")
    integrator: str = setting("RK4", choices=INTEGRATOR_NAMES, doc="MuJoCo's integrator")
    environment: str = setting("contact", choices=("contact", "wall"),
                               doc="the slave's environment: eq. (3) (MuJoCo actuators) or a wall it touches "
                                   "(MuJoCo contact with the stiffness and damping of [environment])")
    wall_axis: int = setting(0, ge=0, whole=True, doc="the wall: the task axis it is normal to (0: x; below r)")
    wall_offset_m: float = setting(0.0, unit="m",
                                   doc="the wall: its face's distance from the slave's initial end effector along the axis")
    wall_normal: float = setting(-1.0, doc="the wall: the direction (+1 or −1 along the axis) of its free side")
    impedance: float = setting(1e-3, gt=0, doc="the wall: MuJoCo's constant impedance d (solimp = (d, d, …))")


class MujocoPlant:
    """One robot's physics on MuJoCo (module docstring): stepped to a time under a held torque.

    Parameters
    ----------
    robot : a :class:`~bilateral.models.robots.planar2link.Planar2Link` or a
        :class:`~bilateral.models.robots.urdf.URDFRobot`.
    q0, qd0 : initial joint angles (rad) and speeds (rad/s, default zero).
    timestep_s : MuJoCo's step.
    obstacle : a wall or a box (:class:`Obstacle`; None: none).
    disturbance : a :class:`~bilateral.models.signals.Piecewise` of n components,
        the d(t) of eq. (1) (N·m; None: none).
    sigma : σ of eq. (1), the sign of the reported force (module docstring).
    integrator : MuJoCo's integrator, one of :data:`INTEGRATOR_NAMES`.
    contact, anchor_m : the contact of eq. (3) (a :class:`~bilateral.models.interaction.Contact`:
        the operator on a master, the environment on a slave) and its rest point
        x⁰ (task axes; default: the contact's anchor for the initial pose).
    friction : the plant's :class:`~bilateral.models.actuators.JointFriction`: the viscous
        part is MuJoCo's joint damping (exact); the smooth Coulomb part is a
        generalised force held over each step at its start (first order in the step).
    """

    def __init__(self, robot, *, q0, qd0=None, timestep_s: float = 1e-4, obstacle: Obstacle | None = None,
                 disturbance: Piecewise | None = None, sigma: float = 1.0, integrator: str = "RK4", contact=None,
                 anchor_m=None, friction=None):
        self._mj = _mujoco()
        if sigma not in (1, -1, 1.0, -1.0):
            raise ValueError(f"sigma must be +1 or -1 (got {sigma})")
        self.robot, self.obstacle, self.contact = robot, obstacle, contact
        self.n, self.r = int(robot.n), int(robot.r)
        self.sigma = float(sigma)
        self.timestep_s = float(timestep_s)
        q0 = np.asarray(q0, dtype=float).reshape(self.n)
        qd0 = np.zeros(self.n) if qd0 is None else np.asarray(qd0, dtype=float).reshape(self.n)
        spring = None
        if contact is not None:
            anchor = contact.anchor_point(robot.h(q0)) if anchor_m is None else np.asarray(anchor_m, dtype=float)
            self.anchor_m = np.asarray(anchor, dtype=float).reshape(self.r)
            spring = (contact, self.anchor_m)
        viscous = None if friction is None else friction.viscous
        self._coulomb = None if friction is None or friction.coulomb is None else friction._replace(viscous=None)
        self.spec, self.model, self._layout = _build(robot, self.timestep_s, obstacle, integrator, spring=spring,
                                                     sigma=self.sigma, viscous=viscous)
        self.data = self._mj.MjData(self.model)
        m = self.model
        if m.nq != self.n or m.nv != self.n:
            raise ValueError(f"{getattr(robot, 'name', 'robot')}: MuJoCo's model has nq = {m.nq}, nv = {m.nv} "
                             f"(the robot has n = {self.n})")
        ids = [m.joint(name).id for name in self._layout.joints]
        self._qadr = np.array([m.jnt_qposadr[i] for i in ids])
        self._dadr = np.array([m.jnt_dofadr[i] for i in ids])
        self._axes = _task_axes(robot)
        self._site = m.site("ee").id
        self._probe = m.geom("probe").id if obstacle is not None else -1
        self._act = np.array([m.actuator("contact_" + "xyz"[ax]).id for ax in self._axes]) if spring else None
        self.data.qpos[self._qadr] = q0
        self.data.qvel[self._dadr] = qd0
        if disturbance is not None and disturbance.size != self.n:
            raise ValueError(f"disturbance must have {self.n} components (got {disturbance.size})")
        if contact is not None and contact.exogenous_force.size != self.r:
            raise ValueError(f"the contact's exogenous force must have {self.r} components")
        self.disturbance = disturbance
        self.fr = None if contact is None else contact.exogenous_force
        self._per_step = self._coulomb is not None or not (_constant(disturbance) and _constant(self.fr))
        self.applied = np.zeros(self.n)
        self._steps = 0
        self.forward()

    @property
    def time_s(self) -> float:
        """MuJoCo's time: a whole number of steps."""
        return self._steps * self.timestep_s

    def _set_inputs(self, t: float) -> None:
        """``qfrc_applied = τ − d(t) − τ_c(q̇)`` (τ_c: the Coulomb friction) and ``ctrl = f^r(t)``, held from now."""
        d = self.data
        qfrc = self.applied.copy()
        if self.disturbance is not None:
            qfrc = qfrc - self.disturbance.value(t)
        if self._coulomb is not None:
            qfrc = qfrc - friction_torque(self._coulomb, d.qvel[self._dadr])
        d.qfrc_applied[:] = 0.0
        d.qfrc_applied[self._dadr] = qfrc
        if self._act is not None:
            d.ctrl[self._act] = self.fr.value(t)

    def advance(self, t_end: float) -> None:
        """Step MuJoCo by whole steps up to ``t_end`` under the held torque ``applied`` (inputs at each step's
        middle), then its derived quantities (contacts, forces) at the new state."""
        target = int(math.floor(t_end / self.timestep_s + 1e-6))
        k = target - self._steps
        if k <= 0:
            return
        mj, m, d, h = self._mj, self.model, self.data, self.timestep_s
        if not self._per_step:
            self._set_inputs(0.0)
            mj.mj_step(m, d, k)
        else:
            for i in range(k):
                self._set_inputs((self._steps + i + 0.5) * h)
                mj.mj_step(m, d)
        self._steps = target
        self.forward()

    def forward(self) -> None:
        """MuJoCo's derived quantities (contacts, forces) at the current state and inputs."""
        self._set_inputs(self.time_s)
        self._mj.mj_forward(self.model, self.data)

    def contact_force(self) -> np.ndarray:
        """The contact force ``f`` at the current state, in the task axes (N, r; the convention of eq. (1)):
        ``−σ`` times the force the obstacle and eq. (3) exert on the robot."""
        mj, m, d = self._mj, self.model, self.data
        F = np.zeros(3)
        if self._probe >= 0:
            out = np.zeros(6)
            for i in range(d.ncon):
                con = d.contact[i]
                if con.efc_address < 0 or self._probe not in (con.geom1, con.geom2):
                    continue
                mj.mj_contactForce(m, d, i, out)
                world = con.frame.reshape(3, 3).T @ out[:3]       # on geom2, from geom1 (the frame's normal: 1 → 2)
                F += world if con.geom2 == self._probe else -world
        f = -self.sigma * F[self._axes]
        if self._act is not None:
            f = f - self.sigma * d.actuator_force[self._act]
        return f

    def state(self) -> tuple:
        """(q, q̇) at MuJoCo's current time."""
        d = self.data
        return d.qpos[self._qadr].copy(), d.qvel[self._dadr].copy()

    def disturbance_at(self, t: float) -> np.ndarray:
        """d(t) of eq. (1) (zero without a disturbance)."""
        return np.zeros(self.n) if self.disturbance is None else self.disturbance.value(t)

    def force_rate(self, t: float):
        """The analytic ḟ^r of eq. (3)'s profile at t (None without a contact)."""
        return None if self.fr is None else self.fr.rate(t)

    def end_effector(self) -> np.ndarray:
        """The end-effector site's position in the task axes (MuJoCo's kinematics)."""
        return self.data.site_xpos[self._site][self._axes].copy()


def robot_plant(system, robot: str, rate_hz: float, settings: MujocoSettings | None = None, *,
                timestep_s: float | None = None, integrator: str | None = None) -> MujocoPlant:
    """The master or the slave of a system on MuJoCo (``simulation.plant = "mujoco"``): its initial state,
    disturbance, σ, joint friction and contact of eq. (3) (the operator on the master, the environment on the
    slave, anchored as the system has it), or, on the slave with ``environment = "wall"``, MuJoCo's wall; MuJoCo
    stepping at :func:`mujoco_timestep` of the loop's rate."""
    if robot not in ("master", "slave"):
        raise ValueError(f"robot must be 'master' or 'slave' (got {robot!r})")
    ms = settings or MujocoSettings()
    master = robot == "master"
    contact, obstacle = (system.operator if master else system.environment), None
    rb = system.master if master else system.slave
    if not master and ms.environment == "wall":
        axis = int(ms.wall_axis)
        if axis >= rb.r:
            raise ValueError(f"mujoco.wall_axis must be below the task dimensions ({rb.r}; got {axis})")
        env = system.environment
        face = float(rb.h(system.q_s0)[axis]) + ms.wall_offset_m
        obstacle = Obstacle.wall(axis, face, ms.wall_normal, stiffness_N_m=env.stiffness_N_m,
                                 damping_Ns_m=env.damping_Ns_m, impedance=ms.impedance)
        contact = None
    return MujocoPlant(rb, obstacle=obstacle, q0=system.q_m0 if master else system.q_s0,
                       qd0=system.qd_m0 if master else system.qd_s0,
                       timestep_s=timestep_s or mujoco_timestep(rate_hz, ms.timestep_s),
                       integrator=integrator or ms.integrator,
                       disturbance=system.disturbance_master if master else system.disturbance_slave,
                       sigma=system.sigma, contact=contact, anchor_m=system.anchor_h if master else system.anchor_e,
                       friction=system.friction_master if master else system.friction_slave)


def free_motion(robot, q0, qd0, tau_fn, duration_s: float, timestep_s: float = 1e-4, integrator: str = "RK4"):
    """MuJoCo's motion of the robot alone: ``tau_fn(t, q, qd)`` held over each step.

    Returns ``(t, q, qd)``: the times of every step (from 0 to ``duration_s``) and the
    joint angles and speeds there, arrays of shapes (K,), (K, n), (K, n).
    """
    mj = _mujoco()
    _, model, lay = _build(robot, timestep_s, None, integrator)
    data = mj.MjData(model)
    ids = [model.joint(name).id for name in lay.joints]
    qa, da = np.array([model.jnt_qposadr[i] for i in ids]), np.array([model.jnt_dofadr[i] for i in ids])
    data.qpos[qa] = np.asarray(q0, dtype=float)
    data.qvel[da] = np.zeros(robot.n) if qd0 is None else np.asarray(qd0, dtype=float)
    steps = int(round(duration_s / timestep_s))
    t = np.arange(steps + 1) * timestep_s
    q, qd = np.empty((steps + 1, robot.n)), np.empty((steps + 1, robot.n))
    q[0], qd[0] = data.qpos[qa], data.qvel[da]
    for k in range(steps):
        data.qfrc_applied[da] = tau_fn(t[k], q[k], qd[k])
        mj.mj_step(model, data)
        q[k + 1], qd[k + 1] = data.qpos[qa], data.qvel[da]
    return t, q, qd
