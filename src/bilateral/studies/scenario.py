"""Scenario files: TOML → a validated :class:`Scenario` (SI units, typed).

Every key is checked: an unknown key, a wrong type or an out-of-range value is
a :class:`ScenarioError` whose one-line message names the key path, e.g.
``slave.masses_kg[1] must be > 0 (got -1)``. See ``scenarios/paper.toml`` for
a complete, commented example.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from bilateral.control import CONTROLLERS, NULL_SPACE_KD, NULL_SPACE_KP, build_controller
from bilateral.control.realistic import RealisticController
from bilateral.models.actuators import Actuator, ActuatorSettings, JointFriction
from bilateral.models.interaction import ANCHORS, CONTACT_SIGNS, Contact
from bilateral.models.network import PLACEMENTS, Channel, ChannelSettings, Network
from bilateral.models.robots import ROBOT_MODELS, smallest_singular_value
from bilateral.models.sensors import Sensors, SensorSettings
from bilateral.models.settings import REQUIRED, SettingError, declared
from bilateral.models.signals import Piecewise
from bilateral.models.system import TeleoperationSystem, controller_view
from bilateral.realtime.settings import TeleopSettings
from bilateral.sim.options import SimulationOptions
from bilateral.sim.plants.mujoco import MujocoSettings

_MISSING = object()


class ScenarioError(ValueError):
    """A scenario that cannot be used; the message names the offending key."""


class UnknownKeyError(ScenarioError):
    """A key the scenario format does not have (a typo, or a key of another section)."""


@dataclass(frozen=True)
class Phase:
    """A named time window ``(start_s, end_s]`` (the first phase includes its start)."""

    name: str
    start_s: float
    end_s: float


@dataclass(frozen=True)
class Scenario:
    """A validated scenario, ready to simulate."""

    name: str
    description: str
    system: TeleoperationSystem
    options: SimulationOptions
    controller_options: dict
    run: tuple
    phases: tuple
    data: dict
    source: str = "<dict>"
    controller_system: TeleoperationSystem | None = None   #: the system as the controllers believe it (model mismatch)
    realism: RealWorld | None = None                        #: sensors, actuators, network (None: the paper's ideal)
    teleop: TeleopSettings | None = None                    #: the ``[teleop]`` table: the real-time sites
    mujoco: MujocoSettings | None = None                    #: the ``[mujoco]`` table (MuJoCo as the plant)

    @property
    def plant(self) -> str:
        """``simulation.plant``: "project" or "mujoco"."""
        return self.options.plant

    @property
    def plant_settings(self):
        """What the plant needs beyond the system and the options (the ``[mujoco]`` table; None: nothing)."""
        return self.mujoco if self.options.plant == "mujoco" else None

    def controller(self, name: str):
        """Build controller ``name`` with this scenario's settings for it, on the controllers' view of the
        system, inside the scenario's sensors, actuators and network where it has them."""
        if name not in CONTROLLERS:
            raise ScenarioError(f"unknown controller {name!r}; choose from {', '.join(CONTROLLERS)}")
        view = self.controller_system or self.system
        try:
            with np.errstate(all="ignore"):
                ctl = build_controller(name, view, **self.controller_options.get(name, {}))
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as err:
            raise ScenarioError(f"controllers.{name}: {err} ({_DERIVED})") from None
        if not _finite_parameters(getattr(ctl, "params", None)):
            raise ScenarioError(f"controllers.{name}: its parameters are not finite ({_DERIVED})")
        if self.realism is None:
            return ctl
        rw = self.realism
        try:
            return RealisticController(ctl, rw.sensors_master, rw.sensors_slave, rw.actuator_master,
                                       rw.actuator_slave, rw.network, self.options.exogenous_force_rate,
                                       self.options.rate_hz, self.system.q_m0, self.system.q_s0,
                                       (self.system.operator.anchor, self.system.environment.anchor),
                                       seed=self.options.seed)
        except ValueError as err:
            raise ScenarioError(f"network: {err}") from None


