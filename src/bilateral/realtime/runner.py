"""Running the two sites: in lock-step in one process, or each in real time in its own process.

:func:`run_lockstep`
    both sites in one process, tick by tick on a virtual clock, packets through
    an :class:`~bilateral.realtime.transport.InProcessLink` (the simulator's
    network model). Deterministic; with no delay it reproduces the sampled
    simulation of the same scenario and rate. Also the loop of MuJoCo as a plant.
:func:`run_site`
    one site at its rate on the monotonic clock (absolute deadlines
    ``epoch + k / rate``; the site sleeps until 0.3 ms before a deadline, then
    spins), over Zenoh or UDP, with the handshake that agrees on the epoch, the
    live status line, signal handling and its log.
:func:`merge_logs`
    the two site logs of a run as one :class:`~bilateral.sim.result.Result`.
"""

from __future__ import annotations

import gc
import json
import math
import os
import signal
import sys
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from bilateral._version import __version__
from bilateral.models.robots.base import model_terms, smallest_singular_value
from bilateral.realtime.devices import Device, DeviceError, SimulatedRobot, TickClock
from bilateral.realtime.messages import MODES
from bilateral.realtime.recording import SiteLog, read_events, read_log
from bilateral.realtime.site import SITES, Site, TeleopSettings
from bilateral.realtime.transport import FaultyTransport, InProcessLink, TransportError, UdpTransport, ZenohTransport
from bilateral.sim.result import Result

#: how long before a deadline a site stops sleeping and spins (the scheduler's wake-up latency, with margin)
SPIN_S = 1.5e-4
#: idle time a site needs before a deadline to print its live status there (it takes up to ~0.2 ms)
IDLE_WORK_S = 4e-4
#: the sleep between two looks for the peer's packet while a site waits for it (sleeping, not spinning, leaves
#: the transport's own threads the CPU they need to deliver it)
POLL_SLEEP_S = 2e-5


def pin_cpu(cpu, site_name: str) -> None:
    """Keep this process on one CPU (``teleop.cpu``; default: the master on the first, the slave on the last): a
    loop that migrates between CPUs starts every tick with cold caches. Nothing where the OS cannot."""
    try:
        cpus = sorted(os.sched_getaffinity(0))
        if len(cpus) < 2 and cpu is None:
            return
        want = cpu if cpu is not None else (cpus[0] if site_name == "master" else cpus[-1])
        os.sched_setaffinity(0, {want})
    except (AttributeError, OSError, ValueError):
        pass


def realtime_priority(priority: int) -> str:
    """Put this process's threads under SCHED_FIFO at ``priority`` (1-99); returns why not (empty: done).

    The loop thread, and one below it the transport's workers (Zenoh's runtime, which delivers the packets the
    loop waits for): with the loop alone at real-time priority the workers waited behind it and everything else,
    and Zenoh's p99 round trip doubled; with the workers at the loop's priority, a killed peer's teardown (done
    by whichever of its threads exits last) held the loop for 9 ms. All of them sleep most of each tick, leaving
    the CPU to the rest of the machine; the kernel's real-time throttling (95 % of each second by default) bounds
    a thread that would not."""
    if not 1 <= priority <= 99:
        return f"a SCHED_FIFO priority is 1-99 (got {priority})"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except AttributeError:
        return "this platform has no SCHED_FIFO"
    except OSError as e:
        return f"SCHED_FIFO refused ({e.strerror}: it needs root or CAP_SYS_NICE)"
    try:      # the process's other threads too: the transport's workers deliver what the loop waits for
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tids = []
    me = threading.get_native_id()
    for tid in tids:           # one below the loop: a dying peer's teardown in one of them cannot hold the loop
        if tid != me:
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(max(1, int(priority) - 1)))
            except OSError:
                pass
    return ""


def tighten_timer_slack() -> None:
    """Ask Linux for 1 µs timer slack (default 50 µs) so that short sleeps end when asked; elsewhere nothing."""
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(29, 1000, 0, 0, 0)          # PR_SET_TIMERSLACK, in ns
    except (OSError, AttributeError):
        pass

#: exit statuses of a site process
EXIT = {"completed": 0, "peer stopped": 3, "peer lost": 4, "no peer": 5, "device fault": 6, "SIGINT": 130,
        "SIGTERM": 143}


