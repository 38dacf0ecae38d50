"""One site of a teleoperator: its device, its half of the packets, its safety, its log.

Two sites run the same tick (``k`` at time ``epoch + k / rate``). Where the
controller runs (``network.placement``: the master by default) is the
**controller site**; the other robot's site is the **remote site**. Per tick:

remote site
    ``begin``: read the device, send a *measurement* packet (its reading, ḟ^r,
    the torque applied over the tick before the reading, energy). ``poll``:
    wait (at most ``remote_wait_fraction`` of a tick; default 0) for the
    *command* of this tick. ``finish``: write the newest command (with no wait
    in real time: the one computed from the last tick's measurement, which
    arrived while the site slept; in a lock-step run: this tick's).
controller site
    ``begin``: read the device. ``poll``: wait (at most
    ``controller_wait_fraction`` of a tick) for the remote's measurement of this
    tick (or use the newest, held). ``finish``: the controller's tick
    (:mod:`bilateral.control.tick`, the functions the simulator's realistic
    controller runs): its torques, the remote's sent as a *command*, the local
    one written, then the observers stepped with the torques applied.

The tick itself is :mod:`bilateral.realtime.tick`: one set of functions, run
as Python (the reference) or compiled with the controller's and the hold's C
kernels (``compiled=True``, :mod:`bilateral.realtime.native`). This class does
what the tick cannot: the device's read and write, the transport, the clock,
the events' text and the log file. With the same devices, network and
scenario a lock-step run of two sites reproduces the sampled simulation
(``tests/test_teleop.py``).

Safety (each site, each tick; :class:`~bilateral.realtime.tick.Mode`):

``engaged``
    the controller's torques.
``safe``
    entered within the tick that finds no valid packet for ``watchdog_s``
    (cause ``watchdog``), the peer's process gone (``peer gone``), the peer
    holding or stopped (``peer safe`` / ``peer stopped``), a runaway joint
    (faster than ``max_joint_speed_rad_s``), a joint out of its workspace
    (``max_joint_travel_rad`` from its reading at tick 0), an overrun, or a
    signal (``SIGINT`` / ``SIGTERM``): the device holds with gravity
    compensation and damping, ``τ = G(q) + σ Jᵀ f̃ − D q̇`` (:func:`safe_hold`;
    ``D`` = ``safe_damping_Nms_rad``, G and J from the site's model of its
    robot, f̃ its force reading within ``±safe_force_bound_N``), within
    :attr:`Site.hold_limits` (the device's limits, at most ``safe_torque_Nm``
    per joint). Each change is logged with its time and cause.
``damping``
    the hold did not hold: ``escalate_after_s`` after it began, a joint still
    faster than ``hold_speed_rad_s``, ``hold_drift_rad`` from where it
    was held, or out of its workspace: damping only, ``τ = −D q̇``, within the
    same bound.
``brake``
    damping did not hold either (the same checks, from where it began): zero
    torque, and the device's ``brake()`` where it has one. A site does not
    re-engage from here.
``resync``
    packets arrive again and every joint is slower than
    ``reengage_speed_rad_s``: after ``resync_ticks`` ticks without the watchdog
    expiring, the peer also in ``resync`` (or beyond), the handshake is done.
    A site re-engages ``max_reengagements`` times at most; the next time it
    would, it gives up (event ``gave up``) and its run ends.
``ramp``
    the controller restarts from its initial state at the current readings; each
    site's torque is the safe hold plus the controller's difference from it
    clipped to ``±A``, with ``A`` growing from 0 by ``reengage_torque_rate_Nm_s /
    rate`` per tick. Its observers take the torques actually applied.
    ``engaged`` once ``A`` covers the whole difference (the controller site: and
    the remote site is engaged).
``stopped``
    the run ended or was interrupted: safe torque, logs flushed.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from functools import partial

import numpy as np

from bilateral.models.ops import mv
from bilateral.models.robots.base import model_terms
from bilateral.realtime import devices as D
from bilateral.realtime import packets
from bilateral.realtime import tick as T
from bilateral.realtime.packets import DROP_REASONS, packet_size
from bilateral.realtime.settings import SITES, TeleopSettings
from bilateral.realtime.tick import F, I, Mode
from bilateral.sim.kernels import TracedKernel

__all__ = ["Site", "SITES", "TeleopSettings", "safe_hold", "safe_torque", "Timing", "SafeHoldKernel"]

MODES = T.MODES


def safe_hold(model, q, qd, force, sigma, damping):
    """``G(q) + σ Jᵀ f − D q̇`` (numbers or traced values; the site clips it to the device's limits)."""
    tt = model_terms(model, q, qd)
    return tt.G + sigma * mv(tt.J.T, force) - damping * qd


def safe_torque(model, q, qd, force, sigma: float, damping: float, limits) -> np.ndarray:
    """The safe state's hold, ``τ = G(q) + σ Jᵀ f̃ − D q̇``, within the device's limits.

    Gravity and the measured contact force f̃ compensated, as eq. (1) has them, and damping: the robot then
    moves as a damped free body under whatever else acts. The contact term matters: with the paper's
    convention (σ = +1, NOTES item 3) the contact (3) acts on the robot as a negative spring and damper,
    which a hold with damping alone cannot resist.
    """
    out = np.zeros(len(q))
    T.clip_into(np.asarray(safe_hold(model, q, qd, force, sigma, damping), dtype=float),
                np.asarray(limits.torque_Nm, dtype=float), out)
    return out


class SafeHoldKernel(TracedKernel):
    """:func:`safe_hold` of one robot model as a compiled kernel: ``(q‖q̇, f‖σ‖D) → τ``."""

    def __init__(self, model, n: int, r: int, notify=None):
        def build(model_s, y_s, u_s, _):
            return safe_hold(model_s, y_s[:n], y_s[n:], u_s[:r], u_s[r], u_s[r + 1])
        super().__init__(model, build, 2 * n, r + 2, f"the safe hold of one {n}-DOF robot", "safe hold", notify)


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
    """Per-tick timing of a site: jitter (wake-up after the deadline: one per deadline, a skipped tick's too, so
    that its maximum is the latest a deadline was met or given up), compute, round trip, the one-way delay of
    each packet accepted (its age at arrival on this site's clock, the clock offset to the peer corrected),
    missed deadlines."""

    def __init__(self):
        self.jitter = Series()
        self.compute = Series()
        self.rtt = Series()
        self.one_way = Series()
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
                "jitter": pct(self.jitter), "compute": pct(self.compute), "round_trip": pct(self.rtt),
                "one_way": pct(self.one_way)}


