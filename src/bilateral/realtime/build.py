"""What a scenario's two sites are made of: their devices, their controller's tick, what they hold before tick 0.

Every driver (lock-step, the site processes) builds its sites here, so that
they run what the simulator runs: the same chains of sensors and actuators
(:mod:`bilateral.models.chain`), the same controller's tick
(:mod:`bilateral.control.tick`), the same rest packets before the first
arrival (:mod:`bilateral.control.realistic`); a site-local law's halves
(:mod:`bilateral.control.sitelocal`) at both sites.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import NamedTuple

import numpy as np

from bilateral.control.realistic import RealisticController
from bilateral.control.sitelocal import SiteLocalController, SiteReading, directions, half_init, halves
from bilateral.control.tick import tick_params
from bilateral.models.chain import chain_of, rest_packet, unpack
from bilateral.models.robots.base import model_terms
from bilateral.models.settings import SettingError, declared
from bilateral.realtime.devices import DeviceError, simulated_robot
from bilateral.realtime.settings import SITES, TeleopSettings
from bilateral.realtime.site import Site
from bilateral.sim.plants import PlantError, require_plant
from bilateral.sim.plants.project import robot_force, robot_plant


def teleop_settings(scenario, **overrides) -> TeleopSettings:
    """The scenario's ``[teleop]`` settings (validated when the scenario was read), with overrides."""
    base = getattr(scenario, "teleop", None) or TeleopSettings()
    given = {k: v for k, v in overrides.items() if v is not None}
    specs = {name: spec for name, _, spec in declared(TeleopSettings)}
    for k, v in given.items():                   # (what the scenario reader checks for a table's keys)
        spec = specs.get(k)
        if spec is None or isinstance(v, str):
            continue
        bad = (not math.isfinite(v) or (spec.gt is not None and not v > spec.gt)
               or (spec.ge is not None and not v >= spec.ge) or (spec.le is not None and not v <= spec.le))
        if bad:
            bounds = ", ".join(b for b in (spec.gt is not None and f"> {spec.gt:g}", spec.ge is not None and
                                           f">= {spec.ge:g}", spec.le is not None and f"<= {spec.le:g}") if b)
            raise SettingError(k, f"teleop.{k} must be finite and {bounds} (got {v:g})")
    out = replace(base, **given)
    rate = scenario.options.rate_hz
    if out.watchdog_s < MIN_WATCHDOG_TICKS / rate:     # (a packet comes once a tick: a shorter one always expires)
        raise SettingError("watchdog_s", f"teleop.watchdog_s must be at least {MIN_WATCHDOG_TICKS} ticks "
                                         f"({MIN_WATCHDOG_TICKS / rate * 1e3:g} ms at {rate:g} Hz; got "
                                         f"{out.watchdog_s * 1e3:g} ms)")
    return out


#: the shortest watchdog, in ticks of the run's rate (the peer's packets come once a tick)
MIN_WATCHDOG_TICKS = 2


def placement_of(scenario) -> str:
    """Where the controller runs: the scenario's ``network.placement``, the master when it says none."""
    rw = scenario.realism
    p = rw.network.placement if rw is not None else "none"
    return "master" if p == "none" else p


def site_model(scenario, site: str):
    """The site's model of its own robot (the controllers' view where it differs: model mismatch)."""
    view = scenario.controller_system or scenario.system
    return view.master if site == "master" else view.slave


class LocalTick(NamedTuple):
    """The tick of a site-local law: each site's half (:class:`~bilateral.control.sitelocal.HalfParams`) and the
    payload each sends at rest at the initial state (what its peer holds before the first packet arrives)."""

    halves: dict              #: by site name
    payloads: dict


def controller_tick(scenario, controller_name: str, *, over_network: bool = False):
    """The controller's tick of a scenario (:class:`~bilateral.control.tick.TickParams`): the realistic
    controller's where the scenario has sensors, actuators or a network, else the bare law's (its observers fed
    its own torques, ḟ^r as ``simulation.exogenous_force_rate`` says); a site-local law's :class:`LocalTick`.

    ``over_network``: the sites are processes with a real network between them, whatever the scenario declares
    (``[network]`` may say none): the observers then take the torques the devices report applied (the local
    robot's, and the remote robot's from its packet), never the law's own commands, which the remote actuator
    applies only after the network's delay. Fed the commands, the proposed controller's NDOBs take that delay
    for a disturbance: over a link delayed 4-5 ms each way it diverged within 0.2 s."""
    ctl = scenario.controller(controller_name)
    if isinstance(ctl, SiteLocalController):
        return local_tick(scenario, ctl), ctl
    if isinstance(ctl, RealisticController):
        tick = ctl.params.tick
    else:
        opt = scenario.options
        tick = tick_params(ctl, rate_hz=opt.rate_hz, force_channel=opt.exogenous_force_rate)
    return (tick._replace(sees_command=False) if over_network else tick), ctl