class ControllerTick:
    """The controller site's law: one tick of :func:`bilateral.sim.loop.controller_step`, as the simulator's.

    ``compiled``: the tick as a :class:`~bilateral.sim.kernels.TickKernel` (the
    same function traced and compiled; about 4 µs a tick instead of 300 µs), else
    the Python function itself. Scenario sensors, actuators and networks are
    the devices' and the transport's business: this is the bare law.
    """

    def __init__(self, controller, system, rate_hz: float, compiled: bool = False, notify=None):
        from bilateral.sim.engine import reference_params
        self.recon = None               # the reconstructed force channel of a realistic controller, where it has it
        if getattr(controller, "force_channel", None) == "reconstructed":
            p = controller.params
            self.recon = (p.inner.model, p.anchor_h, p.anchor_e, p.a_fr_h, p.a_fr_e, float(rate_hz))
        #: feed the observers the torques applied (actuator limits or lag make them differ from the commands), as
        #: the realistic controller of the simulator does; else the law's own step, as the sampled simulator
        self.applied_to_observers = bool(getattr(controller, "discrete", False)) and \
            not controller.params.observer_sees_command
        self._fr = None                 # (f̂_h^r, f̂_e^r, their derivatives) of the last tick
        self.last_meas = None           #: the measurement the last tick used (with the reconstructed ḟ^r)
        self.controller = getattr(controller, "inner", controller)
        self.name = self.controller.name
        self.master = getattr(self.controller, "master", system.master)
        self.slave = getattr(self.controller, "slave", system.slave)
        self.lp = reference_params(system, self.controller)
        self.period = 1.0 / rate_hz
        self.rate = float(rate_hz)
        self.state_size = int(self.controller.state_size)
        self.signal_names = tuple(self.controller.signal_names)
        self.signal_sizes = tuple(self.controller.signal_sizes)
        self.kernel = None
        if compiled:
            try:
                from bilateral.sim.kernels import TickKernel
                self.kernel = TickKernel(self.lp, self.master.traceable_model(), self.slave.traceable_model(),
                                         self.state_size, notify=notify)
            except Exception as err:             # no casadi / compiler, or a law that cannot be traced
                (notify or _stderr)(f"the {self.name} controller ticks in Python ({err})")

    def _terms(self, meas):
        return (model_terms(self.master, meas.q_m, meas.qd_m), model_terms(self.slave, meas.q_s, meas.qd_s))

    def _reconstruct(self, meas, first: bool):
        """ḟ^r from the readings, as the simulator's ``"reconstructed"`` channel: (3) inverted with the
        controller's assumed B, K and anchors, then the filtered derivative (:mod:`bilateral.control.realistic`)."""
        from bilateral.models.interaction import intended_force
        from bilateral.models.sensors import velocity_step
        model, anchor_h, anchor_e, a_h, a_e, rate = self.recon
        cm, cs = self._terms(meas)
        fr_h = intended_force(meas.f_h, cm.x, cm.J @ meas.qd_m, model.b_h, model.k_h, anchor_h)
        fr_e = intended_force(meas.f_e, cs.x, cs.J @ meas.qd_s, model.b_e, model.k_e, anchor_e)
        if first or self._fr is None:
            d_h, d_e = np.zeros_like(fr_h), np.zeros_like(fr_e)
        else:
            d_h = velocity_step(self._fr[0], self._fr[2], fr_h, rate, a_h)
            d_e = velocity_step(self._fr[1], self._fr[3], fr_e, rate, a_e)
        self._fr = (fr_h, fr_e, d_h, d_e)
        return meas._replace(dfr_h=d_h, dfr_e=d_e)

    def init(self, meas) -> np.ndarray:
        if self.recon is not None:
            meas = self._reconstruct(meas, True)
        return np.asarray(self.controller.init(meas, *self._terms(meas)), dtype=float)

    def step(self, state, meas, applied=None, observers_see_applied: bool = False):
        """``τ_m, τ_s`` and the next state for this tick's measurement; ``applied``: the torques each robot's
        actuators applied over the last tick, which the observers take where :attr:`applied_to_observers` or
        ``observers_see_applied`` (a ramp) says so (else the law's own step, the sampled simulator's)."""
        if self.recon is not None:
            meas = self._reconstruct(meas, False)
        self.last_meas = meas
        if (self.applied_to_observers or observers_see_applied) and applied is not None:
            from bilateral.control.base import LAW_PARTS
            parts = LAW_PARTS[type(self.lp)]
            cm, cs = self._terms(meas)
            tau_m, tau_s, _, sig = parts.command(self.lp, state, meas, cm, cs)
            u = parts.observer_input(self.lp, meas, cm, cs, applied[0], applied[1])
            return tau_m, tau_s, state + parts.observe(self.lp, state, meas, cm, cs, u, sig) / self.rate
        if self.kernel is not None:
            from bilateral.sim.kernels import measurement_vector
            return self.kernel(state, measurement_vector(meas), self.period)   # views of a fresh array
        from bilateral.sim.loop import controller_step
        return controller_step(self.lp, self.master, self.slave, state, meas, self.period)

    def signals(self, state, meas) -> np.ndarray:
        """The controller's recorded signals (d̂, …) at this state and measurement (for the merged result)."""
        from bilateral.sim.loop import call_law
        return np.asarray(call_law(self.lp, state, meas, *self._terms(meas))[3], dtype=float)


