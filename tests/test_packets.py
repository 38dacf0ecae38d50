"""Packets between the sites: the declared layout round-trips, and every malformed, stale or replayed packet is
dropped by the site's tick (:func:`bilateral.realtime.tick.receive`) and counted, never raised."""

import math
from collections import Counter

import numpy as np
import pytest

from bilateral.realtime.packets import (
    DROP_REASONS,
    HEADER,
    MAGIC,
    OFFSET,
    VERSION,
    Packet,
    PacketError,
    decode,
    encode,
    packet_size,
)
from bilateral.realtime.tick import F, I, receive, site_state


class Receiver:
    """The receiving half of a site's tick on its own state: a controller site (the master) taking the slave's
    measurements, or the slave taking the master's commands."""

    def __init__(self, site, kind, n, r, max_age_s=0.5):
        own = "slave" if site == "master" else "master"
        self.s = site_state(controller=kind == "measurement", site=0 if own == "master" else 1, n=n, pn=n, r=r, ss=0,
                            nsig=0, words=packet_size(n, r) // 8 + 1)
        self.s.f[F.MAX_AGE], self.s.f[F.MAX_SKEW] = max_age_s, 0.05
        self.dropped, self.accepted = Counter(), 0

    def accept(self, buf, now_s):
        if not isinstance(buf, (bytes, bytearray)):
            self.dropped["size"] += 1
            return None
        code = receive(self.s, np.frombuffer(bytes(buf), dtype=np.uint8), now_s)
        if code:
            self.dropped[DROP_REASONS[code - 1]] += 1
            return None
        self.accepted += 1
        return True

    @property
    def dropped_total(self):
        return sum(self.dropped.values())

    @property
    def last_seq(self):
        return int(self.s.i[I.LAST_SEQ])


def packet(seq=1, t=10.0, n=2, r=2, site="slave", kind="measurement", rng=None):
    rng = rng or np.random.default_rng(seq)
    return Packet(site, kind, seq, t, rng.normal(size=n), rng.normal(size=n), rng.normal(size=r),
                  rng.normal(size=n), float(rng.normal()))


def test_a_packet_round_trips_exactly():
    for n, r in ((2, 2), (7, 3), (3, 2)):
        p = packet(n=n, r=r, seq=2 ** 40 + 3)
        b = encode(p)
        assert len(b) == packet_size(n, r) and b[:4] == MAGIC
        q = decode(b, n, r)
        assert (q.site, q.kind, q.seq, q.send_time_s, q.energy_J) == (p.site, p.kind, p.seq, p.send_time_s, p.energy_J)
        for a, c in zip(q[4:8], p[4:8]):
            assert np.array_equal(a, c)
        assert q.force_rate is None
    p = packet()._replace(mode="ramp", tick=-3, ack=41, ack_time_s=2.5, epoch_s=7.25, force_rate=np.array([1.0, -2.0]))
    q = decode(encode(p), 2, 2)
    assert (q.mode, q.tick, q.ack, q.ack_time_s, q.epoch_s) == ("ramp", -3, 41, 2.5, 7.25)
    assert np.array_equal(q.force_rate, p.force_rate)


@pytest.mark.parametrize("mutate, reason", [
    (lambda b: b[:-1], "size"),
    (lambda b: b"XXXX" + b[4:], "magic"),
    (lambda b: b[:4] + (VERSION + 1).to_bytes(2, "little") + b[6:], "version"),
    (lambda b: b[:6] + bytes([7]) + b[7:], "site"),
    (lambda b: b[:7] + bytes([9]) + b[8:], "kind"),
    (lambda b: b[:12] + bytes([17]) + b[13:], "mode"),
    (lambda b: b[:64] + np.array([math.nan]).tobytes() + b[72:], "not finite"),
    (lambda b: b[:40] + np.array([math.inf]).tobytes() + b[48:], "not finite"),
    (lambda b: b[:56] + np.array([math.nan]).tobytes() + b[64:], "not finite"),
])
def test_each_defect_is_named(mutate, reason):
    with pytest.raises(PacketError) as err:
        decode(mutate(encode(packet())), 2, 2)
    assert err.value.reason == reason and reason in DROP_REASONS


def test_large_finite_values_are_finite():
    """Each word is checked on its own: values whose sum overflows (a faulted reading held at ±DBL_MAX) pass."""
    big = np.finfo(float).max
    p = packet()._replace(q=np.array([big, big]), energy_J=big)
    q = decode(encode(p), 2, 2)
    assert np.array_equal(q.q, p.q) and q.energy_J == big


def test_ten_thousand_malformed_packets_are_all_dropped_and_counted():
    rng = np.random.default_rng(7)
    rx = Receiver("slave", "measurement", 2, 2)
    good = [encode(packet(seq=s, t=1.0 + 1e-3 * s, rng=rng)) for s in range(1, 101)]
    for b in good[:50]:
        assert rx.accept(b, now_s=1.06) is not None
    bad = []
    for i in range(10_000):
        kind = i % 5
        if kind == 0:                                    # random bytes, random length
            bad.append(rng.bytes(int(rng.integers(0, 200))))
        elif kind == 1:                                  # wrong version
            b = good[i % 100]
            bad.append(b[:4] + (VERSION + 1 + i % 7).to_bytes(2, "little") + b[6:])
        elif kind == 2:                                  # a NaN somewhere in the body
            b = bytearray(good[i % 100])
            k = 40 + 8 * int(rng.integers(0, (len(b) - 40) // 8))   # a float field: a time stamp or the body
            b[k:k + 8] = np.array([math.nan]).tobytes()
            bad.append(bytes(b))
        elif kind == 3:                                  # a replayed sequence number
            bad.append(good[i % 50])
        else:                                            # stale or from the future
            bad.append(encode(packet(seq=10_000 + i, t=1.06 + (-5.0 if i % 2 else 5.0), rng=rng)))
    for b in bad:
        assert rx.accept(b, now_s=1.06) is None
    assert rx.dropped_total == 10_000 and rx.accepted == 50
    assert {"version", "not finite", "replayed", "stale", "future"} <= set(rx.dropped)
    for b in good[50:]:                                  # the loop goes on: newer packets are accepted
        assert rx.accept(b, now_s=1.1) is not None
    assert rx.accepted == 100 and rx.last_seq == 100


def test_a_packet_from_the_wrong_peer_is_dropped():
    rx = Receiver("master", "command", 2, 2)
    assert rx.accept(encode(packet(site="slave", kind="command")), now_s=10.0) is None
    assert rx.accept(encode(packet(site="master", kind="measurement")), now_s=10.0) is None
    assert rx.accept(encode(packet(n=3)), now_s=10.0) is None
    assert dict(rx.dropped) == {"site": 1, "kind": 1, "size": 1}
    assert rx.accept("not bytes", now_s=10.0) is None


def test_the_layout_is_the_declared_one():
    """The offsets the tick uses are those of the declared header; the header is the documented 64 bytes."""
    assert HEADER.itemsize == 64 and OFFSET["seq"] == 16 and OFFSET["epoch_s"] == 56
    b = encode(packet(seq=77)._replace(tick=-5, ack=9))
    head = np.frombuffer(b[:64], dtype=HEADER)[0]
    assert (int(head["seq"]), int(head["tick"]), int(head["ack"]), int(head["version"])) == (77, -5, 9, VERSION)


def test_a_sequence_number_beyond_the_window_is_dropped_and_the_genuine_ones_go_on():
    """One packet far ahead (2⁶³−1, or just past the window) must not make every later genuine packet look
    replayed: it is dropped as ``ahead``; the window counts from the newest accepted (from −1 before any)."""
    from bilateral.realtime.tick import SEQ_WINDOW
    rx = Receiver("slave", "measurement", 2, 2)
    assert rx.accept(encode(packet(seq=SEQ_WINDOW, t=1.0)), now_s=1.0) is None     # the first: at most window − 1
    assert rx.accept(encode(packet(seq=5, t=1.0)), now_s=1.0)
    for seq in (2 ** 63 - 1, 5 + SEQ_WINDOW + 1):
        assert rx.accept(encode(packet(seq=seq, t=1.0)), now_s=1.0) is None
    assert rx.dropped == {"ahead": 3}
    assert rx.accept(encode(packet(seq=6, t=1.001)), now_s=1.001)
    assert rx.accept(encode(packet(seq=6 + SEQ_WINDOW, t=1.002)), now_s=1.002)    # at the window's edge: accepted
    assert rx.accepted == 3


def test_the_stale_limit_follows_the_links_delay():
    """Over a link 0.8 s long (beyond ``max_packet_age_s`` = 0.5 s) every packet is accepted: a packet is stale when
    it is older than the youngest one seen by more than the limit; one held 0.6 s longer than the link is stale."""
    rx = Receiver("slave", "measurement", 2, 2, max_age_s=0.5)
    for s in range(1, 200):
        assert rx.accept(encode(packet(seq=s, t=1e-3 * s)), now_s=1e-3 * s + 0.8 + 1e-4 * (s % 7)) is not None
    assert rx.accept(encode(packet(seq=200, t=0.2)), now_s=0.2 + 0.8 + 0.6) is None
    assert rx.dropped == {"stale": 1}
    assert rx.accept(encode(packet(seq=201, t=0.201)), now_s=0.201 + 0.8 + 0.4) is not None   # within the limit
