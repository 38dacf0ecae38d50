"""The link emulator (bilateral.realtime.link): each datagram held for its direction's delay plus jitter, the loss
fraction and burst length as asked, the order kept, the same fate for the same seed."""

import socket
import threading
import time

import numpy as np
import pytest

from bilateral.realtime.link import LinkEmulator, LinkProfile


def relay(ports, profile, seed=0):
    m, s, ts, tm = (f"127.0.0.1:{p}" for p in ports)
    return LinkEmulator(master=m, slave=s, listen_to_slave=ts, listen_to_master=tm, to_slave=profile,
                        to_master=profile, seed=seed).start()


def endpoints(ports):
    out = []
    for p in ports[:2]:
        sk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sk.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        sk.bind(("127.0.0.1", p))
        out.append(sk)
    return out


class Receiver(threading.Thread):
    """Takes every datagram as it arrives, with its time."""

    def __init__(self, sk, n, timeout=3.0, silence=0.25):
        super().__init__(daemon=True)
        self.sk, self.n, self.timeout, self.silence, self.got = sk, n, timeout, silence, {}
        self.start()

    def run(self):
        t_end = time.monotonic() + self.timeout
        last = None
        self.sk.settimeout(0.02)
        while len(self.got) < self.n and time.monotonic() < t_end:
            try:
                data = self.sk.recv(64)
            except TimeoutError:
                if last is not None and time.monotonic() - last > self.silence:     # the rest was lost
                    return
                continue
            last = self.got[int.from_bytes(data, "little")] = time.monotonic()

    def wait(self):
        self.join()
        return self.got


def send_all(src, to_port, n, gap_s=0.0):
    sent = {}
    for k in range(n):
        sent[k] = time.monotonic()
        src.sendto(k.to_bytes(4, "little"), ("127.0.0.1", to_port))
        if gap_s:
            time.sleep(gap_s)
    return sent


def test_each_datagram_is_held_for_the_delay_plus_its_jitter_and_keeps_its_order():
    ports = (47411, 47412, 47413, 47414)
    master, slave = endpoints(ports)
    em = relay(ports, LinkProfile(delay_s=0.03, jitter_s=0.01))
    try:
        rx = Receiver(slave, 200)
        sent = send_all(master, ports[2], 200, gap_s=0.001)
        got = rx.wait()
        rx = Receiver(master, 20)
        send_all(slave, ports[3], 20)
        got_back = rx.wait()
    finally:
        em.stop()
        master.close()
        slave.close()
    assert len(got) == 200 and len(got_back) == 20
    delays = np.array([got[k] - sent[k] for k in range(200)])
    assert delays.min() >= 0.03 - 1e-4 and delays.max() < 0.03 + 0.01 + 0.015   # (scheduling on a loaded host)
    assert 0.032 < np.mean(delays) < 0.041                       # 30 ms + a mean 5 ms of jitter, in order
    order = sorted(got, key=got.get)
    assert order == sorted(order)
    st = em.stats()["to slave"]
    assert st.received == st.sent == 200 and st.lost == 0
    # the relay's own record of each hold is the delay the datagram saw, but for the two loopback hops; the sender,
    # the relay and the receiver share this process, and a slow spell of the VM now and then delays the receiving
    # thread by more than 6 ms for a datagram or two
    off = np.abs(np.asarray(st.delays_s) - delays)
    assert np.median(off) < 1e-3 and np.mean(off < 0.006) >= 0.95, (np.median(off), np.sort(off)[-5:])


@pytest.mark.parametrize("burst", [1.0, 4.0])
def test_the_loss_fraction_and_its_burst_length_are_as_asked_and_seeded(burst):
    ports = (47421, 47422, 47423, 47424)
    fates = []
    for _ in range(2):                               # the same seed: the same datagrams lost
        master, slave = endpoints(ports)
        em = relay(ports, LinkProfile(loss=0.2, burst=burst), seed=5)
        try:
            # (generous: this VM's slow spells stall the relay's thread for tens of ms now and then)
            rx = Receiver(slave, 4000, timeout=10.0, silence=1.0)
            send_all(master, ports[2], 4000, gap_s=1e-4)
            got = rx.wait()
        finally:
            em.stop()
            master.close()
            slave.close()
        st = em.stats()["to slave"]
        # the same arrivals (none lost before the relay: its receive buffer holds a stall) and every datagram the
        # relay let through received
        assert st.received == 4000 and st.sent == len(got) == 4000 - st.lost, (st.received, st.sent, len(got))
        fates.append(np.array([k in got for k in range(4000)]))
    assert np.array_equal(fates[0], fates[1])
    lost = ~fates[0]
    assert 0.17 < lost.mean() < 0.23
    runs, r = [], 0
    for x in lost:
        if x:
            r += 1
        elif r:
            runs.append(r)
            r = 0
    mean_run = np.mean(runs)
    expected = 1 / (1 - 0.2) if burst == 1.0 else burst     # independent losses: runs of 1/(1 − p) on average
    assert abs(mean_run - expected) < 0.25 * expected, (mean_run, expected)


