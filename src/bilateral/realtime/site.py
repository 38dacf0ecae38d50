"""One site of a teleoperator: its device, its half of the packets, its safety, its log.

Two sites run the same tick (``k`` at time ``epoch + k / rate``). Where the
controller runs (``network.placement``: the master by default) is the
**controller site**; the other robot's site is the **remote site**. Per tick:

remote site
    ``begin``: read the device, send a *measurement* packet (q, q̇, f, ḟ^r, the
    torque applied over the last tick, energy). ``poll``: wait (at most
    ``remote_wait_fraction`` of a tick; default 0) for the *command* of this tick.
    ``finish``: write the newest command (with no wait in real time: the one
    computed from the last tick's measurement, which arrived while the site
    slept; in a lock-step run: this tick's).
controller site
    ``begin``: read the device. ``poll``: wait (at most ``controller_wait_fraction``
    of a tick) for the remote's measurement of this tick (or use the newest, held). ``finish``: the controller tick —
    :func:`bilateral.sim.loop.controller_step`, the function the simulator's
    kernels are traced from, or its compiled :class:`~bilateral.sim.kernels.TickKernel`
    — write the local torque, send the remote's as a *command*.

With no delay the remote's command of tick k is applied at tick k, as in the
sampled simulation: a lock-step run (:func:`bilateral.realtime.runner.run_lockstep`)
reproduces it (``tests/test_teleop.py``).

Safety (each site, each tick; :data:`~bilateral.realtime.messages.MODES`):

``engaged``
    the controller's torques.
``safe``
    entered within the tick that finds no valid packet for ``watchdog_s``
    (cause ``watchdog``), the peer's process gone (``peer gone``, Zenoh's
    liveliness), the peer in its safe state or stopped (``peer safe`` /
    ``peer stopped``), or a signal (``SIGINT`` / ``SIGTERM``): the device holds
    with gravity compensation and damping, ``τ = G(q) + σ Jᵀ f̃ − D q̇``
    (:func:`safe_torque`; ``D`` = ``safe_damping_Nms_rad``, G and J from the
    site's model of its robot, f̃ its force reading), within the device's
    limits. Each change is logged with its time and cause.
``resync``
    packets arrive again: after ``resync_ticks`` ticks without the watchdog
    expiring, the peer also in ``resync`` (or beyond), the handshake is done.
``ramp``
    the controller restarts from its initial state at the current readings; each
    site's torque is the safe hold plus the controller's difference from it
    clipped to ``±A``, with ``A`` growing from 0 by ``reengage_torque_rate_Nm_s /
    rate`` per tick: the part of any torque step that re-engagement adds is at
    most that bound, while the hold keeps following the state (a torque merely
    slew-limited lags it, and against the paper's negative contact spring that
    diverged). Its observers are fed the torques actually applied (the last
    tick's: fed the law's own, which the ramp withholds, they would wind up).
    ``engaged`` once ``A`` covers the whole difference (the controller site: and
    the remote site is engaged).
``stopped``
    the run ended or was interrupted: safe torque, logs flushed.

This module's :class:`Site` is the reference tick, in Python. A real-time site
runs the same tick compiled where it can
(:class:`~bilateral.realtime.compiled_site.CompiledSite`, held equal to this one
by ``tests/test_compiled_site.py``): a change to the modes belongs in both.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from bilateral.control.base import Measurement
from bilateral.models.ops import mv
from bilateral.models.robots.base import model_terms
from bilateral.models.settings import setting
from bilateral.realtime.devices import clip_torque
from bilateral.realtime.messages import MODES, Encoder, Packet, Receiver
from bilateral.realtime.transport import TRANSPORTS
from bilateral.sim.kernels import TracedKernel

SITES = ("master", "slave")


@dataclass(frozen=True)
class TeleopSettings:
    """Keys of a scenario's ``[teleop]`` table (every one optional)."""

    transport: str = setting("zenoh", choices=TRANSPORTS, doc="zenoh, udp or inprocess (one process, lock-step)")
    watchdog_s: float = setting(0.005, gt=0, unit="s", doc="no valid packet for this long: the safe state")
    safe_damping_Nms_rad: float = setting(5.0, ge=0, unit="N·m·s/rad",
                                          doc="D of the safe state's τ = G(q) + σ Jᵀ f − D q̇")
    resync_ticks: float = setting(50.0, ge=1, unit="ticks",
                                  doc="ticks of the re-synchronisation handshake (no watchdog expiry) before the ramp")
    reengage_torque_rate_Nm_s: float = setting(500.0, gt=0, unit="N·m/s",
                                               doc="slew bound of the re-engagement ramp (a torque step ≤ this / rate)")
    start: str = setting("engaged", choices=("engaged", "ramp"),
                         doc="at tick 0: the controller's torques at once (as the simulator), or ramped from the hold")
    controller_wait_fraction: float = setting(0.35, ge=0, unit="ticks",
                                              doc="how long in a tick the controller site waits for the remote "
                                                  "site's measurement of that tick")
    remote_wait_fraction: float = setting(0.0, ge=0, unit="ticks",
                                          doc="how long in a tick the remote site waits for the command computed "
                                              "from its measurement of that tick (0: it applies the newest command "
                                              "it has, one tick later, and keeps its tick short)")
    start_delay_s: float = setting(0.3, gt=0, unit="s", doc="tick 0 this long after the master first hears the slave")
    connect_timeout_s: float = setting(20.0, gt=0, unit="s", doc="give up when the peer is not heard for this long")
    max_packet_age_s: float = setting(0.5, gt=0, unit="s", doc="an older packet is stale (dropped)")
    master_endpoint: str = setting("tcp/127.0.0.1:7447", text=True, doc="Zenoh: where the master site listens")
    slave_endpoint: str = setting("tcp/127.0.0.1:7448", text=True, doc="Zenoh: where the slave site listens")
    multicast_scouting: str = setting("off", choices=("off", "on"), doc="Zenoh multicast scouting")
    master_udp: str = setting("127.0.0.1:47001", text=True, doc="UDP: the master site's host:port")
    slave_udp: str = setting("127.0.0.1:47002", text=True, doc="UDP: the slave site's host:port")
    same_clock: str = setting("auto", choices=("auto", "yes", "no"),
                              doc="both sites read one monotonic clock (auto: yes when both addresses are loopback); "
                                  "else the slave estimates the offset from the packets' time stamps")
    host_liveness: str = setting("auto", choices=("auto", "yes", "no"),
                                 doc="both sites on one host: each sees the other's process die within a tick "
                                     "(a robust mutex in shared memory, bilateral.realtime.liveness; auto: yes "
                                     "when both addresses are loopback and the host has them)")
    overrun_ticks: float = setting(10.0, ge=1, unit="ticks",
                                   doc="a site this many ticks behind its deadlines enters the safe state")
    max_joint_speed_rad_s: float = setting(50.0, gt=0, unit="rad/s",
                                           doc="a faster joint reading puts the site in its safe state (runaway)")
    cpu: float = setting(-1.0, ge=-1, doc="the CPU a site process keeps to (−1: the master the first, the slave the "
                                         "last of those allowed)")
    realtime_priority: float = setting(10.0, ge=0, le=99,
                                       doc="SCHED_FIFO priority (1-99) of each site's loop thread (Linux; needs root or "
                                           "CAP_SYS_NICE, else the site says so and runs as usual; 0: the normal "
                                           "scheduler)")
    fault_drop_fraction: float = setting(0.0, ge=0, doc="fault injection: drop this fraction of the packets a site "
                                         "sends (0 in real use)")
    fault_spike_at_s: float = setting(-1.0, doc="fault injection: a delay spike starts at this run time (−1: none)")
    fault_spike_s: float = setting(0.0, ge=0, unit="s", doc="fault injection: the spike's length (packets held)")
    status_interval_s: float = setting(1.0, gt=0, unit="s", doc="the live status line's period")
    log_flush_s: float = setting(1.0, gt=0, unit="s", doc="a site flushes its log at least this often")