class Drops:
    """What a site accepted and dropped of its peer's packets, by reason (:data:`~bilateral.realtime.packets.DROP_REASONS`)."""

    def __init__(self):
        self.accepted = 0
        self.dropped: Counter = Counter()

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())


def cause_text(settings, cause: int, detail: float) -> str:
    """The text of a mode change's cause (:class:`~bilateral.realtime.tick.Cause`)."""
    C = T.Cause
    return {C.START: "start",
            C.FAULT: f"the device's reading is not finite at tick {int(detail)}",
            C.OVERRUN: f"overrun: {int(detail)} ticks late",
            C.RUNAWAY: f"runaway: a joint at {detail:.3g} rad/s (teleop.max_joint_speed_rad_s "
                       f"{settings.max_joint_speed_rad_s:g})",
            C.GONE: "peer gone",
            C.WATCHDOG: f"watchdog: no valid packet for {1e3 * detail:.1f} ms",
            C.PEER_SAFE: "peer safe", C.PEER_STOPPED: "peer stopped", C.AGAIN: "packets again",
            C.LOST: "lost again during the handshake", C.HANDSHAKE: "handshake done",
            C.RAMP_DONE: "ramp done",
            C.DRIFT: f"the hold did not hold: a joint {detail:.3g} rad from where it was held (teleop.hold_drift_rad "
                     f"{settings.hold_drift_rad:g})",
            C.WORKSPACE: f"workspace: a joint {detail:.3g} rad from its start (teleop.max_joint_travel_rad "
                         f"{settings.max_joint_travel_rad:g})",
            C.HOLD_SPEED: f"the hold did not hold: a joint at {detail:.3g} rad/s (teleop.hold_speed_rad_s "
                          f"{settings.hold_speed_rad_s:g})",
            C.GAVE_UP: f"gave up: {int(detail)} re-engagements made (teleop.max_reengagements)"}[cause]


