"""The site's tick compiled equals the tick run as Python: the same packets, torques, modes and log rows, the same
drops. It is one set of functions (:mod:`bilateral.realtime.tick`); this holds numba's and the C kernels' execution
of it to the reference execution, through a delay spike (the watchdog, the safe state, the handshake, the ramp and
the re-engagement) and on malformed packets."""

from __future__ import annotations

import struct

import numpy as np
import pytest

pytest.importorskip("numba")
pytest.importorskip("casadi")

from bilateral.realtime import build  # noqa: E402
from bilateral.realtime.devices import TickClock  # noqa: E402
from bilateral.realtime.lockstep import run_lockstep  # noqa: E402
from bilateral.realtime.packets import Packet, encode  # noqa: E402
from bilateral.realtime.recording import read_log  # noqa: E402
from bilateral.studies.scenario import load_scenario  # noqa: E402


@pytest.fixture(scope="module")
def paper():
    return load_scenario("paper", {"simulation.mode": "sampled"})


def _run(sc, compiled_site, out, sent):
    """A 2.5 s lock-step run with a 100 ms delay spike at 1 s, the torques written 0.3 ms after the readings;
    every packet sent is kept in ``sent``."""
    from bilateral.realtime import transport

    original = transport.InProcessLink.end

    def end(link, name):
        e = original(link, name)
        send = e.send

        def keep(data, name=name):
            sent.append((name, bytes(data)))
            send(data)
        e.send = keep
        return e
    transport.InProcessLink.end = end
    try:
        return run_lockstep(sc, "proposed", compiled=True, compiled_site=compiled_site, ticks=2500, out_dir=out,
                            spike=(1.0, 0.1, 0.1), compute_s=3e-4)    # (the plants move between read and write)
    finally:
        transport.InProcessLink.end = original


def test_the_compiled_tick_equals_the_python_tick_through_a_fault_and_its_recovery(paper, tmp_path):
    sent_py, sent_c = [], []
    _, py = _run(paper, False, tmp_path / "py", sent_py)
    _, cs = _run(paper, True, tmp_path / "c", sent_c)
    assert not any(s.compiled for s in py.values()) and all(s.compiled for s in cs.values())
    for name in ("master", "slave"):
        ev_py = [(e["tick"], e["from"], e["to"], e["cause"]) for e in py[name].events]
        ev_c = [(e["tick"], e["from"], e["to"], e["cause"]) for e in cs[name].events]
        assert ev_c == ev_py
        # the fault happened and was recovered from: safe, resync, ramp, engaged again
        assert [e[2] for e in ev_py] == ["engaged", "safe", "resync", "ramp", "engaged"]
        _, a = read_log(tmp_path / "py" / f"{name}.log")
        _, b = read_log(tmp_path / "c" / f"{name}.log")
        assert a["tick"].shape[0] == b["tick"].shape[0] == 2500
        for col in a:
            if col in ("compute", "missed"):          # the wall clock's, not the tick's
                continue
            x, y = a[col], b[col]
            assert np.array_equal(np.isnan(x), np.isnan(y)), col
            ok = ~np.isnan(x)
            assert np.allclose(x[ok], y[ok], rtol=1e-10, atol=1e-10), (col, np.max(np.abs(x[ok] - y[ok])))
        assert np.max(np.abs(a["tau"])) > 1.0           # (torques that are not trivially equal)
    # the packets: as many, the same headers (but the send-time bits), the same bodies
    assert len(sent_c) == len(sent_py) > 4000
    for (na, pa), (nb, pb) in zip(sent_py, sent_c):
        assert na == nb and len(pa) == len(pb)
        assert pa[:40] == pb[:40]                       # magic … ack
        body_a = np.frombuffer(pa, dtype="<f8", offset=64)
        body_b = np.frombuffer(pb, dtype="<f8", offset=64)
        assert np.allclose(body_a, body_b, rtol=1e-10, atol=1e-10)


class _Inbox:
    """A transport whose receive hands out prepared packets."""

    peer_gone = False

    def __init__(self):
        self.inbox: list = []

    def receive(self):
        out, self.inbox = self.inbox, []
        return out

    def send(self, data):
        pass


