"""Run records a researcher opens: ``bilateral replay`` (a recorded run through the simulator's plant),
``bilateral view`` (a run's rerun recording), and ``teleop --view`` (the live stream beside a real run)."""

import json
import socket
import subprocess
import sys
import time
import urllib.request

import numpy as np
import pytest

from bilateral.studies.replay import ReplayError, replay

TIMEOUT_S = 180


def bilateral(*args, **kw):
    return subprocess.run([sys.executable, "-m", "bilateral.cli", *args], capture_output=True, text=True,
                          timeout=TIMEOUT_S, **kw)


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory):
    """Both sites in lock-step (every read and write at its tick) on the paper's simulated devices."""
    out = tmp_path_factory.mktemp("lockstep")
    p = bilateral("teleop", "paper", "--transport", "inprocess", "--duration", "0.6", "--no-figures", "--out", str(out))
    assert p.returncode == 0, p.stderr[-2000:]
    return out


def test_a_lockstep_run_replays_through_the_simulators_plant_to_rounding(lockstep_run):
    for site in ("master", "slave"):
        for truth in (False, True):
            rp = replay(lockstep_run / f"{site}.log", truth=truth, instants="ticks")
            assert len(rp.ticks) >= 590
            assert np.max(np.abs(rp.q)) < 1e-12 and np.max(np.abs(rp.qd)) < 1e-10
            assert np.max(np.abs(rp.torque)) < 1e-7


def test_a_model_that_is_not_the_robot_shows_in_the_residuals(lockstep_run, tmp_path):
    """The same log replayed with a model whose slave is 20 % heavier: the residual torque is what the extra mass
    needs to make the recorded motion (M's 20 %: of the order of the run's accelerations × 0.2 M)."""
    from bilateral.realtime.recording import read_log
    head, cols = read_log(lockstep_run / "slave.log")
    data = head["scenario_data"]
    data["slave"]["masses_kg"] = [1.2 * m for m in data["slave"]["masses_kg"]]
    raw = (lockstep_run / "slave.log").read_bytes()
    body = raw[raw.index(b"\n") + 1:]
    (tmp_path / "slave.log").write_bytes((json.dumps(head) + "\n").encode() + body)
    exact = replay(lockstep_run / "slave.log", instants="ticks")
    wrong = replay(tmp_path / "slave.log", instants="ticks")
    assert np.sqrt(np.mean(wrong.torque ** 2)) > 1e6 * max(np.sqrt(np.mean(exact.torque ** 2)), 1e-15)
    assert np.sqrt(np.mean(wrong.torque ** 2)) > 0.05


def test_replay_on_the_command_line_prints_and_plots(lockstep_run, tmp_path):
    p = bilateral("replay", str(lockstep_run / "master.log"), "--out", str(tmp_path / "r"))
    assert p.returncode == 0, p.stderr
    assert "one-tick steps compared" in p.stdout and "torque residual per joint: RMS" in p.stdout
    assert (tmp_path / "r" / "replay.png").stat().st_size > 10_000
    s = json.loads((tmp_path / "r" / "replay.json").read_text())
    assert s["site"] == "master" and s["compared"] >= 590 and len(s["qd_rad_s"]["rms"]) == 2
    rows = (tmp_path / "r" / "replay.csv").read_text().splitlines()
    assert rows[0].startswith("tick,t,q_res_1") and len(rows) == s["compared"] + 1
    (tmp_path / "junk.log").write_text("not a log\n")
    for target, says in ((tmp_path / "junk.log", "not a site log"), (tmp_path / "none.log", "not a site log")):
        p = bilateral("replay", str(target))
        assert p.returncode == 2 and "Traceback" not in p.stderr and says in p.stderr, p.stderr


def test_replay_refuses_the_truth_of_a_real_robot(lockstep_run, tmp_path):
    from bilateral.realtime.recording import read_log
    head, _ = read_log(lockstep_run / "master.log")
    head["truth"] = False
    raw = (lockstep_run / "master.log").read_bytes()
    (tmp_path / "master.log").write_bytes((json.dumps(head) + "\n").encode() + raw[raw.index(b"\n") + 1:])
    with pytest.raises(ReplayError, match="recorded no true state"):
        replay(tmp_path / "master.log", truth=True)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_view_records_a_run_and_serves_the_web_viewer(lockstep_run):
    pytest.importorskip("rerun")
    run = lockstep_run / "proposed"
    (run / "run.rrd").unlink(missing_ok=True)
    p = bilateral("view", str(lockstep_run), "--record-only")
    assert p.returncode == 0, p.stderr
    assert (run / "run.rrd").stat().st_size > 10_000
    import rerun.chunk
    entities = {ch.entity_path for ch in rerun.chunk.RrdReader(str(run / "run.rrd")).stream()}
    assert {"/world/master/arm", "/safety/mode_m", "/timing/jitter_us_m", "/energy/actuator_s"} <= entities
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "bilateral.cli", "view", str(run), "--web", "--port", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        body, t0 = None, time.monotonic()
        while body is None and time.monotonic() - t0 < 60:
            try:
                body = urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2).read()
            except OSError:
                time.sleep(0.3)
        assert body is not None and b"<html" in body.lower()
    finally:
        proc.terminate()
        proc.wait(timeout=20)
    p = bilateral("view", str(lockstep_run / "nothing-here"))
    assert p.returncode == 2 and "is not a folder" in p.stderr


def test_teleop_view_streams_every_row_of_both_sites(tmp_path):
    """``--view --view-save``: the viewer process follows the site logs while the sites run; the stream holds every
    logged row of both sites and the arms."""
    pytest.importorskip("rerun")
    import rerun.chunk
    out, rrd = tmp_path / "run", tmp_path / "live.rrd"
    p = bilateral("teleop", "paper", "--transport", "udp", "--duration", "1", "--no-figures", "--out", str(out),
                  "--set", 'teleop.master_udp="127.0.0.1:47181"', "--set", 'teleop.slave_udp="127.0.0.1:47182"',
                  "--watchdog-s", "0.1", "--set", "teleop.overrun_ticks=100", "--view", "--view-save", str(rrd))
    assert p.returncode in (0, 8, 9), p.stderr[-2000:]
    assert "live view: streamed" in p.stderr
    from bilateral.realtime.recording import read_log
    rows = {}
    for ch in rerun.chunk.RrdReader(str(rrd)).stream():
        rows[ch.entity_path] = rows.get(ch.entity_path, 0) + ch.num_rows
    for site in ("master", "slave"):
        logged = len(read_log(out / f"{site}.log")[1]["tick"])
        # (> 200 of the 1,001: a slow spell of a loaded 2-core VM skipped 568 ticks of one such run)
        assert rows[f"/{site}/q/1"] == rows[f"/{site}/timing/jitter_us"] == logged > 200
        assert rows[f"/world/{site}/arm"] >= 45
    # the same real two-process run replayed: its residuals are printed and plotted; small (the device is the
    # model stepped in real time), not zero (its reads and writes were not at the ticks)
    p = bilateral("replay", str(out / "slave.log"), "--out", str(tmp_path / "replay"))
    assert p.returncode == 0 and "torque residual per joint: RMS" in p.stdout, p.stderr
    s = json.loads((tmp_path / "replay" / "replay.json").read_text())
    assert s["compared"] > 200 and 0 < max(s["q_rad"]["rms"]) < 1e-3
    assert (tmp_path / "replay" / "replay.png").exists()