def _stderr(msg: str) -> None:
    print(f"bilateral: {msg}", file=sys.stderr, flush=True)


def teleop_settings(scenario, **overrides) -> TeleopSettings:
    """The scenario's ``[teleop]`` settings (validated when the scenario was read), with overrides."""
    base = getattr(scenario, "teleop", None) or TeleopSettings()
    return replace(base, **{k: v for k, v in overrides.items() if v is not None})


def placement_of(scenario) -> str:
    """Where the controller runs: the scenario's ``network.placement``, the master when it says none."""
    rw = scenario.realism
    p = rw.network.placement if rw is not None else "none"
    return "master" if p == "none" else p


def make_device(scenario, site: str, clock, *, compiled: bool, plant: str = "project", notify=None, rate_hz=None,
                realtime: bool = False):
    """The device of one site for a scenario: its plant (the project's, or MuJoCo's) with its sensors and actuator."""
    sc, rw = scenario, scenario.realism
    rate = rate_hz or sc.options.rate_hz
    max_step = sc.options.max_step_s
    if realtime:                       # a tick a little longer than max_step must not take two steps
        max_step = max(max_step, 1.5 / rate)
    if plant == "mujoco":
        from bilateral.realtime.mujoco_device import mujoco_device
        try:
            return mujoco_device(sc, site, clock)
        except ValueError as err:
            raise DeviceError(f"the {site}'s MuJoCo device: {err}") from None
    sens = act = None
    if rw is not None:
        sens = rw.sensors_master if site == "master" else rw.sensors_slave
        act = rw.actuator_master if site == "master" else rw.actuator_slave
    return SimulatedRobot(sc.system, site, clock, sensors=sens, actuator=act, rate_hz=rate, max_step_s=max_step,
                          duration_s=sc.options.duration_s, force_rate=sc.options.exogenous_force_rate == "analytic",
                          seed=sc.options.seed, compiled=compiled, notify=notify)


def site_model(scenario, site: str):
    """The site's model of its own robot (the controllers' view where it differs: model mismatch)."""
    view = scenario.controller_system or scenario.system
    return view.master if site == "master" else view.slave


def build_site(name, placement, device, model, transport, settings, rate_hz, controller, *, peer_n, clock,
               force_rate: bool, sigma: float, compiled: bool, notify=None) -> Site:
    """The site: its tick compiled (:class:`~bilateral.realtime.compiled_site.CompiledSite`) where ``compiled``
    and it can be, else :class:`Site` (with its safe hold compiled where ``compiled``), saying why when it asked."""
    ctl = controller if placement == name else None
    if compiled:
        try:
            from bilateral.realtime.compiled_site import CompiledSite
            return CompiledSite(name, placement, device, model, transport, settings, rate_hz, ctl, peer_n=peer_n,
                                clock=clock, force_rate=force_rate, sigma=sigma, notify=notify)
        except ImportError as err:
            reason = f"numba is missing ({err}; the fast extra has it)"
        except Exception as err:          # a device, controller or model the compiled tick does not cover
            reason = str(err)
        if notify is not None:
            notify(f"the {name} site's tick runs in Python: {reason}")
    site = Site(name, placement, device, model, transport, settings, rate_hz, ctl, peer_n=peer_n, clock=clock,
                force_rate=force_rate, sigma=sigma)
    if compiled:
        site.compile_hold(notify)
    return site


