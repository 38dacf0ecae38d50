"""One site's tick, written once: the safety modes, the packets, the controller's inputs and outputs, the log row.

A site (:class:`~bilateral.realtime.site.Site`) keeps its state in a
:class:`SiteState` (named arrays; its scalars in two arrays indexed by the
enums :class:`I` and :class:`F`) and runs each tick as the phases below. They
are ordinary Python on numpy arrays, written in the subset numba compiles (as
the simulation loop is, :mod:`bilateral.sim.loop`): the reference site runs them
as they are, a real-time site runs them compiled (:mod:`bilateral.realtime.native`).
Where a phase needs the controller's or the safe hold's numbers it calls an
``eval_*`` function: the equations of :mod:`bilateral.control.tick` on the
reference path (:class:`PythonSteps`), their generated C kernels when compiled.

================  ======================================================================================
:func:`begin`     the device's reading (put in the state by the site), its finite check, the actuator's
                  work over the last tick, the start
:func:`receive`   one packet: :func:`~bilateral.realtime.packets.check_packet`, then newer than the last
                  one accepted, neither stale nor from the future; the watchdog's clock, the round trip,
                  the clock offset, the epoch
:func:`send`      the site's packet of this tick (:func:`~bilateral.realtime.packets.write_packet`)
:func:`watch`     the safety modes (watchdog, peer, speed, workspace, escalation, overrun, handshake), then what the controller
                  reads (:func:`~bilateral.control.tick.tick_command`'s readings)
:func:`command`   the controller's torques (the controller site) or the command received (the remote
                  site), the ramp or the hold: the torque the site writes to its device
:func:`observe`   the controller's observers stepped with the torques applied (the device's write is the
                  site's), and the tick's log row
================  ======================================================================================

Modes (:class:`Mode`): ``starting`` (before tick 0), ``engaged`` (the controller's
torques), ``safe`` (the hold: gravity and the measured contact, within a bound,
compensated, with damping, within the hold's torque limits), ``damping`` and
``brake`` (the escalation of a hold that does not hold: damping only, then zero
torque), ``resync`` (packets again and the robot near rest: the handshake),
``ramp`` (re-engaging from the hold within a growing bound), ``stopped``. The
speed, drift and workspace checks run in every mode (:func:`watch_modes`). Each
change is queued as an event with its :class:`Cause`.
"""

from __future__ import annotations

import math
from enum import IntEnum
from typing import NamedTuple

import numpy as np

from bilateral.realtime.packets import (
    B_COMMAND,
    B_ENERGY,
    B_FORCE,
    B_PAYLOAD,
    B_Q,
    B_QD,
    B_RATE,
    MODE_NAMES,
    O_FLAGS,
    O_MODE,
    W_ACK,
    W_ACK_TIME,
    W_BODY,
    W_EPOCH,
    W_SENT,
    W_SEQ,
    W_TICK,
    body_at,
    check_packet,
    write_packet,
)


class Mode(IntEnum):
    """A site's safety mode (sent in every packet)."""

    STARTING = 0
    ENGAGED = 1
    SAFE = 2
    RESYNC = 3
    RAMP = 4
    STOPPED = 5
    DAMPING = 6      #: the hold did not hold: damping only, τ = −D q̇
    BRAKE = 7        #: damping did not hold either: zero torque (the device's ``brake()`` where it has one)


#: the modes' names, in order (as a packet carries them)
MODES = tuple(m.name.lower() for m in Mode)
if MODES != MODE_NAMES:
    raise ImportError(f"the packets' mode names {MODE_NAMES} are not the modes' {MODES}")


class Cause(IntEnum):
    """Why a site changed its mode (the event's text: :func:`bilateral.realtime.site.cause_text`)."""

    START = 0
    FAULT = 1
    OVERRUN = 2
    RUNAWAY = 3
    GONE = 4
    WATCHDOG = 5
    PEER_SAFE = 6
    PEER_STOPPED = 7
    AGAIN = 8
    LOST = 9
    HANDSHAKE = 10
    RAMP_DONE = 11
    DRIFT = 12        #: the hold (or damping) let a joint move ``hold_drift_rad`` from where it began
    WORKSPACE = 13    #: a joint ``max_joint_travel_rad`` from where it was at tick 0
    GAVE_UP = 14      #: ``max_reengagements`` re-engagements made: the site holds to the end
    HOLD_SPEED = 15   #: the hold (or damping) let a joint move faster than ``hold_speed_rad_s``


#: the integer scalars of a site's state (indices of :attr:`SiteState.i`)
I = IntEnum("I", ["MODE", "TICK", "SEQ", "ACK", "LAST_SEQ", "PEER_MODE", "PEER_KNOWN", "HEARD", "FRESH", "CURRENT",
                  "FRESH_RUN", "RESYNC_FROM", "SAMPLES", "ESTIMATE", "CONTROLLER", "SITE", "PEER_SITE", "KIND_IN",
                  "N", "R", "PN", "NM", "NS", "SS", "NSIG", "START", "LAST_TICK", "LATE", "OVERRUN", "HAS_STATE",
                  "RTT_NEW", "N_EVENTS", "HAS_QPREV", "TARGET", "RATE_KNOWN", "PEER_RATE", "USE_RATE",
                  "HOLD_MEASUREMENTS", "HOLD_COMMANDS", "FRESH_LOCAL", "SEES_COMMAND", "RAN", "RAN_RAMP", "EV_MAX",
                  "NP", "SEQ_WINDOW", "ATTEMPTS", "MAX_ATTEMPTS", "GAVE_UP", "HAS_ORIGIN", "LOCAL", "PW", "PPW"],
            start=0)