@dataclass(frozen=True)
class RealWorld:
    """The effects of a scenario's ``[master.sensors]``, ``[*.actuator]`` and ``[network]`` tables."""

    sensors_master: Sensors
    sensors_slave: Sensors
    actuator_master: Actuator
    actuator_slave: Actuator
    network: Network


#: where a controller's derived values come from (the tables are validated on their own before)
_DERIVED = ("values derived from the robots' masses_kg and lengths_m at the initial pose and from system.alpha, "
            "system.beta: too large or too small?")


def _finite_parameters(params) -> bool:
    """True unless a float of ``params`` (the numbers the kernels would take) is NaN or infinite."""
    from bilateral.sim.trace import TracingError, parameter_values
    try:
        values = parameter_values(params, [])
    except (TracingError, TypeError, ValueError):     # not walkable: nothing to check here
        return True
    return all(math.isfinite(v) for v in values)


# -- a small validating reader -------------------------------------------------

class _Table:
    def __init__(self, data, path):
        if not isinstance(data, dict):
            raise ScenarioError(f"{path or 'scenario'} must be a table")
        self.d, self.path, self.used = data, path, set()

    def key(self, k):
        return f"{self.path}.{k}" if self.path else k

    def has(self, k):
        return k in self.d

    def raw(self, k, default=_MISSING):
        self.used.add(k)
        if k not in self.d:
            if default is _MISSING:
                raise ScenarioError(f"{self.key(k)} is required")
            return default
        return self.d[k]

    def _num(self, v, where, gt=None, ge=None, integer=False, le=None):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ScenarioError(f"{where} must be a number (got {_show(v)})")
        v = float(v)
        if not math.isfinite(v):
            raise ScenarioError(f"{where} must be finite (got {v})")
        if gt is not None and not v > gt:
            raise ScenarioError(f"{where} must be > {gt:g} (got {v:g})")
        if ge is not None and not v >= ge:
            raise ScenarioError(f"{where} must be >= {ge:g} (got {v:g})")
        if le is not None and not v <= le:
            raise ScenarioError(f"{where} must be <= {le:g} (got {v:g})")
        return v

    def number(self, k, default=_MISSING, gt=None, ge=None, le=None):
        v = self.raw(k, default)
        return v if v is default and default is not _MISSING else self._num(v, self.key(k), gt, ge, le=le)

    def vector(self, k, default=_MISSING, length=None, gt=None, ge=None, le=None):
        v = self.raw(k, default)
        if v is default and default is not _MISSING:
            return default
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            v = [v] * (length or 1)
        if not isinstance(v, list):
            raise ScenarioError(f"{self.key(k)} must be a list of numbers (got {_show(v)})")
        if length is not None and len(v) != length:
            raise ScenarioError(f"{self.key(k)} must have {length} values (got {len(v)})")
        return [self._num(x, f"{self.key(k)}[{i}]", gt, ge, le=le) for i, x in enumerate(v)]

    def string(self, k, default=_MISSING, choices=None):
        v = self.raw(k, default)
        if not isinstance(v, str):
            raise ScenarioError(f"{self.key(k)} must be a string (got {_show(v)})")
        if choices is not None and v not in choices:
            raise ScenarioError(f"{self.key(k)} must be one of {', '.join(map(repr, choices))} (got {v!r})")
        return v

    def table(self, k, required=False):
        v = self.raw(k, _MISSING if required else {})
        if not isinstance(v, dict):
            raise ScenarioError(f"{self.key(k)} must be a table (got {_show(v)})")
        return _Table(v, self.key(k))

    def tables(self, k):
        v = self.raw(k, [])
        if not isinstance(v, list) or not all(isinstance(x, dict) for x in v):
            raise ScenarioError(f"{self.key(k)} must be an array of tables ([[{self.key(k)}]])")
        return [_Table(x, f"{self.key(k)}[{i}]") for i, x in enumerate(v)]

    def finish(self):
        unknown = [k for k in self.d if k not in self.used]
        if unknown:
            known = sorted(self.used)
            raise UnknownKeyError(f"unknown key {self.key(unknown[0])}" +
                                (f" (known here: {', '.join(known)})" if known else ""))