def _log_header(scenario, site, controller_name, rate_hz, settings, placement) -> dict:
    return {"format": "bilateral site log", "version": 1, "site": site, "placement": placement,
            "controller": controller_name, "scenario": scenario.name, "rate_hz": rate_hz,
            "settings": {k: getattr(settings, k) for k in settings.__dataclass_fields__}, "package": __version__}


# -- lock-step ----------------------------------------------------------------------------------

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
    ``compiled_site``: run the sites' ticks compiled where they can be (default: as ``compiled``).
    ``compute_s``: a tick's compute time: each site's torque is written this long after its reading (the devices'
    plants move on meanwhile, as in real time; 0: at once, as in the sampled simulation).
    """
    wall0 = time.perf_counter()
    plant = plant or getattr(scenario, "plant", "project")
    settings = settings or teleop_settings(scenario)
    sc = scenario
    rate = sc.options.rate_hz
    n_ticks = ticks if ticks is not None else int(round(sc.options.duration_s * rate)) + 1
    placement = placement_of(sc)
    clock = TickClock(rate)
    rw = sc.realism
    net = rw.network if (rw is not None and emulate_network) else None
    to_c = net.measurements if net is not None else None
    to_r = net.commands if net is not None else None
    to_master, to_slave = (to_c, to_r) if placement == "master" else (to_r, to_c)
    link = InProcessLink(n_ticks, rate, to_master, to_slave, seed=sc.options.seed)
    if spike is not None:
        link.spike(int(round(spike[0] * rate)), int(round(spike[1] * rate)), int(math.ceil(spike[2] * rate - 1e-9)))
    ctl = ControllerTick(sc.controller(controller_name), sc.controller_system or sc.system, rate, compiled, notify)
    tmp = None
    if out_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="bilateral-lockstep-")
        out_dir = tmp.name
    out = Path(out_dir)
    sites = {}
    now = clock
    for name in SITES:
        dev = make_device(sc, name, clock, compiled=compiled, plant=plant, notify=notify)
        peer_n = (sc.system.slave if name == "master" else sc.system.master).n
        site = build_site(name, placement, dev, site_model(sc, name), link.end(name), settings, rate, ctl,
                          peer_n=peer_n, clock=now, force_rate=sc.options.exogenous_force_rate == "analytic",
                          sigma=sc.system.sigma, compiled=compiled if compiled_site is None else compiled_site)
        site.log = SiteLog(out / f"{name}.log", _log_header(sc, name, ctl.name, rate, settings, placement),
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
    result.metadata.update(engine="lockstep" + (" (compiled)" if compiled else ""), plant=plant,
                           wall_time_s=time.perf_counter() - wall0,
                           packets_lost=dict(link.lost),
                           dropped={k: dict(s.receiver.dropped) for k, s in sites.items()})
    if tmp is not None:
        tmp.cleanup()
    return result, sites


# -- the merge ----------------------------------------------------------------------------------

def merge_logs(master_log, slave_log, scenario, ctl: ControllerTick) -> Result:
    """The two site logs of a run as one :class:`Result` (the simulator's signals, by tick).

    Positions, speeds and forces are each site's readings, torques the ones its
    device applied, ``d_m``/``d_s`` the devices' true disturbances (NaN for a real
    device), and the controller's signals (d̂, …) are recomputed from the state
    and measurement the controller site logged. Ticks present in both logs are
    kept. ``mode_m``/``mode_s`` hold each site's safety mode (index into
    :data:`~bilateral.realtime.messages.MODES`).
    """
    from bilateral.control.base import Measurement
    hm, m = read_log(master_log)
    hs, s = read_log(slave_log)
    placement = hm["placement"]
    cl = m if placement == "master" else s
    ticks = np.intersect1d(m["tick"][:, 0], s["tick"][:, 0])
    im = np.searchsorted(m["tick"][:, 0], ticks)
    is_ = np.searchsorted(s["tick"][:, 0], ticks)
    ic = im if placement == "master" else is_

    def pick(cols, idx, key):
        return np.ascontiguousarray(cols[key][idx])
    sysm = scenario.system
    q_m, qd_m, q_s, qd_s = pick(m, im, "q"), pick(m, im, "qd"), pick(s, is_, "q"), pick(s, is_, "qd")
    x_m = np.array([sysm.master.h(q) for q in q_m]).reshape(len(ticks), -1)
    x_s = np.array([sysm.slave.h(q) for q in q_s]).reshape(len(ticks), -1)
    f_h, f_e = pick(m, im, "force"), pick(s, is_, "force")
    sig_sizes = dict(zip(ctl.signal_names, ctl.signal_sizes))
    sig = np.full((len(ticks), sum(ctl.signal_sizes)), np.nan)
    state, dfr_h, dfr_e = pick(cl, ic, "state"), pick(cl, ic, "dfr_h"), pick(cl, ic, "dfr_e")
    for i in range(len(ticks)):
        if np.all(np.isfinite(state[i])):
            t = ticks[i] / hm["rate_hz"]
            meas = Measurement(t, q_m[i], qd_m[i], q_s[i], qd_s[i], f_h[i], f_e[i], dfr_h[i], dfr_e[i], np.zeros(0))
            try:
                with np.errstate(all="ignore"):
                    sig[i] = ctl.signals(state[i], meas)
            except (np.linalg.LinAlgError, ArithmeticError, ValueError):   # a singular pose: no signals there
                pass
    signals = {"q_m": q_m, "qd_m": qd_m, "q_s": q_s, "qd_s": qd_s, "x_m": x_m, "x_s": x_s, "f_h": f_h, "f_e": f_e,
               "tau_m": pick(m, im, "tau"), "tau_s": pick(s, is_, "tau"), "e_P": x_m - sysm.alpha * x_s,
               "e_F": f_h + sysm.beta * f_e, "d_m": pick(m, im, "d"), "d_s": pick(s, is_, "d")}
    o = 0
    for name, size in sig_sizes.items():
        signals[name] = sig[:, o:o + size]
        o += size
    signals["sv_min_m"] = np.array([[smallest_singular_value(sysm.master.J(q))] for q in q_m]).reshape(-1, 1)
    signals["sv_min_s"] = np.array([[smallest_singular_value(sysm.slave.J(q))] for q in q_s]).reshape(-1, 1)
    signals["mode_m"], signals["mode_s"] = pick(m, im, "mode"), pick(s, is_, "mode")
    engaged = MODES.index("engaged")
    complete = len(ticks) > 0 and bool(np.all(signals["mode_m"] == engaged) and np.all(signals["mode_s"] == engaged))
    events = read_events(master_log) + read_events(slave_log)
    meta = {"controller": ctl.name, "mode": "sampled", "rate_hz": hm["rate_hz"], "status": "completed"
            if complete else "stopped", "stop_reason": None if complete else _first_cause(events),
            "engine": "teleop", "version": __version__, "placement": placement, "events": events,
            "teleop": {"master": hm.get("settings"), "ticks": int(len(ticks))}}
    t = ticks / hm["rate_hz"]
    return Result(t, signals, scenario.data, meta)


def _first_cause(events) -> str:
    for ev in events:
        if ev.get("to") in ("safe", "stopped") and ev.get("cause") != "completed":
            when = ev.get("time_s")
            return f"{ev['site']} site: {ev['to']} at t = {when if when is None else round(when, 4)} s ({ev['cause']})"
    return "a site was not engaged throughout"


# -- real time ----------------------------------------------------------------------------------

def sleep_until(deadline: float, clock=time.monotonic, idle=None, every_s: float = 2e-4) -> None:
    """Sleep until ``SPIN_S`` before ``deadline``, then spin to it; ``idle(left)`` is called every ``every_s`` while
    sleeping, with the time left to the deadline (a remote site takes its command as it arrives: the round trip is
    then measured at receipt)."""
    while True:
        left = deadline - clock()
        if left <= 0:
            return
        if left > SPIN_S:
            if idle is None:
                time.sleep(left - SPIN_S)
            else:
                time.sleep(min(left - SPIN_S, every_s))
                idle(deadline - clock())


def _addresses(settings: TeleopSettings) -> tuple[str, str]:
    """The master's and the slave's address of the run's transport."""
    if settings.transport == "zenoh":
        return settings.master_endpoint, settings.slave_endpoint
    return settings.master_udp, settings.slave_udp