class _Int:
    """An attribute of the site kept in its state's ``i`` (an int, a bool or a mode name)."""

    def __init__(self, index, kind=int):
        self.index, self.kind = index, kind

    def __get__(self, obj, owner=None):
        if obj is None:
            return self
        v = int(obj.s.i[self.index])
        return MODES[v] if self.kind is str else self.kind(v)

    def __set__(self, obj, value):
        obj.s.i[self.index] = MODES.index(value) if self.kind is str else int(value)


class _Float:
    """An attribute of the site kept in its state's ``f``."""

    def __init__(self, index):
        self.index = index

    def __get__(self, obj, owner=None):
        return self if obj is None else float(obj.s.f[self.index])

    def __set__(self, obj, value):
        obj.s.f[self.index] = value


#: modules whose functions the compiled :func:`site_call` holds (part of its cache stamp)
COMPILED_DEPENDS = (T, packets, D)

#: the tick's phases, as :func:`site_call` takes them (the last two: :func:`site_call_device`'s)
BEGIN, RECEIVE, SEND, WATCH, COMMAND, OBSERVE, READ_BEGIN, FINISH = range(8)
NO_BYTES = np.frombuffer(b"", dtype=np.uint8)
NO_ROW = np.empty(0)


def site_call(ev, s, phase, k, now, flag, raw, row):
    """One phase of the tick (:mod:`bilateral.realtime.tick`): the one entry the compiled site compiles."""
    if phase == BEGIN:
        return T.begin(s, k, now)
    if phase == RECEIVE:
        return T.receive(s, raw, now)
    if phase == SEND:
        return T.send(s, now)
    if phase == WATCH:
        return T.watch(s, now, flag)
    if phase == COMMAND:
        return T.command(ev, s, now)
    T.observe(ev, s, row)
    return 0


def site_call_device(ev, s, dev, ds, phase, k, k_dev, now, t_dev, flag, raw, row):
    """The tick's one entry: :func:`site_call`'s phases, and two more for a compiled site on a compiled simulated
    device (``dev``, ``ds``: its evaluator and state), whose read and write join the phases, so that a tick is two
    calls and the packets'.

    READ_BEGIN: the device read at ``t_dev`` (the device's tick ``k_dev``) into the state, then
    :func:`~bilateral.realtime.tick.begin` of the site's tick ``k``.
    FINISH: watch, command, the device's write at ``t_dev``, observe; returns the size of the command packet.
    """
    if phase == READ_BEGIN:
        D.device_read_into(dev, ds, t_dev, k_dev, s.q, s.qd, s.force, s.rate, s.paired, s.truth)
        return T.begin(s, k, now)
    if phase == FINISH:
        T.watch(s, now, flag)
        size = T.command(ev, s, now)
        D.device_write_from(dev, ds, t_dev, s.want, s.applied, s.saturated)
        T.observe(ev, s, row)
        return size
    return site_call(ev, s, phase, k, now, flag, raw, row)


def python_entry(ev, s, dev=None, ds=None):
    """The tick's entry in Python, :func:`site_call_device` bound to the evaluator and the state (the reference path
    fuses no device: it reads and writes it through the device's own methods)."""
    return partial(site_call_device, ev, s, None, None)