def _show(v):
    s = repr(v)
    return (s[:40] + "…") if len(s) > 40 else s


# -- sections -------------------------------------------------------------------

def _profile(tables, size, where, default_zero=True):
    """Piecewise profile from ``[[...]]`` pieces (``kind = "constant"`` or ``"sinusoid"``)."""
    if not tables:
        if default_zero:
            return Piecewise.constant(np.zeros(size))
        raise ScenarioError(f"{where} needs at least one piece")
    pieces, last = [], None
    for i, t in enumerate(tables):
        start = t.number("start_s", 0.0 if i == 0 else _MISSING, ge=0)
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


def _read_settings(settings_cls, t: _Table, sizes: dict) -> dict:
    """The values of a settings dataclass (:mod:`bilateral.models.settings`) from table ``t``, validated."""
    kw: dict = {}
    for name, default, spec in declared(settings_cls):
        key = spec.key or name
        n = sizes[spec.size] if isinstance(spec.size, str) else spec.size
        d = _MISSING if default is REQUIRED or spec.required else default
        if spec.whole:
            kw[name] = _whole(t, key, d, spec.ge, spec.le)
            continue
        if spec.choices is not None:
            kw[name] = t.string(key, d, spec.choices or None)
            continue
        v = t.raw(key, d)
        if spec.initial and isinstance(v, str):
            if v != "initial":
                raise ScenarioError(f"{t.key(key)} must be \"initial\" or a list of {n} values (got {v!r})")
            kw[name] = v
        elif n is None:
            kw[name] = t.number(key, d, gt=spec.gt, ge=spec.ge, le=spec.le)
        else:
            fallback = d if d is _MISSING else list(d) if isinstance(d, (list, tuple)) else [d] * n
            kw[name] = t.vector(key, fallback, length=n, gt=spec.gt, ge=spec.ge, le=spec.le)
    return kw


def _build_robot(cls, t: _Table, side, base_dir, values):
    try:
        return cls.from_settings(side, base_dir, **values)
    except SettingError as err:
        raise ScenarioError(f"{t.key(err.key)}: {err}" if err.key else f"{t.path}: {err}") from None
    except (ImportError, ValueError) as err:
        raise ScenarioError(f"{t.path}: {err}") from None


def _robot(t: _Table, side, base_dir):
    """The plant's robot of a ``[master]``/``[slave]`` table, its initial state, and the controller's model of it."""
    model = t.string("model", "planar2link", tuple(ROBOT_MODELS))
    cls = ROBOT_MODELS[model]
    values = _read_settings(cls.settings, t, {})
    robot = _build_robot(cls, t, side, base_dir, values)
    q0 = np.radians(t.vector("initial_joint_angles_deg", length=robot.n))
    qd0 = np.radians(t.vector("initial_joint_speeds_deg_s", [0.0] * robot.n, length=robot.n))
    why = _unusable_dynamics(robot, q0, qd0)
    if why:
        raise ScenarioError(f"{t.path}: {why} at the initial state (masses or lengths too large or too small?)")
    own = _controller_model(cls, t, side, base_dir, values, q0, qd0)
    return robot, q0, qd0, own


def _controller_model(cls, t: _Table, side, base_dir, values, q0, qd0):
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
    mt = _Table(merged, ct.path)
    own = _read_settings(cls.settings, mt, {})
    ct.used |= mt.used
    scale = 1.0 if own_scale else ct.number("mass_scale", 1.0, gt=0)
    ct.finish()
    if scale != 1.0:
        if "masses_kg" not in own:
            raise ScenarioError(f"{ct.key('mass_scale')}: the {t.d.get('model', 'planar2link')} model has no "
                                "masses_kg to scale")
        own["masses_kg"] = [scale * m for m in own["masses_kg"]]
    robot = _build_robot(cls, ct, f"{side} (controller's model)", base_dir, own)
    why = _unusable_dynamics(robot, q0, qd0)
    if why:
        raise ScenarioError(f"{ct.path}: {why} at the initial state")
    return robot


