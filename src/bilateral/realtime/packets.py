"""The packets two sites exchange: one declared layout, and the functions that write and check it.

The layout is declared once, :data:`HEADER` (a numpy structured type, little-endian)
and :data:`BODY` (float64 fields whose sizes are the sender's joint count n and
task dimensions r)::

    offset  size  field
    0       4     magic  b"BLTP"
    4       2     version (uint16, :data:`VERSION`)
    6       1     site   (uint8: 0 master, 1 slave: the sender)
    7       1     kind   (uint8: 0 measurement, 1 command)
    8       2     n      (uint16: joints)
    10      2     r      (uint16: task dimensions)
    12      1     mode   (uint8: the sender's safety mode, :class:`~bilateral.realtime.tick.Mode`)
    13      1     flags  (uint8: bit 0, force_rate is known)
    14      2     p      (uint16: payload words, 0 but for a site-local law's packet)
    16      8     seq    (uint64: the sender's packet counter, one per tick)
    24      8     tick   (int64: the tick of the run the packet belongs to; negative before the start)
    32      8     ack    (uint64: the newest seq received from the peer: the round trip)
    40      8     send_time_s (float64: the sender's monotonic clock)
    48      8     ack_time_s  (float64: when the packet ``ack`` arrived, sender's clock: the clock offset)
    56      8     epoch_s     (float64: the run's tick 0 on the master's clock; −1 until agreed)
    64      8 n   q       (rad)
    ..      8 n   qd      (rad/s)
    ..      8 r   force   (N: f_h from the master, f_e from the slave)
    ..      8 r   force_rate (N/s: d/dt f^r where the sender's device knows it, else zeros)
    ..      8 n   command (N·m: the torque applied over the tick before the reading (measurement), or to
                           apply (command))
    ..      8     energy  (J: the sender's actuator work so far)
    ..      8 p   payload (a site-local law's half: what it sends the other half, its port's E_in last)

:func:`write_packet` and :func:`check_packet` are the only code that writes and
reads these bytes: the site's tick calls them (in Python, or compiled with it by
numba), and :func:`encode` / :func:`decode` wrap them for Python callers (tests,
tools). The offsets they use are computed from the declaration
(:data:`OFFSET`), never written by hand. :func:`check_packet` drops a packet
that fails (size, magic, version, site, kind, mode, shape, finite values),
returning the reason's code (:data:`DROP_REASONS`); it never raises on bytes.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

MAGIC = b"BLTP"
VERSION = 4   #: 3: the modes damping and brake; 4: the payload of a site-local law's half (kind "local")
SITES = {"master": 0, "slave": 1}
#: a remote site's readings, the controller site's command, a site-local half's readings and payload
KINDS = {"measurement": 0, "command": 1, "local": 2}

#: the header, as a structured type (little-endian, no padding)
HEADER = np.dtype([("magic", "u1", (4,)), ("version", "<u2"), ("site", "u1"), ("kind", "u1"), ("n", "<u2"),
                   ("r", "<u2"), ("mode", "u1"), ("flags", "u1"), ("p", "<u2"), ("seq", "<u8"),
                   ("tick", "<i8"), ("ack", "<u8"), ("send_time_s", "<f8"), ("ack_time_s", "<f8"),
                   ("epoch_s", "<f8")])
#: the body's float64 fields, with their sizes: a joint count ("n"), the task dimensions ("r"), the payload's
#: words ("p") or a number
BODY = (("q", "n"), ("qd", "n"), ("force", "r"), ("force_rate", "r"), ("command", "n"), ("energy", 1),
        ("payload", "p"))


def _body_at() -> tuple:
    """Each body field's first word from the body's start, as ``(a, b, d, c)`` for ``a n + b r + d p + c``, then
    the body's end (its length): summed from :data:`BODY`."""
    at, acc = [], (0, 0, 0, 0)
    for _, size in BODY:
        at.append(acc)
        step = {"n": (1, 0, 0, 0), "r": (0, 1, 0, 0), "p": (0, 0, 1, 0)}.get(size) or (0, 0, 0, int(size))
        acc = tuple(x + y for x, y in zip(acc, step))
    return tuple(at) + (acc,)


BODY_AT = _body_at()
#: the body's fields by index into :data:`BODY_AT` (compiled as literals)
B_Q, B_QD, B_FORCE, B_RATE, B_COMMAND, B_ENERGY, B_PAYLOAD, B_END = range(len(BODY) + 1)
#: byte offset of each header field
OFFSET = {name: HEADER.fields[name][1] for name in HEADER.names}
HEADER_BYTES = HEADER.itemsize