#: the float scalars of a site's state (indices of :attr:`SiteState.f`)
F = IntEnum("F", ["LAST_VALID", "ACK_TIME", "RAMP", "ENERGY", "RTT", "OFFSET", "BEST_RTT", "EPOCH", "T_BEGIN",
                  "DEADLINE", "WAITED", "PERIOD", "WATCHDOG", "MAX_SPEED", "RESYNC_TICKS", "RAMP_STEP", "SIGMA",
                  "DAMPING", "MAX_AGE", "MAX_SKEW", "PEER_SEND", "PEER_ACK_TIME", "PEER_EPOCH",
                  "PEER_ENERGY", "PEER_TICK", "PEER_ACK", "PEER_SEQ", "REST_SPEED", "HOLD_DRIFT", "MAX_TRAVEL",
                  "FORCE_BOUND", "ESCALATE_AFTER", "HOLD_SINCE", "HOLD_SPEED", "MAX_TORQUE", "ONE_WAY", "BASE_AGE"],
            start=0)

#: the send times kept for round trips
SENT_RING = 256
#: events queued per phase at most (a phase makes one or two)
EVENTS = 8


class SiteState(NamedTuple):
    """A site's state: scalars in ``i`` and ``f`` (indexed by :class:`I`, :class:`F`), vectors by name.

    n is the site's joint count, pn the peer's, r the task dimensions (the
    packets both ways carry the remote robot's joints: pn at the controller
    site, n at the remote site); the
    controller parts (nm, ns: the master's and the slave's joints, ss the
    controller's state, nsig its logged signals) are empty on the remote site.
    """

    i: np.ndarray             #: int64 scalars (:class:`I`)
    f: np.ndarray             #: float64 scalars (:class:`F`)
    q: np.ndarray             #: this tick's reading of the device: q̃ (n)
    qd: np.ndarray            #: v (n)
    force: np.ndarray         #: f̃ (r)
    rate: np.ndarray          #: ḟ^r where the device knows it (r)
    paired: np.ndarray        #: the torque applied over the tick before the reading (n)
    q_prev: np.ndarray        #: the last tick's q̃ (the actuator's work)
    truth: np.ndarray         #: the device's true q, q̇, contact force and disturbance (3n + r; NaN: unknown)
    saturated: np.ndarray     #: per joint, 1.0 where the device clipped the torque (n)
    want: np.ndarray          #: the torque the site writes to its device (n)
    applied: np.ndarray       #: the torque the device applied (n)
    command: np.ndarray       #: the controller site's command to send, the remote site's command received
    p_q: np.ndarray           #: the peer's newest packet: q̃ (the remote robot's joints)
    p_qd: np.ndarray
    p_force: np.ndarray
    p_rate: np.ndarray
    p_command: np.ndarray     #: the torque in the peer's packet (applied before its reading, or to apply)
    ctl_state: np.ndarray     #: the controller's state (ss)
    ctl_before: np.ndarray    #: the state this tick's torques came from (logged)
    reads: np.ndarray         #: the controller's readings: q_m, q̇_m, f_h, q_s, q̇_s, f_e, ḟ_h^r, ḟ_e^r
    ctl_out: np.ndarray       #: the controller's command: τ_m, τ_s, its logged signals (nm + ns + nsig)
    obs: np.ndarray           #: the torques its observers take: master's, slave's (nm + ns)
    sent_t: np.ndarray        #: send times of the last packets (:data:`SENT_RING`), by sequence number
    sent_seq: np.ndarray
    rx: np.ndarray            #: a received packet (float64 words)
    tx: np.ndarray            #: the packet to send
    ev_i: np.ndarray          #: queued events: (from, to, cause, tick) each
    ev_f: np.ndarray          #: their clock and detail
    anchor: np.ndarray        #: q̃ where the site entered its safe state or its damping (the hold's drift from it)
    origin: np.ndarray        #: q̃ at the run's first tick (the workspace check's centre)
    pay: np.ndarray           #: a site-local half's payload to send (pw: its E_in last)
    p_pay: np.ndarray         #: the peer half's newest payload (ppw)
    port: np.ndarray          #: a site-local half's passivity port (:data:`bilateral.control.passivity.PORT`)


#: the sequence window of :func:`site_state` until its site sets its own (that of the default settings at 1 kHz:
#: :func:`bilateral.realtime.site.sequence_window`)
SEQ_WINDOW = 21_000