def _built(t: _Table, settings_cls, sizes: dict, build):
    """``build(**settings)`` of a table declared by ``settings_cls``; its ValueError names the table."""
    kw = _read_settings(settings_cls, t, sizes)
    t.finish()
    try:
        return build(**kw)
    except ValueError as err:
        raise ScenarioError(f"{t.path}: {err}") from None


def _sensors(t: _Table, n: int, r: int) -> Sensors:
    return _built(t.table("sensors"), SensorSettings, {"n": n, "r": r}, Sensors)


def _actuator(t: _Table, n: int):
    """The actuators of ``[<side>.actuator]`` and the plant's joint friction declared there."""
    def build(viscous_friction_Nms_rad, coulomb_friction_Nm, coulomb_width_rad_s, **kw):
        return Actuator(**kw), JointFriction.of(n, viscous_friction_Nms_rad, coulomb_friction_Nm, coulomb_width_rad_s)
    return _built(t.table("actuator"), ActuatorSettings, {"n": n}, build)


def _network(top: _Table) -> Network:
    nt = top.table("network")
    placement = nt.string("placement", "none", PLACEMENTS)
    channels = {direction: _built(nt.table(direction), ChannelSettings, {}, Channel)
                for direction in ("measurements", "commands")}
    nt.finish()
    try:
        return Network(placement, channels["measurements"], channels["commands"])
    except ValueError as err:
        raise ScenarioError(f"network: {err}") from None


#: largest condition number of M(q_0) accepted (beyond it the joint accelerations are numerically meaningless)
MAX_INERTIA_CONDITION = 1e12


def _unusable_dynamics(robot, q0, qd0) -> str:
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


def _contact(t: _Table, r):
    force = _profile(t.tables("exogenous_force"), r, t.key("exogenous_force"))
    return Contact(t.number("damping_Ns_m", gt=0), t.number("stiffness_N_m", gt=0), force,
                   t.string("anchor", "initial", ANCHORS))


def _controller_settings(cls, t: _Table, sizes: dict):
    """The settings of controller ``cls`` (its :class:`~bilateral.control.base.Law`) from its table, as they are
    declared."""
    values = _read_settings(cls.settings, t, sizes)
    t.finish()
    return cls.settings(**values)


def parse_scenario(data: dict, source: str = "<dict>", *, copy: bool = True) -> Scenario:
    """Validate a scenario given as a dict (the parsed TOML) and build it.

    ``Scenario.data`` is a copy of ``data`` (``copy=False``: ``data`` itself, for
    a caller that never changes it again, such as a sweep's variant).

    numpy's floating-point warnings are silenced here: what they would report
    (an overflow at an extreme value) is checked and reported as a
    :class:`ScenarioError` naming the key instead.
    """
    with np.errstate(all="ignore"):
        return _parse(data, source, copy)