def _loopback(settings: TeleopSettings) -> bool:
    return all(("127.0.0.1" in a or "localhost" in a or "[::1]" in a) for a in _addresses(settings))


def same_clock(settings: TeleopSettings) -> bool:
    """Do both sites read one monotonic clock (``teleop.same_clock``; auto: both addresses are loopback)?"""
    if settings.same_clock != "auto":
        return settings.same_clock == "yes"
    return _loopback(settings)


def host_liveness(settings: TeleopSettings) -> str:
    """Why the sites do not watch each other's process on this host (``teleop.host_liveness``); empty: they do."""
    from bilateral.realtime import liveness
    if settings.host_liveness == "no":
        return "teleop.host_liveness = \"no\""
    if settings.host_liveness == "auto" and not _loopback(settings):
        return "the sites' addresses are not both loopback"
    return liveness.available()


def open_transport(site: str, settings: TeleopSettings):
    """This site's transport of ``settings.transport`` (zenoh or udp)."""
    if settings.transport == "zenoh":
        own, peer = ((settings.master_endpoint, settings.slave_endpoint) if site == "master" else
                     (settings.slave_endpoint, settings.master_endpoint))
        return ZenohTransport(site, own, peer, scouting=settings.multicast_scouting == "on")
    if settings.transport == "udp":
        own, peer = ((settings.master_udp, settings.slave_udp) if site == "master" else
                     (settings.slave_udp, settings.master_udp))
        return UdpTransport(own, peer)
    raise TransportError(f"a site process needs teleop.transport = \"zenoh\" or \"udp\" (got {settings.transport!r}; "
                         "\"inprocess\" runs both sites in one process)")