def safe_hold(model, q, qd, force, sigma, damping):
    """``G(q) + σ Jᵀ f − D q̇`` (numbers or traced values; :func:`safe_torque` clips it to the limits)."""
    tt = model_terms(model, q, qd)
    return tt.G + sigma * mv(tt.J.T, force) - damping * qd


class SafeHoldKernel(TracedKernel):
    """:func:`safe_hold` of one robot model as a compiled kernel: ``(q‖q̇, f‖σ‖D) → τ``."""

    def __init__(self, model, n: int, r: int, notify=None):
        def build(model_s, y_s, u_s, _):
            return safe_hold(model_s, y_s[:n], y_s[n:], u_s[:r], u_s[r], u_s[r + 1])
        super().__init__(model, build, 2 * n, r + 2, f"the safe hold of one {n}-DOF robot", "safe hold", notify)
        self.n, self.r = n, r
        self._y, self._u = np.zeros(2 * n), np.zeros(r + 2)

    def __call__(self, q, qd, force, sigma, damping):
        n, r = self.n, self.r
        self._y[:n], self._y[n:] = q, qd
        self._u[:r], self._u[r], self._u[r + 1] = force, sigma, damping
        return self._out(self._y, self._u, 0.0)


def safe_torque(model, q: np.ndarray, qd: np.ndarray, force: np.ndarray, sigma: float, damping: float,
                limits, kernel=None) -> np.ndarray:
    """The safe state's hold, ``τ = G(q) + σ Jᵀ f̃ − D q̇``, within the device's limits.

    Gravity and the measured contact force f̃ compensated, as eq. (1) has them, and damping: the robot then
    moves as a damped free body under whatever else acts. The contact term matters: with the paper's
    convention (σ = +1, NOTES item 3) the contact (3) acts on the robot as a negative spring and damper,
    which a hold with damping alone cannot resist.
    """
    if kernel is not None:
        return clip_torque(kernel(q, qd, force, sigma, damping), limits)
    return clip_torque(np.asarray(safe_hold(model, q, qd, force, sigma, damping), dtype=float), limits)


