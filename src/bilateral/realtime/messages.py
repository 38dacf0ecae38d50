"""The packets two sites exchange: a versioned binary layout, validated on receipt.

One packet layout serves both directions (little-endian, 8-byte aligned)::

    offset  size  field
    0       4     magic  b"BLTP"
    4       2     version (uint16, :data:`VERSION`)
    6       1     site   (uint8: 0 master, 1 slave: the sender)
    7       1     kind   (uint8: 0 measurement, 1 command)
    8       2     n      (uint16: joints)
    10      2     r      (uint16: task dimensions)
    12      1     mode   (uint8: the sender's safety mode, :data:`MODES`)
    13      1     flags  (uint8: bit 0, force_rate is known)
    14      2     reserved (zero)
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
    ..      8 n   command (N·m: the torque applied (measurement) or to apply (command))
    ..      8     energy  (J: the sender's actuator work so far)

:class:`Receiver` checks every packet — size, magic, version, site, kind, sizes,
finite values, a sequence number newer than the last one accepted, a send time
neither older than ``max_age_s`` nor ahead of the receiver's clock by more than
``max_skew_s`` — and drops one that fails, counting the reason. It never
raises on a packet: a malformed, stale or replayed packet cannot stop a loop.
"""

from __future__ import annotations

import math
import struct
from collections import Counter
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

MAGIC = b"BLTP"
VERSION = 1
SITES = {"master": 0, "slave": 1}
KINDS = {"measurement": 0, "command": 1}
#: magic, version, site, kind, n, r, mode, flags, reserved, seq, tick, ack, send time, ack time, epoch
_HEADER = struct.Struct("<4sHBBHHBBHQqQddd")
#: the safety modes of a site (:mod:`bilateral.realtime.site`), as sent in ``mode``
MODES = ("starting", "engaged", "safe", "resync", "ramp", "stopped")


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


def packet_size(n: int, r: int) -> int:
    """Bytes of a packet for n joints and r task dimensions."""
    return _HEADER.size + 8 * (3 * n + 2 * r + 1)


class Encoder:
    """:func:`encode` for one sender, into a buffer kept between calls (a loop's packets, without allocations)."""

    def __init__(self, site: str, kind: str, n: int, r: int):
        self.site, self.kind, self.n, self.r = SITES[site], KINDS[kind], n, r
        self.buf = bytearray(packet_size(n, r))
        self.body = np.frombuffer(self.buf, dtype="<f8", offset=_HEADER.size)

    def __call__(self, seq, tick, ack, send_time_s, ack_time_s, epoch_s, mode, q, qd, force, force_rate, command,
                 energy_J) -> bytes:
        n, r, b = self.n, self.r, self.body
        known = force_rate is not None
        _HEADER.pack_into(self.buf, 0, MAGIC, VERSION, self.site, self.kind, n, r, MODES.index(mode), int(known), 0,
                          seq, tick, ack, send_time_s, ack_time_s, epoch_s)
        b[:n] = q
        b[n:2 * n] = qd
        b[2 * n:2 * n + r] = force
        b[2 * n + r:2 * n + 2 * r] = force_rate if known else 0.0
        b[2 * n + 2 * r:3 * n + 2 * r] = command
        b[-1] = energy_J
        return bytes(self.buf)


def encode(p: Packet) -> bytes:
    """The bytes of packet ``p`` (:class:`Encoder`'s layout)."""
    return Encoder(p.site, p.kind, len(p.q), len(p.force))(int(p.seq), int(p.tick), int(p.ack), float(p.send_time_s),
                                                            float(p.ack_time_s), float(p.epoch_s), p.mode, p.q, p.qd,
                                                            p.force, p.force_rate, p.command, float(p.energy_J))


class PacketError(ValueError):
    """Why a packet was dropped (its ``reason`` is one of :data:`DROP_REASONS`)."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


#: the reasons a receiver drops a packet, as counted in :attr:`Receiver.dropped`
DROP_REASONS = ("size", "magic", "version", "site", "kind", "mode", "shape", "not finite", "replayed", "stale",
                "future")


def decode(buf: bytes, n: int, r: int) -> Packet:
    """The packet in ``buf`` for n joints and r task dimensions; :class:`PacketError` names what is wrong."""
    if len(buf) != packet_size(n, r):
        raise PacketError("size")
    magic, version, site, kind, pn, pr, mode, flags, _, seq, tick, ack, sent, ack_time, epoch = _HEADER.unpack_from(buf)
    if magic != MAGIC:
        raise PacketError("magic")
    if version != VERSION:
        raise PacketError("version")
    if site not in SITES.values():
        raise PacketError("site")
    if kind not in KINDS.values():
        raise PacketError("kind")
    if mode >= len(MODES):
        raise PacketError("mode")
    if (pn, pr) != (n, r):
        raise PacketError("shape")
    body = np.frombuffer(buf, dtype="<f8", offset=_HEADER.size)      # read-only views of the bytes, no copies
    if not (math.isfinite(sent + ack_time + epoch) and np.isfinite(body).all()):
        raise PacketError("not finite")
    site_name = "master" if site == 0 else "slave"
    kind_name = "measurement" if kind == 0 else "command"
    o = 2 * n + r
    rate = body[o:o + r] if flags & 1 else None
    return Packet(site_name, kind_name, seq, sent, body[:n], body[n:2 * n], body[2 * n:o], body[o + r:o + r + n],
                  float(body[-1]), MODES[mode], tick, ack, ack_time, epoch, rate)


@dataclass
class Receiver:
    """Validates packets from one peer (``site``, ``kind``, n joints, r task dimensions); counts what it drops.

    ``accept(buf, now_s)`` returns the packet, or None when it is dropped. The
    default bounds suit a 1 kHz loop on one machine or a LAN: a packet older
    than ``max_age_s`` is stale, one stamped more than ``max_skew_s`` ahead of
    the receiver's clock is implausible (both clocks are monotonic; across two
    machines their offset must be estimated first, as the handshake of the
    real-time sites will).
    """

    site: str
    kind: str
    n: int
    r: int
    max_age_s: float = 0.5
    max_skew_s: float = 0.05
    last_seq: int = -1
    accepted: int = 0
    dropped: Counter = field(default_factory=Counter)

    def accept(self, buf: bytes, now_s: float) -> Packet | None:
        try:
            p = decode(buf, self.n, self.r)
            if p.site != self.site:
                raise PacketError("site")
            if p.kind != self.kind:
                raise PacketError("kind")
            if p.seq <= self.last_seq or p.seq >= 2 ** 63:   # (a sequence number no sender reaches)
                raise PacketError("replayed")
            if p.send_time_s < now_s - self.max_age_s:
                raise PacketError("stale")
            if p.send_time_s > now_s + self.max_skew_s:
                raise PacketError("future")
        except PacketError as err:
            self.dropped[err.reason] += 1
            return None
        except (struct.error, ValueError, TypeError):     # anything else odd about the bytes: a size problem
            self.dropped["size"] += 1
            return None
        self.last_seq = p.seq
        self.accepted += 1
        return p

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())
