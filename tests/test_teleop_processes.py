"""The two sites as real processes over loopback: a Zenoh run end to end, SIGINT on one side, a killed slave.

Each test is bounded in time (the sites' runs are 2-4 s; a hung process is killed at the timeout). Timing
figures are not asserted here (they depend on the machine's load): ``benchmarks/bench_teleop.py`` measures them.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bilateral.realtime.process import EXIT
from bilateral.realtime.recording import read_events, read_log
from bilateral.realtime.settings import TeleopSettings
from bilateral.realtime.tick import MODES
from bilateral.sim.result import Result

TIMEOUT_S = 120


def site_key(out) -> str:
    """The shared key of the two site processes writing to ``out`` (made once)."""
    from bilateral.realtime.auth import ensure_key
    Path(out).mkdir(parents=True, exist_ok=True)
    return str(ensure_key(Path(out) / "sites.key"))


def teleop(out, *args, ports=(47101, 47102)):
    if "--site" in args:
        args = (*args, "--key-file", site_key(out))
    cmd = [sys.executable, "-m", "bilateral.cli", "teleop", "paper", "--out", str(out),
           "--set", f'teleop.master_udp="127.0.0.1:{ports[0]}"', "--set", f'teleop.slave_udp="127.0.0.1:{ports[1]}"',
           "--set", f'teleop.master_endpoint="tcp/127.0.0.1:{ports[0]}"',
           "--set", f'teleop.slave_endpoint="tcp/127.0.0.1:{ports[1]}"', *args]
    return cmd


#: a site that ran its whole plan, or one that a loaded machine made skip ticks (missed deadlines: not run, and
#: so not "completed"); nothing else
RAN = {0: "completed", 8: "ticks skipped"}


#: a run of the whole plan on a loaded 2-core machine may also have held: a packet late beyond the watchdog (5 ms)
#: puts the sites in their safe state until they re-engage, and the outcome says so (``safe state``)
LOADED = {**RAN, 9: "safe state"}


#: the watchdog and overrun limits of the tests whose subject is neither (a device plugged in, forged and replayed
#: packets, mutual TLS, the whole loop end to end): a loaded 2-core CI machine stalls a site now and then for more
#: than the default 5 ms (seen: 6-27 ms) or 10 ticks (seen: 12-63), which puts both sites in their safe state and the
#: run is no clean one; 100 ms and 100 ticks keep the test on its subject (the watchdog's and the overrun's own
#: tests keep the defaults)
PATIENT = ("--watchdog-s", "0.1", "--set", "teleop.overrun_ticks=100")


#: the mode changes of a hold and its way back (``tick.watch_modes``): held, the handshake (or lost again), the ramp
#: (or held again), engaged; a loaded machine's run may end at any of these stages
REENGAGING = {("engaged", "safe"), ("safe", "resync"), ("resync", "safe"), ("resync", "ramp"), ("ramp", "safe"),
              ("ramp", "engaged")}


#: the outcomes of a site whose run was cut short or not run whole, each with its exit code (none is ``completed``)
CUT_SHORT = ("ticks skipped", "safe state", "peer stopped", "gave up")


def ran_its_plan(code: int, summary: dict) -> bool:
    """Did a site run its plan, every tick engaged (the ticks a loaded machine skips aside)?"""
    return RAN.get(code) == summary["outcome"] and "safe" not in summary.get("detail", "")


def wait_rows(log: Path, rows: int, timeout=60.0, engaged=0) -> bool:
    """Wait until ``log`` holds ``rows`` rows, the last ``engaged`` of them engaged (a fault injected then hits a
    site that controls, not one a slow spell of the machine put in its safe state a moment before)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        try:
            mode = read_log(log)[1]["mode"][:, 0]
            if mode.size >= rows and np.all(mode[mode.size - engaged:] == MODES.index("engaged")):
                return True
        except (OSError, ValueError, KeyError):
            pass
        time.sleep(0.02 if engaged else 0.1)
    return False