def site_state(*, controller: bool, site: int, n: int, pn: int, r: int, ss: int, nsig: int, words: int,
               local: bool = False, pw: int = 0, ppw: int = 0) -> SiteState:
    """A zeroed :class:`SiteState` of these sizes (``words``: float64 words of the larger packet). ``local``: a
    site-local half's site (its state ss, its signals nsig, its payload pw words, its peer's ppw)."""
    nm, ns = (n, pn) if site == 0 else (pn, n)
    c = 1 if controller or local else 0
    # the joints of the packets: the remote robot's both ways (centralised), the peer's robot's arriving (local)
    npk = pn if controller or local else n
    i = np.zeros(len(I), dtype=np.int64)
    f = np.zeros(len(F))
    i[I.N], i[I.R], i[I.PN], i[I.NM], i[I.NS], i[I.SS], i[I.NSIG] = n, r, pn, nm, ns, ss * c, nsig * c
    i[I.NP] = npk
    i[I.CONTROLLER], i[I.SITE], i[I.PEER_SITE], i[I.KIND_IN] = c, site, 1 - site, 2 if local else 0 if controller else 1
    i[I.LOCAL], i[I.PW], i[I.PPW] = 1 if local else 0, pw, ppw
    reads = (3 * n + r + ppw) if local else (2 * nm + 2 * ns + 4 * r) * c
    out = (n + nsig) if local else (nm + ns + nsig) * c
    i[I.LAST_SEQ], i[I.EV_MAX], i[I.SEQ_WINDOW], i[I.MAX_ATTEMPTS] = -1, EVENTS, SEQ_WINDOW, 2 ** 62
    f[F.BEST_RTT], f[F.LAST_VALID], f[F.ACK_TIME], f[F.EPOCH], f[F.RTT] = math.inf, -math.inf, -1.0, -1.0, math.nan
    f[F.REST_SPEED], f[F.HOLD_DRIFT], f[F.MAX_TRAVEL], f[F.FORCE_BOUND] = math.inf, math.inf, math.inf, math.inf
    f[F.HOLD_SPEED], f[F.MAX_TORQUE], f[F.BASE_AGE] = math.inf, math.inf, math.inf
    z = np.zeros
    return SiteState(i, f, z(n), z(n), z(r), z(r), z(n), z(n), np.full(3 * n + r, np.nan), z(n), z(n), z(n), z(npk),
                     z(npk), z(npk), z(r), z(r), z(npk), z(ss * c), z(ss * c), z(reads), z(out),
                     z((nm + ns) * c * (0 if local else 1)), z(SENT_RING), np.full(SENT_RING, -1.0), z(words),
                     z(words), np.zeros(4 * EVENTS, dtype=np.int64), z(2 * EVENTS), z(n), z(n), z(pw), z(ppw),
                     z(5 if local else 0))


# -- the modes ------------------------------------------------------------------------------------------------------

def set_mode(s: SiteState, mode, cause, now, detail):
    """Enter ``mode`` (nothing when already there) and queue the event (:func:`enter_mode` does the rest)."""
    if mode == s.i[I.MODE]:
        return
    queue_event(s, mode, cause, now, detail)
    enter_mode(s, mode)


def queue_event(s: SiteState, mode, cause, now, detail):
    """Queue an event from the current mode to ``mode`` (the same one for an event that changes no mode)."""
    i = s.i
    j = i[I.N_EVENTS]
    if j < i[I.EV_MAX]:
        s.ev_i[4 * j], s.ev_i[4 * j + 1], s.ev_i[4 * j + 2], s.ev_i[4 * j + 3] = i[I.MODE], mode, cause, i[I.TICK]
        s.ev_f[2 * j], s.ev_f[2 * j + 1] = now, detail
        i[I.N_EVENTS] = j + 1


def enter_mode(s: SiteState, mode):
    """The side effects of entering ``mode``: the handshake's counters, the ramp's bound, the controller's restart."""
    i = s.i
    i[I.MODE] = mode
    if mode == Mode.SAFE or mode == Mode.DAMPING or mode == Mode.BRAKE:
        i[I.FRESH_RUN] = 0
        put(s.anchor, 0, s.q)            # the hold's drift is measured from here
        s.f[F.HOLD_SINCE] = s.f[F.T_BEGIN]
    if mode == Mode.RESYNC:
        i[I.RESYNC_FROM] = i[I.TICK]
    if mode == Mode.RAMP:
        s.f[F.RAMP] = 0.0
        if i[I.CONTROLLER]:
            i[I.HAS_STATE] = 0            # the controller restarts from its initial state at the readings


def holding(mode) -> bool:
    """The site holds its robot (safe, damping or brake) rather than controlling it."""
    return mode == Mode.SAFE or mode == Mode.DAMPING or mode == Mode.BRAKE


