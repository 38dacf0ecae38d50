"""Authenticated packets (bilateral.realtime.auth): the handshake, the tags, the key file, the settings compared.

In one process over a pair of queues (the two-process runs with a third, forging process are in
tests/test_teleop_processes.py).
"""

import os
import threading

import pytest

from bilateral.realtime.auth import (
    HELLO_MAGIC,
    TAG_BYTES,
    AuthError,
    SealedTransport,
    first_difference,
    read_key,
    write_key,
)
from bilateral.realtime.packets import Packet, decode, encode

SETTINGS = {"scenario": "paper (x)", "rate_hz": 1000.0, "ticks": 101, "controller": "proposed",
            "placement": "master", "joints": [2, 2], "task_dims": 2, "packet_version": 2, "transport": "udp"}


class Wire:
    """Two ends of a lossless datagram link; ``tap`` keeps every datagram sent, ``inject`` adds one."""

    def __init__(self):
        self.queues = {"master": [], "slave": []}
        self.tap = []
        self.lock = threading.Lock()

    def end(self, site):
        wire, other = self, "slave" if site == "master" else "master"

        class End:
            peer_gone = None

            def send(self, data):
                with wire.lock:
                    wire.queues[other].append(bytes(data))
                    wire.tap.append((other, bytes(data)))

            def receive(self):
                with wire.lock:
                    out, wire.queues[site] = wire.queues[site], []
                return out

            def close(self):
                pass
        return End()

    def inject(self, to, data):
        with self.lock:
            self.queues[to].append(bytes(data))


