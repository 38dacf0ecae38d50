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

from bilateral.realtime.recording import read_events, read_log
from bilateral.sim.result import Result

TIMEOUT_S = 120


def teleop(out, *args, ports=(47101, 47102)):
    cmd = [sys.executable, "-m", "bilateral.cli", "teleop", "paper", "--out", str(out),
           "--set", f'teleop.master_udp="127.0.0.1:{ports[0]}"', "--set", f'teleop.slave_udp="127.0.0.1:{ports[1]}"',
           "--set", f'teleop.master_endpoint="tcp/127.0.0.1:{ports[0]}"',
           "--set", f'teleop.slave_endpoint="tcp/127.0.0.1:{ports[1]}"', *args]
    return cmd


def wait_rows(log: Path, rows: int, timeout=60.0) -> bool:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        try:
            if len(read_log(log)[1]["tick"]) >= rows:
                return True
        except (OSError, ValueError, KeyError):
            pass
        time.sleep(0.1)
    return False


@pytest.mark.parametrize("transport, ports", [("zenoh", (47111, 47112)), ("udp", (47113, 47114))])
def test_both_sites_end_to_end(tmp_path, transport, ports):
    if transport == "zenoh":
        pytest.importorskip("zenoh", reason="the zenoh transport needs the realtime extra (eclipse-zenoh)")
    p = subprocess.run(teleop(tmp_path, "--transport", transport, "--duration", "1.5", ports=ports),
                       capture_output=True, text=True, timeout=TIMEOUT_S)
    assert p.returncode == 0, p.stderr[-2000:]
    ticks = {}
    for site in ("master", "slave"):
        s = json.loads((tmp_path / f"{site}.timing.json").read_text())
        ticks[site] = s["ticks"]
        assert s["outcome"] == "completed" and s["deadlines"] == 1501       # every deadline run or skipped
        assert s["ticks"] > 500 and s["accepted"] > 500      # (a loaded machine skips ticks: they are not run)
        # nothing malformed on loopback; packets queued while a site was still starting may arrive stale
        assert set(s["dropped"]) <= {"stale"}
    res = Result.load(tmp_path / "proposed")         # the merged run, in the standard format
    # the ticks both sites ran: at least as many as the two sites' runs overlap in the 1501 deadlines
    assert res.t.size >= max(ticks["master"] + ticks["slave"] - 1501, 1)
    assert np.all(np.diff(res.t) > 0) and res.t[-1] <= 1.5 + 1e-9
    assert {"q_m", "q_s", "tau_s", "d_hat_s", "e_P", "mode_m"} <= set(res.signals)
    assert "merged the site logs" in p.stdout


def test_sigint_on_the_slave_puts_both_sites_in_the_safe_state_and_flushes_both_logs(tmp_path):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    procs = {site: subprocess.Popen(teleop(tmp_path, "--transport", "udp", "--duration", "30", "--site", site,
                                           ports=(47121, 47122)),
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
             for site in ("slave", "master")}
    try:
        assert wait_rows(tmp_path / "master.log", 800)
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
    """Both sites on one host: the slave's death is seen from its mutex (liveness), not after 5 ms of silence."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    procs = {site: subprocess.Popen(teleop(tmp_path, "--transport", "udp", "--duration", "4", "--site", site,
                                           ports=(47131, 47132)),
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
             for site in ("slave", "master")}
    try:
        assert wait_rows(tmp_path / "master.log", 800)
        t_kill = time.monotonic()
        procs["slave"].kill()
        procs["master"].wait(timeout=TIMEOUT_S)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
    safe = [e for e in read_events(tmp_path / "master.log") if e["to"] == "safe" and e["clock_s"] > t_kill - 0.002]
    # the kernel's release of the dead owner's mutex, seen in the next tick (benchmarks/fault_checks.py --only kill
    # measures it in ticks: 0.1-1.2 ms mostly); not the watchdog, which needs 5 ms of silence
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
    procs = {site: subprocess.Popen(teleop(tmp_path, "--transport", "udp", "--duration", "1", "--site", site,
                                           *(["--device", "mydevice:make"] if site == "slave" else []), ports=ports),
                                    stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
             for site in ("slave", "master")}
    try:
        errs = {site: p.communicate(timeout=TIMEOUT_S)[1] for site, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
    assert procs["slave"].returncode == 0, errs["slave"][-1500:]
    assert int((tmp_path / "reads.txt").read_text()) > 900      # the plugged-in device was read every tick
    s = json.loads((tmp_path / "slave.timing.json").read_text())
    assert s["outcome"] == "completed" and s["ticks"] > 500      # (ticks a loaded machine skips are not run)