def watch_modes(s: SiteState, now, gone):
    """The watchdog, the peer's mode and the robot's motion: enter the safe state within this tick when they say
    so, escalate a hold that does not hold (safe → damping → brake); the handshake, of a robot near rest only."""
    i, f = s.i, s.f
    mode = i[I.MODE]
    if mode == Mode.STARTING or mode == Mode.STOPPED:
        return
    peer = i[I.PEER_MODE]
    silent = now - f[F.LAST_VALID]
    expired = silent >= f[F.WATCHDOG] - 1e-9     # (the watchdog runs from the first packet; a tick's float error aside)
    speed, drift, travel = 0.0, 0.0, 0.0          # checked in every mode
    for j in range(s.qd.shape[0]):
        speed = max(speed, abs(s.qd[j]))
        drift = max(drift, abs(s.q[j] - s.anchor[j]))
        if i[I.HAS_ORIGIN]:
            travel = max(travel, abs(s.q[j] - s.origin[j]))
    if mode == Mode.ENGAGED or mode == Mode.RAMP:
        if i[I.OVERRUN]:
            set_mode(s, Mode.SAFE, Cause.OVERRUN, now, i[I.OVERRUN])
        elif speed > f[F.MAX_SPEED]:
            set_mode(s, Mode.SAFE, Cause.RUNAWAY, now, speed)
        elif travel > f[F.MAX_TRAVEL]:
            set_mode(s, Mode.SAFE, Cause.WORKSPACE, now, travel)
        elif gone:
            set_mode(s, Mode.SAFE, Cause.GONE, now, 0.0)
        elif i[I.HEARD] and expired:
            set_mode(s, Mode.SAFE, Cause.WATCHDOG, now, silent)
        elif holding(peer):
            set_mode(s, Mode.SAFE, Cause.PEER_SAFE, now, 0.0)
        elif peer == Mode.STOPPED and i[I.TICK] < i[I.LAST_TICK] and f[F.PEER_TICK] < i[I.LAST_TICK]:
            # (a peer that stopped at the run's last tick ended its plan: this site, a tick or two behind, ends its
            # own)
            set_mode(s, Mode.SAFE, Cause.PEER_STOPPED, now, 0.0)
        return
    if mode != Mode.BRAKE and now - f[F.HOLD_SINCE] >= f[F.ESCALATE_AFTER] - 1e-9:
        # the hold (safe or resync) or the damping had its time: a robot still too fast (hold_speed), too far from
        # where it was held or out of its workspace goes one step down
        down = Mode.BRAKE if mode == Mode.DAMPING else Mode.DAMPING
        if speed > f[F.HOLD_SPEED]:
            set_mode(s, down, Cause.HOLD_SPEED, now, speed)
        elif drift > f[F.HOLD_DRIFT]:
            set_mode(s, down, Cause.DRIFT, now, drift)
        elif travel > f[F.MAX_TRAVEL]:
            set_mode(s, down, Cause.WORKSPACE, now, travel)
        mode = i[I.MODE]
    ready = peer == Mode.RESYNC or peer == Mode.RAMP or peer == Mode.ENGAGED
    if (mode == Mode.SAFE or mode == Mode.DAMPING) and not gone and i[I.FRESH_RUN] >= 1 and not i[I.GAVE_UP] \
            and speed < f[F.REST_SPEED] and (peer == Mode.SAFE or peer == Mode.DAMPING or ready):
        if i[I.ATTEMPTS] >= i[I.MAX_ATTEMPTS]:
            i[I.GAVE_UP] = 1
            queue_event(s, mode, Cause.GAVE_UP, now, i[I.ATTEMPTS])
        else:
            i[I.ATTEMPTS] += 1
            set_mode(s, Mode.RESYNC, Cause.AGAIN, now, 0.0)
    if i[I.MODE] == Mode.RESYNC:
        if gone or expired:
            set_mode(s, Mode.SAFE, Cause.LOST, now, 0.0)
        elif i[I.TICK] - i[I.RESYNC_FROM] >= f[F.RESYNC_TICKS] and ready:
            set_mode(s, Mode.RAMP, Cause.HANDSHAKE, now, 0.0)


# -- the phases -----------------------------------------------------------------------------------------------------

def put(dst, at, src):
    """``src`` into ``dst`` from index ``at``, element by element (the compiled tick allocates nothing: numba's
    slice assignment may copy its source first)."""
    for j in range(src.shape[0]):
        dst[at + j] = src[j]


def take(dst, src, at):
    """``dst`` filled from ``src`` at index ``at`` on, element by element."""
    for j in range(dst.shape[0]):
        dst[j] = src[at + j]


def all_finite(a) -> bool:
    for v in a:
        if not math.isfinite(v):
            return False
    return True


def begin(s: SiteState, k, now) -> int:
    """Start tick k at ``now`` with the device's reading in the state. Returns 1 when the reading is not finite
    (the site stopped: its device cannot go on), else 0."""
    i, f = s.i, s.f
    i[I.TICK], i[I.LATE], i[I.RAN], i[I.RAN_RAMP] = k, 0, 0, 0
    f[F.T_BEGIN] = now
    fault = 0
    if not (all_finite(s.q) and all_finite(s.qd) and all_finite(s.force)):
        fault = 1
        set_mode(s, Mode.STOPPED, Cause.FAULT, now, k)
        for j in range(s.q.shape[0]):
            if not math.isfinite(s.q[j]):
                s.q[j] = 0.0 if math.isnan(s.q[j]) else (1.7976931348623157e308 if s.q[j] > 0 else -1.7976931348623157e308)
        s.qd[:] = 0.0
        s.force[:] = 0.0
    if i[I.HAS_QPREV] and not fault:        # the work of the torque held over the last tick (exact for a ZOH)
        e = 0.0
        for j in range(s.q.shape[0]):
            e += s.applied[j] * (s.q[j] - s.q_prev[j])
        f[F.ENERGY] += e
    put(s.q_prev, 0, s.q)
    i[I.HAS_QPREV] = 1
    if k >= 0 and not i[I.HAS_ORIGIN] and not fault:        # the workspace check's centre
        put(s.origin, 0, s.q)
        i[I.HAS_ORIGIN] = 1
    if k >= 0 and i[I.MODE] == Mode.STARTING:        # tick 0 (or the first one reached, if the loop skipped it)
        set_mode(s, Mode.ENGAGED if i[I.START] == 0 else Mode.RAMP, Cause.START, now, 0.0)
    return fault