def test_bad_profiles_and_a_port_in_use_are_one_line():
    with pytest.raises(ValueError, match=r"loss must be in \[0, 1\)"):
        LinkProfile(loss=1.0)
    with pytest.raises(ValueError, match="burst must be a mean run length >= 1"):
        LinkProfile(burst=0.5)
    with pytest.raises(ValueError, match="delay_s must be in"):
        LinkProfile(delay_s=float("inf"))
    from bilateral.realtime.transport import TransportError
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", 47433))
    try:
        with pytest.raises(TransportError, match="cannot bind UDP 127.0.0.1:47433"):
            LinkEmulator(master="127.0.0.1:47431", slave="127.0.0.1:47432", listen_to_slave="127.0.0.1:47433",
                         listen_to_master="127.0.0.1:47434")
    finally:
        busy.close()


def test_the_command_refuses_a_bad_profile_in_one_line_and_reports_its_counts(capsys):
    from bilateral.cli import main
    assert main(["link", "--loss", "1.5"]) == 2
    assert capsys.readouterr().err.strip() == "bilateral: error: loss must be in [0, 1) (got 1.5)"
    assert main(["link", "--duration", "0.1", "--to-slave", "127.0.0.1:47441", "--to-master",
                 "127.0.0.1:47442", "--delay-ms", "5"]) == 0
    out = capsys.readouterr().out
    assert "link to slave: 0 received, 0 lost, 0 sent" in out and "5 ms + [0, 0) ms" in out


def test_a_tcp_path_is_held_for_its_delay_each_way_and_keeps_the_stream_whole():
    """The TCP relay (for Zenoh's links): an echo through it takes two delays; 500 writes arrive whole and in
    order."""
    from bilateral.realtime.link import TcpRelay
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", 47451))
    server.listen(1)

    def echo():
        conn, _ = server.accept()
        while data := conn.recv(65536):
            conn.sendall(data)
        conn.close()
    threading.Thread(target=echo, daemon=True).start()
    relay = TcpRelay("127.0.0.1:47452", "127.0.0.1:47451", LinkProfile(delay_s=0.03)).start()
    try:
        c = socket.create_connection(("127.0.0.1", 47452))
        c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        t0 = time.monotonic()
        c.sendall(b"ping")
        assert c.recv(16) == b"ping"
        rtt = time.monotonic() - t0
        assert 0.06 - 1e-3 <= rtt < 0.06 + 0.02
        msg = b"".join(k.to_bytes(4, "little") for k in range(500))
        for k in range(500):
            c.sendall(msg[4 * k:4 * k + 4])
        got = b""
        c.settimeout(3.0)
        while len(got) < len(msg):
            got += c.recv(65536)
        assert got == msg
        c.close()
    finally:
        relay.stop()
        server.close()
    assert relay.bytes["forward"] == relay.bytes["back"] == 4 + 2000


def test_the_tcp_command_refuses_loss_in_one_line(capsys):
    from bilateral.cli import main
    assert main(["link", "--tcp", "--loss", "0.1"]) == 2
    assert "--tcp relays a stream" in capsys.readouterr().err


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_bilateral_link_stops_on_sigint_and_sigterm_even_started_with_sigint_ignored(sig):
    """A process started in the background of a non-interactive shell inherits SIGINT ignored; ``bilateral link``
    installs its own handlers, so either signal ends it with its counts printed and exit status 0."""
    import signal
    import subprocess
    import sys
    proc = subprocess.Popen([sys.executable, "-m", "bilateral.cli", "link", "--master", "127.0.0.1:47521", "--slave",
                             "127.0.0.1:47522", "--to-slave", "127.0.0.1:47523", "--to-master", "127.0.0.1:47524",
                             "--delay-ms", "1"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        assert proc.stdout.readline().startswith("link: ")
        proc.send_signal(getattr(signal, sig))
        out, err = proc.communicate(timeout=20)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert "link to slave: 0 received" in out and "link to master: 0 received" in out