class _Stop:
    def __init__(self):
        self.cause: str | None = None

    def __call__(self, signum, frame):
        self.cause = signal.Signals(signum).name


def run_site(scenario, site_name: str, controller_name: str, out_dir, *, settings: TeleopSettings | None = None,
             duration_s: float | None = None, compiled: bool = True, status=None, plant: str | None = None,
             device=None) -> int:
    """One site in real time until the run's end, a signal or the peer's end; returns the exit status (:data:`EXIT`).

    Writes ``<out_dir>/<site>.log`` (and its events) as it runs and
    ``<out_dir>/<site>.timing.json`` at the end. ``device``: this site's device instead of the simulated one (a
    :class:`~bilateral.realtime.devices.Device`, or a factory called with ``(scenario, site, clock)``; the clock
    gives the run's time in s, 0 at tick 0).
    """
    settings = settings or teleop_settings(scenario)
    sc = scenario
    plant = plant or getattr(sc, "plant", "project")
    rate = sc.options.rate_hz
    period = 1.0 / rate
    duration = sc.options.duration_s if duration_s is None else duration_s
    n_ticks = int(round(duration * rate)) + 1
    placement = placement_of(sc)
    say = status or (lambda line: print(line, file=sys.stderr, flush=True))
    stop = _Stop()
    old = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    clock = time.monotonic
    ctl = ControllerTick(sc.controller(controller_name), sc.controller_system or sc.system, rate, compiled,
                         notify=lambda msg: say(f"{site_name}: {msg}")) if placement == site_name else None
    epoch_box = [-1.0]

    def device_clock():
        e = epoch_box[0]
        return max(0.0, clock() - e) if e >= 0 else 0.0
    if device is not None:            # a real device: a factory called with (scenario, site, clock)
        dev = device(sc, site_name, device_clock) if callable(device) else device
        if not isinstance(dev, Device):
            raise DeviceError(f"{dev!r} is not a device: it needs n, r, limits, read(), write(), enable(), disable() "
                              "(bilateral.realtime.devices.Device)")
    else:
        dev = make_device(sc, site_name, device_clock, compiled=compiled, plant=plant, realtime=True,
                          notify=lambda msg: say(f"{site_name}: {msg}"))
    transport = open_transport(site_name, settings)
    alive = None
    why_not = host_liveness(settings)
    if not why_not:                   # a killed peer seen within a tick, not after the watchdog (liveness)
        from bilateral.realtime import liveness
        key = liveness.key_of(settings.transport, *_addresses(settings))
        try:
            alive = liveness.Alive(key, site_name)
            watch = liveness.PeerWatch(key, SITES[1 - SITES.index(site_name)])
            transport = liveness.WatchedTransport(transport, watch)
        except OSError as e:
            say(f"{site_name}: the host liveness could not start ({e}); the watchdog alone watches the peer")
    elif settings.host_liveness == "yes":
        say(f"{site_name}: teleop.host_liveness: {why_not}; the watchdog alone watches the peer")
    if settings.fault_drop_fraction > 0 or settings.fault_spike_s > 0:
        transport = FaultyTransport(transport, lambda: clock() - epoch_box[0] if epoch_box[0] >= 0 else -1.0,
                                    drop_fraction=settings.fault_drop_fraction, spike_at_s=settings.fault_spike_at_s,
                                    spike_s=settings.fault_spike_s, seed=1 + SITES.index(site_name))
    peer_n = (sc.system.slave if site_name == "master" else sc.system.master).n
    site = build_site(site_name, placement, dev, site_model(sc, site_name), transport, settings, rate, ctl,
                      peer_n=peer_n, clock=clock, force_rate=sc.options.exogenous_force_rate == "analytic",
                      sigma=sc.system.sigma, compiled=compiled, notify=lambda msg: say(f"{site_name}: {msg}"))
    site.estimate_offset = not same_clock(settings)
    site.last_tick = n_ticks - 1
    out = Path(out_dir)
    site.log = SiteLog(out / f"{site_name}.log", _log_header(sc, site_name, controller_name, rate, settings, placement),
                       site.log_columns(), settings.log_flush_s)
    pin_cpu(settings.cpu if settings.cpu >= 0 else None, site_name)
    warm_up(site)
    status_line(site)             # (its first call costs ~20 ms: not in the loop)
    tighten_timer_slack()
    if settings.realtime_priority > 0:       # (after the warm-up, which may compile: not at real-time priority)
        why = realtime_priority(int(settings.realtime_priority))
        if why:
            say(f"{site_name}: teleop.realtime_priority: {why}; the loop runs under the normal scheduler")
    gc.collect()
    gc.freeze()                   # no collector pauses inside the loop: its few cycles wait for the end
    gc.disable()
    dev.enable()
    outcome = "completed"
    t_start = clock()
    next_status = t_start + settings.status_interval_s
    k_hand = 0
    deadline = t_start
    last_heard = t_start
    try:
        # -- the handshake: ticks on this site's own grid until tick 0 of the run is agreed --------------
        while True:
            if stop.cause:
                outcome = stop.cause
                break
            if site_name == "master" and site.epoch < 0 and site.heard >= 20:
                site.epoch = clock() + settings.start_delay_s
            if site.epoch >= 0:
                epoch_box[0] = site.epoch
                k0 = math.floor((clock() - site.epoch) * rate) + 1
                if k0 >= 0:
                    k0 = 0
                    break
                deadline = site.epoch + k0 * period
            else:
                k_hand += 1
                deadline = t_start + k_hand * period
            sleep_until(deadline)
            site._deadline = deadline
            site.begin(-1, clock())
            site.finish(clock())
            if site.heard:
                last_heard = max(last_heard, site.last_valid)
            if clock() - last_heard > settings.connect_timeout_s:
                outcome = "no peer"
                break
        # -- the run -------------------------------------------------------------------------------
        if outcome == "completed":
            say(f"{site_name}: started ({settings.transport}, {rate:g} Hz, controller at the {placement}; "
                f"clock offset to the master {1e6 * site.clock_offset:.0f} µs)")
            safe_since = None
            k = 0
            wait = settings.controller_wait_fraction if site.is_controller else settings.remote_wait_fraction
            site.defer_log = True

            def idle(left):
                nonlocal next_status
                if not site.is_controller:
                    site._drain(clock())
                site.log_pending()
                if left > IDLE_WORK_S:            # the live status: only where it cannot make the next tick late
                    now = clock()
                    if now >= next_status:
                        next_status = now + settings.status_interval_s
                        say(status_line(site))
            while k < n_ticks:
                deadline = site.epoch + k * period
                sleep_until(deadline, idle=idle)
                woke = clock()
                if woke > deadline + period:            # more than a tick late: skip to the current tick
                    k_now = min(n_ticks - 1, int((woke - site.epoch) * rate))
                    site.timing.missed += k_now - k
                    site.timing.skipped += k_now - k
                    if k_now - k >= settings.overrun_ticks:     # the loop cannot keep its rate: nobody controls
                        site.overrun(k_now - k, woke)
                    k = k_now
                    deadline = site.epoch + k * period
                site._deadline = deadline
                site.timing.jitter.append(woke - deadline)
                site.begin(k, woke)
                wait_end = deadline + wait * period
                t_wait0 = clock()
                while not site.poll(clock()) and clock() < wait_end:
                    time.sleep(POLL_SLEEP_S)
                site._waited = clock() - t_wait0
                site.finish(clock())
                k += 1
                if stop.cause:
                    outcome = stop.cause
                    break
                if site.fault:
                    outcome = "device fault"
                    break
                if site.mode in ("safe", "resync"):
                    safe_since = safe_since or clock()
                    if site.peer_mode == "stopped" and clock() - safe_since > 0.05:
                        outcome = "peer stopped"
                        break
                    if clock() - site.last_valid > settings.connect_timeout_s:
                        outcome = "peer lost"
                        break
                else:
                    safe_since = None
    finally:
        # -- the end: the safe state, the peer told, the log flushed -----------------------------------
        site.set_mode("stopped", outcome, clock())
        for _ in range(3):
            try:
                site._send(clock(), "measurement" if not site.is_controller else "command")
            except Exception:
                pass
            time.sleep(period)
        if alive is not None:
            alive.close()             # a normal end: the peer hears of it through the packets just sent
        try:
            dev.write(np.zeros(dev.n))
            dev.disable()
        finally:
            site.log_pending(-1)
            site.log.close()
            transport.close()
            for s, h in old.items():
                signal.signal(s, h)
        injected = getattr(transport, "dropped", 0)
        summary = dict(site.timing.summary(), site=site_name, outcome=outcome, transport=settings.transport,
                       injected_drops=injected, sent=site.seq,
                       rate_hz=rate, dropped=dict(site.receiver.dropped), accepted=site.receiver.accepted,
                       events=site.events, clock_offset_s=site.clock_offset)
        (out / f"{site_name}.timing.json").write_text(json.dumps(summary, indent=1))
        gc.enable()
    say(f"{site_name}: {outcome} after {site.timing.ticks} ticks; " + timing_text(site.timing.summary()))
    return EXIT.get(outcome, 1)