def local_tick(scenario, ctl) -> LocalTick:
    """The :class:`LocalTick` of a built site-local controller
    (:class:`~bilateral.control.sitelocal.SiteLocalController`): each half started at its rest reading
    (:func:`rest_state`)."""
    hp = halves(ctl.params)
    rest = rest_state(scenario, ctl)
    cs = chains(scenario)
    payloads = {}
    for site, tag in (("master", "m"), ("slave", "s")):
        payloads[site] = half_init(hp[tag], SiteReading(*unpack(cs[site], rest[site][0])))[1]
    return LocalTick({"master": hp["m"], "slave": hp["s"]}, payloads)


def chains(scenario) -> dict:
    """Each robot's :class:`~bilateral.models.chain.Chain` at the scenario's rate."""
    from bilateral.models.actuators import Actuator
    from bilateral.models.sensors import Sensors
    rw, sysm, rate = scenario.realism, scenario.system, scenario.options.rate_hz
    out = {}
    for site, robot in (("master", sysm.master), ("slave", sysm.slave)):
        sens = Sensors.ideal(robot.n) if rw is None else (rw.sensors_master if site == "master" else rw.sensors_slave)
        act = Actuator.ideal(robot.n) if rw is None else (rw.actuator_master if site == "master" else rw.actuator_slave)
        out[site] = chain_of(sens, act, robot.n, robot.r, rate)
    return out


def rest_state(scenario, ctl) -> dict:
    """Per robot ``(packet, τ₋₁)``: its packet at rest at the initial state (q̃₀, q̇₀, f₀ + bias, τ₋₁) and τ₋₁, the
    gravity torque of the controller's model at the initial reading (what held it before tick 0)."""
    sysm, cs = scenario.system, chains(scenario)
    out = {}
    for site in SITES:
        chain = cs[site]
        q0 = sysm.q_m0 if site == "master" else sysm.q_s0
        qd0 = sysm.qd_m0 if site == "master" else sysm.qd_s0
        if isinstance(ctl, RealisticController):
            tau0 = ctl.rest_torque(site, chain, q0)
        else:
            qt = rest_packet(chain, q0, qd0, np.zeros(chain.r), np.zeros(chain.n))[:chain.n]
            model = ctl.master if site == "master" else ctl.slave
            tau0 = np.asarray(model_terms(model, qt, np.zeros(chain.n)).G, dtype=float)
        pl = robot_plant(sysm, site)
        fr = (sysm.operator if site == "master" else sysm.environment).exogenous_force
        c0 = tuple(np.asarray(a[0], dtype=float) for a in (fr.offset, fr.amplitude, fr.omega_rad_s, fr.phase_rad))
        f0 = np.asarray(robot_force(pl, 0.0, np.concatenate((q0, qd0)), c0), dtype=float)
        out[site] = (rest_packet(chain, q0, qd0, f0, tau0), tau0)
    return out


def make_device(scenario, site: str, clock, *, compiled: bool, plant: str | None = None, notify=None,
                realtime: bool = False, rest_torque=None):
    """The device of one site: the scenario's plant (``simulation.plant``: the project's or MuJoCo's) with the
    robot's sensors and actuators. ``realtime``: a tick a little longer than ``max_step_s`` takes one plant step."""
    sc, rw = scenario, scenario.realism
    plant = plant or getattr(sc.options, "plant", None) or getattr(sc, "plant", "project")
    try:
        require_plant(plant)
    except PlantError as err:
        raise DeviceError(str(err)) from None
    rate = sc.options.rate_hz
    if plant == "mujoco":
        from bilateral.realtime.mujoco_device import mujoco_device
        try:
            return mujoco_device(sc, site, clock, rest_torque=rest_torque)
        except ValueError as err:
            raise DeviceError(f"the {site}'s MuJoCo device: {err}") from None
    from bilateral.sim.engine import tableaus_of
    max_step = sc.options.max_step_s
    if realtime:
        max_step = max(max_step, 1.5 / rate)
    sens = act = None
    if rw is not None:
        sens = rw.sensors_master if site == "master" else rw.sensors_slave
        act = rw.actuator_master if site == "master" else rw.actuator_slave
    kw = dict(sensors=sens, actuator=act, rate_hz=rate, max_step_s=max_step, duration_s=sc.options.duration_s,
              force_rate=sc.options.exogenous_force_rate == "analytic", seed=sc.options.seed,
              tableau=tableaus_of(sc.options)[0], rest_torque=rest_torque)
    if compiled:
        try:
            from bilateral.realtime.native import compiled_device
            return simulated_robot(sc.system, site, clock, compiled=compiled_device(notify), **kw)
        except Exception as err:          # no numba, casadi or compiler, or a model that cannot be traced
            if notify is not None:
                notify(f"the {site} device runs in Python ({err})")
    return simulated_robot(sc.system, site, clock, **kw)


