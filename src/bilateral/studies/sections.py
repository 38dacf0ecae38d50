"""The sections of a scenario: its robots and their controller's models, profiles, contacts, sensors, actuators,
network and controllers' tables, each read and validated into the objects the simulator takes."""

from __future__ import annotations

import math

import numpy as np

from bilateral.models.actuators import Actuator, ActuatorSettings, JointFriction
from bilateral.models.interaction import Contact
from bilateral.models.network import PLACEMENTS, Channel, ChannelSettings, Network
from bilateral.models.robots import ROBOT_MODELS
from bilateral.models.sensors import Sensors, SensorSettings
from bilateral.models.settings import SettingError, declared
from bilateral.models.signals import Piecewise
from bilateral.studies.declarations import ContactSettings, RobotSettings
from bilateral.studies.reader import MISSING, ScenarioError, Table, built, read_settings


def profile(tables, size, where, default_zero=True):
    """Piecewise profile from ``[[...]]`` pieces (``kind = "constant"`` or ``"sinusoid"``)."""
    if not tables:
        if default_zero:
            return Piecewise.constant(np.zeros(size))
        raise ScenarioError(f"{where} needs at least one piece")
    pieces, last = [], None
    for i, t in enumerate(tables):
        start = t.number("start_s", 0.0 if i == 0 else MISSING, ge=0)
        if i == 0 and start != 0:
            raise ScenarioError(f"{t.key('start_s')} must be 0 for the first piece (got {start:g})")
        if last is not None and start <= last:
            raise ScenarioError(f"{t.key('start_s')} must be > the previous piece's start ({last:g})")
        last = start
        kind = t.string("kind", "constant", ("constant", "sinusoid"))
        zero = [0.0] * size
        if kind == "constant":
            value = t.vector("value", length=size)
            pieces.append((start, value, zero, zero, zero))
        else:
            offset = t.vector("offset", zero, length=size)
            amp = t.vector("amplitude", length=size)
            if t.has("frequency_hz") and t.has("angular_frequency_rad_s"):
                raise ScenarioError(f"{t.path}: give frequency_hz or angular_frequency_rad_s, not both")
            if t.has("frequency_hz"):
                omega = [2 * math.pi * f for f in t.vector("frequency_hz", length=size, ge=0)]
                for j, w in enumerate(omega):
                    if not math.isfinite(w):
                        raise ScenarioError(f"{t.key('frequency_hz')}[{j}] is too large (2π f overflows)")
            else:
                omega = t.vector("angular_frequency_rad_s", length=size, ge=0)
            phase = [math.radians(p) for p in t.vector("phase_deg", zero, length=size)]
            pieces.append((start, offset, amp, omega, phase))
        t.finish()
    try:
        return Piecewise.from_pieces(pieces)
    except ValueError as err:
        raise ScenarioError(f"{where}: {err}") from None

def build_robot(cls, t: Table, side, base_dir, values):
    try:
        return cls.from_settings(side, base_dir, **values)
    except SettingError as err:
        raise ScenarioError(f"{t.key(err.key)}: {err}" if err.key else f"{t.path}: {err}") from None
    except (ImportError, ValueError) as err:
        raise ScenarioError(f"{t.path}: {err}") from None

def robot_of(t: Table, side, base_dir):
    """The plant's robot of a ``[master]``/``[slave]`` table, its initial state, and the controller's model of it."""
    model = t.string("model", "planar2link", tuple(ROBOT_MODELS))
    cls = ROBOT_MODELS[model]
    values = read_settings(cls.settings, t, {})
    robot = build_robot(cls, t, side, base_dir, values)
    common = read_settings(RobotSettings, t, {"n": robot.n})
    q0 = np.radians(common["initial_joint_angles_deg"])
    qd0 = np.radians(common["initial_joint_speeds_deg_s"])
    why = unusable_dynamics(robot, q0, qd0)
    if why:
        raise ScenarioError(f"{t.path}: {why} at the initial state (masses or lengths too large or too small?)")
    own = controller_model(cls, t, side, base_dir, values, q0, qd0)
    return robot, q0, qd0, own

