"""How the two sites' packets travel: Zenoh, plain UDP, or an in-process link with emulated delay and loss.

A transport of one site (:class:`Transport`) is three methods::

    send(data: bytes)          publish one packet to the peer (never blocks for long)
    receive() -> list[bytes]   every packet that arrived since the last call (non-blocking)
    close()

plus ``peer_gone``: True once the transport knows the peer's process ended (Zenoh's
liveliness; None where the transport cannot tell, UDP). Transports move bytes
only; the site's tick validates them (:func:`bilateral.realtime.tick.receive`).

:data:`TRANSPORTS` is the registry (``teleop.transport``, ``--transport``): a
name and a class. A class that two site processes use has
``open(site, settings)`` (this site's end, from the ``[teleop]`` settings) and
``addresses(settings)`` (the master's and the slave's); adding a transport is
its class and one line in the registry.

``zenoh`` (extra ``bilateral[realtime]``)
    a Zenoh session in peer mode: each site listens on its own endpoint and
    connects to the other's (default ``tcp/127.0.0.1:7447`` for the master and
    ``…:7448`` for the slave; two hosts: give each site's address), multicast
    scouting off unless asked. Packets go on the key ``<prefix>/<site>/data``;
    each site declares a liveliness token, so that a peer's end (even a killed
    process) is known when its session drops. ``teleop.zenoh_config``: the
    session starts from a Zenoh configuration file (its TLS with ``tls/``
    endpoints, mutual TLS, access control).
``udp``
    one non-blocking datagram socket per site, bound to its own address and
    sending to the peer's (the baseline that shows what Zenoh costs). Once the
    authenticated handshake is done, the peer's address is pinned: a datagram
    from any other is dropped unread and counted (:meth:`UdpTransport.pin`).
``inprocess``
    :class:`InProcessLink`: both sites in one process, delivery by tick with the
    delays, jitter and losses of :mod:`bilateral.models.network` (the same
    random numbers as the simulator's), for deterministic tests.
"""

from __future__ import annotations

import socket
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from bilateral.models.network import Channel, arrival_ticks
from bilateral.models.noise import STREAMS


@runtime_checkable
class Transport(Protocol):
    """One site's end of the link (module docstring)."""

    peer_gone: bool | None

    def send(self, data: bytes) -> None: ...

    def receive(self) -> list: ...

    def close(self) -> None: ...


class TransportError(RuntimeError):
    """A transport cannot be set up (the message says why and what to do)."""


# -- in-process: deterministic, by tick ---------------------------------------------------------

class InProcessLink:
    """Two ends in one process; a packet sent at tick j is delivered at tick ``arrive[j]`` of its channel.

    ``arrival_ticks`` of :mod:`bilateral.models.network` gives those ticks from the
    channel's delay, jitter and losses and the run's seed (per channel: the
    simulator's streams), so a lock-step run sees exactly the packets the
    simulator's network would deliver. The link's ``tick`` is set by the driver.
    ``spike(start_tick, ticks, extra_ticks)`` adds a delay spike: packets sent in
    that window arrive ``extra_ticks`` later.
    """

    open = None            #: no site process opens it: both sites run in one process (lock-step)

    def __init__(self, ticks: int, rate_hz: float, to_master: Channel | None = None, to_slave: Channel | None = None,
                 seed: int = 0, min_lag: int = 0):
        self.tick = 0
        j = np.arange(ticks)
        self._arrive = {            # (``min_lag``: a packet is delivered that many ticks after it was sent at the least)
            "master": np.maximum(arrival_ticks(to_master or Channel(), ticks, rate_hz, seed, STREAMS["measurements"]),
                                 j + min_lag),
            "slave": np.maximum(arrival_ticks(to_slave or Channel(), ticks, rate_hz, seed, STREAMS["commands"]),
                                j + min_lag)}
        self._queues: dict[str, list] = {"master": [], "slave": []}
        self._sent = {"master": 0, "slave": 0}
        self._spikes: list = []
        self.lost = {"master": 0, "slave": 0}
        self.gone = {"master": False, "slave": False}

    def spike(self, start_tick: int, ticks: int, extra_ticks: int) -> None:
        self._spikes.append((start_tick, start_tick + ticks, extra_ticks))

    def end(self, site: str) -> InProcessEnd:
        return InProcessEnd(self, site)

    def _send(self, to: str, data: bytes) -> None:
        j = self.tick
        arrive = self._arrive[to]
        at = int(arrive[j]) if j < arrive.shape[0] else j
        if at >= np.iinfo(np.int64).max // 4:
            self.lost[to] += 1
            return
        for a, b, extra in self._spikes:
            if a <= j < b:
                at += extra
        self._queues[to].append((at, data))
        self._sent[to] += 1

    def _receive(self, site: str) -> list:
        q = self._queues[site]
        ready = [d for at, d in q if at <= self.tick]
        if ready:
            self._queues[site] = [(at, d) for at, d in q if at > self.tick]
        return ready