def _parse(data: dict, source: str, copy: bool) -> Scenario:
    top = _Table(data, "")
    base_dir = Path(source).parent if source != "<dict>" else None
    name = top.string("name", Path(source).stem if source != "<dict>" else "scenario")
    description = top.string("description", "")

    sim = top.table("simulation")
    options_kw = _read_settings(SimulationOptions, sim, {})
    sim.finish()
    try:
        options = SimulationOptions(**options_kw)
    except ValueError as err:
        raise ScenarioError(f"simulation: {err}") from None

    st = top.table("system")
    alpha = st.number("alpha", 1.0, gt=0)
    beta = st.number("beta", 1.0, gt=0)
    sign = st.string("contact_sign", "paper", tuple(CONTACT_SIGNS))
    st.finish()

    robots, own, effects = {}, {}, {}
    for side in ("master", "slave"):
        t = top.table(side, required=True)
        robot, q0, qd0, own[side] = _robot(t, side, base_dir)
        dist = _profile(t.tables("disturbance"), robot.n, t.key("disturbance"))
        effects[side] = (_sensors(t, robot.n, robot.r),) + _actuator(t, robot.n)
        t.finish()
        robots[side] = (robot, q0, qd0, dist)
    (m, q_m0, qd_m0, d_m), (s, q_s0, qd_s0, d_s) = robots["master"], robots["slave"]
    for side, (robot, q0, _, _) in robots.items():
        sv = smallest_singular_value(robot.J(q0))
        if not sv >= options.min_singular_value:          # NaN too
            raise ScenarioError(f"{side}.initial_joint_angles_deg is a singular pose (smallest singular value of J "
                                f"{sv:.3g} < simulation.min_singular_value {options.min_singular_value:g})")
    if m.r != s.r:
        raise ScenarioError(f"master and slave task spaces differ (r = {m.r} and {s.r})")
    contacts = {}
    for side, robot in (("operator", m), ("environment", s)):
        t = top.table(side, required=True)
        contacts[side] = _contact(t, robot.r)
        t.finish()

    network = _network(top)
    teleop = _built(top.table("teleop"), TeleopSettings, {}, TeleopSettings)
    mujoco = _built(top.table("mujoco"), MujocoSettings, {}, MujocoSettings)
    if mujoco.wall_normal not in (1.0, -1.0):
        raise ScenarioError(f"mujoco.wall_normal must be 1 or -1 (got {mujoco.wall_normal:g})")
    ct = top.table("controllers")
    assumed = _assumed_contacts(ct, contacts)
    run = ct.raw("run", list(CONTROLLERS))
    if not isinstance(run, list) or not all(isinstance(x, str) for x in run) or not run:
        raise ScenarioError("controllers.run must be a non-empty list of controller names")
    for i, x in enumerate(run):
        if x not in CONTROLLERS:
            raise ScenarioError(f"controllers.run[{i}] must be one of {', '.join(CONTROLLERS)} (got {x!r})")
        if x in run[:i]:
            raise ScenarioError(f"controllers.run[{i}] names {x!r} a second time")
    null_space = dict(null_space_kp=ct.number("null_space_kp_1_s2", NULL_SPACE_KP, ge=0),
                      null_space_kd=ct.number("null_space_kd_1_s", NULL_SPACE_KD, ge=0))
    sizes = {"n_m": m.n, "n_s": s.n, "r": m.r, "2r": 2 * m.r}
    controller_options = {name: dict(null_space, settings=_controller_settings(cls, ct.table(name), sizes))
                          for name, cls in CONTROLLERS.items()}
    ct.finish()

    phases: list[Phase] = []
    for t in top.tables("phases"):
        ph = Phase(t.string("name"), t.number("start_s", ge=0), t.number("end_s", gt=0))
        if ph.end_s <= ph.start_s or ph.end_s > options.duration_s + 1e-12:
            raise ScenarioError(f"{t.key('end_s')} must be in ({ph.start_s:g}, duration_s = {options.duration_s:g}]")
        t.finish()
        if any(p.name == ph.name for p in phases):
            raise ScenarioError(f"{t.key('name')} {ph.name!r} is the name of an earlier phase (names must differ)")
        phases.append(ph)
    if not phases:
        phases = [Phase("whole run", 0.0, options.duration_s)]
    top.finish()

    (sens_m, act_m, fric_m), (sens_s, act_s, fric_s) = effects["master"], effects["slave"]
    try:
        system = TeleoperationSystem(m, s, contacts["operator"], contacts["environment"], d_m, d_s,
                                     q_m0=q_m0, q_s0=q_s0, qd_m0=qd_m0, qd_s0=qd_s0,
                                     alpha=alpha, beta=beta, contact_sign=sign,
                                     friction_master=fric_m, friction_slave=fric_s)
    except ValueError as err:
        raise ScenarioError(str(err)) from None
    view = None
    if own["master"] or own["slave"] or assumed:
        view = controller_view(system, own["master"], own["slave"], *(assumed or (None, None)))
    realism = RealWorld(sens_m, sens_s, act_m, act_s, network)
    # the reconstructed force channel needs sampled mode too; SimulationOptions has said so already
    effective = [k for k, ideal in (("master.sensors", sens_m.is_ideal), ("slave.sensors", sens_s.is_ideal),
                                    ("master.actuator", act_m.is_ideal), ("slave.actuator", act_s.is_ideal),
                                    ("network.placement", network.placement == "none"),
                                    ("simulation.exogenous_force_rate", options.exogenous_force_rate != "reconstructed"))
                 if not ideal]
    if effective and options.mode != "sampled":
        raise ScenarioError(f'{effective[0]} needs simulation.mode = "sampled" (sensors, actuators and a network act '
                            "tick by tick)")
    ideal = not effective
    return Scenario(name, description, system, options, controller_options, tuple(run), tuple(phases),
                    _copy_data(data) if copy else data, source, view, None if ideal else realism, teleop, mujoco)


