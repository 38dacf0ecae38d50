"""Both sites of a teleoperator in one process, tick by tick on a virtual clock.

:func:`run_lockstep` runs the two sites of a scenario with their packets
through an :class:`~bilateral.realtime.transport.InProcessLink` (the
simulator's network model: the same delays, jitter and losses for the same
seed), their devices on a :class:`~bilateral.realtime.devices.TickClock`.
Deterministic; with the scenario's sensors, actuators and network it
reproduces the sampled simulation of the same scenario and rate
(``tests/test_teleop.py``), on the reference sites and the compiled ones.
"""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

from bilateral.realtime.build import (
    LocalTick,
    build_site,
    controller_tick,
    log_header,
    make_device,
    placement_of,
    rest_state,
    teleop_settings,
)
from bilateral.realtime.devices import TickClock
from bilateral.realtime.merge import merge_logs
from bilateral.realtime.recording import SiteLog
from bilateral.realtime.settings import SITES, TeleopSettings
from bilateral.realtime.transport import InProcessLink


def run_lockstep(scenario, controller_name: str, *, settings: TeleopSettings | None = None, compiled: bool = False,
                 ticks: int | None = None, out_dir=None, spike: tuple | None = None, plant: str | None = None,
                 emulate_network: bool = True, notify=None, progress=None, compiled_site: bool | None = None,
                 compute_s: float = 0.0):
    """Both sites in one process on a virtual clock (module docstring); returns ``(result, sites)``.

    ``ticks``: how many (default: the scenario's rows in sampled mode, duration × rate + 1).
    ``spike``: ``(start_s, length_s, extra_delay_s)``, a delay spike on both channels.
    ``emulate_network``: deliver packets with the scenario's ``[network]`` delays and losses (else at once).
    ``out_dir``: where the site logs go (default: a temporary directory, removed).
    ``progress``: called with the completed fraction now and then.
    ``plant``: ``"project"`` or ``"mujoco"`` (default: the scenario's ``simulation.plant``).
    ``compiled``: the devices' plants and chains compiled; ``compiled_site``: the sites' ticks compiled (default: as
    ``compiled``). ``compute_s``: a tick's compute time: each site's torque is written this long after its reading
    (the devices' plants move on meanwhile, as in real time; 0: at once, as in the sampled simulation).
    """
    wall0 = time.perf_counter()
    sc = scenario
    plant = plant or getattr(sc, "plant", "project")
    settings = settings or teleop_settings(sc)
    rate = sc.options.rate_hz
    n_ticks = ticks if ticks is not None else int(round(sc.options.duration_s * rate)) + 1
    placement = placement_of(sc)
    clock = TickClock(rate)
    rw = sc.realism
    net = rw.network if (rw is not None and emulate_network) else None
    to_c = net.measurements if net is not None else None
    to_r = net.commands if net is not None else None
    to_master, to_slave = (to_c, to_r) if placement == "master" else (to_r, to_c)
    tick, ctl = controller_tick(sc, controller_name)
    local = isinstance(tick, LocalTick)           # (two halves read each other's packets a tick late at the least)
    link = InProcessLink(n_ticks, rate, to_master, to_slave, seed=sc.options.seed, min_lag=1 if local else 0)
    if spike is not None:
        link.spike(int(round(spike[0] * rate)), int(round(spike[1] * rate)), int(math.ceil(spike[2] * rate - 1e-9)))
    rest = rest_state(sc, ctl)
    tmp = None
    if out_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="bilateral-lockstep-")
        out_dir = tmp.name
    out = Path(out_dir)
    sites = {}
    for name in SITES:
        dev = make_device(sc, name, clock, compiled=compiled, plant=plant, notify=notify, rest_torque=rest[name][1])
        site = build_site(sc, name, dev, link.end(name), settings, placement=placement, tick=tick, rest=rest,
                          clock=clock, compiled=compiled if compiled_site is None else compiled_site, initial=True,
                          notify=notify)
        site.log = SiteLog(out / f"{name}.log", log_header(sc, name, ctl.name, settings, placement, dev, ticks=n_ticks),
                           site.log_columns(), settings.log_flush_s)
        site.epoch = 0.0
        dev.enable()
        sites[name] = site
    c, r = sites[placement], sites["slave" if placement == "master" else "master"]
    try:
        for k in range(n_ticks):
            clock.tick = k
            link.tick = k
            clock.within = 0.0
            t = clock()
            for s in (c, r):
                s._deadline = t
            r.begin(k, t)
            c.begin(k, t)
            clock.within = compute_s         # the torques are written this long after the readings
            c.poll(t)
            c.finish(clock())
            r.poll(t)
            r.finish(clock())
            if progress is not None and k % max(1, n_ticks // 20) == 0:
                progress(k / n_ticks)
    finally:
        for s in sites.values():
            s.log.close()
    result = merge_logs(out / "master.log", out / "slave.log", sc, ctl)
    result.metadata["options"] = vars(sc.options).copy()
    ran = {name: ("compiled" if s.compiled else "python") + " site, " + (
        "compiled" if getattr(s.device, "compiled", False) else "python") + " device" for name, s in sites.items()}
    result.metadata.update(engine="lockstep", ran=ran, plant=plant,
                           wall_time_s=time.perf_counter() - wall0, packets_lost=dict(link.lost),
                           dropped={k: dict(s.receiver.dropped) for k, s in sites.items()})
    if tmp is not None:
        tmp.cleanup()
    return result, sites