def sequence_window(settings, rate_hz: float) -> int:
    """How far beyond the newest accepted sequence number (−1 before the first) a packet may be: the packets a
    peer sends, one a tick, over the longest wait for it (``teleop.connect_timeout_s``) and a second more; a packet
    further ahead is dropped (``ahead``), so that no one packet can make every later genuine one look replayed."""
    return int(math.ceil((settings.connect_timeout_s + 1.0) * rate_hz))


class Site:
    """One site (module docstring).

    Parameters
    ----------
    name : ``"master"`` or ``"slave"``.
    device : this site's :class:`~bilateral.realtime.devices.Device`.
    transport : this site's end (:mod:`bilateral.realtime.transport`).
    settings : :class:`~bilateral.realtime.settings.TeleopSettings`.
    rate_hz : the loop's rate.
    tick : the controller's tick (:class:`~bilateral.control.tick.TickParams`) on the controller site, None on
        the remote site.
    model : the site's model of its own robot (the safe hold's gravity and Jacobian).
    peer_n : joints of the peer's robot.
    sigma : σ of eq. (1). ``force_rate``: pass ḟ^r on from the devices (the ``"analytic"`` channel).
    hold_measurements, hold_commands : the network's policies when nothing new arrived in a tick (hold the last
        packet, else zeros): the controller site's for measurements, the remote site's for commands.
    initial_peer : what this site holds of its peer before the first packet: the remote robot's rest packet
        (q̃, v, f̃, τ) on the controller site, the held command on the remote site (None: nothing, until the
        handshake's packets).
    compiled : a function ``(tick, model, n, r, limits) → (evaluator, bind)`` that gives the tick's compiled
        evaluator and ``bind(ev, s, dev=None, ds=None) → call``, the compiled entry of :func:`site_call_device`
        with the state (and a compiled simulated device's) bound (:func:`bilateral.realtime.native.compiled_site`);
        None: the tick in Python.
    clock : the site's monotonic clock (s). ``log``: a :class:`~bilateral.realtime.recording.SiteLog` or None.
    half : a site-local law's half for this site (:class:`~bilateral.control.sitelocal.HalfParams`; ``tick`` is
        then None): the site runs it with its own readings and the peer half's payloads (packets of kind
        ``"local"``); ``initial_payload`` is what it sends before its half first runs (its payload at rest), and
        ``initial_peer`` the peer half's payload it holds before the first arrives.
    """

    mode = _Int(I.MODE, str)
    peer_mode = _Int(I.PEER_MODE, str)
    tick = _Int(I.TICK)
    seq = _Int(I.SEQ)
    heard = _Int(I.HEARD)
    fresh_run = _Int(I.FRESH_RUN)
    gave_up = _Int(I.GAVE_UP, bool)
    reengagements = _Int(I.ATTEMPTS)
    estimate_offset = _Int(I.ESTIMATE, bool)
    last_tick = _Int(I.LAST_TICK)
    last_valid = _Float(F.LAST_VALID)
    epoch = _Float(F.EPOCH)
    clock_offset = _Float(F.OFFSET)
    rtt_now = _Float(F.RTT)
    energy = _Float(F.ENERGY)
    ramp_bound = _Float(F.RAMP)
    _deadline = _Float(F.DEADLINE)
    _waited = _Float(F.WAITED)

    def __init__(self, name, device, transport, settings: TeleopSettings, rate_hz: float, *, tick=None, model,
                 peer_n: int, sigma: float = 1.0, force_rate: bool = True, hold_measurements: bool = True,
                 hold_commands: bool = True, initial_peer=None, compiled=None, clock=time.monotonic, log=None,
                 rows: int = 1024, half=None, initial_payload=None):
        self.name, self.peer = name, ("slave" if name == "master" else "master")
        self.device, self.transport, self.settings, self.model = device, transport, settings, model
        self.is_controller = tick is not None
        self.half = half
        self.is_local = half is not None
        self.rate_hz = float(rate_hz)
        self.period = 1.0 / self.rate_hz
        self.clock, self.log = clock, log
        self.n, self.r, self.peer_n = device.n, device.r, peer_n
        self.tick_params = tick
        from bilateral.control.base import law_of
        from bilateral.control.tick import state_size
        ss = state_size(tick) if tick is not None else 0
        nsig = sum(int(k) for _, k in law_of(tick.inner).signals(tick.inner)) if tick is not None else 0
        pw = ppw = 0
        if half is not None:
            from bilateral.control.sitelocal import half_signals
            law, other = law_of(half.inner), self.peer
            ss = int(law.local_state_size(half.inner, name))
            nsig = sum(int(k) for _, k in half_signals(half.inner, name, self.r))
            pw, ppw = law.payload_size(half.inner, name) + 1, law.payload_size(half.inner, other) + 1
        words = max(packet_size(self.n, self.r, pw), packet_size(peer_n, self.r, ppw)) // 8
        s = self.s = T.site_state(controller=self.is_controller, site=SITES.index(name), n=self.n, pn=peer_n,
                                  r=self.r, ss=ss, nsig=nsig, words=words, local=self.is_local, pw=pw, ppw=ppw)
        if initial_payload is not None:
            s.pay[:] = np.asarray(initial_payload, dtype=float)
        i, f = s.i, s.f
        i[I.START] = 0 if settings.start == "engaged" else 1
        i[I.LAST_TICK] = 2 ** 62            #: the run's last tick (a peer that stops after it has ended is no fault)
        i[I.USE_RATE] = int(bool(force_rate))
        i[I.HOLD_MEASUREMENTS], i[I.HOLD_COMMANDS] = int(hold_measurements), int(hold_commands)
        i[I.FRESH_LOCAL] = int(getattr(device, "delay_ticks", 0) == 0)
        i[I.SEES_COMMAND] = int(bool(tick.sees_command)) if tick is not None else 0
        f[F.PERIOD], f[F.WATCHDOG], f[F.MAX_SPEED] = self.period, settings.watchdog_s, settings.max_joint_speed_rad_s
        f[F.RESYNC_TICKS], f[F.RAMP_STEP] = settings.resync_ticks, settings.reengage_torque_rate_Nm_s / self.rate_hz
        f[F.SIGMA], f[F.DAMPING] = float(sigma), settings.safe_damping_Nms_rad
        f[F.MAX_AGE], f[F.MAX_SKEW] = settings.max_packet_age_s, 0.05
        f[F.REST_SPEED], f[F.HOLD_DRIFT] = settings.reengage_speed_rad_s, settings.hold_drift_rad
        f[F.MAX_TRAVEL], f[F.FORCE_BOUND] = settings.max_joint_travel_rad, settings.safe_force_bound_N
        f[F.ESCALATE_AFTER], i[I.MAX_ATTEMPTS] = settings.escalate_after_s, settings.max_reengagements
        f[F.HOLD_SPEED], f[F.MAX_TORQUE] = settings.hold_speed_rad_s, settings.max_torque_Nm
        i[I.SEQ_WINDOW] = sequence_window(settings, self.rate_hz)
        if initial_peer is not None:
            self._hold_initial(np.asarray(initial_peer, dtype=float))
        self.limits = np.asarray(device.limits.torque_Nm, dtype=float)
        #: the bound of every torque the site's safe modes write: the device's limits, within teleop.safe_torque_Nm
        self.hold_limits = np.minimum(self.limits, settings.safe_torque_Nm)
        self._steps(compiled)
        self.receiver = Drops()
        self.timing = Timing()
        self.events: list = []
        self.cause = ""
        self.fault: str | None = None     #: why the device cannot go on (a non-finite reading)
        self.defer_log = False            #: log rows in idle time (a real-time site) rather than at once
        self._truth = getattr(device, "truth_into", None)
        self._saturated = hasattr(device, "saturated")
        # a compiled site on a compiled simulated device: the device's read and write join the site's phases
        # (:func:`site_call_device`), two compiled calls a tick rather than six
        self._fused = self.compiled and isinstance(device, D.SimulatedDevice) and device.compiled
        if self._fused:
            self.s.i[I.RATE_KNOWN] = int(device._force_rate)
        self._bind()
        self._width = T.row_width(s)
        self.rows = np.empty((rows, self._width))
        self._nrows = 0
        self._tx_bytes = s.tx.view(np.uint8)

    def _hold_initial(self, packet) -> None:
        s, pn, r = self.s, self.peer_n, self.r
        if self.is_local:                        # the peer half's payload at rest
            s.p_pay[:] = packet
        elif self.is_controller:                   # the remote robot at rest: q̃, v, f̃, τ
            s.p_q[:], s.p_qd[:], s.p_force[:] = packet[:pn], packet[pn:2 * pn], packet[2 * pn:2 * pn + r]
            s.p_command[:] = packet[2 * pn + r:3 * pn + r]
        else:                                    # the command held before the first arrives
            s.p_command[:] = packet[:self.n]
        s.i[I.PEER_KNOWN] = 1

    def _steps(self, compiled) -> None:
        """The tick's evaluator and how its entries are bound: the compiled ones where given, else the Python
        ones."""
        if compiled is not None:
            self.ev, self._binder = compiled(self.tick_params, self.model, self.n, self.r, self.hold_limits,
                                             half=self.half)
        else:
            self.ev, self._binder = T.PythonSteps(self.tick_params, partial(safe_hold, self.model), self.hold_limits,
                                                  half=self.half), python_entry
        self.compiled = compiled is not None

    def _bind(self) -> None:
        """The tick's entry on this site's state (and its device's, when fused): ``_call(phase, k, k_dev, now,
        t_dev, flag, raw, row)``."""
        dev = self.device if self._fused else None
        self._ds = dev.ds if dev is not None else None
        self._call = self._binder(self.ev, self.s, *((dev.ev, dev.ds) if dev is not None else ()))

    # -- modes and events ----------------------------------------------------------------------------
    def set_mode(self, mode: str, cause: str, now: float) -> None:
        """Enter ``mode`` from Python (the run's end, a signal), with its side effects and its event."""
        if mode == self.mode:
            return
        self.record_event(self.mode, mode, cause, now, self.tick)
        T.enter_mode(self.s, MODES.index(mode))
        self.cause = cause

    def record_event(self, was: str, mode: str, cause: str, now: float, tick: int) -> None:
        """A mode change, kept in :attr:`events` and written to the log's events."""
        ev = {"site": self.name, "tick": tick, "time_s": now - self.epoch if self.epoch >= 0 else None,
              "clock_s": now, "from": was, "to": mode, "cause": cause}
        self.events.append(ev)
        if self.log is not None:
            self.log.event(**ev)

    def _events_out(self) -> None:
        """The mode changes the tick made, as events with their causes' text."""
        s = self.s
        for j in range(int(s.i[I.N_EVENTS])):
            was, to, cause, tick = (int(x) for x in s.ev_i[4 * j:4 * j + 4])
            self.cause = cause_text(self.settings, cause, float(s.ev_f[2 * j + 1]))
            self.record_event(MODES[was], MODES[to], self.cause, float(s.ev_f[2 * j]), tick)
            if to == Mode.STOPPED and cause == T.Cause.FAULT:
                self.fault = self.cause
            if to == Mode.BRAKE and was != Mode.BRAKE and hasattr(self.device, "brake"):
                self.device.brake()
        s.i[I.N_EVENTS] = 0

    def overrun(self, ticks: int) -> None:
        """The driver found this site ``ticks`` ticks late: the next tick enters the safe state."""
        self.s.i[I.OVERRUN] = ticks

    # -- packets -------------------------------------------------------------------------------------
    def _drain(self) -> None:
        """Take every packet that arrived (each judged at the clock's time of its taking)."""
        s, rx, call = self.s, self.receiver, self._call
        for buf in self.transport.receive():
            code = call(RECEIVE, 0, 0, self.clock(), 0.0, False, np.frombuffer(buf, dtype=np.uint8), NO_ROW)
            if code:
                rx.dropped[DROP_REASONS[code - 1]] += 1
                continue
            rx.accepted += 1
            if s.i[I.TICK] >= 0:
                self.timing.one_way.append(float(s.f[F.ONE_WAY]))
            if s.i[I.RTT_NEW]:
                s.i[I.RTT_NEW] = 0
                self.timing.rtt.append(float(s.f[F.RTT]))

    def _send(self, now: float) -> None:
        size = self._call(SEND, 0, 0, now, 0.0, False, NO_BYTES, NO_ROW)
        self.transport.send(bytes(self._tx_bytes[:size]))

    # -- a tick --------------------------------------------------------------------------------------
    def _read(self) -> None:
        """The device's reading into the state (and its truth, where the device knows it)."""
        s = self.s
        rd = self.device.read()
        s.q[:], s.qd[:], s.force[:] = rd.q, rd.qd, rd.force
        if rd.force_rate is not None:
            s.rate[:] = rd.force_rate
            s.i[I.RATE_KNOWN] = 1
        else:
            s.i[I.RATE_KNOWN] = 0
        s.paired[:] = rd.paired if rd.paired is not None else s.applied
        if self._truth is not None:
            self._truth(s.truth, rd.time_s)

    def begin(self, k: int, now: float) -> None:
        """Start tick k: read the device; the remote site sends its measurement."""
        s = self.s
        if self._fused:
            dev = self.device
            t = float(dev.clock())
            k_dev = dev._tick_of(t)
            if dev.ds is not self._ds:               # (the device's noise grew: a new state to bind)
                self._bind()
            self._call(READ_BEGIN, k, k_dev, now, t, False, NO_BYTES, NO_ROW)
        else:
            self._read()
            self._call(BEGIN, k, 0, now, 0.0, False, NO_BYTES, NO_ROW)
        if s.i[I.N_EVENTS]:
            self._events_out()
        self._drain()
        if not self.is_controller and not self.is_local:     # (a half sends once it has computed its payload)
            self._send(now)

    def poll(self, now: float) -> bool:
        """Take what arrived; True once this tick's packet from the peer is in (nothing more to wait for)."""
        self._drain()
        return bool(self.s.i[I.CURRENT])

    def finish(self, now: float) -> None:
        """End the tick: the modes, the controller, the torque written, the packet sent, the observers, the log."""
        s, call = self.s, self._call
        self._drain()
        logged = s.i[I.TICK] >= 0 and self.log is not None
        if logged and self._nrows >= self.rows.shape[0]:
            self.log_pending()
        row = self.rows[self._nrows] if logged else NO_ROW
        gone = bool(self.transport.peer_gone)
        if self._fused:
            size = call(FINISH, 0, 0, now, float(self.device.clock()), gone, NO_BYTES, row)
            if size:
                self.transport.send(bytes(self._tx_bytes[:size]))
        else:
            call(WATCH, 0, 0, now, 0.0, gone, NO_BYTES, NO_ROW)
            size = call(COMMAND, 0, 0, now, 0.0, False, NO_BYTES, NO_ROW)
            if size:
                self.transport.send(bytes(self._tx_bytes[:size]))
            s.applied[:] = self.device.write(s.want)
            if self._saturated:
                s.saturated[:] = self.device.saturated
            call(OBSERVE, 0, 0, now, 0.0, False, NO_BYTES, row)
        if s.i[I.N_EVENTS]:
            self._events_out()
        if s.i[I.TICK] < 0:                      # the handshake's ticks are not the run's
            return
        t_end = self.clock()
        timing = self.timing
        timing.ticks += 1
        compute = t_end - s.f[F.T_BEGIN] - s.f[F.WAITED]
        timing.compute.append(compute)
        missed = t_end > s.f[F.DEADLINE] + self.period
        if missed:
            timing.missed += 1
        if logged:
            row[6], row[8] = compute, float(missed)
            self._nrows += 1
            if not self.defer_log:
                self.log_pending()

    # -- the log -------------------------------------------------------------------------------------
    def log_columns(self) -> list:
        """``(name, size)`` of the log row's columns (:data:`bilateral.realtime.tick.ROW`)."""
        sizes = T.row_sizes(self.s)
        return [(name, sizes[k]) for name, k in T.row_columns(self.s)]

    def log_pending(self) -> None:
        """Write the log rows kept so far (in a site's idle time, or when full)."""
        k = self._nrows
        if k and self.log is not None:
            self.log.row(self.rows[:k].ravel().copy())
            self._nrows = 0

    # -- what a driver reads -------------------------------------------------------------------------
    @property
    def late(self) -> bool:
        return bool(self.s.i[I.LATE])

    @property
    def applied(self) -> np.ndarray:
        return self.s.applied.copy()

    @property
    def peer_packet(self):
        """The peer's newest packet as this site holds it (None: none yet)."""
        from bilateral.realtime.packets import Packet
        s = self.s
        if not s.i[I.PEER_KNOWN]:
            return None
        f = s.f
        kind = "local" if self.is_local else "measurement" if self.is_controller else "command"
        return Packet(self.peer, kind, int(f[F.PEER_SEQ]),
                      float(f[F.PEER_SEND]), s.p_q.copy(), s.p_qd.copy(), s.p_force.copy(), s.p_command.copy(),
                      float(f[F.PEER_ENERGY]), self.peer_mode, int(f[F.PEER_TICK]), int(f[F.PEER_ACK]),
                      float(f[F.PEER_ACK_TIME]), float(f[F.PEER_EPOCH]), s.p_rate.copy() if s.i[I.PEER_RATE] else None,
                      s.p_pay.copy() if self.is_local else None)

    @property
    def state(self):
        """The controller's state (None before it started, or on the remote site)."""
        return self.s.ctl_state.copy() if self.s.i[I.HAS_STATE] else None

    def safe_torque(self) -> np.ndarray:
        """The safe state's torque at this tick's reading (:func:`safe_torque`)."""
        s = self.s
        return safe_torque(self.model, s.q.copy(), s.qd.copy(), s.force.copy(), float(s.f[F.SIGMA]),
                           float(s.f[F.DAMPING]), self.device.limits)

    def warm_up(self) -> None:
        """Run each phase once on a copy of the state (the first calls load the compiled ones), leaving the site
        as it is."""
        s = T.SiteState(*(a.copy() for a in self.s))
        ev = self.ev.copy() if hasattr(self.ev, "copy") else self.ev
        row = np.empty(self._width)
        s.i[I.PEER_KNOWN] = 1
        dev = self.device if self._fused else None
        ds = D.DeviceState(*(a.copy() for a in dev.ds)) if dev is not None else None
        call = self._binder(ev, s, *((dev.ev, ds) if dev is not None else ()))
        no_command = False
        for phase in (BEGIN, RECEIVE, SEND, WATCH, COMMAND, OBSERVE) + ((READ_BEGIN, FINISH) if dev else ()):
            if phase == OBSERVE and no_command:     # (the observers step from the command's values)
                continue
            try:
                call(phase, 0 if phase in (BEGIN, READ_BEGIN) else -1, 0, 0.0, 0.0, False, NO_BYTES, row)
            except (ArithmeticError, ValueError, np.linalg.LinAlgError):  # a zero pose may be singular: a warm-up
                no_command = no_command or phase == COMMAND