class InProcessEnd:
    """One site's end of an :class:`InProcessLink`."""

    def __init__(self, link: InProcessLink, site: str):
        self.link, self.site = link, site
        self.peer = "slave" if site == "master" else "master"

    @property
    def peer_gone(self) -> bool:
        return self.link.gone[self.peer]

    def send(self, data: bytes) -> None:
        self.link._send(self.peer, data)

    def receive(self) -> list:
        return self.link._receive(self.site)

    def close(self) -> None:
        self.link.gone[self.site] = True


# -- fault injection (tests and scripted checks) ------------------------------------------------

class FaultyTransport:
    """Wraps a transport's ``send`` with injected faults: a fraction of packets dropped at random, and a delay
    spike (packets sent in ``[spike_at_s, spike_at_s + spike_s)`` of the run held until its end).

    ``run_time()`` gives the run's time (s since tick 0, negative before). For the scripted fault checks and
    tests only (``teleop.fault_drop_fraction``, ``teleop.fault_spike_at_s``, ``teleop.fault_spike_s``).
    """

    def __init__(self, inner, run_time, *, drop_fraction: float = 0.0, spike_at_s: float = -1.0,
                 spike_s: float = 0.0, seed: int = 0):
        self.inner, self.run_time = inner, run_time
        self.drop_fraction, self.spike_at_s, self.spike_s = drop_fraction, spike_at_s, spike_s
        self.rng = np.random.default_rng(seed)
        self.held: list = []
        self.dropped = 0

    @property
    def peer_gone(self):
        return self.inner.peer_gone

    def send(self, data: bytes) -> None:
        t = self.run_time()
        if self.drop_fraction > 0 and t >= 0 and self.rng.random() < self.drop_fraction:
            self.dropped += 1
            return
        if self.spike_s > 0 and self.spike_at_s <= t < self.spike_at_s + self.spike_s:
            self.held.append(data)
            return
        for d in self.held:                     # the spike is over: what it held goes out now (late, then dropped
            self.inner.send(d)                  # by the receiver as older than what it has)
        self.held = []
        self.inner.send(data)

    def receive(self) -> list:
        return self.inner.receive()

    def close(self) -> None:
        self.inner.close()


# -- UDP -------------------------------------------------------------------------------------

def udp_address(text: str) -> tuple:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise TransportError(f"a UDP address is host:port with a port of 1-65535 (got {text!r})")
    return host, int(port)


class UdpTransport:
    """A non-blocking datagram socket bound to ``own`` and sending to ``peer`` (``host:port`` each)."""

    peer_gone = None

    @staticmethod
    def addresses(settings) -> tuple:
        return settings.master_udp, settings.slave_udp

    @classmethod
    def open(cls, site: str, settings) -> UdpTransport:
        """This site's socket on its own address, sending to the peer's (or to ``teleop.udp_to_slave`` /
        ``udp_to_master``: a link emulator's, :mod:`bilateral.realtime.link`)."""
        m, s = cls.addresses(settings)
        if site == "master":
            return cls(m, settings.udp_to_slave or s)
        return cls(s, settings.udp_to_master or m)

    def __init__(self, own: str, peer: str):
        self.peer = udp_address(peer)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(udp_address(own))
        except OSError as err:
            self.sock.close()
            raise TransportError(f"cannot bind UDP {own}: {err.strerror} (is another site running there?)") from None
        self.sock.setblocking(False)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sources: list = []    #: the sender of each datagram of the last :meth:`receive`
        self.pinned = None         #: the peer's address once the authenticated handshake named it (:meth:`pin`)
        self.dropped_address = 0   #: datagrams from any other address after that, dropped unread

    def pin(self, address) -> None:
        """From now on take datagrams from ``address`` only (the sender of the hello that sealed the session)."""
        self.pinned = address

    def send(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.peer)
        except OSError:            # the peer's port is closed (ICMP refused) or the buffer is full: a lost packet
            pass

    def receive(self) -> list:
        out, self.sources = [], []
        while True:
            try:
                data, src = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:        # an ICMP error from an earlier send: ignore it
                continue
            if self.pinned is not None and src != self.pinned:
                self.dropped_address += 1
                continue
            out.append(data)
            self.sources.append(src)

    def close(self) -> None:
        self.sock.close()


# -- Zenoh -----------------------------------------------------------------------------------

