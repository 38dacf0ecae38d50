"""A user-space link emulator: a UDP relay between the two sites with delay, jitter, loss and bursts.

The kernel's netem (``tc qdisc add dev lo root netem delay 5ms``) is not on every
host; this relay is. Each site sends to the relay's port for its direction
(``teleop.udp_to_slave`` at the master, ``teleop.udp_to_master`` at the slave)
instead of to the peer; the relay holds every datagram for its direction's
delay plus a jitter drawn uniformly on ``[0, jitter_s)``, drops some (independent
losses, or Gilbert–Elliott bursts of a mean length), and sends it on to the
peer's own address (``teleop.slave_udp`` / ``teleop.master_udp``). Datagrams of
one direction leave in the order they arrived unless ``reorder`` is set (then
each leaves at its own time, as jitter on a real path may have it). The random
draws are seeded: the same seed and the same arrivals give the same fate. Each
direction's socket asks the kernel for a receive buffer of
:data:`RECEIVE_BUFFER_BYTES` (capped by ``net.core.rmem_max``), so that a relay
stalled for a moment (a loaded host) does not lose datagrams the profile would
not have.

From the command line: ``bilateral link`` (see ``bilateral link --help``). On a
host with netem, the same emulation at the kernel: ``tc qdisc add dev lo root
netem delay 50ms 10ms loss 2%`` (both directions on loopback: a one-way delay
of 50 ms each way), ``tc qdisc del dev lo root`` to remove it.
"""

from __future__ import annotations

import heapq
import math
import random
import select
import socket
import threading
import time
from dataclasses import dataclass, field

from bilateral.realtime.transport import TransportError, udp_address

#: the receive buffer each direction's socket asks for: at the kernel's default (208 KiB: about 270 small
#: datagrams) a relay that stalls for 30 ms at 10,000 datagrams/s would lose datagrams of its own
RECEIVE_BUFFER_BYTES = 1 << 22


@dataclass(frozen=True)
class LinkProfile:
    """One direction of the emulated link."""

    delay_s: float = 0.0        #: the constant one-way delay
    jitter_s: float = 0.0       #: an extra delay drawn uniformly on [0, jitter_s) per datagram
    loss: float = 0.0           #: the long-run fraction of datagrams lost
    burst: float = 1.0          #: the mean length of a run of losses (1: independent losses; > 1: Gilbert–Elliott)
    reorder: bool = False       #: datagrams leave at their own times (else in arrival order)

    def __post_init__(self):
        for name, v, hi in (("delay_s", self.delay_s, 3600.0), ("jitter_s", self.jitter_s, 3600.0)):
            if not (math.isfinite(v) and 0.0 <= v <= hi):
                raise ValueError(f"{name} must be in [0, {hi:g}] s (got {v})")
        if not (math.isfinite(self.loss) and 0.0 <= self.loss < 1.0):
            raise ValueError(f"loss must be in [0, 1) (got {self.loss})")
        if not (math.isfinite(self.burst) and self.burst >= 1.0):
            raise ValueError(f"burst must be a mean run length >= 1 (got {self.burst})")


@dataclass
class LinkStats:
    """What one direction did."""

    received: int = 0
    lost: int = 0
    sent: int = 0
    delays_s: list = field(default_factory=list)   #: each sent datagram's time in the relay


class _Direction:
    """One direction: a socket that receives, a queue of held datagrams, a destination."""

    def __init__(self, listen: str, to: str, profile: LinkProfile, rng: random.Random):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(udp_address(listen))
        except OSError as err:
            self.sock.close()
            raise TransportError(f"the link emulator cannot bind UDP {listen}: {err.strerror}") from None
        self.sock.setblocking(False)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
        except OSError:                # (best effort: the kernel's cap applies anyway)
            pass
        self.to, self.profile, self.rng = udp_address(to), profile, rng
        self.held: list = []           # (leave time, arrival count, datagram, arrival time)
        self.count = 0
        self.last_leave = -math.inf
        self.bad = False               # the Gilbert–Elliott state
        self.stats = LinkStats()
        p = profile
        self.p_bad_good = 1.0 / p.burst
        self.p_good_bad = p.loss * self.p_bad_good / (1.0 - p.loss) if p.loss > 0 else 0.0

    def lost(self) -> bool:
        p = self.profile
        if p.loss == 0.0:
            return False
        if p.burst == 1.0:
            return self.rng.random() < p.loss
        self.bad = (self.rng.random() >= self.p_bad_good) if self.bad else (self.rng.random() < self.p_good_bad)
        return self.bad

    def take(self, now: float) -> None:
        while True:
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue
            self.stats.received += 1
            if self.lost():
                self.stats.lost += 1
                continue
            p = self.profile
            leave = now + p.delay_s + (self.rng.random() * p.jitter_s if p.jitter_s > 0 else 0.0)
            if not p.reorder:
                leave = max(leave, self.last_leave)
                self.last_leave = leave
            self.count += 1
            heapq.heappush(self.held, (leave, self.count, data, now))

    def release(self, now: float) -> None:
        while self.held and self.held[0][0] <= now:
            _, _, data, arrived = heapq.heappop(self.held)
            try:
                self.sock.sendto(data, self.to)
            except OSError:
                pass
            self.stats.sent += 1
            self.stats.delays_s.append(now - arrived)

    def next_leave(self) -> float:
        return self.held[0][0] if self.held else math.inf