class Series:
    """A growing array of floats: ``append`` as a list's, the values as an array view (no conversion)."""

    def __init__(self, capacity: int = 4096):
        self._a = np.empty(capacity)
        self.size = 0

    def append(self, v: float) -> None:
        if self.size == self._a.shape[0]:
            self._a = np.concatenate((self._a, np.empty(self._a.shape[0])))
        self._a[self.size] = v
        self.size += 1

    def values(self, last: int | None = None) -> np.ndarray:
        """The values (the ``last`` so many only), a view."""
        return self._a[max(0, self.size - last) if last is not None else 0:self.size]

    def __len__(self) -> int:
        return self.size


class Timing:
    """Per-tick timing of a site: jitter (wake-up after the deadline), compute, round trip, missed deadlines."""

    def __init__(self):
        self.jitter = Series()
        self.compute = Series()
        self.rtt = Series()
        self.missed = 0
        self.skipped = 0
        self.ticks = 0

    def summary(self, last: int | None = None) -> dict:
        """p50 / p99 / max (µs) of jitter, compute and round trip, and the missed deadlines; ``last``: of the
        last so many ticks only, the percentiles then the nearest ranks of one sort (the live status: a fraction
        of np.percentile's cost, which is about 0.15 ms a call here)."""
        def pct(series):
            v = series.values(last)
            if not v.size:
                return None
            if last is not None:
                a = np.sort(v) * 1e6
                m = a.size - 1
                return {"p50_us": float(a[m // 2]), "p99_us": float(a[int(0.99 * m)]), "max_us": float(a[m])}
            a = v * 1e6
            return {"p50_us": float(np.percentile(a, 50)), "p99_us": float(np.percentile(a, 99)),
                    "max_us": float(a.max())}
        return {"ticks": self.ticks, "missed": self.missed, "skipped": self.skipped,
                "deadlines": self.ticks + self.skipped,   # (a skipped tick is a missed deadline, not a tick run)
                "missed_fraction": self.missed / (self.ticks + self.skipped) if self.ticks else 0.0,
                "jitter": pct(self.jitter), "compute": pct(self.compute), "round_trip": pct(self.rtt)}


class Site:
    """One site (module docstring).

    Parameters
    ----------
    name : ``"master"`` or ``"slave"``.
    placement : where the controller runs, ``"master"`` or ``"slave"``.
    device : this site's :class:`~bilateral.realtime.devices.Device`.
    model : the site's model of its own robot (gravity compensation of the safe state).
    transport : this site's end (:mod:`bilateral.realtime.transport`).
    settings : :class:`TeleopSettings`.
    rate_hz : the loop's rate.
    controller : the controller site's law: an object with ``init(meas, tm, ts)``, a
        ``step(state, meas) -> (τ_m, τ_s, next state)`` and the models ``master``,
        ``slave`` (:class:`ControllerTick`); None on the remote site.
    peer_n : joints of the peer's robot; r: task dimensions.
    log : a :class:`~bilateral.realtime.recording.SiteLog` or None.
    clock : the site's monotonic clock (s).
    """

    def __init__(self, name, placement, device, model, transport, settings: TeleopSettings, rate_hz: float,
                 controller=None, *, peer_n: int, log=None, clock=time.monotonic, force_rate: bool = True,
                 sigma: float = 1.0):
        self.name, self.peer = name, ("slave" if name == "master" else "master")
        self.is_controller = placement == name
        self.device, self.model, self.transport, self.settings = device, model, transport, settings
        self.rate_hz = float(rate_hz)
        self.period = 1.0 / self.rate_hz
        self.controller, self.log, self.clock = controller, log, clock
        self.force_rate = force_rate
        self.sigma = float(sigma)
        self.n, self.r, self.peer_n = device.n, device.r, peer_n
        self.receiver = Receiver(self.peer, "measurement" if self.is_controller else "command", peer_n, device.r,
                                 max_age_s=settings.max_packet_age_s)
        self._encode = Encoder(name, "command" if self.is_controller else "measurement",
                               peer_n if self.is_controller else device.n, device.r)
        self._ack, self._ack_time = 0, -1.0
        self._log_width = sum(k for _, k in self.log_columns())
        self.mode = "starting"
        self.cause = ""
        self.epoch = -1.0             #: tick 0 on this site's clock (−1: not agreed yet)
        self.clock_offset = 0.0       #: the master's clock minus this site's (the slave estimates it)
        self._best_rtt = math.inf
        self._offset_samples = 0
        self.estimate_offset = False  #: the slave estimates the clock offset (two hosts); else both read one clock
        self.seq = 0
        self.tick = -1
        self.last_valid = -math.inf   #: when the last valid packet arrived (this site's clock)
        self.peer_packet: Packet | None = None   #: the newest valid packet
        self.peer_mode = "starting"
        self.fresh = False            #: a new valid packet arrived since the last tick's end
        self.current = False          #: the peer's packet of this tick (or a newer one) arrived
        self.fresh_run = 0            #: consecutive ticks with a fresh packet
        self._resync_from = 0         #: the tick the handshake began
        self.ramp_bound = 0.0         #: the ramp's A: how far the torque may be from the safe hold
        self.heard = 0                #: valid packets so far
        self.state: np.ndarray | None = None     #: the controller's state (controller site)
        self.reading = None
        self.applied = np.zeros(self.n)
        self.last_torque = np.zeros(self.n)
        self.command = np.zeros(peer_n)          #: the torque to send (controller site) or the one received (remote)
        self.energy = 0.0
        self._q_prev: np.ndarray | None = None
        self.sent_at: dict = {}
        self.timing = Timing()
        self.events: list = []
        self.max_step = settings.reengage_torque_rate_Nm_s / self.rate_hz
        self._t_begin = 0.0
        self.rtt_now = math.nan
        self.late = False
        self.fault: str | None = None   #: why the device cannot go on (a non-finite reading)
        self.hold_kernel = None         #: the safe hold compiled (:meth:`compile_hold`), else computed in Python
        self._pending: deque = deque()  #: log rows not built yet (:meth:`log_pending`)
        self.defer_log = False          #: build log rows in idle time (a real-time site) rather than at once
        self._knows_d = hasattr(device, "true_disturbance")
        self.last_tick = 2 ** 62        #: the run's last tick (a peer that stops after it has ended is no fault)
        if self.is_controller:
            self._no_control = np.concatenate((np.full(2 * peer_n + self.r, np.nan), np.zeros(2 * self.r),
                                               np.full(controller.state_size, np.nan), np.full(peer_n, np.nan)))

    # -- modes ---------------------------------------------------------------------------
    def set_mode(self, mode: str, cause: str, now: float) -> None:
        if mode == self.mode:
            return
        self.record_event(self.mode, mode, cause, now, self.tick)
        self.mode, self.cause = mode, cause
        if mode == "safe":
            self.fresh_run = 0                # the handshake counts fresh packets from here
        if mode == "resync":
            self._resync_from = self.tick
        if mode == "ramp":
            self.ramp_bound = 0.0
        if mode == "ramp" and self.is_controller:
            self.state = None                 # the controller restarts from its initial state

    def record_event(self, was: str, mode: str, cause: str, now: float, tick: int) -> None:
        """A mode change, kept in :attr:`events` and written to the log's events."""
        ev = {"site": self.name, "tick": tick, "time_s": now - self.epoch if self.epoch >= 0 else None,
              "clock_s": now, "from": was, "to": mode, "cause": cause}
        self.events.append(ev)
        if self.log is not None:
            self.log.event(**ev)

    def _watch(self, now: float) -> None:
        """The watchdog and the peer's mode: enter the safe state within this tick when they say so."""
        if self.mode in ("starting", "stopped"):
            return
        active = self.mode in ("engaged", "ramp")
        gone = self.transport.peer_gone
        if active:
            speed = float(np.max(np.abs(self.reading.qd)))
            if self._overrun:
                self.set_mode("safe", self._overrun, now)
            elif speed > self.settings.max_joint_speed_rad_s:
                self.set_mode("safe", f"runaway: a joint at {speed:.3g} rad/s (teleop.max_joint_speed_rad_s "
                                      f"{self.settings.max_joint_speed_rad_s:g})", now)
            elif gone:
                self.set_mode("safe", "peer gone", now)
            elif self.peer_packet is not None and now - self.last_valid >= self.settings.watchdog_s - 1e-9:
                # (the watchdog runs from the first packet: the first may be a network delay away; a tick's float
                # error aside)
                self.set_mode("safe", f"watchdog: no valid packet for {1e3 * (now - self.last_valid):.1f} ms", now)
            elif self.peer_mode == "safe" or (self.peer_mode == "stopped" and self.tick < self.last_tick):
                self.set_mode("safe", f"peer {self.peer_mode}", now)
        if self.mode == "safe" and not gone and self.fresh_run >= 1 and self.peer_mode in ("safe", "resync", "ramp",
                                                                                           "engaged"):
            self.set_mode("resync", "packets again", now)
        if self.mode == "resync":                 # resync_ticks ticks with no watchdog expiry and the peer ready
            if gone or now - self.last_valid >= self.settings.watchdog_s - 1e-9:
                self.set_mode("safe", "lost again during the handshake", now)
            elif self.tick - self._resync_from >= self.settings.resync_ticks and \
                    self.peer_mode in ("resync", "ramp", "engaged"):
                self.set_mode("ramp", "handshake done", now)

    # -- packets -------------------------------------------------------------------------
    def _drain(self, now: float) -> None:
        for buf in self.transport.receive():
            now = self.clock()                 # the time of receipt, not of the call (a slow tick must not age it)
            p = self.receiver.accept(buf, now + (self.clock_offset if self.name == "slave" else -self.clock_offset))
            if p is None:
                continue
            self.heard += 1
            self.last_valid = now
            self.peer_packet = p
            self.peer_mode = p.mode
            self.fresh = True
            if p.tick >= self.tick:
                self.current = True
            if p.ack in self.sent_at:
                t1 = self.sent_at[p.ack]
                if not self.is_controller and p.kind == "command":
                    self.rtt_now = now - t1
                    if self.tick >= 0:
                        self.timing.rtt.append(self.rtt_now)
                if self.name == "slave" and p.ack_time_s >= 0 and self.estimate_offset:  # θ = ((t2−t1) + (t3−t4)) / 2
                    rtt = (now - t1) - (p.send_time_s - p.ack_time_s)
                    self._offset_samples += 1
                    if rtt < self._best_rtt:
                        self._best_rtt = rtt
                        self.clock_offset = 0.5 * ((p.ack_time_s - t1) + (p.send_time_s - now))
            if self.name == "slave" and p.epoch_s >= 0 and self.tick < 0 and (
                    not self.estimate_offset or self._offset_samples >= 20):
                self.epoch = p.epoch_s - self.clock_offset      # refined until tick 0, then fixed
            self._ack, self._ack_time = p.seq, now

    def _send(self, now: float, kind: str) -> None:
        if kind == "measurement":
            rd = self.reading
            q, qd, f = rd.q, rd.qd, rd.force
            rate = rd.force_rate if self.force_rate else None
            cmd = self.applied
        else:
            q, qd, f, rate = np.zeros(self.peer_n), np.zeros(self.peer_n), np.zeros(self.r), None
            cmd = self.command if self.mode in ("engaged", "ramp") else np.zeros(self.peer_n)
        self.seq += 1
        data = self._encode(self.seq, self.tick, self._ack, now, self._ack_time,
                            self.epoch if self.name == "master" else -1.0, self.mode, q, qd, f, rate, cmd, self.energy)
        self.sent_at[self.seq] = now
        if len(self.sent_at) > 256:
            self.sent_at.pop(next(iter(self.sent_at)))
        self.transport.send(data)

    # -- a tick --------------------------------------------------------------------------
    def begin(self, k: int, now: float) -> None:
        """Start tick k: read the device; the remote site sends its measurement."""
        self._t_begin = now
        self.tick = k
        self.late = False
        self._meas = None
        rd = self.device.read()
        with np.errstate(all="ignore"):
            total = float(rd.q.sum() + rd.qd.sum() + rd.force.sum())
        if not math.isfinite(total):
            self.fault = f"the device's reading is not finite at tick {k}"
            self.set_mode("stopped", self.fault, now)
            rd = rd._replace(q=np.nan_to_num(rd.q), qd=np.zeros(self.n), force=np.zeros(self.r))
        self.reading = rd
        q = self.reading.q
        if self._q_prev is not None:           # work of the torque held over the last tick (exact for a ZOH)
            self.energy += float(np.dot(self.applied, q - self._q_prev))
        self._q_prev = q
        if k >= 0 and self.mode == "starting":       # tick 0 (or the first one reached, if the loop skipped it)
            self.set_mode("engaged" if self.settings.start == "engaged" else "ramp", "start", now)
        self._drain(now)
        if not self.is_controller:
            self._send(now, "measurement")

    def poll(self, now: float) -> bool:
        """Take what arrived; True once this tick's packet from the peer is in (nothing more to wait for)."""
        self._drain(now)
        return self.current

    def finish(self, now: float) -> None:
        """End tick k: the watchdog, the controller (controller site), the torque written, the packet sent, the log."""
        self._drain(now)
        self.fresh_run = self.fresh_run + 1 if self.fresh else 0
        self.late = not self.current
        self._watch(now)
        self.fresh = self.current = False      # from here on, packets count for the next tick
        self._overrun = ""
        target = None                          # the controller's torque for this robot, where there is one
        if self.mode in ("engaged", "ramp") and self.peer_packet is not None:
            if self.is_controller:
                meas = self._meas = self.measurement()
                if self.state is None:
                    self.state = np.asarray(self.controller.init(meas), dtype=float)
                self._state_before = self.state
                p = self.peer_packet            # the torques applied over the last tick: this site's and the peer's
                applied = (self.applied, p.command) if self.name == "master" else (p.command, self.applied)
                # while ramping, the observers take the torques actually applied (not the law's, which the ramp
                # withholds: they would wind up)
                tau_m, tau_s, self.state = self.controller.step(self.state, meas, applied,
                                                                self.mode == "ramp")
                self._meas = getattr(self.controller, "last_meas", None) or meas   # (a reconstructed ḟ^r in it)
                own, other = (tau_m, tau_s) if self.name == "master" else (tau_s, tau_m)
                target = np.asarray(own, dtype=float)
                self.command = np.asarray(other, dtype=float)
            elif self.peer_packet.mode in ("engaged", "ramp"):
                self.command = self.peer_packet.command
                target = self.command
        if self.is_controller:                 # the command first: the remote site is waiting for it
            self._send(now, "command")
        if self.mode == "engaged" and target is not None:
            want = target
        elif self.mode == "ramp" and target is not None:
            hold = self.safe_torque()          # the hold, plus the controller's difference from it within ±A
            self.ramp_bound += self.max_step
            gap = target - hold
            want = hold + np.clip(gap, -self.ramp_bound, self.ramp_bound)
            peer_ready = not self.is_controller or self.peer_mode == "engaged"
            if np.all(np.abs(gap) <= self.ramp_bound) and peer_ready:
                self.set_mode("engaged", "ramp done", now)
        else:
            want = self.safe_torque()
        self.last_torque = np.asarray(want, dtype=float)
        self.applied = self.device.write(self.last_torque)
        if self.tick < 0:                      # the handshake's ticks are not the run's
            return
        t_end = self.clock()
        self.timing.ticks += 1
        self._compute = t_end - self._t_begin - self._waited
        self.timing.compute.append(self._compute)
        self._missed = t_end > self._deadline + self.period
        if self._missed:
            self.timing.missed += 1
        if self.log is not None:              # the row is built later, in idle time (log_pending)
            self._pending.append(self.log_parts())
            if not self.defer_log:
                self.log_pending(-1)

    _deadline = 0.0          #: this tick's deadline (set by the driver)
    _waited = 0.0            #: time spent waiting for the peer in this tick (not compute)
    _state_before = None     #: the controller state the tick's torques came from (logged)
    _meas = None             #: the controller's measurement of this tick (None: it did not run)
    _compute = 0.0           #: this tick's compute time (s)
    _overrun = ""            #: why the loop fell behind (set by the driver; cleared each tick)
    _missed = False          #: this tick ended after the next deadline

    def compile_hold(self, notify=None) -> None:
        """Compile the safe hold (a real-time site: the hold must be cheap when it matters); Python if it cannot."""
        try:
            self.hold_kernel = SafeHoldKernel(self.model.traceable_model(), self.n, self.r, notify)
        except Exception as err:              # no casadi or compiler, or a model without a traceable form
            if notify is not None:
                notify(f"the {self.name} site's safe hold runs in Python ({err})")

    def overrun(self, ticks: int, now: float) -> None:
        """The driver found this site ``ticks`` ticks late: the next tick enters the safe state."""
        self._overrun = f"overrun: {ticks} ticks late"

    def safe_torque(self) -> np.ndarray:
        """The safe state's torque at this tick's reading (:func:`safe_torque`)."""
        rd = self.reading
        return safe_torque(self.model, rd.q, rd.qd, rd.force, self.sigma, self.settings.safe_damping_Nms_rad,
                           self.device.limits, self.hold_kernel)

    def measurement(self) -> Measurement:
        """The controller's :class:`~bilateral.control.base.Measurement`: the local reading and the peer's packet."""
        rd, p = self.reading, self.peer_packet
        zero = np.zeros(self.r)
        rate_local = rd.force_rate if (self.force_rate and rd.force_rate is not None) else zero
        rate_peer = p.force_rate if (self.force_rate and p.force_rate is not None) else zero
        t = self.tick * self.period
        if self.name == "master":
            return Measurement(t, rd.q, rd.qd, p.q, p.qd, rd.force, p.force, rate_local, rate_peer, np.zeros(0))
        return Measurement(t, p.q, p.qd, rd.q, rd.qd, p.force, rd.force, rate_peer, rate_local, np.zeros(0))

    def log_parts(self) -> tuple:
        """What this tick's log row is made of, by reference (cheap: the row is built later, :meth:`log_row`)."""
        ctl = None
        if self.is_controller and self._meas is not None:
            p, meas = self.peer_packet, self._meas
            ctl = (p.q, p.qd, p.force, meas.dfr_h, meas.dfr_e, self._state_before, self.command)
        return ((self.tick, self.tick * self.period, MODES.index(self.mode), float(self.late), self.rtt_now,
                 self._t_begin - self._deadline, self._compute, self._waited, float(self._missed)),
                self.reading, self.applied, self.energy, self.reading.time_s, ctl)

    def log_row(self, parts: tuple | None = None) -> np.ndarray:
        """A row of the site log (columns of :meth:`log_columns`), a fresh array: this tick's, or that of
        ``parts`` (:meth:`log_parts`)."""
        head, rd, applied, energy, t_dev, ctl = parts or self.log_parts()
        row = np.empty(self._log_width)
        n, r = self.n, self.r
        row[:9] = head
        o = 9
        for v, k in ((rd.q, n), (rd.qd, n), (rd.force, r), (applied, n)):
            row[o:o + k] = v
            o += k
        row[o] = energy
        row[o + 1:o + 1 + n] = self.device.true_disturbance(t_dev) if self._knows_d else np.nan
        o += 1 + n
        if self.is_controller:
            if ctl is None:                  # the controller did not run in this tick
                row[o:] = self._no_control
            else:
                pn, ss = self.peer_n, self.controller.state_size
                for v, k in zip(ctl, (pn, pn, r, r, r, ss, pn)):
                    row[o:o + k] = v
                    o += k
        return row

    def log_pending(self, budget: int = 4) -> None:
        """Build and log up to ``budget`` of the rows waiting (in a site's idle time; all with ``budget`` < 0)."""
        pending = self._pending
        while pending and budget != 0:
            self.log.row(self.log_row(pending.popleft()))
            budget -= 1

    def log_columns(self) -> list:
        cols = [("tick", 1), ("t", 1), ("mode", 1), ("late", 1), ("rtt", 1), ("jitter", 1), ("compute", 1), ("wait", 1),
                ("missed", 1), ("q", self.n), ("qd", self.n),
                ("force", self.r), ("tau", self.n), ("energy", 1), ("d", self.n)]
        if self.is_controller:
            cols += [("peer_q", self.peer_n), ("peer_qd", self.peer_n), ("peer_force", self.r), ("dfr_h", self.r),
                     ("dfr_e", self.r), ("state", self.controller.state_size), ("command", self.peer_n)]
        return cols