def receive(s: SiteState, raw, now) -> int:
    """One packet arrived at ``now`` (this site's clock): 0 when accepted (its fields are then the peer's packet),
    else the drop reason's code (:data:`~bilateral.realtime.packets.DROP_REASONS`, 1-based)."""
    i, f = s.i, s.f
    rx = s.rx
    code = check_packet(raw, rx, i[I.NP], i[I.R], i[I.PPW], i[I.PEER_SITE], i[I.KIND_IN])
    if code:
        return code
    ints = rx.view(np.int64)
    seq = ints[W_SEQ]
    if seq < 0 or seq <= i[I.LAST_SEQ]:              # (one at or beyond 2^63 no sender reaches)
        return 9                                     # replayed
    if seq > i[I.LAST_SEQ] + i[I.SEQ_WINDOW]:        # further ahead than the peer can have counted since
        return 12                                    # ahead
    t_recv = now + (f[F.OFFSET] if i[I.SITE] == 1 else -f[F.OFFSET])
    # the stale limit follows the link: a packet is stale when older than the youngest one seen plus MAX_AGE (a
    # link's own delay is no staleness; what comes here passed the authentication, its time stamp is the peer's)
    age = t_recv - rx[W_SENT]
    if age < f[F.BASE_AGE]:
        f[F.BASE_AGE] = age
    if age > max(f[F.BASE_AGE], 0.0) + f[F.MAX_AGE]:
        return 10                                    # stale
    if rx[W_SENT] > t_recv + f[F.MAX_SKEW]:
        return 11                                    # future
    i[I.LAST_SEQ] = seq
    f[F.ONE_WAY] = t_recv - rx[W_SENT]              # this packet's one-way delay (the offset to the peer corrected)
    n, r = i[I.NP], i[I.R]
    o = W_BODY
    take(s.p_q, rx, o + body_at(B_Q, n, r))
    take(s.p_qd, rx, o + body_at(B_QD, n, r))
    take(s.p_force, rx, o + body_at(B_FORCE, n, r))
    take(s.p_rate, rx, o + body_at(B_RATE, n, r))
    take(s.p_command, rx, o + body_at(B_COMMAND, n, r))
    take(s.p_pay, rx, o + body_at(B_PAYLOAD, n, r, i[I.PPW]))
    b = rx.view(np.uint8)
    i[I.PEER_RATE] = b[O_FLAGS] & 1
    i[I.PEER_MODE] = b[O_MODE]
    f[F.PEER_ENERGY] = rx[o + body_at(B_ENERGY, n, r)]
    f[F.PEER_SEND], f[F.PEER_ACK_TIME], f[F.PEER_EPOCH] = rx[W_SENT], rx[W_ACK_TIME], rx[W_EPOCH]
    f[F.PEER_SEQ], f[F.PEER_TICK], f[F.PEER_ACK] = seq, ints[W_TICK], ints[W_ACK]
    i[I.HEARD] += 1
    i[I.PEER_KNOWN] = 1
    i[I.FRESH] = 1
    f[F.LAST_VALID] = now
    if ints[W_TICK] >= i[I.TICK]:
        i[I.CURRENT] = 1
    ack = ints[W_ACK]
    slot = ack % SENT_RING
    if s.sent_seq[slot] == ack:
        t1 = s.sent_t[slot]
        if not i[I.CONTROLLER] or i[I.LOCAL]:
            f[F.RTT] = now - t1
            if i[I.TICK] >= 0:
                i[I.RTT_NEW] = 1
        if i[I.SITE] == 1 and f[F.PEER_ACK_TIME] >= 0 and i[I.ESTIMATE]:     # θ = ((t2−t1) + (t3−t4)) / 2
            rtt = (now - t1) - (f[F.PEER_SEND] - f[F.PEER_ACK_TIME])
            i[I.SAMPLES] += 1
            if rtt < f[F.BEST_RTT]:
                f[F.BEST_RTT] = rtt
                f[F.OFFSET] = 0.5 * ((f[F.PEER_ACK_TIME] - t1) + (f[F.PEER_SEND] - now))
    if i[I.SITE] == 1 and f[F.PEER_EPOCH] >= 0 and i[I.TICK] < 0 and (not i[I.ESTIMATE] or i[I.SAMPLES] >= 20):
        f[F.EPOCH] = f[F.PEER_EPOCH] - f[F.OFFSET]   # refined until tick 0, then fixed
    i[I.ACK] = seq
    f[F.ACK_TIME] = now
    return 0


def send(s: SiteState, now) -> int:
    """This site's packet of the tick into ``tx`` (a command from the controller site, a measurement from the
    remote site); returns its size in bytes."""
    i, f = s.i, s.f
    i[I.SEQ] += 1
    seq = i[I.SEQ]
    slot = seq % SENT_RING
    s.sent_t[slot] = now
    s.sent_seq[slot] = seq
    epoch = f[F.EPOCH] if i[I.SITE] == 0 else -1.0
    mode = i[I.MODE]
    if i[I.LOCAL]:                       # a half's readings and its payload (its peer half's input)
        return write_packet(s.tx, i[I.N], i[I.R], i[I.SITE], 2, mode, seq, i[I.TICK], i[I.ACK], now, f[F.ACK_TIME],
                            epoch, s.q, s.qd, s.force, s.rate, i[I.USE_RATE] != 0 and i[I.RATE_KNOWN] != 0, s.paired,
                            f[F.ENERGY], s.pay)
    if i[I.CONTROLLER]:
        active = mode == Mode.ENGAGED or mode == Mode.RAMP
        return write_packet(s.tx, i[I.NP], i[I.R], i[I.SITE], 1, mode, seq, i[I.TICK], i[I.ACK], now, f[F.ACK_TIME],
                            epoch, s.q[:0], s.q[:0], s.force[:0], s.rate[:0], False,
                            s.command if active else s.command[:0], f[F.ENERGY], s.pay)
    return write_packet(s.tx, i[I.NP], i[I.R], i[I.SITE], 0, mode, seq, i[I.TICK], i[I.ACK], now, f[F.ACK_TIME], epoch,
                        s.q, s.qd, s.force, s.rate, i[I.USE_RATE] != 0 and i[I.RATE_KNOWN] != 0, s.paired,
                        f[F.ENERGY], s.pay)