# the offsets as module constants (numba compiles them as literals); the float and 64-bit ones are 8-aligned
O_VERSION, O_SITE, O_KIND, O_N, O_R, O_MODE, O_FLAGS, O_P = (OFFSET[k] for k in ("version", "site", "kind", "n",
                                                                                "r", "mode", "flags", "p"))
W_SEQ, W_TICK, W_ACK, W_SENT, W_ACK_TIME, W_EPOCH = (OFFSET[k] // 8 for k in ("seq", "tick", "ack", "send_time_s",
                                                                             "ack_time_s", "epoch_s"))
W_BODY = HEADER_BYTES // 8
M0, M1, M2, M3 = MAGIC

#: the reasons a packet is dropped, in the order :func:`check_packet` tests them (its code is 1 + the index)
DROP_REASONS = ("size", "magic", "version", "site", "kind", "mode", "shape", "not finite", "replayed", "stale",
                "future", "ahead")

#: the safety modes a packet can carry (the names of :class:`~bilateral.realtime.tick.Mode`, in order)
MODE_NAMES = ("starting", "engaged", "safe", "resync", "ramp", "stopped", "damping", "brake")


def body_at(field: int, n: int, r: int, p: int = 0) -> int:
    """The first word of body field ``field`` (:data:`B_Q` …, :data:`B_END`: the body's length) for n joints, r
    task dimensions and p payload words, counted from the body's start (word :data:`W_BODY` of a packet)."""
    a, b, d, c = BODY_AT[field]
    return a * n + b * r + d * p + c


def body_words(n: int, r: int, p: int = 0) -> int:
    """float64 values of the body for n joints, r task dimensions and p payload words."""
    return body_at(B_END, n, r, p)


def packet_size(n: int, r: int, p: int = 0) -> int:
    """Bytes of a packet for n joints, r task dimensions and p payload words."""
    return HEADER_BYTES + 8 * body_words(n, r, p)


def write_packet(buf, n, r, site, kind, mode, seq, tick, ack, send_time, ack_time, epoch, q, qd, force, rate,
                 rate_known, command, energy, payload):
    """The packet for n joints, r task dimensions and ``payload`` (its length is p) into ``buf`` (a float64 array
    of at least its size in words); returns its size in bytes. An empty vector is sent as zeros (a command
    packet's readings, an unknown ``rate``, the command of a site that is not engaged)."""
    p = payload.shape[0]
    b = buf.view(np.uint8)
    ints = buf.view(np.int64)
    b[0], b[1], b[2], b[3] = M0, M1, M2, M3
    b[O_VERSION], b[O_VERSION + 1] = VERSION & 255, VERSION >> 8
    b[O_SITE], b[O_KIND] = site, kind
    b[O_N], b[O_N + 1], b[O_R], b[O_R + 1] = n & 255, n >> 8, r & 255, r >> 8
    b[O_MODE], b[O_FLAGS], b[O_P], b[O_P + 1] = mode, 1 if rate_known else 0, p & 255, p >> 8
    ints[W_SEQ], ints[W_TICK], ints[W_ACK] = seq, tick, ack
    buf[W_SENT], buf[W_ACK_TIME], buf[W_EPOCH] = send_time, ack_time, epoch
    o = W_BODY
    _put(buf, o + body_at(B_Q, n, r), q, n)
    _put(buf, o + body_at(B_QD, n, r), qd, n)
    _put(buf, o + body_at(B_FORCE, n, r), force, r)
    _put(buf, o + body_at(B_RATE, n, r), rate if rate_known else rate[:0], r)
    _put(buf, o + body_at(B_COMMAND, n, r), command, n)
    buf[o + body_at(B_ENERGY, n, r)] = energy
    _put(buf, o + body_at(B_PAYLOAD, n, r, p), payload, p)
    return 8 * (o + body_at(B_END, n, r, p))


def _put(buf, o, v, k):
    """``v`` (k values, or empty: zeros) into ``buf`` from word ``o``; returns the next word."""
    for i in range(k):
        buf[o + i] = v[i] if v.shape[0] > 0 else 0.0
    return o + k


def _u16(b, o):
    """The little-endian uint16 at byte ``o`` of ``b``, as an int."""
    return int(b[o]) | (int(b[o + 1]) << 8)