def build_site(scenario, name: str, device, transport, settings, *, placement: str, tick, rest, clock,
               compiled: bool, initial: bool, notify=None) -> Site:
    """The site ``name`` of a scenario: the controller site (``placement``) with the controller's ``tick``, or the
    remote site. ``rest``: :func:`rest_state`; ``initial``: hold the peer's rest packet (or command) before the
    first arrival (lock-step; the site processes learn it in the handshake)."""
    sc = scenario
    peer = SITES[1 - SITES.index(name)]
    rw = sc.realism
    net = rw.network if rw is not None else None
    if isinstance(tick, LocalTick):
        return _local_site(sc, name, peer, net, device, transport, settings, tick, clock, compiled, initial, notify)
    controller = placement == name
    if initial:
        initial_peer = rest[peer][0] if controller else rest[name][1]
    else:
        initial_peer = None
    peer_n = (sc.system.slave if name == "master" else sc.system.master).n
    kw = dict(tick=tick if controller else None, model=site_model(sc, name), peer_n=peer_n, sigma=sc.system.sigma,
              force_rate=sc.options.exogenous_force_rate == "analytic",
              hold_measurements=net is None or net.measurements.on_loss == "hold",
              hold_commands=net is None or net.commands.on_loss == "hold", initial_peer=initial_peer, clock=clock)
    return _site(sc, name, device, transport, settings, compiled, notify, "tick", kw)


def _local_site(sc, name, peer, net, device, transport, settings, tick: LocalTick, clock, compiled, initial,
                notify) -> Site:
    """A site-local law's site: its half, the payloads at rest, the hold policy of the channel that reaches it."""
    from bilateral.models.network import Network
    into = directions(net or Network())["to_master" if name == "master" else "to_slave"]
    peer_n = (sc.system.slave if name == "master" else sc.system.master).n
    kw = dict(tick=None, model=site_model(sc, name), peer_n=peer_n, sigma=sc.system.sigma,
              force_rate=sc.options.exogenous_force_rate == "analytic", hold_measurements=into.on_loss == "hold",
              hold_commands=into.on_loss == "hold", initial_peer=tick.payloads[peer] if initial else None,
              clock=clock, half=tick.halves[name], initial_payload=tick.payloads[name])
    return _site(sc, name, device, transport, settings, compiled, notify, "half", kw)


def _site(sc, name, device, transport, settings, compiled, notify, what: str, kw) -> Site:
    """The site compiled where it can be (``what`` it runs: its "tick" or its "half"), else in Python, saying why."""
    if compiled:
        try:
            from bilateral.realtime.native import compiled_site
            return Site(name, device, transport, settings, sc.options.rate_hz, compiled=compiled_site(notify), **kw)
        except Exception as err:          # no numba, casadi or compiler, or a model that cannot be traced
            if notify is not None:
                notify(f"the {name} site's {what} runs in Python ({err})")
    return Site(name, device, transport, settings, sc.options.rate_hz, **kw)


def log_header(scenario, site: str, controller_name: str, settings, placement: str, device=None, *,
               ticks: int) -> dict:
    """What a site log's header line says of the run (``truth``: the device knows its true state; ``ticks``: how
    many the run is to have, 0 … ticks − 1, by which the merge judges it complete)."""
    from bilateral._version import __version__
    return {"format": "bilateral site log", "version": 2, "site": site, "placement": placement, "ticks": int(ticks),
            "truth": device is None or hasattr(device, "truth_into"),
            "controller": controller_name, "scenario": scenario.name, "rate_hz": scenario.options.rate_hz,
            "scenario_data": scenario.data,
            "settings": {k: getattr(settings, k) for k in settings.__dataclass_fields__}, "package": __version__}