class TcpRelay:
    """One TCP path held for a delay: connections to ``listen`` are joined to ``to``; the bytes of each direction
    leave ``delay_s`` plus a jitter on ``[0, jitter_s)`` after they arrived, in order (a stream cannot reorder; TCP
    resends what a real path loses, so ``loss`` is not emulated here). For Zenoh's TCP links: each site connects
    to the relay instead of to its peer (``teleop.zenoh_connect_to_slave`` / ``zenoh_connect_to_master``)."""

    def __init__(self, listen: str, to: str, profile: LinkProfile = LinkProfile(), seed: int = 0):
        self.to, self.profile, self.rng = udp_address(to), profile, random.Random(seed)
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.server.bind(udp_address(listen))
        except OSError as err:
            self.server.close()
            raise TransportError(f"the link emulator cannot bind TCP {listen}: {err.strerror}") from None
        self.server.listen(8)
        self.server.settimeout(0.1)
        self._stop = threading.Event()
        self._threads: list = []
        self.bytes = {"forward": 0, "back": 0}

    def start(self) -> TcpRelay:
        self._spawn(self._accept)
        return self

    def _spawn(self, fn, *args) -> None:
        th = threading.Thread(target=fn, args=args, daemon=True)
        th.start()
        self._threads.append(th)

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self.server.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            try:
                out = socket.create_connection(self.to, timeout=2.0)
            except OSError:
                conn.close()
                continue
            for s in (conn, out):
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._spawn(self._pump, conn, out, "forward")
            self._spawn(self._pump, out, conn, "back")

    def _pump(self, src, dst, name: str) -> None:
        """Read ``src`` as bytes come, send each chunk to ``dst`` at its time (a thread of its own does the
        waiting, so that reading never stops)."""
        held: list = []
        cv = threading.Condition()
        done = [False]

        def sender():
            last = -math.inf
            while True:
                with cv:
                    while not held and not done[0]:
                        cv.wait(0.1)
                    if not held and done[0]:
                        break
                    leave, chunk = held.pop(0)
                leave = max(leave, last)
                last = leave
                wait = leave - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                try:
                    dst.sendall(chunk)
                except OSError:
                    break
                self.bytes[name] += len(chunk)
            for s in (src, dst):
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
        th = threading.Thread(target=sender, daemon=True)
        th.start()
        src.settimeout(0.1)
        p = self.profile
        while not self._stop.is_set():
            try:
                chunk = src.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                break
            if not chunk:
                break
            leave = time.monotonic() + p.delay_s + (self.rng.random() * p.jitter_s if p.jitter_s > 0 else 0.0)
            with cv:
                held.append((leave, chunk))
                cv.notify()
        with cv:
            done[0] = True
            cv.notify()
        th.join(p.delay_s + p.jitter_s + 2.0)

    def stop(self) -> None:
        self._stop.set()
        self.server.close()
        for th in self._threads:
            th.join(2.0)


class LinkEmulator:
    """Two directions between the sites: datagrams to ``listen_to_slave`` go to ``slave`` under ``to_slave``, those
    to ``listen_to_master`` to ``master`` under ``to_master``. :meth:`start` runs it in a thread, :meth:`stop`
    ends it; :meth:`run` runs it in the calling thread until ``duration_s`` or :meth:`stop`."""

    def __init__(self, *, master: str, slave: str, listen_to_slave: str, listen_to_master: str,
                 to_slave: LinkProfile = LinkProfile(), to_master: LinkProfile = LinkProfile(), seed: int = 0):
        self.directions = {"to slave": _Direction(listen_to_slave, slave, to_slave, random.Random(2 * seed + 1))}
        try:
            self.directions["to master"] = _Direction(listen_to_master, master, to_master, random.Random(2 * seed + 2))
        except TransportError:
            self.directions["to slave"].sock.close()
            raise
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def run(self, duration_s: float = math.inf, clock=time.monotonic) -> None:
        t_end = clock() + duration_s
        socks = [d.sock for d in self.directions.values()]
        while not self._stop.is_set():
            now = clock()
            if now >= t_end:
                break
            for d in self.directions.values():
                d.take(now)
                d.release(now)
            wait = min(min(d.next_leave() for d in self.directions.values()) - clock(), t_end - clock(), 0.05)
            if wait > 2e-4:
                select.select(socks, [], [], wait - 1e-4)
            elif wait > 0:
                time.sleep(0)
        self.close()

    def start(self) -> LinkEmulator:
        self._thread = threading.Thread(target=self.run, name="link emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)

    def close(self) -> None:
        for d in self.directions.values():
            d.sock.close()

    def stats(self) -> dict:
        return {name: d.stats for name, d in self.directions.items()}