def _zenoh():
    try:
        import zenoh
    except ImportError:
        raise TransportError("the zenoh transport needs the realtime extra: pip install 'bilateral[realtime]' "
                             "(or choose teleop.transport = \"udp\")") from None
    return zenoh


class ZenohTransport:
    """A Zenoh peer session (module docstring): publishes on ``<prefix>/<site>/data``, subscribes to the peer's.

    Received samples wait in a Zenoh ring channel (the oldest dropped beyond 4096)
    drained by :meth:`receive`; the peer's liveliness token tells when its session ends.
    """

    @staticmethod
    def addresses(settings) -> tuple:
        return settings.master_endpoint, settings.slave_endpoint

    @classmethod
    def open(cls, site: str, settings) -> ZenohTransport:
        m, s = cls.addresses(settings)
        own, peer = (m, settings.zenoh_connect_to_slave or s) if site == "master" else \
            (s, settings.zenoh_connect_to_master or m)
        return cls(site, own, peer, scouting=settings.multicast_scouting == "on", config=settings.zenoh_config)

    def __init__(self, site: str, listen: str, connect: str, *, prefix: str = "bilateral", scouting: bool = False,
                 config: str = ""):
        zenoh = _zenoh()
        self.site = site
        peer = "slave" if site == "master" else "master"
        if config:
            if not Path(config).is_file():
                raise TransportError(f"teleop.zenoh_config: no file {config}")
            try:
                conf = zenoh.Config.from_file(config)
            except Exception as err:
                raise TransportError(f"teleop.zenoh_config {config}: {err}") from None
        else:
            conf = zenoh.Config()
        try:
            conf.insert_json5("mode", '"peer"')
            conf.insert_json5("listen/endpoints", f'["{listen}"]')
            conf.insert_json5("connect/endpoints", f'["{connect}"]')
            conf.insert_json5("scouting/multicast/enabled", "true" if scouting else "false")
            self.session = zenoh.open(conf)
        except Exception as err:          # zenoh raises its own ZError with the reason
            raise TransportError(f"cannot open a Zenoh session listening on {listen}: {err}") from None
        self._peer_alive: bool | None = None
        self._gone = False
        self.pub = self.session.declare_publisher(f"{prefix}/{site}/data",
                                                  congestion_control=zenoh.CongestionControl.DROP,
                                                  priority=zenoh.Priority.REAL_TIME, express=True)
        # a channel drained by the loop, not a Python callback: a callback would need the interpreter's lock,
        # which a loop spinning to its deadline holds for up to the switch interval (5 ms)
        self.sub = self.session.declare_subscriber(f"{prefix}/{peer}/data", zenoh.handlers.RingChannel(4096))
        self.token = self.session.liveliness().declare_token(f"{prefix}/alive/{site}")
        self.live = self.session.liveliness().declare_subscriber(f"{prefix}/alive/{peer}",
                                                                 zenoh.handlers.FifoChannel(16), history=True)
        self._put = zenoh.SampleKind.PUT

    @property
    def peer_gone(self) -> bool:
        """True once the peer's liveliness token, seen before, is gone (its session closed or dropped)."""
        while True:
            sample = self.live.try_recv()
            if sample is None:
                return self._gone
            if sample.kind == self._put:
                self._peer_alive, self._gone = True, False
            elif self._peer_alive:
                self._gone = True

    def send(self, data: bytes) -> None:
        self.pub.put(data)

    def receive(self) -> list:
        out = []
        while True:
            sample = self.sub.try_recv()
            if sample is None:
                return out
            out.append(sample.payload.to_bytes())

    def close(self) -> None:
        for x in (self.live, self.token, self.sub, self.pub):
            try:
                x.undeclare()
            except Exception:
                pass
        try:
            self.session.close()
        except Exception:
            pass


#: the registry: ``teleop.transport`` name → class (a class with ``open`` serves site processes)
TRANSPORTS: dict = {"zenoh": ZenohTransport, "udp": UdpTransport, "inprocess": InProcessLink}


def open_transport(site: str, settings):
    """This site's end of the transport ``settings.transport`` (a site process's: zenoh or udp)."""
    cls = TRANSPORTS[settings.transport]
    if cls.open is None:
        raise TransportError(f"a site process needs a network transport ({', '.join(process_transports())}; got "
                             f"teleop.transport = {settings.transport!r}, which runs both sites in one process)")
    return cls.open(site, settings)


def process_transports() -> tuple:
    """The transports two site processes can use."""
    return tuple(name for name, cls in TRANSPORTS.items() if cls.open is not None)


def addresses(settings) -> tuple:
    """The master's and the slave's address of the run's transport (a network transport's)."""
    return TRANSPORTS[settings.transport].addresses(settings)