def watch(s: SiteState, now, gone) -> int:
    """The tick's safety modes, then what the controller reads. Returns 1 when the controller runs this tick
    (the controller site, engaged or ramping, its peer's packet known), else 0."""
    i = s.i
    i[I.FRESH_RUN] = i[I.FRESH_RUN] + 1 if i[I.FRESH] else 0
    i[I.LATE] = 0 if i[I.CURRENT] else 1
    watch_modes(s, now, gone)
    fresh = i[I.FRESH]
    i[I.FRESH], i[I.CURRENT], i[I.OVERRUN], i[I.TARGET] = 0, 0, 0, 0
    mode = i[I.MODE]
    if not ((mode == Mode.ENGAGED or mode == Mode.RAMP) and i[I.PEER_KNOWN]):
        return 0
    if i[I.LOCAL]:                            # a half: its reading and the peer half's payload, held or zeroed
        n, r, w = i[I.N], i[I.R], i[I.PPW]
        rd = s.reads
        put(rd, 0, s.q)
        put(rd, n, s.qd)
        put(rd, 2 * n, s.force)
        put(rd, 2 * n + r, s.paired)
        use = fresh or i[I.HOLD_MEASUREMENTS] != 0
        for j in range(w):
            rd[3 * n + r + j] = s.p_pay[j] if use else 0.0
        i[I.RAN] = 1
        i[I.RAN_RAMP] = 1 if mode == Mode.RAMP else 0
        return 1
    if not i[I.CONTROLLER]:                   # the command to apply: the newest, held or zeroed when none is new
        if i[I.PEER_MODE] == Mode.ENGAGED or i[I.PEER_MODE] == Mode.RAMP or not i[I.HEARD]:
            if fresh or i[I.HOLD_COMMANDS]:
                put(s.command, 0, s.p_command)
            else:
                s.command[:] = 0.0
            i[I.TARGET] = 1
        return 0
    nm, ns, r = i[I.NM], i[I.NS], i[I.R]       # the readings: q_m, q̇_m, f_h, q_s, q̇_s, f_e, ḟ_h^r, ḟ_e^r
    rd = s.reads
    use_peer = fresh or i[I.HOLD_MEASUREMENTS] != 0
    if i[I.SITE] == 0:
        lq, lqd, lf, pq, pqd, pf = 0, nm, 2 * nm, 2 * nm + r, 2 * nm + r + ns, 2 * nm + r + 2 * ns
    else:
        pq, pqd, pf, lq, lqd, lf = 0, nm, 2 * nm, 2 * nm + r, 2 * nm + r + ns, 2 * nm + r + 2 * ns
    pn = i[I.PN]
    put(rd, lq, s.q)
    put(rd, lqd, s.qd)
    put(rd, lf, s.force)
    for j in range(pn):
        rd[pq + j] = s.p_q[j] if use_peer else 0.0
        rd[pqd + j] = s.p_qd[j] if use_peer else 0.0
    for j in range(r):
        rd[pf + j] = s.p_force[j] if use_peer else 0.0
    o = 2 * nm + 2 * ns + 2 * r                          # ḟ^r: the local device's, the peer's, where they know it
    local_rate = i[I.USE_RATE] != 0 and i[I.RATE_KNOWN] != 0
    peer_rate = i[I.USE_RATE] != 0 and i[I.PEER_RATE] != 0 and use_peer
    lo, po = (o, o + r) if i[I.SITE] == 0 else (o + r, o)
    for j in range(r):
        rd[lo + j] = s.rate[j] if local_rate else 0.0
        rd[po + j] = s.p_rate[j] if peer_rate else 0.0
    # the torques the observers take for the robots (used if the tick's command is not theirs): the local
    # robot's of this tick where it reads its sensors at once (its write fills it in), else the one paired with
    # its reading; the remote robot's from its packet
    lo, po = (0, nm) if i[I.SITE] == 0 else (nm, 0)
    put(s.obs, lo, s.paired)
    for j in range(pn):
        s.obs[po + j] = s.p_command[j] if use_peer else 0.0
    i[I.RAN] = 1
    i[I.RAN_RAMP] = 1 if mode == Mode.RAMP else 0
    return 1


def command(ev, s: SiteState, now) -> int:
    """The torque the site writes to its device this tick (into ``want``); the controller site's command packet
    into ``tx``. Returns its size in bytes (0: the remote site sends none here)."""
    i, f = s.i, s.f
    n = i[I.N]
    target = s.want[:0]
    if i[I.RAN] and i[I.LOCAL]:                   # a half: its torque, next state, port and payload at once
        if not i[I.HAS_STATE]:
            eval_half_init(ev, s)
            i[I.HAS_STATE] = 1
        put(s.ctl_before, 0, s.ctl_state)
        eval_half(ev, s)
        target = s.ctl_out[:n]
        i[I.TARGET] = 1
    elif i[I.RAN]:
        if not i[I.HAS_STATE]:                   # at the start and after a re-engagement
            eval_init(ev, s)
            i[I.HAS_STATE] = 1
        put(s.ctl_before, 0, s.ctl_state)
        eval_command(ev, s)
        nm, ns = i[I.NM], i[I.NS]
        out = s.ctl_out
        if i[I.SITE] == 0:
            target = out[:nm]
            take(s.command, out, nm)
        else:
            target = out[nm:nm + ns]
            take(s.command, out, 0)
        i[I.TARGET] = 1
    elif i[I.TARGET]:
        target = s.command
    sent = send(s, now) if i[I.CONTROLLER] else 0      # the command first: the remote site is waiting for it
    mode = i[I.MODE]
    want = s.want
    if mode == Mode.ENGAGED and i[I.TARGET]:
        put(want, 0, target)
    elif mode == Mode.RAMP and i[I.TARGET]:
        eval_hold(ev, s, want)                          # the hold, plus the controller's difference within ±A
        f[F.RAMP] += f[F.RAMP_STEP]
        a = f[F.RAMP]
        done = True
        for j in range(n):
            gap = target[j] - want[j]
            if abs(gap) > a:
                done = False
            want[j] = want[j] + min(max(gap, -a), a)
        peer_ready = (not i[I.CONTROLLER]) or i[I.PEER_MODE] == Mode.ENGAGED or (
            i[I.LOCAL] and i[I.PEER_MODE] == Mode.RAMP)      # (two halves ramp each on its own)
        if done and peer_ready:
            set_mode(s, Mode.ENGAGED, Cause.RAMP_DONE, now, 0.0)
    elif mode == Mode.DAMPING:
        damp_into(ev, s, want)
    elif mode == Mode.BRAKE:
        want[:] = 0.0
    else:
        eval_hold(ev, s, want)
    if (mode == Mode.ENGAGED or mode == Mode.RAMP) and i[I.TARGET]:   # the controller's within max_torque_Nm
        b = f[F.MAX_TORQUE]
        for j in range(n):
            x = want[j]
            want[j] = 0.0 if not math.isfinite(x) else min(max(x, -b), b)
    return sent