def sealed_pair(key, wire=None, settings=(SETTINGS, SETTINGS)):
    wire = wire or Wire()
    m = SealedTransport(wire.end("master"), key, "master", dict(settings[0]))
    s = SealedTransport(wire.end("slave"), key, "slave", dict(settings[1]))
    errors = {}

    def go(t):
        try:
            t.handshake(5.0)
        except AuthError as err:
            errors[t.site] = str(err)
    threads = [threading.Thread(target=go, args=(t,)) for t in (m, s)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(10)
    return m, s, wire, errors


def packet(seq, **kw):
    import numpy as np
    base = dict(site="master", kind="command", seq=seq, send_time_s=1.0, q=np.zeros(2), qd=np.zeros(2),
                force=np.zeros(2), command=np.array([1.0, -2.0]), energy_J=0.0)
    base.update(kw)
    base["command"] = np.asarray(base["command"], dtype=float)
    return encode(Packet(**base))


def test_the_handshake_agrees_a_session_and_the_packets_pass_tagged():
    key = os.urandom(32)
    m, s, wire, errors = sealed_pair(key)
    assert not errors and m.sealed and s.sealed
    raw = packet(7)
    m.send(raw)
    assert wire.tap[-1][1][-TAG_BYTES:] != raw[-TAG_BYTES:] and len(wire.tap[-1][1]) == len(raw) + TAG_BYTES
    got = s.receive()
    assert got == [raw] and decode(got[0], 2, 2).command.tolist() == [1.0, -2.0]
    assert s.dropped["unauthenticated"] == 0


def test_forged_tampered_reflected_and_replayed_packets_are_dropped_and_counted():
    key = os.urandom(32)
    m, s, wire, _ = sealed_pair(key)
    m.send(packet(1))
    genuine = wire.tap[-1][1]
    assert s.receive() == [genuine[:-TAG_BYTES]]
    forged = packet(2, command=[4000.0, 4000.0])
    wire.inject("slave", forged)                                     # no tag
    wire.inject("slave", forged + os.urandom(TAG_BYTES))             # a made-up tag
    flipped = bytearray(genuine)
    flipped[-TAG_BYTES - 9] ^= 1                                     # one bit of the command changed
    wire.inject("slave", bytes(flipped))
    wire.inject("slave", packet(2 ** 63 - 1) + os.urandom(TAG_BYTES))   # the huge sequence number
    wire.inject("master", genuine)                                   # reflected to its sender
    assert s.receive() == [] and s.dropped["unauthenticated"] == 4
    assert m.receive() == [] and m.dropped["unauthenticated"] == 1
    # a capture of this run replayed in the next: another session, the tags fail
    m2, s2, wire2, _ = sealed_pair(key)
    wire2.inject("slave", genuine)
    assert s2.receive() == [] and s2.dropped["unauthenticated"] == 1
    m2.send(packet(1))
    assert len(s2.receive()) == 1


def test_a_hello_captured_in_an_earlier_run_cannot_complete_a_handshake():
    key = os.urandom(32)
    _, _, wire, _ = sealed_pair(key)
    old_hellos = [d for to, d in wire.tap if to == "master" and d[:4] == HELLO_MAGIC]
    assert old_hellos
    lone = SealedTransport(Wire().end("master"), key, "master", dict(SETTINGS))
    for d in old_hellos:                                             # the slave's hellos of the earlier run
        lone._on_hello(d)
    assert not lone.sealed


def test_another_key_is_never_authenticated():
    wire = Wire()
    m = SealedTransport(wire.end("master"), os.urandom(32), "master", dict(SETTINGS))
    s = SealedTransport(wire.end("slave"), os.urandom(32), "slave", dict(SETTINGS))
    t = threading.Thread(target=lambda: pytest.raises(AuthError, s.handshake, 0.3))
    t.start()
    with pytest.raises(AuthError, match=r"no authenticated peer within 0.3 s .* failed their tag"):
        m.handshake(0.3)
    t.join(5)
    assert not m.sealed and not s.sealed and m.dropped["unauthenticated"] > 0


@pytest.mark.parametrize("key, mine, theirs", [("rate_hz", 1000.0, 500.0), ("scenario", "paper (a)", "paper (b)"),
                                               ("placement", "master", "slave"), ("joints", [2, 2], [2, 3])])
def test_sites_whose_settings_differ_both_refuse_in_one_line(key, mine, theirs):
    a, b = dict(SETTINGS, **{key: mine}), dict(SETTINGS, **{key: theirs})
    m, s, _, errors = sealed_pair(os.urandom(32), settings=(a, b))
    assert not m.sealed and not s.sealed
    assert errors["master"] == f"the sites' settings differ: {key} {mine!r} at the master, {theirs!r} at the slave"
    assert errors["slave"] == f"the sites' settings differ: {key} {theirs!r} at the slave, {mine!r} at the master"
    assert first_difference(SETTINGS, SETTINGS, "master", "slave") == ""


def test_the_key_file(tmp_path):
    p = write_key(tmp_path / "k")
    assert len(read_key(p)) == 32 and (p.stat().st_mode & 0o777) == 0o600
    with pytest.raises(AuthError, match="exists"):
        write_key(p)
    os.chmod(p, 0o644)
    with pytest.raises(AuthError, match="open to other users"):
        read_key(p)
    short = tmp_path / "short"
    short.write_text("abcd")
    os.chmod(short, 0o600)
    with pytest.raises(AuthError, match="holds 2 bytes"):
        read_key(short)
    bad = tmp_path / "bad"
    bad.write_text("not hex at all")
    os.chmod(bad, 0o600)
    with pytest.raises(AuthError, match="does not hold a key in hex"):
        read_key(bad)
    with pytest.raises(AuthError, match="cannot read"):
        read_key(tmp_path / "missing")


def test_ensure_key_writes_once_and_then_returns_the_same_file(tmp_path):
    from bilateral.realtime.auth import ensure_key
    p = ensure_key(tmp_path / "k")
    key = read_key(p)
    assert ensure_key(tmp_path / "k") == p and read_key(p) == key
    with pytest.raises(AuthError, match="cannot write"):
        ensure_key(tmp_path / "no such dir" / "k")


def test_over_udp_the_handshake_pins_the_peers_address_and_a_third_sender_is_dropped_and_counted():
    import socket
    import time

    from bilateral.realtime.transport import UdpTransport
    key = os.urandom(32)
    um, us = UdpTransport("127.0.0.1:47211", "127.0.0.1:47212"), UdpTransport("127.0.0.1:47212", "127.0.0.1:47211")
    m, s = SealedTransport(um, key, "master", dict(SETTINGS)), SealedTransport(us, key, "slave", dict(SETTINGS))
    try:
        threads = [threading.Thread(target=t.handshake, args=(5.0,)) for t in (m, s)]
        for th in threads:
            th.start()
        for th in threads:
            th.join(10)
        assert m.sealed and s.sealed and us.pinned == ("127.0.0.1", 47211) and um.pinned == ("127.0.0.1", 47212)
        third = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        genuine = packet(1)
        for _ in range(5):
            third.sendto(genuine + bytes(TAG_BYTES), ("127.0.0.1", 47212))
        m.send(genuine)
        time.sleep(0.05)
        assert s.receive() == [genuine]
        assert us.dropped_address == 5 and s.dropped["unauthenticated"] == 0
        third.close()
    finally:
        m.close()
        s.close()