@pytest.mark.parametrize("transport, ports", [("zenoh", (47111, 47112)), ("udp", (47113, 47114))])
def test_both_sites_end_to_end(tmp_path, transport, ports):
    if transport == "zenoh":
        pytest.importorskip("zenoh", reason="the zenoh transport needs the realtime extra (eclipse-zenoh)")
    p = subprocess.run(teleop(tmp_path, "--transport", transport, "--duration", "1.5", *PATIENT, ports=ports),
                       capture_output=True, text=True, timeout=TIMEOUT_S)
    # a clean run, or one a slow spell of a loaded machine held or cut short (seen on this 2-core VM: compute p99
    # 3.4 ms, 228 of 679 deadlines missed, 20 re-engagements and the site gave up): said so, never "completed"
    assert p.returncode in {EXIT[o] for o in ("completed", *CUT_SHORT)}, p.stderr[-2000:]
    ticks = {}
    for site in ("master", "slave"):
        s = json.loads((tmp_path / f"{site}.timing.json").read_text())
        ticks[site] = s["ticks"]
        assert s["outcome"] in ("completed", *CUT_SHORT), s
        whole = s["outcome"] in LOADED.values()
        assert (s["deadlines"] == 1501) == whole, s       # a whole run met or skipped every deadline; a cut one not
        assert (s["outcome"] == "completed") == (s["ticks"] == 1501 and not s["detail"])
        if s["outcome"] != "completed" and s["outcome"] != "ticks skipped":     # held: a late packet or tick
            to = [e["to"] for e in read_events(tmp_path / f"{site}.log")]
            assert any(c in s["detail"] for c in ("watchdog", "peer safe", "overrun", "re-engagements")) \
                or s["outcome"] == "peer stopped", s["detail"]
            assert to[0] == "engaged" and to[-1] == "stopped" and "safe" in to, to
            # every change on the way back is one of the re-engagement's (the run may end at any of its stages)
            steps = set(zip(to[:-2], to[1:-1]))
            if s["outcome"] == "gave up":                       # (giving up is logged as a change from the hold)
                steps.discard(("safe", "safe"))
            assert steps <= REENGAGING, (steps - REENGAGING, to)
        if whole:
            assert s["ticks"] > 500 and s["accepted"] > 500      # (a loaded machine skips ticks: they are not run)
        # nothing malformed on loopback; packets queued while a site was still starting may arrive stale
        assert set(s["dropped"]) <= {"stale", "before the handshake"}
    res = Result.load(tmp_path / "proposed")         # the merged run, in the standard format
    # the ticks both sites ran: at least as many as the two sites' runs overlap in the 1501 deadlines
    assert res.t.size >= max(ticks["master"] + ticks["slave"] - 1501, 1)
    assert np.all(np.diff(res.t) > 0) and res.t[-1] <= 1.5 + 1e-9
    assert {"q_m", "q_s", "tau_s", "d_hat_s", "e_P", "mode_m"} <= set(res.signals)
    assert "merged the site logs" in p.stdout