def check_packet(raw, words, n, r, p, site, kind) -> int:
    """0 when the bytes ``raw`` are a well-formed packet of ``site`` and ``kind`` for n joints, r task
    dimensions and p payload words (copied into ``words``, a float64 array of its size), else 1 + the index of
    the reason in :data:`DROP_REASONS` (the sequence number and the time stamps are the receiver's to judge)."""
    size = HEADER_BYTES + 8 * body_words(n, r, p)
    if raw.shape[0] != size:
        return 1                                       # size
    b = words.view(np.uint8)
    for i in range(size):                              # (element by element: the compiled tick allocates nothing)
        b[i] = raw[i]
    if not (b[0] == M0 and b[1] == M1 and b[2] == M2 and b[3] == M3):
        return 2                                       # magic
    if _u16(b, O_VERSION) != VERSION:
        return 3                                       # version
    if b[O_SITE] > 1:
        return 4                                       # site
    if b[O_KIND] > 2:
        return 5                                       # kind
    if b[O_MODE] >= len(MODE_NAMES):
        return 6                                       # mode
    if _u16(b, O_N) != n or _u16(b, O_R) != r or _u16(b, O_P) != p:
        return 7                                       # shape
    for i in (W_SENT, W_ACK_TIME, W_EPOCH):
        if not np.isfinite(words[i]):
            return 8                                   # not finite
    for i in range(W_BODY, size // 8):                 # (each word: a sum of large finite ones may overflow)
        if not np.isfinite(words[i]):
            return 8
    if b[O_SITE] != site:
        return 4                                       # site
    if b[O_KIND] != kind:
        return 5                                       # kind
    return 0


# -- for Python callers ---------------------------------------------------------------------------

class Packet(NamedTuple):
    """One packet's contents (see the module docstring)."""

    site: str
    kind: str
    seq: int
    send_time_s: float
    q: np.ndarray
    qd: np.ndarray
    force: np.ndarray
    command: np.ndarray
    energy_J: float
    mode: str = "engaged"
    tick: int = 0
    ack: int = 0
    ack_time_s: float = -1.0
    epoch_s: float = -1.0
    force_rate: np.ndarray | None = None   #: None: the sender's device does not know it (sent as zeros)
    payload: np.ndarray | None = None      #: a site-local half's payload (None: none)


class PacketError(ValueError):
    """Why a packet was dropped (its ``reason`` is one of :data:`DROP_REASONS`)."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


def encode(p: Packet) -> bytes:
    """The bytes of packet ``p`` (:func:`write_packet`)."""
    n, r = len(p.command), len(p.force)
    payload = np.asarray(p.payload if p.payload is not None else np.zeros(0), dtype=float)
    buf = np.zeros(packet_size(n, r, payload.shape[0]) // 8)
    known = p.force_rate is not None
    rate = np.asarray(p.force_rate if known else np.zeros(r), dtype=float)
    size = write_packet(buf, n, r, SITES[p.site], KINDS[p.kind], MODE_NAMES.index(p.mode), int(p.seq), int(p.tick),
                        int(p.ack), float(p.send_time_s), float(p.ack_time_s), float(p.epoch_s),
                        np.asarray(p.q, dtype=float), np.asarray(p.qd, dtype=float), np.asarray(p.force, dtype=float),
                        rate, known, np.asarray(p.command, dtype=float), float(p.energy_J), payload)
    return buf.view(np.uint8)[:size].tobytes()


def decode(buf: bytes, n: int, r: int, site: str | None = None, kind: str | None = None, p: int = 0) -> Packet:
    """The packet in ``buf`` for n joints, r task dimensions and p payload words; :class:`PacketError` names what
    is wrong."""
    raw = np.frombuffer(buf, dtype=np.uint8)
    words = np.zeros(max(packet_size(n, r, p), len(buf)) // 8 + 1)
    head = np.frombuffer(bytes(buf[:HEADER_BYTES]).ljust(HEADER_BYTES, b"\0"), dtype=HEADER)[0]
    code = check_packet(raw, words, n, r, p, SITES[site] if site else int(head["site"]),
                        KINDS[kind] if kind else int(head["kind"]))
    if code:
        raise PacketError(DROP_REASONS[code - 1])
    body = words[W_BODY:W_BODY + body_words(n, r, p)].copy()
    sizes = {"n": n, "r": r, "p": p}
    field = {name: body[body_at(j, n, r, p):body_at(j, n, r, p) + sizes.get(size, size)]
             for j, (name, size) in enumerate(BODY)}
    rate = field["force_rate"] if int(head["flags"]) & 1 else None
    kinds = {v: k for k, v in KINDS.items()}
    return Packet("master" if head["site"] == 0 else "slave", kinds[int(head["kind"])],
                  int(head["seq"]), float(head["send_time_s"]), field["q"], field["qd"], field["force"],
                  field["command"], float(field["energy"][0]), MODE_NAMES[int(head["mode"])], int(head["tick"]),
                  int(head["ack"]), float(head["ack_time_s"]), float(head["epoch_s"]), rate,
                  field["payload"] if p else None)
