"""The site tick compiled: a :class:`~bilateral.realtime.site.Site` whose per-tick work runs in numba.

A real-time site spends its tick in Python (a device read, a packet decoded
and checked, the safety modes, the controller's inputs, a packet encoded, a log
row): 150-200 µs a tick with hot caches, 300-600 µs in the real loop, where the
other site and the transport's threads evict them between ticks. That is too
slow for the 1 kHz targets. :class:`CompiledSite` keeps all of a tick's state in
two flat arrays (``F``: floats, ``I``: integers) and does the work in the
phases of one compiled entry, :func:`site_call`, which also call the generated C
kernels (the plant step of the simulated device, the controller tick, the safe
hold) by address:

=================  ===================================================================
``core_begin``     the device read (its plant integrated up to the read), the finite
                   check, the actuator work, the start
``core_receive``   one packet: decoded, checked (as :class:`~bilateral.realtime.messages.Receiver`),
                   the watchdog's clock, the round trip and the clock offset
``encode_packet``  the site's packet (:class:`~bilateral.realtime.messages.Encoder`'s layout)
``core_watch``     the safety modes (watchdog, peer, runaway, overrun, handshake) and
                   the controller's measurement
``core_apply``     the controller tick, the ramp or the hold, the torque written to the
                   device, the outgoing packet, the log row
=================  ===================================================================

Python is left the clock, the sleeps, the transport's send and receive, the
events' text, and the rare ticks that need the controller's Python functions:
its initial state (at the start and after a re-engagement) and the ramp's
ticks (whose observers take the applied torques: :meth:`ControllerTick.step`).

It is the same tick as :class:`Site`'s, which stays the reference:
``tests/test_compiled_site.py`` runs both side by side in lock-step, through a
watchdog expiry, the safe state, the handshake and the ramp, and holds every
packet, torque and log row equal. :func:`compilable` says when a site can be
compiled (:func:`~bilateral.realtime.runner.build_site` chooses): numba installed (the ``fast`` extra), a
:class:`~bilateral.realtime.devices.SimulatedRobot` with a compiled plant step,
ideal sensors and no actuator lag, the compiled safe hold and, on the controller
site, the compiled controller tick without a reconstructed force channel; any
other site runs :class:`Site` as before.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numba.extending import register_jitable

from bilateral.models.signals import piece_index
from bilateral.realtime import messages
from bilateral.realtime.messages import DROP_REASONS, MODES, VERSION, Packet, packet_size
from bilateral.realtime.site import Site
from bilateral.sim import cache
from bilateral.sim.native import CACHED, call_kernel

#: modules whose constants the compiled code holds (the packet layout's version): part of its cache stamp
COMPILED_DEPENDS = (messages,)

# -- the layout of I (integers) -----------------------------------------------------------------------------------
#: mode codes (the index in MODES)
STARTING, ENGAGED, SAFE, RESYNC, RAMP, STOPPED = (MODES.index(m) for m in ("starting", "engaged", "safe", "resync",
                                                                       "ramp", "stopped"))
N_MODES = len(MODES)
(I_MODE, I_TICK, I_SEQ, I_ACK, I_LAST_SEQ, I_PEER_MODE, I_HAS_PEER, I_FRESH, I_CURRENT, I_FRESH_RUN, I_RESYNC_FROM,
 I_HEARD, I_SAMPLES, I_ESTIMATE, I_CONTROLLER, I_SITE, I_PEER_SITE, I_KIND_IN, I_N, I_R, I_PN, I_SS, I_NM, I_NS,
 I_SITE_RATE, I_DEV_RATE, I_PEER_RATE, I_START, I_LAST_TICK, I_LATE, I_OVERRUN, I_HAS_STATE, I_CTL_PENDING,
 I_CTL_DONE, I_CTL_ADDR, I_HOLD_ADDR, I_DEV_ADDR, I_N_BREAKS, I_NEXT_BREAK, I_ENABLED, I_HAS_QPREV, I_TARGET,
 I_RTT_NEW, I_N_EV, I_ROWS, I_ROW_CAP, I_WIDTH, I_FAULT) = range(48)
I_EV = 48              #: events: (from, to, cause, tick) × EV_MAX
EV_MAX = 8
I_FIELDS = I_EV + 4 * EV_MAX       #: then the F fields' (start, end)

# -- the layout of F (floats): scalars, then the vectors (their bounds in I) --------------------------------------
(F_LAST_VALID, F_ACK_TIME, F_RAMP, F_ENERGY, F_RTT, F_OFFSET, F_BEST_RTT, F_EPOCH, F_T_BEGIN, F_DEADLINE, F_WAITED,
 F_PERIOD, F_WATCHDOG, F_MAX_SPEED, F_RESYNC_TICKS, F_MAX_STEP, F_SIGMA, F_DAMPING, F_MAX_AGE, F_MAX_SKEW, F_DEV_T,
 F_PLANT_STEP, F_READ_T, F_PEER_SEND, F_PEER_ACK_TIME, F_PEER_EPOCH, F_PEER_ENERGY, F_PEER_TICK, F_PEER_ACK,
 F_PEER_SEQ) = range(30)
F_EV = 30              #: events: (clock, detail) × EV_MAX
F_SCALARS = F_EV + 2 * EV_MAX

#: the vector fields of F, in order (name, what it holds)
FIELDS = ("q", "qd", "force", "rate", "q_prev", "applied", "last_torque", "command",
          "peer_q", "peer_qd", "peer_force", "peer_rate", "peer_command",
          "state", "state_before", "meas", "ctl_out", "ctl_w", "ctl_th", "h1",
          "hold_th", "hold_y", "hold_u", "hold_out", "hold_w",
          "y", "dev_force", "dev_u", "dev_out", "dev_w", "dev_th", "limits", "breaks",
          "fr_starts", "fr_coef", "d_starts", "d_coef", "d_piece", "sent_t", "sent_seq", "rx", "tx")
(V_Q, V_QD, V_FORCE, V_RATE, V_QPREV, V_APPLIED, V_LAST_TAU, V_COMMAND, V_PQ, V_PQD, V_PF, V_PRATE, V_PCMD,
 V_STATE, V_STATE_BEFORE, V_MEAS, V_CTL_OUT, V_CTL_W, V_CTL_TH, V_H1, V_HOLD_TH, V_HOLD_Y, V_HOLD_U, V_HOLD_OUT,
 V_HOLD_W, V_Y, V_DEV_FORCE, V_DEV_U, V_DEV_OUT, V_DEV_W, V_DEV_TH, V_LIMITS, V_BREAKS, V_FR_STARTS, V_FR_COEF, V_D_STARTS,
 V_D_COEF, V_D_PIECE, V_SENT_T, V_SENT_SEQ, V_RX, V_TX) = range(len(FIELDS))
SENT_RING = 256        #: the send times kept for round trips (Site keeps the last 256 too)

#: causes of the mode changes the compiled tick makes (their text: :func:`cause_text`)
(C_START, C_FAULT, C_OVERRUN, C_RUNAWAY, C_GONE, C_WATCHDOG, C_PEER_SAFE, C_PEER_STOPPED, C_AGAIN, C_LOST,
 C_HANDSHAKE, C_RAMP_DONE) = range(12)


# -- helpers -------------------------------------------------------------------------------------------------------

@register_jitable
def vec(F, I, field):
    """The view of F holding vector ``field``."""
    return F[I[I_FIELDS + 2 * field]:I[I_FIELDS + 2 * field + 1]]


@register_jitable
def set_mode(F, I, mode, cause, now, detail):
    """Enter ``mode`` (nothing when already there), with its side effects as :meth:`Site.set_mode`; queue the event."""
    if mode == I[I_MODE]:
        return
    j = I[I_N_EV]
    if j < EV_MAX:
        I[I_EV + 4 * j] = I[I_MODE]
        I[I_EV + 4 * j + 1] = mode
        I[I_EV + 4 * j + 2] = cause
        I[I_EV + 4 * j + 3] = I[I_TICK]
        F[F_EV + 2 * j] = now
        F[F_EV + 2 * j + 1] = detail
        I[I_N_EV] = j + 1
    enter_mode(F, I, mode)


@register_jitable
def enter_mode(F, I, mode):
    """The side effects of entering ``mode`` (the handshake's counters, the ramp's bound, the controller's restart)."""
    I[I_MODE] = mode
    if mode == SAFE:
        I[I_FRESH_RUN] = 0
    if mode == RESYNC:
        I[I_RESYNC_FROM] = I[I_TICK]
    if mode == RAMP:
        F[F_RAMP] = 0.0
        if I[I_CONTROLLER]:
            I[I_HAS_STATE] = 0


@register_jitable
def clip_into(tau, limits, out):
    """:func:`~bilateral.realtime.devices.clip_torque` into ``out``."""
    for i in range(tau.shape[0]):
        x = tau[i]
        if not math.isfinite(x):
            out[i] = 0.0
        elif x > limits[i]:
            out[i] = limits[i]
        elif x < -limits[i]:
            out[i] = -limits[i]
        else:
            out[i] = x


@register_jitable
def piece_coefficients(F, I, starts_field, coef_field, k, t, out):
    """The offset, amplitude, ω and φ (each k long) of the profile's piece holding at t, into ``out`` (4 k)."""
    starts = vec(F, I, starts_field)
    coef = vec(F, I, coef_field)
    p = starts.shape[0]
    i = piece_index(starts, t)
    for part in range(4):
        for j in range(k):
            out[part * k + j] = coef[(part * p + i) * k + j]


@register_jitable
def device_advance(F, I, t_end):
    """The simulated device's plant from its time to ``t_end`` under the held torque:
    :meth:`~bilateral.realtime.devices.SimulatedRobot._advance`, the same RK4 steps, split at the switching times."""
    t0 = F[F_DEV_T]
    if not t_end > t0:
        return
    n, r = I[I_N], I[I_R]
    y, u, out, w, th, h1 = vec(F, I, V_Y), vec(F, I, V_DEV_U), vec(F, I, V_DEV_OUT), vec(F, I, V_DEV_W), \
        vec(F, I, V_DEV_TH), vec(F, I, V_H1)
    breaks = vec(F, I, V_BREAKS)
    nb = I[I_NEXT_BREAK]
    while nb < breaks.shape[0] and breaks[nb] <= t0:
        nb += 1
    I[I_NEXT_BREAK] = nb
    applied = vec(F, I, V_APPLIED)
    s0 = t0
    j = nb
    while True:
        s1 = t_end
        if j < breaks.shape[0] and breaks[j] < t_end:     # a switching time inside: split there
            s1 = breaks[j]
            j += 1
        tp = 0.5 * (s0 + s1)
        piece_coefficients(F, I, V_FR_STARTS, V_FR_COEF, r, tp, u[1 + n:1 + n + 4 * r])
        piece_coefficients(F, I, V_D_STARTS, V_D_COEF, n, tp, u[1 + n + 4 * r:])
        steps = max(1, int(math.ceil((s1 - s0) / F[F_PLANT_STEP] - 1e-9)))
        h = (s1 - s0) / steps
        u[1:1 + n] = applied
        for i in range(steps):
            u[0] = s0 + i * h
            h1[0] = h
            call_kernel(I[I_DEV_ADDR], (th, y, u, h1), out, w)
            y[:] = out[:2 * n]
        s0 = s1
        if s1 == t_end:
            break
    vec(F, I, V_DEV_FORCE)[:] = out[2 * n:2 * n + r]  # the contact force at the end of the last step (the plant's:
    #                                                   the reading's is copied from it at a read)
    F[F_DEV_T] = t_end


@register_jitable
def all_finite(a):
    for v in a:
        if not math.isfinite(v):
            return False
    return True


@register_jitable
def safe_hold_into(F, I, out):
    """The safe state's hold at this tick's reading, within the limits (:func:`~bilateral.realtime.site.safe_torque`)."""
    n, r = I[I_N], I[I_R]
    y, u = vec(F, I, V_HOLD_Y), vec(F, I, V_HOLD_U)
    y[:n] = vec(F, I, V_Q)
    y[n:] = vec(F, I, V_QD)
    u[:r] = vec(F, I, V_FORCE)
    u[r] = F[F_SIGMA]
    u[r + 1] = F[F_DAMPING]
    h1 = vec(F, I, V_H1)
    h1[0] = 0.0
    raw = vec(F, I, V_HOLD_OUT)
    call_kernel(I[I_HOLD_ADDR], (vec(F, I, V_HOLD_TH), y, u, h1), raw, vec(F, I, V_HOLD_W))
    clip_into(raw, vec(F, I, V_LIMITS), out)


# -- packets -------------------------------------------------------------------------------------------------------

@register_jitable
def encode_packet(F, I, now, command_kind):
    """The site's packet of this tick into ``tx`` (:class:`~bilateral.realtime.messages.Encoder`'s layout);
    returns its size in bytes. ``command_kind``: a command (the controller site) or a measurement."""
    tx = vec(F, I, V_TX)
    b = tx.view(np.uint8)
    ints = tx.view(np.int64)
    r = I[I_R]
    n = I[I_PN] if command_kind else I[I_N]
    rate_known = (not command_kind) and I[I_SITE_RATE] != 0 and I[I_DEV_RATE] != 0
    I[I_SEQ] += 1
    seq = I[I_SEQ]
    b[0], b[1], b[2], b[3] = 66, 76, 84, 80                    # b"BLTP"
    b[4], b[5] = VERSION & 255, VERSION >> 8
    b[6], b[7] = I[I_SITE], 1 if command_kind else 0
    b[8], b[9], b[10], b[11] = n & 255, n >> 8, r & 255, r >> 8
    b[12], b[13], b[14], b[15] = I[I_MODE], 1 if rate_known else 0, 0, 0
    ints[2], ints[3], ints[4] = seq, I[I_TICK], I[I_ACK]
    tx[5], tx[6] = now, F[F_ACK_TIME]
    tx[7] = F[F_EPOCH] if I[I_SITE] == 0 else -1.0
    body = tx[8:8 + 3 * n + 2 * r + 1]
    if command_kind:
        body[:2 * n + 2 * r] = 0.0
        if I[I_MODE] == ENGAGED or I[I_MODE] == RAMP:
            body[2 * n + 2 * r:3 * n + 2 * r] = vec(F, I, V_COMMAND)
        else:
            body[2 * n + 2 * r:3 * n + 2 * r] = 0.0
    else:
        body[:n] = vec(F, I, V_Q)
        body[n:2 * n] = vec(F, I, V_QD)
        body[2 * n:2 * n + r] = vec(F, I, V_FORCE)
        if rate_known:
            body[2 * n + r:2 * n + 2 * r] = vec(F, I, V_RATE)
        else:
            body[2 * n + r:2 * n + 2 * r] = 0.0
        body[2 * n + 2 * r:3 * n + 2 * r] = vec(F, I, V_APPLIED)
    body[3 * n + 2 * r] = F[F_ENERGY]
    slot = seq % SENT_RING
    vec(F, I, V_SENT_T)[slot] = now
    vec(F, I, V_SENT_SEQ)[slot] = seq
    return 64 + 8 * (3 * n + 2 * r + 1)


@register_jitable
def check_packet(F, I, buf, now):
    """0 when ``buf`` is a valid packet from the peer (then decoded into the ``peer_*`` fields), else 1 + the
    index of the reason in :data:`~bilateral.realtime.messages.DROP_REASONS` (the checks and their order of
    :class:`~bilateral.realtime.messages.Receiver`)."""
    n, r = I[I_PN], I[I_R]
    size = 64 + 8 * (3 * n + 2 * r + 1)
    if buf.shape[0] != size:
        return 1                                           # size
    rx = vec(F, I, V_RX)
    b = rx.view(np.uint8)
    b[:size] = buf
    if not (b[0] == 66 and b[1] == 76 and b[2] == 84 and b[3] == 80):
        return 2                                           # magic
    if b[4] + 256 * b[5] != VERSION:
        return 3                                           # version
    if b[6] > 1:
        return 4                                           # site
    if b[7] > 1:
        return 5                                           # kind
    if b[12] >= N_MODES:
        return 6                                           # mode
    if b[8] + 256 * b[9] != n or b[10] + 256 * b[11] != r:
        return 7                                           # shape
    if not (math.isfinite(rx[5] + rx[6] + rx[7]) and all_finite(rx[8:size // 8])):
        return 8                                           # not finite
    if b[6] != I[I_PEER_SITE]:
        return 4                                           # site
    if b[7] != I[I_KIND_IN]:
        return 5                                           # kind
    ints = rx.view(np.int64)
    seq = ints[2]
    if seq < 0 or seq <= I[I_LAST_SEQ]:                    # (one at or beyond 2^63 no sender reaches)
        return 9                                           # replayed
    t_recv = now + (F[F_OFFSET] if I[I_SITE] == 1 else -F[F_OFFSET])
    if rx[5] < t_recv - F[F_MAX_AGE]:
        return 10                                          # stale
    if rx[5] > t_recv + F[F_MAX_SKEW]:
        return 11                                          # future
    I[I_LAST_SEQ] = seq
    body = rx[8:size // 8]
    vec(F, I, V_PQ)[:] = body[:n]
    vec(F, I, V_PQD)[:] = body[n:2 * n]
    vec(F, I, V_PF)[:] = body[2 * n:2 * n + r]
    vec(F, I, V_PRATE)[:] = body[2 * n + r:2 * n + 2 * r]
    vec(F, I, V_PCMD)[:] = body[2 * n + 2 * r:3 * n + 2 * r]
    I[I_PEER_RATE] = b[13] & 1
    I[I_PEER_MODE] = b[12]
    F[F_PEER_ENERGY] = body[3 * n + 2 * r]
    F[F_PEER_SEND], F[F_PEER_ACK_TIME], F[F_PEER_EPOCH] = rx[5], rx[6], rx[7]
    F[F_PEER_SEQ], F[F_PEER_TICK], F[F_PEER_ACK] = seq, ints[3], ints[4]
    return 0


# -- the phases of a tick --------------------------------------------------------------------------------------------

@register_jitable
def core_begin(F, I, k, now, t_dev):
    """:meth:`Site.begin` up to the packets: the device read at ``t_dev``, the finite check, the actuator's work
    over the last tick, the start. Returns 1 when the reading is not finite (the site stopped), else 0."""
    I[I_TICK] = k
    I[I_LATE] = 0
    I[I_CTL_PENDING] = 0
    I[I_CTL_DONE] = 0
    F[F_T_BEGIN] = now
    device_advance(F, I, t_dev)
    n, r = I[I_N], I[I_R]
    y = vec(F, I, V_Y)
    q, qd, force = vec(F, I, V_Q), vec(F, I, V_QD), vec(F, I, V_FORCE)
    q[:] = y[:n]
    qd[:] = y[n:]
    force[:] = vec(F, I, V_DEV_FORCE)
    F[F_READ_T] = t_dev
    if I[I_DEV_RATE]:                                  # ḟ^r of the piece holding at t
        starts, coef = vec(F, I, V_FR_STARTS), vec(F, I, V_FR_COEF)
        p = starts.shape[0]
        i = piece_index(starts, t_dev)
        rate = vec(F, I, V_RATE)
        for j in range(r):
            amp, om, ph = coef[(p + i) * r + j], coef[(2 * p + i) * r + j], coef[(3 * p + i) * r + j]
            rate[j] = amp * om * math.cos(om * t_dev + ph)
    fault = 0
    if not (all_finite(q) and all_finite(qd) and all_finite(force)):
        fault = 1
        I[I_FAULT] = 1
        set_mode(F, I, STOPPED, C_FAULT, now, k)
        for i in range(n):
            if not math.isfinite(q[i]):
                q[i] = 0.0 if math.isnan(q[i]) else (1.7976931348623157e308 if q[i] > 0 else -1.7976931348623157e308)
        qd[:] = 0.0
        force[:] = 0.0
    q_prev, applied = vec(F, I, V_QPREV), vec(F, I, V_APPLIED)
    if I[I_HAS_QPREV]:
        e = 0.0
        for i in range(n):
            e += applied[i] * (q[i] - q_prev[i])
        F[F_ENERGY] += e
    q_prev[:] = q
    I[I_HAS_QPREV] = 1
    if k >= 0 and I[I_MODE] == STARTING:
        set_mode(F, I, ENGAGED if I[I_START] == 0 else RAMP, C_START, now, 0.0)
    return fault


@register_jitable
def core_receive(F, I, buf, now):
    """One packet arrived at ``now``: :meth:`Site._drain`'s work on it. Returns 0 when accepted, else the drop
    reason's code (:func:`check_packet`)."""
    code = check_packet(F, I, buf, now)
    if code:
        return code
    I[I_HEARD] += 1
    F[F_LAST_VALID] = now
    I[I_HAS_PEER] = 1
    I[I_FRESH] = 1
    peer_tick = int(F[F_PEER_TICK])
    if peer_tick >= I[I_TICK]:
        I[I_CURRENT] = 1
    ack = int(F[F_PEER_ACK])
    slot = ack % SENT_RING
    if vec(F, I, V_SENT_SEQ)[slot] == ack:
        t1 = vec(F, I, V_SENT_T)[slot]
        if not I[I_CONTROLLER] and I[I_KIND_IN] == 1:
            F[F_RTT] = now - t1
            if I[I_TICK] >= 0:
                I[I_RTT_NEW] = 1
        if I[I_SITE] == 1 and F[F_PEER_ACK_TIME] >= 0 and I[I_ESTIMATE]:     # θ = ((t2−t1) + (t3−t4)) / 2
            rtt = (now - t1) - (F[F_PEER_SEND] - F[F_PEER_ACK_TIME])
            I[I_SAMPLES] += 1
            if rtt < F[F_BEST_RTT]:
                F[F_BEST_RTT] = rtt
                F[F_OFFSET] = 0.5 * ((F[F_PEER_ACK_TIME] - t1) + (F[F_PEER_SEND] - now))
    if I[I_SITE] == 1 and F[F_PEER_EPOCH] >= 0 and I[I_TICK] < 0 and (not I[I_ESTIMATE] or I[I_SAMPLES] >= 20):
        F[F_EPOCH] = F[F_PEER_EPOCH] - F[F_OFFSET]
    I[I_ACK] = int(F[F_PEER_SEQ])
    F[F_ACK_TIME] = now
    return 0


@register_jitable
def watch(F, I, now, gone):
    """:meth:`Site._watch`: enter the safe state within this tick when the watchdog or the peer say so."""
    mode = I[I_MODE]
    if mode == STARTING or mode == STOPPED:
        return
    peer = I[I_PEER_MODE]
    silent = now - F[F_LAST_VALID]
    expired = silent >= F[F_WATCHDOG] - 1e-9
    if mode == ENGAGED or mode == RAMP:
        speed = 0.0
        for v in vec(F, I, V_QD):
            speed = max(speed, abs(v))
        if I[I_OVERRUN]:
            set_mode(F, I, SAFE, C_OVERRUN, now, I[I_OVERRUN])
        elif speed > F[F_MAX_SPEED]:
            set_mode(F, I, SAFE, C_RUNAWAY, now, speed)
        elif gone:
            set_mode(F, I, SAFE, C_GONE, now, 0.0)
        elif I[I_HAS_PEER] and expired:
            set_mode(F, I, SAFE, C_WATCHDOG, now, silent)
        elif peer == SAFE:
            set_mode(F, I, SAFE, C_PEER_SAFE, now, 0.0)
        elif peer == STOPPED and I[I_TICK] < I[I_LAST_TICK]:
            set_mode(F, I, SAFE, C_PEER_STOPPED, now, 0.0)
    if I[I_MODE] == SAFE and not gone and I[I_FRESH_RUN] >= 1 and (peer == SAFE or peer == RESYNC or peer == RAMP
                                                                     or peer == ENGAGED):
        set_mode(F, I, RESYNC, C_AGAIN, now, 0.0)
    if I[I_MODE] == RESYNC:
        if gone or expired:
            set_mode(F, I, SAFE, C_LOST, now, 0.0)
        elif I[I_TICK] - I[I_RESYNC_FROM] >= F[F_RESYNC_TICKS] and (peer == RESYNC or peer == RAMP or peer == ENGAGED):
            set_mode(F, I, RAMP, C_HANDSHAKE, now, 0.0)


@register_jitable
def core_watch(F, I, now, gone):
    """:meth:`Site.finish` up to the controller: the handshake's count, the safety modes, the controller's
    measurement. Returns what Python must do before :func:`core_apply`: 0 nothing, bit 0 the controller's initial
    state, bit 1 the ramp's controller step (its observers fed the applied torques)."""
    I[I_FRESH_RUN] = I[I_FRESH_RUN] + 1 if I[I_FRESH] else 0
    I[I_LATE] = 0 if I[I_CURRENT] else 1
    watch(F, I, now, gone)
    I[I_FRESH] = 0
    I[I_CURRENT] = 0
    I[I_OVERRUN] = 0
    I[I_TARGET] = 0
    mode = I[I_MODE]
    if not ((mode == ENGAGED or mode == RAMP) and I[I_HAS_PEER]):
        return 0
    if not I[I_CONTROLLER]:
        peer = I[I_PEER_MODE]
        if peer == ENGAGED or peer == RAMP:
            vec(F, I, V_COMMAND)[:] = vec(F, I, V_PCMD)
            I[I_TARGET] = 1
        return 0
    I[I_CTL_PENDING] = 1                               # the measurement: [t, q_m, q̇_m, q_s, q̇_s, f_h, f_e, ḟ_h, ḟ_e]
    u = vec(F, I, V_MEAS)
    nm, ns, r = I[I_NM], I[I_NS], I[I_R]
    u[0] = I[I_TICK] * F[F_PERIOD]
    local_rate = I[I_SITE_RATE] != 0 and I[I_DEV_RATE] != 0
    peer_rate = I[I_SITE_RATE] != 0 and I[I_PEER_RATE] != 0
    if I[I_SITE] == 0:
        lq, lqd, pq, pqd = 1, 1 + nm, 1 + 2 * nm, 1 + 2 * nm + ns
        lf, pf = 1 + 2 * nm + 2 * ns, 1 + 2 * nm + 2 * ns + r
    else:
        pq, pqd, lq, lqd = 1, 1 + nm, 1 + 2 * nm, 1 + 2 * nm + ns
        pf, lf = 1 + 2 * nm + 2 * ns, 1 + 2 * nm + 2 * ns + r
    n, pn = I[I_N], I[I_PN]
    u[lq:lq + n] = vec(F, I, V_Q)
    u[lqd:lqd + n] = vec(F, I, V_QD)
    u[pq:pq + pn] = vec(F, I, V_PQ)
    u[pqd:pqd + pn] = vec(F, I, V_PQD)
    u[lf:lf + r] = vec(F, I, V_FORCE)
    u[pf:pf + r] = vec(F, I, V_PF)
    if local_rate:
        u[lf + 2 * r:lf + 3 * r] = vec(F, I, V_RATE)
    else:
        u[lf + 2 * r:lf + 3 * r] = 0.0
    if peer_rate:
        u[pf + 2 * r:pf + 3 * r] = vec(F, I, V_PRATE)
    else:
        u[pf + 2 * r:pf + 3 * r] = 0.0
    need = 0
    if not I[I_HAS_STATE]:
        need |= 1
    if mode == RAMP:
        need |= 2
    return need


@register_jitable
def core_apply(F, I, now, t_dev, row):
    """:meth:`Site.finish` from the controller on: its tick (unless Python did it), the command packet, the
    torque (the controller's, the ramp's or the hold), the device write at ``t_dev``, the log ``row`` (jitter,
    wait and the round trip in it; Python adds compute and missed). Returns the size of the packet to send (0:
    none)."""
    n = I[I_N]
    mode = I[I_MODE]
    target = vec(F, I, V_DEV_OUT)[:0]
    sent = 0
    if I[I_CTL_PENDING]:
        out = vec(F, I, V_CTL_OUT)
        state = vec(F, I, V_STATE)
        if not I[I_CTL_DONE]:
            h1 = vec(F, I, V_H1)
            h1[0] = F[F_PERIOD]
            call_kernel(I[I_CTL_ADDR], (vec(F, I, V_CTL_TH), state, vec(F, I, V_MEAS), h1), out, vec(F, I, V_CTL_W))
        nm, ns = I[I_NM], I[I_NS]
        vec(F, I, V_STATE_BEFORE)[:] = state
        state[:] = out[nm + ns:]
        if I[I_SITE] == 0:
            target = out[:nm]
            vec(F, I, V_COMMAND)[:] = out[nm:nm + ns]
        else:
            target = out[nm:nm + ns]
            vec(F, I, V_COMMAND)[:] = out[:nm]
        I[I_TARGET] = 1
    elif I[I_TARGET]:
        target = vec(F, I, V_COMMAND)
    if I[I_CONTROLLER]:                                 # the command first: the remote site is waiting for it
        sent = encode_packet(F, I, now, True)
    want = vec(F, I, V_LAST_TAU)
    if mode == ENGAGED and I[I_TARGET]:
        want[:] = target
    elif mode == RAMP and I[I_TARGET]:
        safe_hold_into(F, I, want)                      # the hold, plus the controller's difference within ±A
        F[F_RAMP] += F[F_MAX_STEP]
        a = F[F_RAMP]
        done = True
        for i in range(n):
            gap = target[i] - want[i]
            if abs(gap) > a:
                done = False
            want[i] = want[i] + min(max(gap, -a), a)
        peer_ready = (not I[I_CONTROLLER]) or I[I_PEER_MODE] == ENGAGED
        if done and peer_ready:
            set_mode(F, I, ENGAGED, C_RAMP_DONE, now, 0.0)
    else:
        safe_hold_into(F, I, want)
    device_advance(F, I, t_dev)                         # the device's write: its plant up to now, then the torque
    applied = vec(F, I, V_APPLIED)
    if I[I_ENABLED]:
        clip_into(want, vec(F, I, V_LIMITS), applied)
    else:
        applied[:] = 0.0
    if I[I_TICK] >= 0 and row.shape[0] > 0:
        log_row(F, I, row)
    return sent


@register_jitable
def log_row(F, I, row):
    """This tick's row of the site log (:meth:`Site.log_columns`), but compute and missed (Python's)."""
    n, r, pn = I[I_N], I[I_R], I[I_PN]
    row[0] = I[I_TICK]
    row[1] = I[I_TICK] * F[F_PERIOD]
    row[2] = I[I_MODE]
    row[3] = I[I_LATE]
    row[4] = F[F_RTT]
    row[5] = F[F_T_BEGIN] - F[F_DEADLINE]
    row[7] = F[F_WAITED]
    o = 9
    row[o:o + n] = vec(F, I, V_Q)
    row[o + n:o + 2 * n] = vec(F, I, V_QD)
    row[o + 2 * n:o + 2 * n + r] = vec(F, I, V_FORCE)
    row[o + 2 * n + r:o + 3 * n + r] = vec(F, I, V_APPLIED)
    o += 3 * n + r
    row[o] = F[F_ENERGY]
    d = row[o + 1:o + 1 + n]
    piece = vec(F, I, V_D_PIECE)                        # the disturbance d at the read's time (the log's truth)
    t = F[F_READ_T]
    piece_coefficients(F, I, V_D_STARTS, V_D_COEF, n, t, piece)
    for j in range(n):
        d[j] = piece[j] + piece[n + j] * math.sin(piece[2 * n + j] * t + piece[3 * n + j])
    o += 1 + n
    if I[I_CONTROLLER]:
        ss = I[I_SS]
        if I[I_CTL_PENDING]:
            u = vec(F, I, V_MEAS)
            nm, ns = I[I_NM], I[I_NS]
            dfr = 1 + 2 * nm + 2 * ns + 2 * r
            row[o:o + pn] = vec(F, I, V_PQ)
            row[o + pn:o + 2 * pn] = vec(F, I, V_PQD)
            row[o + 2 * pn:o + 2 * pn + r] = vec(F, I, V_PF)
            row[o + 2 * pn + r:o + 2 * pn + 3 * r] = u[dfr:dfr + 2 * r]
            row[o + 2 * pn + 3 * r:o + 2 * pn + 3 * r + ss] = vec(F, I, V_STATE_BEFORE)
            row[o + 2 * pn + 3 * r + ss:o + 3 * pn + 3 * r + ss] = vec(F, I, V_COMMAND)
        else:                                           # the controller did not run in this tick
            row[o:o + 2 * pn + r] = np.nan
            row[o + 2 * pn + r:o + 2 * pn + 3 * r] = 0.0
            row[o + 2 * pn + 3 * r:] = np.nan


#: the phases of :func:`site_call`
BEGIN, RECEIVE, SEND, WATCH, APPLY = range(5)


@njit(cache=CACHED)
def site_call(F, I, phase, k, now, t_dev, flag, buf, row):
    """The one compiled entry of a site's tick: ``phase`` (:data:`BEGIN` … :data:`APPLY`) with its arguments.

    BEGIN: :func:`core_begin` (k, now, t_dev). RECEIVE: :func:`core_receive` (buf, now). SEND:
    :func:`encode_packet` (now, flag: a command). WATCH: :func:`core_watch` (now, flag: the peer gone). APPLY:
    :func:`core_apply` (now, t_dev, row). One entry, not five: the helpers compile once (numba optimises each
    entry with all it calls). Nothing here allocates.
    """
    if phase == BEGIN:
        return core_begin(F, I, k, now, t_dev)
    if phase == RECEIVE:
        return core_receive(F, I, buf, now)
    if phase == SEND:
        return encode_packet(F, I, now, flag)
    if phase == WATCH:
        return core_watch(F, I, now, flag)
    return core_apply(F, I, now, t_dev, row)


# -- the site ---------------------------------------------------------------------------------------------------------

def cause_text(site: Site, cause: int, detail: float) -> str:
    """The text of a mode change's cause (as :class:`Site` words it)."""
    st = site.settings
    return {C_START: "start",
            C_FAULT: f"the device's reading is not finite at tick {int(detail)}",
            C_OVERRUN: f"overrun: {int(detail)} ticks late",
            C_RUNAWAY: f"runaway: a joint at {detail:.3g} rad/s (teleop.max_joint_speed_rad_s "
                       f"{st.max_joint_speed_rad_s:g})",
            C_GONE: "peer gone",
            C_WATCHDOG: f"watchdog: no valid packet for {1e3 * detail:.1f} ms",
            C_PEER_SAFE: "peer safe", C_PEER_STOPPED: "peer stopped", C_AGAIN: "packets again",
            C_LOST: "lost again during the handshake", C_HANDSHAKE: "handshake done",
            C_RAMP_DONE: "ramp done"}[cause]


def compilable(device, controller) -> str | None:
    """Why a site with this device and controller cannot run compiled (None: it can)."""
    from bilateral.realtime.devices import SimulatedRobot
    if type(device) is not SimulatedRobot:             # (a subclass may read or write otherwise: Python calls it)
        return "its device is not the simulated robot"
    if device.kernel is None:
        return "its device's plant step is not compiled"
    s = device.sensors
    if device._any_quantised or s.velocity != "exact" or device._biased or device._noisy or \
            s.force_cutoff_rad_s > 0 or s.delay_ticks or device._a_lag != 0.0:
        return "its device has sensor or actuator models (the compiled tick has ideal ones only)"
    if controller is not None:
        if controller.kernel is None:
            return "its controller tick is not compiled"
        if controller.recon is not None or controller.applied_to_observers:
            return "its controller reconstructs ḟ^r or feeds its observers the applied torques"
    return None


def _marker():
    import sys

    from bilateral.sim.native import _STAMP, module_digest
    return cache.loop_dir() / f"site-{_STAMP[:12]}{module_digest(sys.modules[__name__])[:32]}"


def precompile(notify=None) -> None:
    """Compile :func:`site_call` (its one signature), or load it from the cache: once per version of the package,
    under a lock, so that two site processes starting cold compile it once. ``notify`` hears when it compiles."""
    from numba import types
    if site_call.signatures:
        return
    with cache.lock("compiled-site"):
        marker = _marker()
        if not marker.exists() and notify is not None:
            notify("compiling the sites' tick (the first run of this version: about a minute; then cached) ...")
        f64, i64 = types.Array(types.float64, 1, "C"), types.Array(types.int64, 1, "C")
        site_call.compile((f64, i64, types.int64, types.int64, types.float64, types.float64, types.boolean,
                           types.Array(types.uint8, 1, "C", readonly=True), f64))
        marker.touch()


NO_BYTES = np.frombuffer(b"", dtype=np.uint8)   #: no packet (read-only, as the received ones: one signature)
NO_ROW = np.empty(0)                            #: no log row


class _Slot:
    """An attribute of :class:`Site` kept in F or I (a float, an int, a bool or a mode)."""

    def __init__(self, where: str, index: int, kind=float):
        self.where, self.index, self.kind = where, index, kind

    def __get__(self, obj, owner=None):
        if obj is None:
            return self
        v = getattr(obj, self.where)[self.index]
        return MODES[v] if self.kind is str else self.kind(v)

    def __set__(self, obj, value):
        getattr(obj, self.where)[self.index] = MODES.index(value) if self.kind is str else value


class _View:
    """An array attribute of :class:`Site` kept in a vector field of F (read: the view; set: copied in)."""

    def __init__(self, field: str):
        self.field = field

    def __get__(self, obj, owner=None):
        return self if obj is None else obj.view(self.field)

    def __set__(self, obj, value):
        obj.view(self.field)[:] = value


class CompiledSite(Site):
    """A :class:`Site` whose tick runs compiled (module docstring); the same arguments, and ``rows``: how many log
    rows it keeps before writing them (in idle time, or when full)."""

    mode = _Slot("I", I_MODE, str)
    peer_mode = _Slot("I", I_PEER_MODE, str)
    tick = _Slot("I", I_TICK, int)
    seq = _Slot("I", I_SEQ, int)
    heard = _Slot("I", I_HEARD, int)
    fresh_run = _Slot("I", I_FRESH_RUN, int)
    estimate_offset = _Slot("I", I_ESTIMATE, bool)
    last_tick = _Slot("I", I_LAST_TICK, int)
    last_valid = _Slot("F", F_LAST_VALID)
    epoch = _Slot("F", F_EPOCH)
    clock_offset = _Slot("F", F_OFFSET)
    rtt_now = _Slot("F", F_RTT)
    energy = _Slot("F", F_ENERGY)
    ramp_bound = _Slot("F", F_RAMP)
    _deadline = _Slot("F", F_DEADLINE)
    _waited = _Slot("F", F_WAITED)
    _t_begin = _Slot("F", F_T_BEGIN)
    applied = _View("applied")
    command = _View("command")

    def __init__(self, name, placement, device, model, transport, settings, rate_hz, controller=None, *, peer_n,
                 log=None, clock=None, force_rate=True, sigma=1.0, rows: int = 1024, notify=None):
        why = compilable(device, controller if placement == name else None)
        if why:
            raise ValueError(f"the {name} site cannot run compiled: {why}")
        hold = self._hold_kernel(model, device, notify)
        self._allocate(name, placement, device, controller, peer_n, hold)
        kw = {} if clock is None else {"clock": clock}
        super().__init__(name, placement, device, model, transport, settings, rate_hz, controller, peer_n=peer_n,
                         log=log, force_rate=force_rate, sigma=sigma, **kw)
        self.hold_kernel = hold
        self._notify = notify
        self._constants(settings, sigma, force_rate, device, controller, hold)
        self.rows = np.empty((rows, self._log_width))
        self._tx_bytes = vec(self.F, self.I, V_TX).view(np.uint8)

    # -- the arrays ------------------------------------------------------------------------------------------------
    @staticmethod
    def _hold_kernel(model, device, notify):
        from bilateral.realtime.site import SafeHoldKernel
        return SafeHoldKernel(model.traceable_model(), device.n, device.r, notify)

    def _allocate(self, name, placement, device, controller, peer_n, hold):
        n, r = device.n, device.r
        ctl = controller if placement == name else None
        nm, ns = (n, peer_n) if name == "master" else (peer_n, n)
        ss = ctl.state_size if ctl is not None else 0
        ck = ctl.kernel if ctl is not None else None
        dk = device.kernel
        fr, d = device.fr, device.disturbance
        rx = packet_size(peer_n, r) // 8
        tx = max(packet_size(n, r), packet_size(peer_n, r)) // 8
        sizes = {"q": n, "qd": n, "force": r, "rate": r, "q_prev": n, "applied": n, "last_torque": n,
                 "command": peer_n, "peer_q": peer_n, "peer_qd": peer_n, "peer_force": r, "peer_rate": r,
                 "peer_command": peer_n, "state": ss, "state_before": ss,
                 "meas": (1 + 2 * nm + 2 * ns + 4 * r) if ctl is not None else 0,
                 "ctl_out": (nm + ns + ss) if ctl is not None else 0,
                 "ctl_w": ck._w.size if ck is not None else 0, "ctl_th": ck.th.size if ck is not None else 0,
                 "h1": 1, "hold_th": hold.th.size, "hold_y": 2 * n, "hold_u": r + 2, "hold_out": n,
                 "hold_w": hold._w.size, "y": 2 * n, "dev_force": r, "dev_u": 1 + n + 4 * r + 4 * n, "dev_out": 2 * n + r,
                 "dev_w": dk._w.size, "dev_th": dk.th.size, "limits": n, "breaks": len(device.breaks),
                 "fr_starts": fr.starts_s.size, "fr_coef": 4 * fr.offset.size, "d_starts": d.starts_s.size,
                 "d_coef": 4 * d.offset.size, "d_piece": 4 * n, "sent_t": SENT_RING, "sent_seq": SENT_RING,
                 "rx": rx, "tx": tx}
        I = np.zeros(I_FIELDS + 2 * len(FIELDS), dtype=np.int64)
        o = F_SCALARS
        for k, field in enumerate(FIELDS):
            I[I_FIELDS + 2 * k], I[I_FIELDS + 2 * k + 1] = o, o + sizes[field]
            o += sizes[field]
        self.F, self.I = np.zeros(o), I
        I[I_N], I[I_R], I[I_PN], I[I_SS], I[I_NM], I[I_NS] = n, r, peer_n, ss, nm, ns
        I[I_CONTROLLER] = ctl is not None
        I[I_SITE], I[I_PEER_SITE] = (0, 1) if name == "master" else (1, 0)
        I[I_KIND_IN] = 0 if ctl is not None else 1
        I[I_LAST_SEQ] = -1

    def view(self, field: str) -> np.ndarray:
        """The view of F that holds ``field`` (:data:`FIELDS`)."""
        return vec(self.F, self.I, FIELDS.index(field))

    def _constants(self, settings, sigma, force_rate, device, controller, hold):
        F, I, v = self.F, self.I, self.view
        F[F_PERIOD] = self.period
        F[F_WATCHDOG], F[F_MAX_SPEED] = settings.watchdog_s, settings.max_joint_speed_rad_s
        F[F_RESYNC_TICKS], F[F_MAX_STEP] = settings.resync_ticks, self.max_step
        F[F_SIGMA], F[F_DAMPING] = sigma, settings.safe_damping_Nms_rad
        F[F_MAX_AGE], F[F_MAX_SKEW] = self.receiver.max_age_s, self.receiver.max_skew_s
        F[F_BEST_RTT] = math.inf
        F[F_LAST_VALID] = -math.inf
        F[F_ACK_TIME] = -1.0
        I[I_START] = 0 if settings.start == "engaged" else 1
        I[I_SITE_RATE], I[I_DEV_RATE] = bool(force_rate), bool(device._force_rate)
        v("sent_seq")[:] = -1.0
        v("limits")[:] = device.limits.torque_Nm
        if self.is_controller:
            ck = controller.kernel
            I[I_CTL_ADDR] = ck._address
            v("ctl_th")[:] = ck.th
        I[I_HOLD_ADDR] = hold._address
        v("hold_th")[:] = hold.th
        dk = device.kernel
        I[I_DEV_ADDR] = dk._address
        v("dev_th")[:] = dk.th
        v("breaks")[:] = device.breaks
        for prefix, p in (("fr", device.fr), ("d", device.disturbance)):
            v(f"{prefix}_starts")[:] = p.starts_s
            v(f"{prefix}_coef")[:] = np.concatenate([a.ravel() for a in (p.offset, p.amplitude, p.omega_rad_s,
                                                                          p.phase_rad)])
        self._load_device()

    def _load_device(self) -> None:
        """The simulated device's state into F (its plant, its time, its torque)."""
        dev, F, v = self.device, self.F, self.view
        v("y")[:] = dev.y
        v("applied")[:] = dev.applied
        v("dev_force")[:] = v("force")[:] = dev.true_force()
        F[F_DEV_T] = dev.t
        F[F_PLANT_STEP] = dev.max_step_s
        self.I[I_NEXT_BREAK] = dev._next_break
        self.I[I_ENABLED] = dev.enabled

    def _store_device(self) -> None:
        """F's plant state back into the simulated device (Python drives it from here: the run's end)."""
        dev, v = self.device, self.view
        dev.y = v("y").copy()
        dev.applied = v("applied").copy()
        dev._force = v("dev_force").copy()
        dev.t = float(self.F[F_DEV_T])
        dev._next_break = int(self.I[I_NEXT_BREAK])

    # -- what Python code of Site reads ----------------------------------------------------------------------------
    @property
    def reading(self):
        from bilateral.realtime.devices import Reading
        v = self.view
        return Reading(float(self.F[F_READ_T]), v("q"), v("qd"), v("force"), v("rate") if self.I[I_DEV_RATE] else None)

    @reading.setter
    def reading(self, rd) -> None:        # (Site's initial None, and a warm-up's reading: the device's own)
        pass

    @property
    def peer_packet(self):
        if not self.I[I_HAS_PEER]:
            return None
        F, v = self.F, self.view
        return Packet(self.peer, "measurement" if self.is_controller else "command", int(F[F_PEER_SEQ]),
                      float(F[F_PEER_SEND]), v("peer_q"), v("peer_qd"), v("peer_force"), v("peer_command"),
                      float(F[F_PEER_ENERGY]), self.peer_mode, int(F[F_PEER_TICK]), int(F[F_PEER_ACK]),
                      float(F[F_PEER_ACK_TIME]), float(F[F_PEER_EPOCH]), v("peer_rate") if self.I[I_PEER_RATE] else None)

    @peer_packet.setter
    def peer_packet(self, p) -> None:     # (Site's initial None)
        pass

    @property
    def state(self):
        return self.view("state") if self.I[I_HAS_STATE] else None

    @state.setter
    def state(self, value) -> None:
        if value is None:
            self.I[I_HAS_STATE] = 0
        else:
            self.view("state")[:] = value
            self.I[I_HAS_STATE] = 1

    # -- modes -----------------------------------------------------------------------------------------------------
    def set_mode(self, mode: str, cause: str, now: float) -> None:
        if mode == self.mode:
            return
        self.record_event(self.mode, mode, cause, now, self.tick)
        enter_mode(self.F, self.I, MODES.index(mode))   # (in Python: rare)
        self.cause = cause
        if mode == "stopped":
            self._store_device()

    def _events_out(self) -> None:
        """The mode changes the compiled tick made, as events (with their causes' text)."""
        F, I = self.F, self.I
        for j in range(int(I[I_N_EV])):
            was, to, cause, tick = (int(x) for x in I[I_EV + 4 * j:I_EV + 4 * j + 4])
            self.cause = cause_text(self, cause, float(F[F_EV + 2 * j + 1]))
            self.record_event(MODES[was], MODES[to], self.cause, float(F[F_EV + 2 * j]), tick)
            if to == STOPPED and cause == C_FAULT:
                self.fault = self.cause
        I[I_N_EV] = 0

    def overrun(self, ticks: int, now: float) -> None:
        self.I[I_OVERRUN] = ticks

    # -- packets ---------------------------------------------------------------------------------------------------
    def _drain(self, now: float) -> None:
        F, I, rx = self.F, self.I, self.receiver
        for buf in self.transport.receive():
            code = site_call(F, I, RECEIVE, 0, self.clock(), 0.0, False, np.frombuffer(buf, dtype=np.uint8), NO_ROW)
            if code:
                rx.dropped[DROP_REASONS[code - 1]] += 1
                continue
            rx.accepted += 1
            if I[I_RTT_NEW]:
                I[I_RTT_NEW] = 0
                self.timing.rtt.append(float(F[F_RTT]))

    def _send(self, now: float, kind: str) -> None:
        size = site_call(self.F, self.I, SEND, 0, now, 0.0, kind == "command", NO_BYTES, NO_ROW)
        self.transport.send(bytes(self._tx_bytes[:size]))

    # -- a tick ----------------------------------------------------------------------------------------------------
    def begin(self, k: int, now: float) -> None:
        F, I = self.F, self.I
        I[I_ENABLED] = self.device.enabled
        site_call(F, I, BEGIN, k, now, float(self.device.clock()), False, NO_BYTES, NO_ROW)
        if I[I_N_EV]:
            self._events_out()
        self._drain(now)
        if not self.is_controller:
            self._send(now, "measurement")

    def poll(self, now: float) -> bool:
        self._drain(now)
        return bool(self.I[I_CURRENT])

    def finish(self, now: float) -> None:
        F, I = self.F, self.I
        self._drain(now)
        need = site_call(F, I, WATCH, 0, now, 0.0, bool(self.transport.peer_gone), NO_BYTES, NO_ROW)
        if I[I_N_EV]:
            self._events_out()
        if need:
            self._python_controller(need)
        logged = I[I_TICK] >= 0 and self.log is not None
        if logged and I[I_ROWS] >= self.rows.shape[0]:
            self.log_pending(-1)
        row = self.rows[I[I_ROWS]] if logged else NO_ROW
        size = site_call(F, I, APPLY, 0, now, float(self.device.clock()), False, NO_BYTES, row)
        if size:
            self.transport.send(bytes(self._tx_bytes[:size]))
        if I[I_N_EV]:
            self._events_out()
        if I[I_TICK] < 0:                      # the handshake's ticks are not the run's
            return
        t_end = self.clock()
        timing = self.timing
        timing.ticks += 1
        compute = t_end - F[F_T_BEGIN] - F[F_WAITED]
        timing.compute.append(compute)
        missed = t_end > F[F_DEADLINE] + self.period
        if missed:
            timing.missed += 1
        if logged:
            row[6], row[8] = compute, float(missed)
            I[I_ROWS] += 1
            if not self.defer_log:
                self.log_pending(-1)

    def _python_controller(self, need: int) -> None:
        """The controller's initial state (bit 0 of ``need``) and the ramp's step (bit 1), in Python."""
        meas = self.measurement()
        if need & 1:
            self.state = np.asarray(self.controller.init(meas), dtype=float)
        if need & 2:
            p = self.peer_packet
            applied = (self.applied, p.command) if self.name == "master" else (p.command, self.applied)
            tau_m, tau_s, new = self.controller.step(self.state, meas, applied, True)
            out = self.view("ctl_out")
            nm, ns = int(self.I[I_NM]), int(self.I[I_NS])
            out[:nm], out[nm:nm + ns], out[nm + ns:] = tau_m, tau_s, new
            self.I[I_CTL_DONE] = 1

    def log_pending(self, budget: int = 4) -> None:
        """Write the log rows kept so far (all of them: one copy)."""
        k = int(self.I[I_ROWS])
        if k and self.log is not None:
            self.log.row(self.rows[:k].ravel().copy())
            self.I[I_ROWS] = 0

    def warm_up(self) -> None:
        """Run each compiled phase once on copies of the state (the first call loads them, or compiles them once:
        the cache keeps them), leaving the site as it is."""
        precompile(self._notify)
        F, I = self.F.copy(), self.I.copy()
        I[I_ENABLED] = 1
        for phase in (BEGIN, RECEIVE, SEND, WATCH, APPLY):
            site_call(F, I, phase, -1, 0.0, 0.0, False, NO_BYTES, np.empty(self._log_width))