def controller_model(cls, t: Table, side, base_dir, values, q0, qd0):
    """The robot of ``[<side>.controller_model]`` (None: none, the controller knows the plant's).

    Its keys are the robot model's own keys, each replacing the plant's value
    (a URDF robot's include ``mass_scale`` and ``payload_kg``), and for a model
    with ``masses_kg``, ``mass_scale``: a factor on every mass.
    """
    if not t.has("controller_model"):
        return None
    ct = t.table("controller_model")
    merged = dict(ct.d)                 # a key not given is the plant's value
    for name, _, spec in declared(cls.settings):
        merged.setdefault(spec.key or name, values[name])
    own_scale = any((spec.key or name) == "mass_scale" for name, _, spec in declared(cls.settings))
    if not own_scale:                   # the model has masses_kg: mass_scale is the reader's
        merged.pop("mass_scale", None)
    mt = Table(merged, ct.path)
    own = read_settings(cls.settings, mt, {})
    ct.used |= mt.used
    scale = 1.0 if own_scale else ct.number("mass_scale", 1.0, gt=0)
    ct.finish()
    if scale != 1.0:
        if "masses_kg" not in own:
            raise ScenarioError(f"{ct.key('mass_scale')}: the {t.d.get('model', 'planar2link')} model has no "
                                "masses_kg to scale")
        own["masses_kg"] = [scale * m for m in own["masses_kg"]]
    robot = build_robot(cls, ct, f"{side} (controller's model)", base_dir, own)
    why = unusable_dynamics(robot, q0, qd0)
    if why:
        raise ScenarioError(f"{ct.path}: {why} at the initial state")
    return robot

def sensors_of(t: Table, n: int, r: int) -> Sensors:
    return built(t.table("sensors"), SensorSettings, {"n": n, "r": r}, Sensors)

def actuator_of(t: Table, n: int):
    """The actuators of ``[<side>.actuator]`` and the plant's joint friction declared there."""
    def build(viscous_friction_Nms_rad, coulomb_friction_Nm, coulomb_width_rad_s, **kw):
        return Actuator(**kw), JointFriction.of(n, viscous_friction_Nms_rad, coulomb_friction_Nm, coulomb_width_rad_s)
    return built(t.table("actuator"), ActuatorSettings, {"n": n}, build)

def network_of(top: Table) -> Network:
    nt = top.table("network")
    placement = nt.string("placement", "none", PLACEMENTS)
    channels = {direction: built(nt.table(direction), ChannelSettings, {}, Channel)
                for direction in ("measurements", "commands")}
    nt.finish()
    if channels["measurements"].on_loss == "zero":
        raise ScenarioError('network.measurements.on_loss = "zero" would hand the controller q = 0 for a lost '
                            'measurement (a singular pose for most arms); use "hold" (zeros are for commands)')
    try:
        return Network(placement, channels["measurements"], channels["commands"])
    except ValueError as err:
        raise ScenarioError(f"network: {err}") from None

#: largest condition number of M(q_0) accepted (beyond it the joint accelerations are numerically meaningless)
MAX_INERTIA_CONDITION = 1e12

def unusable_dynamics(robot, q0, qd0) -> str:
    """Why the robot's model terms at (q0, q̇0) cannot be simulated ('' when they can)."""
    try:
        terms = robot.terms(q0, qd0)
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as err:
        return f"the model cannot be evaluated ({err})"
    if not all(np.all(np.isfinite(np.asarray(v, dtype=float))) for v in terms):
        return "the model terms (M, C q̇, G, h, J) are not finite"
    eig = np.linalg.eigvalsh(0.5 * (terms.M + terms.M.T))
    if not eig[0] > 0 or not eig[-1] < MAX_INERTIA_CONDITION * eig[0]:
        return f"the inertia matrix is singular or ill-conditioned (eigenvalues {eig[0]:.3g} … {eig[-1]:.3g})"
    return ""

def contact_of(t: Table, r):
    force = profile(t.tables("exogenous_force"), r, t.key("exogenous_force"))
    return Contact(exogenous_force=force, **read_settings(ContactSettings, t, {}))

def controller_settings(cls, t: Table, sizes: dict):
    """The settings of controller ``cls`` (its :class:`~bilateral.control.base.Law`) from its table, as they are
    declared."""
    values = read_settings(cls.settings, t, sizes)
    t.finish()
    return cls.settings(**values)

def assumed_contacts(ct: Table, contacts: dict):
    """The contacts of ``[controllers.model]``: the impedances of (3) the controllers assume (None: the true ones)."""
    if not ct.has("model"):
        return None
    mt = ct.table("model")
    out = []
    for side in ("operator", "environment"):
        true = contacts[side]
        out.append(Contact(mt.number(f"{side}_damping_Ns_m", true.damping_Ns_m, gt=0),
                           mt.number(f"{side}_stiffness_N_m", true.stiffness_N_m, gt=0),
                           true.exogenous_force, true.anchor))
    mt.finish()
    return tuple(out)