def warm_up(site: Site) -> None:
    """Call the compiled parts once before the clock matters (the first call of a kernel loads it)."""
    rd = site.device.read()
    site.device.write(np.zeros(site.n))
    if hasattr(site.device, "warm_up"):
        site.device.warm_up()
    site.reading = rd
    site.safe_torque()
    if site.controller is not None:
        from bilateral.control.base import Measurement
        sysn = site.peer_n
        z, zr = np.zeros(sysn), np.zeros(site.r)
        meas = (Measurement(0.0, rd.q, rd.qd, z, z, rd.force, zr, zr, zr, np.zeros(0)) if site.name == "master" else
                Measurement(0.0, z, z, rd.q, rd.qd, zr, rd.force, zr, zr, np.zeros(0)))
        try:
            site.controller.step(site.controller.init(meas), meas)
        except (ArithmeticError, ValueError, np.linalg.LinAlgError):      # a zero pose may be singular: only a warm-up
            pass
    if hasattr(site, "warm_up"):           # a compiled tick: its phases loaded (or compiled once) before the clock
        site.warm_up()


def status_line(site: Site) -> str:
    """The live one-line status: the mode and the last second's timing."""
    s = site.timing.summary(last=int(site.rate_hz))
    return (f"{site.name}: t = {site.tick * site.period:6.2f} s  {site.mode:8s} " + timing_text(s)
            + f"  dropped {site.receiver.dropped_total}")


def timing_text(s: dict) -> str:
    def p(key):
        v = s.get(key)
        return "-" if not v else f"{v['p50_us']:.0f}/{v['p99_us']:.0f}/{v['max_us']:.0f} µs"
    return (f"jitter {p('jitter')}  compute {p('compute')}  round trip {p('round_trip')} (p50/p99/max)  "
            f"missed {s['missed']} of {s.get('deadlines', s['ticks'])} deadlines")