def observe(ev, s: SiteState, row):
    """After the device's write (``applied``): the controller's observers stepped, and the tick's log ``row``
    (when it has room: the handshake's ticks are not logged)."""
    i = s.i
    if i[I.RAN] and not i[I.LOCAL]:             # (a half stepped its observers with its command)
        if i[I.FRESH_LOCAL]:                    # the local robot's torque of this tick: known now
            lo = 0 if i[I.SITE] == 0 else i[I.NM]
            put(s.obs, lo, s.applied)
        eval_step(ev, s, 0 if (i[I.SEES_COMMAND] and not i[I.RAN_RAMP]) else 1)
    if i[I.TICK] >= 0 and row.shape[0] > 0:
        log_row(s, row)


#: the log row's columns: (name, size) with sizes as names of :func:`row_sizes`
ROW = (("tick", "1"), ("t", "1"), ("mode", "1"), ("late", "1"), ("rtt", "1"), ("jitter", "1"), ("compute", "1"),
       ("wait", "1"), ("missed", "1"), ("q", "n"), ("qd", "n"), ("force", "r"), ("paired", "n"), ("tau", "n"),
       ("saturated", "n"), ("energy", "1"), ("true_q", "n"), ("true_qd", "n"), ("true_force", "r"), ("d", "n"))
#: the controller site's further columns
CONTROLLER_ROW = (("reads", "reads"), ("state", "ss"), ("tau_cmd", "cmd"), ("signals", "nsig"))
#: a site-local half's further columns: its reading and the payload it used, its state, torque and signals, the
#: payload it sent and its port
LOCAL_ROW = (("reads", "reads"), ("state", "ss"), ("tau_cmd", "n"), ("signals", "nsig"), ("payload", "pw"),
             ("port", "port"))


def row_sizes(s: SiteState) -> dict:
    i = s.i
    return {"1": 1, "n": int(i[I.N]), "r": int(i[I.R]), "reads": int(s.reads.shape[0]), "ss": int(i[I.SS]),
            "cmd": int(i[I.NM] + i[I.NS]), "nsig": int(i[I.NSIG]), "pw": int(i[I.PW]), "port": int(s.port.shape[0])}


def row_columns(s: SiteState) -> tuple:
    """The log row's columns of this site: :data:`ROW`, then the controller's or the half's."""
    if s.i[I.LOCAL]:
        return ROW + LOCAL_ROW
    return ROW + (CONTROLLER_ROW if s.i[I.CONTROLLER] else ())


def row_width(s: SiteState) -> int:
    sizes = row_sizes(s)
    return sum(sizes[k] for _, k in row_columns(s))


def log_row(s: SiteState, row):
    """This tick's row of the site log (:data:`ROW`, then :data:`CONTROLLER_ROW`); compute and missed are the
    site's (set after the tick's end)."""
    i, f = s.i, s.f
    n, r = i[I.N], i[I.R]
    row[0] = i[I.TICK]
    row[1] = i[I.TICK] * f[F.PERIOD]
    row[2] = i[I.MODE]
    row[3] = i[I.LATE]
    row[4] = f[F.RTT]
    row[5] = f[F.T_BEGIN] - f[F.DEADLINE]
    row[6] = 0.0                         # compute: the site's, set after the tick's end
    row[7] = f[F.WAITED]
    row[8] = 0.0                         # missed: likewise
    o = 9
    for v in (s.q, s.qd, s.force, s.paired, s.applied, s.saturated):
        k = v.shape[0]
        put(row, o, v)
        o += k
    row[o] = f[F.ENERGY]
    o += 1
    put(row, o, s.truth)
    o += 3 * n + r
    if i[I.CONTROLLER]:
        k = s.reads.shape[0]
        ss, c, nsig = i[I.SS], i[I.NM] + i[I.NS], i[I.NSIG]
        if i[I.LOCAL]:
            c = n
        if i[I.RAN]:
            put(row, o, s.reads)
            put(row, o + k, s.ctl_before)
            put(row, o + k + ss, s.ctl_out)
        else:                                    # the controller did not run in this tick
            row[o:o + k + ss + c + nsig] = np.nan
        if i[I.LOCAL]:                           # the payload sent and the port (also when it did not run)
            o += k + ss + c + nsig
            put(row, o, s.pay)
            put(row, o + s.pay.shape[0], s.port)


# -- what the phases evaluate: the equations (reference path), or the kernels (:mod:`bilateral.realtime.native`) ---