def _whole(t: _Table, key: str, default, ge=0, le=None) -> int:
    """A whole number in [ge, le] (le: below 2**63 when not given)."""
    v = t.raw(key, default)
    lo = 0 if ge is None else ge
    ok = isinstance(v, int) and not isinstance(v, bool) and lo <= v and (v < 2 ** 63 if le is None else v <= le)
    if not ok:
        span = f"[{lo:g}, 2**63)" if le is None else f"[{lo:g}, {le:g}]"
        raise ScenarioError(f"{t.key(key)} must be a whole number in {span} (got {_show(v)})")
    return v


def _assumed_contacts(ct: _Table, contacts: dict):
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


def _copy_data(x):
    """A copy of nested tables and lists (what TOML gives), faster than ``copy.deepcopy``."""
    if isinstance(x, dict):
        return {k: _copy_data(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_copy_data(v) for v in x]
    return x


def set_key(data: dict, path: str, value):
    """Set a dotted key (``simulation.mode``) in a scenario dict, creating tables on the way."""
    *parents, last = path.split(".")
    d = data
    for p in parents:
        d = d.setdefault(p, {})
        if not isinstance(d, dict):
            raise ScenarioError(f"cannot set {path}: {p} is not a table")
    d[last] = value


def shipped_scenarios() -> list[str]:
    """Names of the scenarios installed with the package."""
    return sorted(p.name[:-5] for p in resources.files("bilateral.studies").joinpath("scenarios").iterdir()
                  if p.name.endswith(".toml"))


def read_scenario_data(path_or_name) -> tuple[dict, str]:
    """Parse a scenario file (or the name of a shipped scenario) into a dict; also returns the file's path.

    A shipped name (``paper``) is the shipped file unless a *file* of that name
    exists here (a folder of that name, such as an output folder, does not
    count); the path returned says which was read.
    """
    p = Path(path_or_name)
    if not p.is_file() and not p.suffix and str(path_or_name) in shipped_scenarios():
        p = Path(str(resources.files("bilateral.studies").joinpath("scenarios", f"{path_or_name}.toml")))
    if p.is_dir():
        raise ScenarioError(f"{str(path_or_name)!r} is a folder, not a scenario file")
    if not p.exists():
        raise ScenarioError(f"no scenario file {str(path_or_name)!r} (shipped scenarios: "
                            f"{', '.join(shipped_scenarios())})")
    try:
        return tomllib.loads(p.read_text()), str(p)
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"{p}: invalid TOML: {err}") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ScenarioError(f"{p}: cannot read: {err}") from None


def load_scenario(path_or_name, overrides: dict | None = None) -> Scenario:
    """Read, override (dotted keys) and validate a scenario."""
    data, source = read_scenario_data(path_or_name)
    for k, v in (overrides or {}).items():
        set_key(data, k, v)
    return parse_scenario(data, source)