def test_sigint_on_the_slave_puts_both_sites_in_the_safe_state_and_flushes_both_logs(tmp_path):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    procs = {site: subprocess.Popen(teleop(tmp_path, "--transport", "udp", "--duration", "30", "--site", site,
                                           *PATIENT, ports=(47121, 47122)),
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
             for site in ("slave", "master")}
    try:
        assert wait_rows(tmp_path / "master.log", 800, engaged=50)
        procs["slave"].send_signal(signal.SIGINT)
        out = {site: p.communicate(timeout=TIMEOUT_S) for site, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
    assert procs["slave"].returncode == 130 and procs["master"].returncode == 3
    assert "slave: SIGINT after" in out["slave"][1] and "master: peer stopped after" in out["master"][1]
    ev_s = read_events(tmp_path / "slave.log")
    ev_m = read_events(tmp_path / "master.log")
    assert ev_s[-1]["to"] == "stopped" and ev_s[-1]["cause"] == "SIGINT"
    safe = [e for e in ev_m if e["to"] == "safe"]
    assert safe and (safe[-1]["cause"] in ("peer stopped", "peer safe") or "watchdog" in safe[-1]["cause"])
    t_int = ev_s[-1]["clock_s"]
    assert 0 <= safe[-1]["clock_s"] - t_int < 0.05     # the master held within a few ticks of the interrupt
    for site in ("master", "slave"):                  # flushed: the logs reach the interruption
        _, cols = read_log(tmp_path / f"{site}.log")
        assert cols["tick"][-1, 0] >= ev_s[-1]["tick"] - 2


def test_a_killed_slave_puts_the_master_in_its_safe_state_before_the_watchdog_could(tmp_path):
    """Both sites on one host: the slave's death is seen from its mutex (liveness), not after the watchdog's
    silence (the patient watchdog's 100 ms here: the hold comes well before it, and says why)."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    procs = {site: subprocess.Popen(teleop(tmp_path, "--transport", "udp", "--duration", "4", "--site", site,
                                           *PATIENT, ports=(47131, 47132)),
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
             for site in ("slave", "master")}
    try:
        assert wait_rows(tmp_path / "master.log", 800, engaged=50)
        t_kill = time.monotonic()
        procs["slave"].kill()
        procs["master"].wait(timeout=TIMEOUT_S)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
    safe = [e for e in read_events(tmp_path / "master.log") if e["to"] == "safe" and e["clock_s"] > t_kill - 0.002]
    # the kernel's release of the dead owner's mutex, seen in the next tick (benchmarks/fault_checks.py --only kill
    # measures it in ticks, with the default 5 ms watchdog: 0.1-1.2 ms mostly); not the watchdog, which needs 100 ms
    assert safe and safe[0]["cause"] == "peer gone", safe[:1]
    assert safe[0]["clock_s"] - t_kill < 0.05         # (a loose bound: this process's kill may itself be late)
    _, cols = read_log(tmp_path / "master.log")
    assert cols["mode"][-1, 0] != 1.0                 # not engaged at the end: it stayed safe


DEVICE_MODULE = '''
from pathlib import Path
from bilateral.realtime.devices import simulated_robot


class CountingDevice:
    """A stand-in for a vendor's device (the Device protocol only): the simulated robot inside, its reads counted
    into a file at the end."""

    def __init__(self, inner):
        self.inner, self.n, self.r, self.limits, self.reads = inner, inner.n, inner.r, inner.limits, 0

    def read(self):
        self.reads += 1
        return self.inner.read()

    def write(self, tau):
        return self.inner.write(tau)

    def enable(self):
        self.inner.enable()

    def disable(self):
        self.inner.disable()
        Path(__file__).with_name("reads.txt").write_text(str(self.reads))


def make(scenario, site, clock):
    return CountingDevice(simulated_robot(scenario.system, site, clock, rate_hz=scenario.options.rate_hz,
                                          max_step_s=1.5e-3))
'''


def test_a_site_runs_on_a_device_plugged_in_from_outside(tmp_path):
    (tmp_path / "mydevice.py").write_text(DEVICE_MODULE)
    env = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(tmp_path))
    ports = (47141, 47142)
    # (at 250 Hz: the device is the simulated robot stepped in Python, about 0.8 ms a tick here, which a loaded
    # 2-core machine cannot always keep within 1 ms)
    procs = {site: subprocess.Popen(teleop(tmp_path, "--transport", "udp", "--duration", "1", "--site", site,
                                           "--rate-hz", "250", *PATIENT,
                                           *(["--device", "mydevice:make"] if site == "slave" else []), ports=ports),
                                    stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
             for site in ("slave", "master")}
    try:
        errs = {site: p.communicate(timeout=TIMEOUT_S)[1] for site, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
    assert procs["slave"].returncode in RAN, errs["slave"][-1500:]
    s = json.loads((tmp_path / "slave.timing.json").read_text())
    assert ran_its_plan(procs["slave"].returncode, s) and s["ticks"] > 200 and s["rate_hz"] == 250
    # the plugged-in device was read every tick the site ran (a loaded machine skips some: not run, not read)
    assert int((tmp_path / "reads.txt").read_text()) >= s["ticks"]


FAILING_DEVICE = DEVICE_MODULE + '''

class FailingDevice(CountingDevice):
    def read(self):
        if self.clock() > 0.5:                     # half a second into the run (the clock: 0 until tick 0)
            raise RuntimeError("encoder lost")
        return super().read()


def failing(scenario, site, clock):
    dev = FailingDevice(make(scenario, site, clock).inner)
    dev.clock = clock
    return dev
'''


def test_a_device_that_fails_mid_run_ends_its_site_in_one_line_with_its_logs_whole(tmp_path):
    (tmp_path / "mydevice.py").write_text(FAILING_DEVICE)
    env = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(tmp_path))
    ports = (47145, 47146)
    procs = {site: subprocess.Popen(teleop(tmp_path, "--transport", "udp", "--duration", "1", "--site", site,
                                           *(["--device", "mydevice:failing"] if site == "slave" else []),
                                           ports=ports),
                                    stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
             for site in ("slave", "master")}
    try:
        errs = {site: p.communicate(timeout=TIMEOUT_S)[1] for site, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
    assert procs["slave"].returncode == 6, errs["slave"][-1500:]         # device fault
    assert "Traceback" not in errs["slave"]
    line = "slave: the slave's device (FailingDevice): read() raised RuntimeError: encoder lost"
    assert line in errs["slave"].splitlines()
    s = json.loads((tmp_path / "slave.timing.json").read_text())
    assert s["outcome"] == "device fault" and "read() raised RuntimeError" in s["detail"]
    assert len(read_log(tmp_path / "slave.log")[1]["tick"]) == s["ticks"] > 100
    assert procs["master"].returncode not in (0, 1, 2), errs["master"][-1500:]


def test_a_factory_that_is_no_device_factory_is_one_line(tmp_path):
    p = subprocess.run(teleop(tmp_path, "--transport", "udp", "--duration", "1", "--site", "slave", "--device",
                              "os:getcwd", ports=(47147, 47148)), capture_output=True, text=True, timeout=TIMEOUT_S)
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert p.stderr.strip().splitlines()[-1].startswith("bilateral: error: the slave's device factory getcwd raised "
                                                        "TypeError"), p.stderr


ATTACKER = '''
import os, socket, sys, time
import numpy as np
from bilateral.realtime.packets import Packet, encode
ports = int(sys.argv[1]), int(sys.argv[2])           # the master's and the slave's
z = np.zeros(2)
now = time.monotonic()
forged = [
    # commands with the master's identity to the slave: a runaway torque
    encode(Packet("master", "command", 10 + i, now, z, z, z, np.array([4000.0, -4000.0]), 0.0, tick=i)) for i in range(50)
] + [
    # measurements with the slave's identity to the master: a 2 kN contact force
    encode(Packet("slave", "measurement", 10 + i, now, z, z, np.array([2000.0, 2000.0]), z, 0.0, tick=i)) for i in range(50)
] + [
    encode(Packet("master", "command", 11, now, z, z, z, z, 0.0, mode="stopped")),            # a forged stop
    encode(Packet("master", "command", 2 ** 63 - 1, now, z, z, z, z, 0.0)),                 # the huge sequence number
    encode(Packet("master", "command", 12, now, z, z, z, z, 0.0, epoch_s=now + 100.0, tick=-5)),   # a forged epoch
]
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sent = {"master": 0, "slave": 0}
t0 = time.monotonic()
t_end = t0 + float(sys.argv[3])
while time.monotonic() < t_end and not os.path.exists(sys.argv[4]):  # from before the handshake to the run's end
    for b in forged:
        to = "slave" if b[7] == 1 else "master"       # (kind 1, a command, goes to the slave)
        sock.sendto(b, ("127.0.0.1", ports[1] if to == "slave" else ports[0]))
        sent[to] += 1
    time.sleep(0.01)
print(sent["master"], sent["slave"], time.monotonic() - t0)
'''


def test_forged_packets_from_a_third_process_are_dropped_and_the_run_is_a_clean_one(tmp_path):
    """An attacker on the same host sends well-formed packets with the sites' identities (runaway commands, 2 kN
    forces, a stop, the largest sequence number, a forged epoch) to both UDP sites from before the handshake to
    after the run: none has a valid tag, all are dropped and counted, the run completes as a clean one."""
    ports = (47151, 47152)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    stop = tmp_path / "stop"
    attacker = subprocess.Popen([sys.executable, "-c", ATTACKER, str(ports[0]), str(ports[1]), "60", str(stop)],
                                stdout=subprocess.PIPE, text=True, env=env)
    procs = {site: subprocess.Popen(teleop(tmp_path, "--transport", "udp", "--duration", "2", "--site", site,
                                           *PATIENT, ports=ports), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                    text=True, env=env)
             for site in ("slave", "master")}
    try:
        codes = {site: p.wait(timeout=TIMEOUT_S) for site, p in procs.items()}
        stop.touch()                                   # the sites are done: the attacker stops
        *sent, seconds = (float(x) for x in attacker.communicate(timeout=TIMEOUT_S)[0].split())
    finally:
        for p in (*procs.values(), attacker):
            if p.poll() is None:
                p.kill()
    for site, n_sent in zip(("master", "slave"), sent):
        s = json.loads((tmp_path / f"{site}.timing.json").read_text())
        assert ran_its_plan(codes[site], s), (s["outcome"], s.get("detail"), procs[site].stderr.read()[-1500:])
        # the forged packets of the run's 2 s at least (the attacker sends from before the sites start to after
        # their end; before a site's socket is bound, its packets are refused): before the handshake they fail
        # their tag, after it they come from an address other than the one the handshake pinned
        d = s["dropped"]
        assert 0.5 * n_sent / seconds * 2 < d.get("address", 0) <= n_sent, (site, d, n_sent, seconds)
        assert d.get("before the handshake", 0) + d.get("unauthenticated", 0) > 0, (site, d)
        assert set(d) <= {"unauthenticated", "address", "stale", "before the handshake"}, d
        assert not any(e["to"] in ("safe", "resync") for e in read_events(tmp_path / f"{site}.log")), site
    # none of the forged runaway commands reached the robot: applied, one would have been cut to the loop's
    # torque bound (teleop.max_torque_Nm; the paper's robots have no actuator limit of their own); a clean run
    # stays well below it (176 N·m in lock step; up to 298 N·m when a slow spell of this machine made packets late)
    from bilateral.realtime.devices import simulated_robot
    from bilateral.studies.scenario import load_scenario
    sc = load_scenario("paper", {"simulation.mode": "sampled"})
    assert np.all(np.isinf(simulated_robot(sc.system, "slave", time.monotonic, rate_hz=1000.0).limits.torque_Nm))
    header, cols = read_log(tmp_path / "slave.log")
    cap = min(4000.0, header["settings"]["max_torque_Nm"])
    assert np.abs(cols["tau"]).max() < 0.99 * cap


def test_sites_of_different_rates_both_refuse_to_run_and_say_why(tmp_path):
    ports = (47161, 47162)
    procs = {site: subprocess.Popen(teleop(tmp_path, "--transport", "udp", "--duration", "1", "--site", site,
                                           *(["--rate-hz", "500"] if site == "slave" else []), ports=ports),
                                    stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
             for site in ("slave", "master")}
    try:
        out = {site: p.communicate(timeout=TIMEOUT_S)[1] for site, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
    for site, other in (("master", "slave"), ("slave", "master")):
        assert procs[site].returncode == 7, out[site][-1500:]
        assert "Traceback" not in out[site]
        assert "the sites' settings differ: rate_hz" in out[site], out[site][-1500:]
        assert json.loads((tmp_path / f"{site}.timing.json").read_text())["outcome"] == "settings differ"
        _, cols = read_log(tmp_path / f"{site}.log")
        assert cols["tick"].size == 0 or cols["tick"].max() < 0          # not one tick of the run


def test_a_site_process_without_a_key_refuses_in_one_line(tmp_path):
    cmd = [sys.executable, "-m", "bilateral.cli", "teleop", "paper", "--site", "master", "--transport", "udp",
           "--out", str(tmp_path)]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT_S)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert p.stderr.strip().splitlines()[-1].startswith("bilateral: error: a site process needs the sites' shared key")


SNIFFER = '''
import os, socket, struct, sys, time
ports = {int(sys.argv[1]), int(sys.argv[2])}
out, seconds, stop = sys.argv[3], float(sys.argv[4]), sys.argv[5]
s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.ntohs(0x0003))
s.bind(("lo", 0))
s.settimeout(0.2)
print("ready", flush=True)
got, t_end = [], time.monotonic() + seconds
while time.monotonic() < t_end and not os.path.exists(stop):
    try:
        frame = s.recv(65535)
    except socket.timeout:
        continue
    ip = frame[14:]                                   # Ethernet header, then IPv4
    if len(ip) < 28 or ip[0] >> 4 != 4 or ip[9] != 17:
        continue
    h = (ip[0] & 15) * 4
    dport = struct.unpack("!H", ip[h + 2:h + 4])[0]
    if dport in ports:
        got.append((dport, frame))                    # the whole frame: its sender's address and port too
with open(out, "wb") as f:
    for port, payload in got:
        f.write(struct.pack("<HI", port, len(payload)) + payload)
print(len(got), flush=True)
'''

REPLAYER = '''
import os, socket, struct, sys, time
data = open(sys.argv[1], "rb").read()
pkts, o = [], 0
while o < len(data):
    port, n = struct.unpack("<HI", data[o:o + 6])
    pkts.append((port, data[o + 6:o + 6 + n]))
    o += 6 + n
# the IP packets as captured, from the sites' own addresses and ports (a raw socket), their UDP checksum zeroed
# (none: on loopback the captured one is the offloaded partial sum)
ips = []
for port, frame in pkts:
    ip = bytearray(frame[14:])
    h = (ip[0] & 15) * 4
    ip[h + 6:h + 8] = bytes(2)
    ips.append((port, bytes(ip)))
sock = socket.socket(socket.AF_INET, socket.SOCK_RAW, socket.IPPROTO_RAW)
t_end, sent = time.monotonic() + float(sys.argv[2]), 0
while time.monotonic() < t_end and not os.path.exists(sys.argv[3]):   # the capture, again and again
    for i, (port, b) in enumerate(ips):
        sock.sendto(b, ("127.0.0.1", 0))
        sent += 1
        if i % 20 == 19:
            time.sleep(0.01)
print(sent)
'''


def test_packets_captured_in_an_earlier_run_and_replayed_are_dropped(tmp_path):
    """A sniffer on the loopback interface records a run's packets (its hellos too); replayed into the next run
    of the same scenario and key as the frames they were (from the sites' own addresses, which the handshake
    pins), they all fail their tags: that run has its own session keys."""
    try:
        import socket
        socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.ntohs(0x0003)).close()
    except (AttributeError, PermissionError, OSError):
        pytest.skip("capturing on the loopback interface needs Linux and CAP_NET_RAW")
    ports = (47171, 47172)
    key = site_key(tmp_path)
    capture = tmp_path / "capture.bin"

    def sites(out):
        return {site: subprocess.Popen(teleop(out, "--transport", "udp", "--duration", "1", "--site", site,
                                              "--key-file", key, *PATIENT, ports=ports),
                                       stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
                for site in ("slave", "master")}

    def finish(procs, extra, stop):
        try:
            codes = {site: p.wait(timeout=TIMEOUT_S) for site, p in procs.items()}
            stop.touch()                               # the sites are done: the sniffer or replayer stops
            return codes, extra.communicate(timeout=TIMEOUT_S)[0]
        finally:
            for p in (*procs.values(), extra):
                if p.poll() is None:
                    p.kill()
    # the sniffer and the replayer busy-read a raw socket: at the lowest priority the sites' ticks come first on
    # two cores (an attacker's process does not get to decide the sites' scheduling)
    sniffer = subprocess.Popen([sys.executable, "-c", SNIFFER, *map(str, ports), str(capture), "60",
                                str(tmp_path / "stop-sniffer")], stdout=subprocess.PIPE, text=True,
                               preexec_fn=lambda: os.nice(19))
    sniffer.stdout.readline()
    codes, captured = finish(sites(tmp_path / "first"), sniffer, tmp_path / "stop-sniffer")
    assert set(codes.values()) <= set(RAN)
    assert int(captured.split()[-1]) > 1500                 # the first run's packets, both ways
    replayer = subprocess.Popen([sys.executable, "-c", REPLAYER, str(capture), "60", str(tmp_path / "stop-replayer")],
                                stdout=subprocess.PIPE, text=True, preexec_fn=lambda: os.nice(19))
    codes, _ = finish(sites(tmp_path / "second"), replayer, tmp_path / "stop-replayer")
    for site in ("master", "slave"):
        s = json.loads((tmp_path / "second" / f"{site}.timing.json").read_text())
        assert ran_its_plan(codes[site], s), (s["outcome"], s.get("detail"))
        assert s["dropped"].get("unauthenticated", 0) > 500, s["dropped"]
        assert set(s["dropped"]) <= {"unauthenticated", "stale", "before the handshake"}
        assert not any(e["to"] in ("safe", "resync") for e in read_events(tmp_path / "second" / f"{site}.log"))


def test_a_run_whose_slave_is_killed_is_not_called_completed_by_anyone(tmp_path):
    """``bilateral teleop`` (both sites): the slave killed mid-run; the master holds to the end of its plan and
    says so (``safe state``, the share of the run held, the cause), the parent exits non-zero and the merged run is
    stopped."""
    ports = (47181, 47182)
    p = subprocess.Popen(teleop(tmp_path, "--transport", "udp", "--duration", "3", *PATIENT, ports=ports),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_rows(tmp_path / "master.log", 600, timeout=TIMEOUT_S, engaged=50)
        slave = subprocess.run(["pgrep", "-f", "--", f"--out {tmp_path} .*--site slave"], capture_output=True,
                               text=True)
        pids = [int(x) for x in slave.stdout.split()]
        assert pids, "the slave site process was not found"
        for pid in pids:
            os.kill(pid, signal.SIGKILL)
        out, err = p.communicate(timeout=TIMEOUT_S)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 9, (p.returncode, out[-1500:], err[-1500:])          # the master's: safe state
    assert "slave: killed by SIGKILL" in out
    m = json.loads((tmp_path / "master.timing.json").read_text())
    assert m["outcome"] == "safe state" and ("peer gone" in m["detail"] or "watchdog" in m["detail"]), m["detail"]
    assert "merged the site logs" in out and ", stopped (" in out
    assert Result.load(tmp_path / "proposed").metadata["status"] == "stopped"
    held_within_the_bound(tmp_path / "master.log")


def held_within_the_bound(log):
    """Once the disturbances of Table 3 start (t = 2 s), the paper's contact (an active element: NOTES item 3)
    pushes the held arm off; the escalation catches it (damping, then the brake), every torque of the hold within
    ``teleop.safe_torque_Nm`` (the default, 300 N·m), the arm braked and still, far inside the workspace check's
    travel. (A slow spell of a loaded machine may have held the site before, and it re-engaged: the ladder is the
    last hold's.)"""
    header, c = read_log(log)
    events = read_events(log)
    to = [e["to"] for e in events]
    last = max(j for j, m in enumerate(to) if m in ("engaged", "ramp"))       # the last time the site controlled
    assert set(zip(to[:last], to[1:last + 1])) <= REENGAGING, to
    ladder = [m for m in to[last + 1:] if m in ("safe", "damping", "brake")]
    ladder = [m for j, m in enumerate(ladder) if j == 0 or m != ladder[j - 1]]   # (packets again, lost again)
    assert ladder == ["safe", "damping", "brake"], events
    assert all("did not hold" in e["cause"] for e in events if e["to"] in ("damping", "brake"))
    bound = TeleopSettings().safe_torque_Nm
    held = np.isin(c["mode"][:, 0], [MODES.index(m) for m in ("safe", "resync", "damping", "brake")])
    assert header["settings"]["safe_torque_Nm"] == bound and np.abs(c["tau"][held]).max() <= bound
    # (engaged, the controller's torques are bounded by teleop.max_torque_Nm: a slow spell's late packets made
    # them reach 586 N·m once)
    assert np.abs(c["tau"]).max() <= header["settings"]["max_torque_Nm"]
    braked = np.nonzero(c["mode"][:, 0] == MODES.index("brake"))[0]
    assert braked.size > 100 and np.all(c["tau"][braked] == 0.0) and np.all(c["true_qd"][braked[5:]] == 0.0)
    controlled = np.nonzero(np.isin(c["mode"][:, 0], [MODES.index("engaged"), MODES.index("ramp")]))[0]
    q = c["true_q"][controlled[-1] + 1 if controlled.size else 0:]      # the last hold's rows
    # braked far inside the travel the workspace check allows (2π); seen: 0.32-0.63 rad, 1.03 rad once, when a
    # slow spell of the machine (ticks 6-7 apart) let the hold's damping act at a sixth of its rate
    assert np.abs(q - q[0]).max() < 0.25 * header["settings"]["max_joint_travel_rad"]


def test_every_packet_lost_both_sites_hold_within_the_bound_and_say_the_run_did_not_complete(tmp_path):
    ports = (47191, 47192)
    p = subprocess.run(teleop(tmp_path, "--transport", "udp", "--duration", "3", "--set",
                              "teleop.fault_drop_fraction=1.0", ports=ports),
                       capture_output=True, text=True, timeout=TIMEOUT_S)
    assert p.returncode == 9, (p.returncode, p.stdout[-1500:], p.stderr[-1500:])
    for site in ("master", "slave"):
        m = json.loads((tmp_path / f"{site}.timing.json").read_text())
        assert m["outcome"] == "safe state" and "watchdog" in m["detail"], m
        held_within_the_bound(tmp_path / f"{site}.log")


def test_a_site_stopped_for_60_ms_reports_how_late_its_deadlines_really_were(tmp_path):
    """SIGSTOP of the slave for 60 ms: the ticks it skips count as missed deadlines, its jitter's maximum is the
    lateness of the first of them (not that of the tick it resumed at), and its run is not called completed."""
    ports = (47191, 47192)
    procs = {site: subprocess.Popen(teleop(tmp_path, "--transport", "udp", "--duration", "3", "--site", site,
                                           *PATIENT, ports=ports),
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
             for site in ("slave", "master")}
    try:
        assert wait_rows(tmp_path / "slave.log", 800)
        procs["slave"].send_signal(signal.SIGSTOP)
        time.sleep(0.06)
        procs["slave"].send_signal(signal.SIGCONT)
        codes = {site: p.wait(timeout=TIMEOUT_S) for site, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
    s = json.loads((tmp_path / "slave.timing.json").read_text())
    assert s["skipped"] >= 40 and s["missed"] >= s["skipped"]
    assert s["jitter"]["max_us"] >= 45_000, s["jitter"]              # (it was capped below one tick: ≤ 1,000 µs)
    # not completed, and why: the ticks skipped, the hold they caused, or (a machine loaded beyond the stop: seen
    # once, 466 ticks skipped by the master) a peer that gave up re-engaging and stopped, cutting the run short
    assert s["outcome"] in CUT_SHORT and codes["slave"] == EXIT[s["outcome"]], (s["outcome"], s["detail"], codes)
    if s["outcome"] in ("ticks skipped", "safe state"):
        assert f"{s['skipped']} of 3001 ticks not run" in s["detail"] or s["ticks"] + s["skipped"] == 3001
    else:
        assert s["ticks"] + s["skipped"] < 3001


def test_over_zenoh_the_sites_run_on_zenohs_own_mutual_tls(tmp_path):
    """``teleop.zenoh_config``: each site's session starts from a Zenoh configuration with mutual TLS (a CA and a
    certificate for localhost made here by openssl); the run completes over ``tls/`` endpoints."""
    pytest.importorskip("zenoh", reason='the zenoh transport needs the extra: pip install "bilateral[realtime]"')
    import shutil
    if shutil.which("openssl") is None:
        pytest.skip("openssl makes the test's certificates")
    d = tmp_path / "tls"
    d.mkdir()

    def ssl(*args):
        subprocess.run(["openssl", *args], cwd=d, check=True, capture_output=True)
    ssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.pem", "-days", "2",
        "-subj", "/CN=bilateral test CA")
    ssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", "site.key", "-out", "site.csr", "-subj", "/CN=localhost")
    (d / "ext.cnf").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    ssl("x509", "-req", "-in", "site.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial", "-out",
        "site.pem", "-days", "2", "-extfile", "ext.cnf")
    cfg = d / "zenoh.json5"
    ca, cert, key = (str(d / f) for f in ("ca.pem", "site.pem", "site.key"))
    cfg.write_text(f'{{ transport: {{ link: {{ tls: {{ root_ca_certificate: "{ca}", enable_mtls: true, '
                   f'listen_certificate: "{cert}", listen_private_key: "{key}", connect_certificate: "{cert}", '
                   f'connect_private_key: "{key}" }} }} }} }}')
    p = subprocess.run(teleop(tmp_path, "--transport", "zenoh", "--duration", "0.5", "--no-figures", "--set",
                              f'teleop.zenoh_config="{cfg}"', "--master-endpoint", "tls/localhost:47321",
                              "--slave-endpoint", "tls/localhost:47322", *PATIENT, ports=(47321, 47322)),
                       capture_output=True, text=True, timeout=TIMEOUT_S)
    assert p.returncode in RAN, (p.stdout[-1500:], p.stderr[-1500:])
    for site in ("master", "slave"):
        s = json.loads((tmp_path / f"{site}.timing.json").read_text())
        # the run's exit status is the worse of the two sites': judge each site by its own outcome
        # (every deadline run or skipped: a slow spell here skipped up to 166 of the 501; the packets got through)
        assert s["outcome"] in RAN.values() and "safe" not in s.get("detail", ""), s
        assert s["ticks"] + s["skipped"] == s["deadlines"] == 501 and s["accepted"] > 100, s


def test_a_zenoh_config_that_is_not_there_is_one_line(tmp_path):
    pytest.importorskip("zenoh", reason='the zenoh transport needs the extra: pip install "bilateral[realtime]"')
    p = subprocess.run(teleop(tmp_path, "--transport", "zenoh", "--duration", "0.5", "--site", "master", "--set",
                              f'teleop.zenoh_config="{tmp_path / "nothere.json5"}"', ports=(47323, 47324)),
                       capture_output=True, text=True, timeout=TIMEOUT_S)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert p.stderr.strip().splitlines()[-1] == f"bilateral: error: teleop.zenoh_config: no file {tmp_path / 'nothere.json5'}"