class PythonSteps:
    """The reference path's evaluator: the controller's tick and the safe hold as the equations compute them.

    ``tick``: the controller site's :class:`~bilateral.control.tick.TickParams` (None on the remote site);
    ``hold``: ``safe_hold(q, q̇, f, σ, D)`` of the site's model of its robot
    (:func:`bilateral.realtime.site.safe_hold`), ``limits`` the device's torque limits.
    """

    def __init__(self, tick, hold, limits, half=None):
        self.tick, self.hold_fn, self.limits = tick, hold, np.asarray(limits, dtype=float)
        self.half = half          #: a site-local half's :class:`~bilateral.control.sitelocal.HalfParams` (or None)

    def readings(self, s):
        from bilateral.control.tick import Readings
        i = s.i
        nm, ns, r = int(i[I.NM]), int(i[I.NS]), int(i[I.R])
        rd = s.reads
        o = [0, nm, 2 * nm, 2 * nm + r, 2 * nm + r + ns, 2 * nm + r + 2 * ns, 2 * nm + 2 * ns + 2 * r]
        reads = Readings(*(rd[o[j]:o[j + 1]].copy() for j in range(6)))
        return reads, (rd[o[6]:o[6] + r].copy(), rd[o[6] + r:o[6] + 2 * r].copy())

    def time(self, s):
        return float(s.i[I.TICK]) * float(s.f[F.PERIOD])


def _half_reading(s: SiteState):
    from bilateral.control.sitelocal import SiteReading
    n, r = int(s.i[I.N]), int(s.i[I.R])
    rd = s.reads
    return SiteReading(rd[:n].copy(), rd[n:2 * n].copy(), rd[2 * n:2 * n + r].copy(),
                       rd[2 * n + r:3 * n + r].copy()), rd[3 * n + r:].copy()


def eval_half_init(ev, s: SiteState):
    """A half's state at this tick's reading (:func:`~bilateral.control.sitelocal.half_init`); its port and the
    payload it last sent are kept (the energies are the run's, not the engagement's)."""
    from bilateral.control.sitelocal import half_init
    reading, _ = _half_reading(s)
    s.ctl_state[:] = half_init(ev.half, reading)[0]


def eval_half(ev, s: SiteState):
    """One tick of a half (:func:`~bilateral.control.sitelocal.half_tick`): its torque and signals into ``ctl_out``,
    its next state, port and payload."""
    from bilateral.control.sitelocal import half_tick
    reading, received = _half_reading(s)
    tau, local, port, payload, sig = half_tick(ev.half, s.ctl_state.copy(), s.port.copy(), reading, received)
    s.ctl_out[:] = np.concatenate((np.asarray(tau, dtype=float), np.asarray(sig, dtype=float)))
    s.ctl_state[:] = np.asarray(local, dtype=float)
    s.port[:] = np.asarray(port, dtype=float)
    s.pay[:] = np.asarray(payload, dtype=float)


def eval_init(ev, s: SiteState):
    """The controller's state at this tick's readings (:func:`~bilateral.control.tick.tick_init`)."""
    from bilateral.control.tick import tick_init
    reads, dfr = ev.readings(s)
    s.ctl_state[:] = np.asarray(tick_init(ev.tick, ev.time(s), reads, dfr), dtype=float)


def eval_command(ev, s: SiteState):
    """The controller's torques and logged signals (:func:`~bilateral.control.tick.tick_command`) into ``ctl_out``."""
    from bilateral.control.tick import tick_command
    reads, dfr = ev.readings(s)
    tau_m, tau_s, aux = tick_command(ev.tick, s.ctl_state, ev.time(s), reads, dfr)
    ev.aux = aux
    s.ctl_out[:] = np.concatenate((tau_m, tau_s, np.asarray(aux.sig, dtype=float)))


def eval_step(ev, s: SiteState, applied):
    """The controller's next state (:func:`~bilateral.control.tick.tick_observe`): its observers fed the law's
    own torques (``applied`` 0) or ``obs`` (1)."""
    from bilateral.control.tick import tick_observe
    nm = int(s.i[I.NM])
    if applied:
        nxt = tick_observe(ev.tick, ev.aux, s.obs[:nm].copy(), s.obs[nm:].copy())
    else:
        nxt = tick_observe(ev.tick, ev.aux)
    s.ctl_state[:] = np.asarray(nxt, dtype=float)


def eval_hold(ev, s: SiteState, out):
    """The safe state's torque at this tick's reading (the contact force within ``±teleop.safe_force_bound_N``),
    within the hold's limits (:attr:`Site.hold_limits`), into ``out``."""
    force = np.array([hold_force(s, j) for j in range(s.force.shape[0])])
    tau = np.asarray(ev.hold_fn(s.q.copy(), s.qd.copy(), force, float(s.f[F.SIGMA]), float(s.f[F.DAMPING])),
                     dtype=float)
    clip_into(tau, ev.limits, out)


def hold_force(s: SiteState, j):
    """Component j of the contact force the hold compensates: the reading, within ``±F.FORCE_BOUND``."""
    b = s.f[F.FORCE_BOUND]
    return min(max(s.force[j], -b), b)


def damp_into(ev, s: SiteState, out):
    """The damping-only torque ``−D q̇`` within the hold's limits into ``out``."""
    for j in range(out.shape[0]):
        out[j] = -s.f[F.DAMPING] * s.qd[j]
    clip_into(out, ev.limits, out)


def clip_into(tau, limits, out):
    """``τ`` within ``±limits`` into ``out``; a non-finite request becomes zero torque on that joint."""
    for j in range(tau.shape[0]):
        x = tau[j]
        if not math.isfinite(x):
            out[j] = 0.0
        elif x > limits[j]:
            out[j] = limits[j]
        elif x < -limits[j]:
            out[j] = -limits[j]
        else:
            out[j] = x
