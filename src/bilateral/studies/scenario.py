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

from bilateral.control import CONTROLLERS, build_controller, centralised, is_site_local
from bilateral.control.realistic import RealisticController
from bilateral.models.actuators import Actuator
from bilateral.models.network import Network
from bilateral.models.robots import smallest_singular_value
from bilateral.models.sensors import Sensors
from bilateral.models.system import TeleoperationSystem, controller_view
from bilateral.realtime.settings import TeleopSettings
from bilateral.sim.options import SimulationOptions
from bilateral.sim.plants.mujoco import MujocoSettings
from bilateral.studies.declarations import ControllersSettings, PhaseSettings, SystemSettings
from bilateral.studies.reader import ScenarioError, Table, UnknownKeyError, built, copy_data, read_settings, set_key
from bilateral.studies.sections import (
    actuator_of,
    assumed_contacts,
    contact_of,
    controller_settings,
    network_of,
    profile,
    robot_of,
    sensors_of,
)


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
        if is_site_local(ctl.law):
            return self._site_local(ctl)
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


    def _site_local(self, ctl):
        """A site-local law as its two sites run it: tick by tick (the simulator runs it in sampled mode only),
        with the scenario's sensors, actuators and network where it has them (ideal ones where not)."""
        from bilateral.control.sitelocal import SiteLocalController
        from bilateral.models.actuators import Actuator
        from bilateral.models.network import Network
        from bilateral.models.sensors import Sensors
        n_m, n_s = self.system.master.n, self.system.slave.n
        rw = self.realism or RealWorld(Sensors.ideal(n_m), Sensors.ideal(n_s), Actuator.ideal(n_m), Actuator.ideal(n_s),
                                       Network())
        try:
            return SiteLocalController(ctl, rw.sensors_master, rw.sensors_slave, rw.actuator_master,
                                       rw.actuator_slave, rw.network, self.options.rate_hz, self.system.q_m0,
                                       self.system.q_s0, seed=self.options.seed)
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





# -- sections -------------------------------------------------------------------



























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
    top = Table(data, "")
    base_dir = Path(source).parent if source != "<dict>" else None
    name = top.string("name", Path(source).stem if source != "<dict>" else "scenario")
    description = top.string("description", "")

    sim = top.table("simulation")
    options_kw = read_settings(SimulationOptions, sim, {})
    sim.finish()
    try:
        options = SimulationOptions(**options_kw)
    except ValueError as err:
        raise ScenarioError(f"simulation: {err}") from None

    st = top.table("system")
    sys_kw = read_settings(SystemSettings, st, {})
    alpha, beta, sign = sys_kw["alpha"], sys_kw["beta"], sys_kw["contact_sign"]
    st.finish()

    robots, own, effects = {}, {}, {}
    for side in ("master", "slave"):
        t = top.table(side, required=True)
        robot, q0, qd0, own[side] = robot_of(t, side, base_dir)
        dist = profile(t.tables("disturbance"), robot.n, t.key("disturbance"))
        effects[side] = (sensors_of(t, robot.n, robot.r),) + actuator_of(t, robot.n)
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
        contacts[side] = contact_of(t, robot.r)
        t.finish()

    network = network_of(top)
    teleop = built(top.table("teleop"), TeleopSettings, {}, TeleopSettings)
    mujoco = built(top.table("mujoco"), MujocoSettings, {}, MujocoSettings)
    if mujoco.wall_normal not in (1.0, -1.0):
        raise ScenarioError(f"mujoco.wall_normal must be 1 or -1 (got {mujoco.wall_normal:g})")
    if mujoco.wall_axis >= s.r:
        raise ScenarioError(f"mujoco.wall_axis must be a task axis of the slave, 0 to {s.r - 1} (got {mujoco.wall_axis})")
    ct = top.table("controllers")
    assumed = assumed_contacts(ct, contacts)
    run = ct.raw("run", centralised())
    if not isinstance(run, list) or not all(isinstance(x, str) for x in run) or not run:
        raise ScenarioError("controllers.run must be a non-empty list of controller names")
    for i, x in enumerate(run):
        if x not in CONTROLLERS:
            raise ScenarioError(f"controllers.run[{i}] must be one of {', '.join(CONTROLLERS)} (got {x!r})")
        if x in run[:i]:
            raise ScenarioError(f"controllers.run[{i}] names {x!r} a second time")
    null_space = read_settings(ControllersSettings, ct, {})
    sizes = {"n_m": m.n, "n_s": s.n, "r": m.r, "2r": 2 * m.r}
    controller_options = {name: dict(null_space, settings=controller_settings(cls, ct.table(name), sizes))
                          for name, cls in CONTROLLERS.items()}
    ct.finish()

    phases: list[Phase] = []
    for t in top.tables("phases"):
        ph = Phase(**read_settings(PhaseSettings, t, {}))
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
                    copy_data(data) if copy else data, source, view, None if ideal else realism, teleop, mujoco)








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


def scenario_of_log(header: dict, where: str) -> Scenario:
    """The scenario a site log of ``bilateral teleop`` ran (its header holds the data, with every ``--set``; an old
    log only the name); ``where`` names the log in an error."""
    data = header.get("scenario_data")
    if data:
        return parse_scenario(data, f"{where} (its header)")
    if "scenario" not in header:
        raise ScenarioError(f"{where}: its header names no scenario")
    return load_scenario(header["scenario"])


__all__ = ["Scenario", "RealWorld", "Phase", "ScenarioError", "UnknownKeyError", "load_scenario", "parse_scenario",
           "read_scenario_data", "scenario_of_log", "shipped_scenarios", "set_key"]