def _master(sc, compiled_site, notify=None):
    clock = TickClock(sc.options.rate_hz)
    clock.tick = 100
    tick, ctl = build.controller_tick(sc, "proposed")
    rest = build.rest_state(sc, ctl)
    dev = build.make_device(sc, "master", clock, compiled=True, rest_torque=rest["master"][1])
    tr = _Inbox()
    site = build.build_site(sc, "master", dev, tr, build.teleop_settings(sc), placement="master", tick=tick,
                            rest=rest, clock=clock, compiled=compiled_site, initial=False, notify=notify)
    return site, tr


def _malformed(now):
    """Valid measurements from the slave and every kind of bad packet between them."""
    def pkt(seq, **kw):
        fields = dict(site="slave", kind="measurement", seq=seq, send_time_s=now, q=np.array([0.1, 0.2]),
                      qd=np.array([0.0, 1.0]), force=np.array([2.0, -1.0]), command=np.array([0.5, 0.5]),
                      energy_J=0.25, tick=5, force_rate=np.array([0.1, 0.0]))
        fields.update(kw)
        return encode(Packet(**fields))
    good = pkt(1)
    rng = np.random.default_rng(3)
    bad = [rng.bytes(len(good)), rng.bytes(17), b"", b"XXXX" + good[4:], good[:4] + struct.pack("<H", 9) + good[6:],
           good[:6] + bytes([7]) + good[7:], good[:7] + bytes([5]) + good[8:], good[:12] + bytes([99]) + good[13:],
           pkt(2, site="master"), pkt(3, kind="command"), pkt(4, q=np.array([np.nan, 0.0])),
           pkt(5, send_time_s=float("inf")), pkt(1), pkt(6, send_time_s=now - 10.0), pkt(7, send_time_s=now + 1.0),
           good[:8] + struct.pack("<H", 3) + good[10:]]
    return [good] + bad + [pkt(9, q=np.array([0.3, 0.4]))]


def test_the_compiled_site_drops_what_the_python_site_drops(paper):
    results = []
    for compiled_site in (False, True):
        site, tr = _master(paper, compiled_site)
        assert site.compiled == compiled_site
        now = site.clock()
        tr.inbox = _malformed(now)
        site._drain()
        p = site.peer_packet
        results.append((dict(site.receiver.dropped), site.receiver.accepted, site.heard, p.seq, p.q.tolist(),
                        p.force_rate.tolist(), p.energy_J, p.tick))
    assert results[0] == results[1]
    dropped, accepted = results[0][:2]
    assert accepted == 2 and sum(dropped.values()) == 16
    assert set(dropped) == {"size", "magic", "version", "site", "kind", "mode", "shape", "not finite", "replayed",
                            "stale", "future"}


def test_every_site_ticks_compiled_and_one_that_cannot_says_why(paper, monkeypatch):
    """Sensors, actuators, the reconstructed channel: the compiled tick covers them all (they are the devices' and
    the controller's tick's business). Where the kernels cannot be built, the site says why and ticks in Python."""
    sc = load_scenario("paper-realistic")
    site, _ = _master(sc, True)
    assert site.compiled and site.device.ev.__class__.__name__ == "NativeDeviceSteps"
    from bilateral.realtime import native

    def broken(*a, **k):
        raise RuntimeError("no C compiler found")
    monkeypatch.setattr(native, "site_steps", broken)
    heard = []
    site, _ = _master(paper, True, heard.append)
    assert not site.compiled and any("tick runs in Python (no C compiler found)" in m for m in heard)


def test_one_compiled_entry_serves_every_site():
    """A site on a device that is not a compiled simulated one (a real device, MuJoCo) calls the entry with empty
    device states of the same types: one signature, one compilation for every site."""
    pytest.importorskip("numba", reason="the compiled site needs the fast extra")
    from numba import typeof

    from bilateral.realtime import native
    sc = load_scenario("paper", {"simulation.mode": "sampled"})
    site, _ = _master(sc, True)
    assert site._fused
    ev, ds = native.no_device()
    assert typeof(ev) == typeof(site.device.ev) and typeof(ds) == typeof(site.device.ds)
