"""Bad input is one clear line; nothing hangs, nothing silently wrong, nothing computed lost.

Each test named ``test_defect_N_...`` reproduces defect N of the robustness
issue (the way it was found: the paper scenario and one edit) and checks it is
gone. The bounded fuzz campaign at the end runs the mutator of
``tools/fuzz_scenarios.py`` (the long campaign is that script).
"""

import copy
import io
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from bilateral.sim.options import SimulationError
from bilateral.studies.scenario import ScenarioError, parse_scenario, read_scenario_data

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
import fuzz_scenarios  # noqa: E402


@pytest.fixture
def paper_data():
    data, source = read_scenario_data("paper")
    return copy.deepcopy(data), source


def refused(data, source, match):
    """The reader refuses ``data`` with one line containing ``match``; returns the message."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")          # and says it without a numpy warning from inside the math
        with pytest.raises(ScenarioError) as err:
            parse_scenario(data, source)
    msg = str(err.value)
    assert match in msg and "\n" not in msg, msg
    return msg


def cli(*args, cwd=None, timeout=120):
    return subprocess.run([sys.executable, "-m", "bilateral.cli", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=timeout)


def interruptible(args):
    """A ``bilateral`` process that takes Ctrl-C as a terminal would send it. (A process started from a
    non-interactive shell in the background inherits SIGINT ignored, and Python then keeps ignoring it.)"""
    return subprocess.Popen([sys.executable, "-m", "bilateral.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def wait_for(condition, proc, timeout=120):
    """Wait until ``condition()`` holds while ``proc`` runs (fails if it ends first or the time runs out)."""
    t0 = time.perf_counter()
    while not condition():
        assert proc.poll() is None, f"the process ended early: {proc.stderr.read()[-800:]}"
        assert time.perf_counter() - t0 < timeout, f"not within {timeout} s"
        time.sleep(0.05)


def one_line_error(p, match):
    assert p.returncode == 2, (p.returncode, p.stdout[-500:], p.stderr[-1500:])
    assert "Traceback" not in p.stderr and match in p.stderr, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1, p.stderr


def test_defect_1_a_huge_frequency_is_refused_naming_the_key(paper_data):
    data, source = paper_data
    piece = data["master"]["disturbance"][1]
    del piece["angular_frequency_rad_s"]
    piece["frequency_hz"] = [1e308, 1.0]
    refused(data, source, "master.disturbance[1].frequency_hz[0] is too large")


def test_defect_1_in_a_sweep_grid_a_bad_value_is_one_invalid_row(tmp_path):
    from bilateral.studies.sweep import SweepSpec, parse_set, run_sweep
    p = ROOT / "src/bilateral/studies/scenarios/paper.toml"
    text = p.read_text().replace("duration_s = 6.0", "duration_s = 0.2").split("[[phases]]")[0]
    text += '[[phases]]\nname = "all"\nstart_s = 0.0\nend_s = 0.2\n'
    text = text.replace("angular_frequency_rad_s = [2.0, 2.0]\n", "frequency_hz = 0.3\n", 1)
    sc = tmp_path / "short.toml"
    sc.write_text(text)
    spec = SweepSpec(str(sc), ("baseline",), (parse_set("master.disturbance[1].frequency_hz=1e308,1.0"),))
    rows = run_sweep(spec, tmp_path / "out", workers=1, figures=False).rows
    assert [r["status"] for r in rows] == ["invalid", "completed"]
    assert "frequency_hz[0] is too large" in rows[0]["stop_reason"]
    # defect 3 in a sweep: an impossible size in the grid is one invalid row too
    spec = SweepSpec(str(sc), ("baseline",), (parse_set("simulation.duration_s=1e9,0.2"),))
    rows = run_sweep(spec, tmp_path / "out3", workers=1, figures=False).rows
    assert [r["status"] for r in rows] == ["invalid", "completed"]
    assert "more than max_rows" in rows[0]["stop_reason"]


@pytest.mark.parametrize("key, value, match", [
    ("output_rate_hz", 1e308, "asks for inf rows, more than max_rows"),                       # defect 2
    ("duration_s", 1e9, "asks for 1e+12 rows, more than max_rows"),                           # defect 3
    ("duration_s", 1e12, "more than max_rows"),
    ("output_rate_hz", 1e12, "more than max_rows"),
    ("output_rate_hz", 1e-12, "must be at least 1"),                                          # defect 4
    ("max_step_s", 1e-12, "asks for 6e+12 integration steps, more than max_steps"),           # defect 5
    ("max_step_s", 1e-22, "more than max_steps"),
    ("max_step_s", 1e-310, "more than max_steps"),
    ("max_step_s", 5e-324, "asks for inf integration steps"),
])
def test_defects_2_to_5_impossible_or_degenerate_runs_are_refused_before_they_start(paper_data, key, value, match):
    data, source = paper_data
    data["simulation"][key] = value
    if key == "duration_s":
        data.pop("phases")
    msg = refused(data, source, match)
    assert msg.startswith("simulation: ") and key.split("_")[0] in msg


def test_defect_3_raising_the_bound_confirms_a_larger_run(paper_data):
    data, source = paper_data
    data["simulation"]["max_step_s"] = 1e-5             # 600,000 steps
    data["simulation"]["max_steps"] = 1e5
    refused(data, source, "more than max_steps = 1e+05")
    data["simulation"]["max_steps"] = 1e6
    assert parse_scenario(data, source).options.step_count == 600_000


def test_defect_3_a_run_memory_cannot_hold_is_one_error(paper, monkeypatch):
    from bilateral.sim import engine
    real = np.empty

    def no_memory(shape, *a, **k):
        if isinstance(shape, tuple) and len(shape) == 2 and shape[0] > 1000:
            raise MemoryError
        return real(shape, *a, **k)
    monkeypatch.setattr(engine.np, "empty", no_memory)
    with pytest.raises(SimulationError, match="more memory than this machine gives"):
        engine.simulate(paper.system, paper.controller("baseline"), paper.options, engine="python")


def test_defect_4_a_tiny_rate_on_the_command_line_is_refused():
    one_line_error(cli("run", "paper", "--rate-hz", "1e-300", "--no-figures", "--out", os.devnull), "at least 1")


def test_defect_5_a_small_step_is_honoured_by_every_engine(paper):
    """A step the bound admits is taken as asked on every engine: the trajectories agree with each other and
    differ from the default step's."""
    from dataclasses import replace

    from bilateral.sim.engine import simulate
    ctl = paper.controller("proposed")
    fine = replace(paper.options, duration_s=0.05, max_step_s=2.5e-4)
    ref = simulate(paper.system, ctl, fine, engine="python")
    coarse = simulate(paper.system, ctl, replace(fine, max_step_s=1e-3), engine="python")
    assert np.abs(ref["x_m"] - coarse["x_m"]).max() > 1e-12
    for eng in ("generated", "casadi"):
        pytest.importorskip("casadi")
        got = simulate(paper.system, ctl, fine, engine=eng)
        assert np.abs(got["x_m"] - ref["x_m"]).max() < 1e-10, eng


def test_defect_6_duplicate_phases_and_controllers_are_refused(paper_data):
    data, source = paper_data
    d2 = copy.deepcopy(data)
    d2["phases"][2]["name"] = "disturbance-free"
    refused(d2, source, "phases[2].name 'disturbance-free' is the name of an earlier phase")
    data["controllers"]["run"] = ["proposed", "proposed"]
    refused(data, source, "controllers.run[1] names 'proposed' a second time")


@pytest.mark.parametrize("args, match", [
    (["--monte-carlo", "2", "--vary", "simulation.mode=scale(1,2)"], "scale draws numbers"),
    (["--monte-carlo", "2", "--vary", "master.disturbance=scale(1,2)"], "scale draws numbers"),
    (["--monte-carlo", "2", "--vary", "master.masses_kg=scale(1,2)", "--seed", "-1"], "--seed must be >= 0"),
])
def test_defect_7_bad_vary_and_seed_are_one_line_errors(tmp_path, args, match):
    one_line_error(cli("sweep", "paper", "--out", str(tmp_path / "s"), *args), match)


def _short_scenario(tmp_path, duration=0.3):
    p = ROOT / "src/bilateral/studies/scenarios/paper.toml"
    text = p.read_text().replace("duration_s = 6.0", f"duration_s = {duration}").split("[[phases]]")[0]
    text += f'[[phases]]\nname = "all"\nstart_s = 0.0\nend_s = {duration}\n'
    sc = tmp_path / "short.toml"
    sc.write_text(text)
    return str(sc)


def test_defect_8_a_second_sweep_into_a_busy_folder_is_refused(tmp_path):
    from bilateral.studies import sweep
    spec = sweep.SweepSpec(_short_scenario(tmp_path), ("baseline",), (), 2, 1,
                           (sweep.parse_vary("master.masses_kg=scale(0.9,1.1)"),))
    out = tmp_path / "busy"
    with sweep._locked(out):                   # as if another sweep were running into it
        with pytest.raises(sweep.SweepError, match="is in use by another sweep"):
            sweep.run_sweep(spec, out, workers=1, figures=False)
    assert len(sweep.run_sweep(spec, out, workers=1, figures=False).rows) == 2     # free again


def test_defect_8_two_sweep_processes_one_refuses(tmp_path):
    sc = _short_scenario(tmp_path, 3.0)
    common = ["sweep", sc, "--out", str(tmp_path / "both"), "--controller", "baseline", "--no-figures",
              "--monte-carlo", "600", "--vary", "master.masses_kg=scale(0.9,1.1)", "--workers", "1"]
    first = subprocess.Popen([sys.executable, "-m", "bilateral.cli", *common, "--seed", "1"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:               # the first is running its chunks (seconds of work left) when the second starts
        wait_for(lambda: bool(list((tmp_path / "both" / "chunks").glob("chunk_*.csv"))), first)
        second = cli(*common, "--seed", "2")
        one_line_error(second, "is in use by another sweep")
    finally:
        out, err = first.communicate(timeout=300)
    assert first.returncode == 0, err[-1000:]


def test_defect_9_ctrl_c_stops_at_once_keeps_chunks_and_resumes_identically(tmp_path):
    sc = _short_scenario(tmp_path, 3.0)
    args = ["sweep", sc, "--controller", "baseline", "--no-figures", "--monte-carlo", "400", "--seed", "3",
            "--vary", "master.masses_kg=scale(0.9,1.1)", "--chunk-size", "4", "--workers", "2"]
    out = tmp_path / "int"
    proc = interruptible([*args, "--out", str(out)])
    wait_for(lambda: len(list((out / "chunks").glob("chunk_*.csv"))) >= 3, proc)
    assert proc.poll() is None, "the sweep ended before it could be interrupted"
    t0 = time.perf_counter()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    took = time.perf_counter() - t0
    kept = len(list((out / "chunks").glob("chunk_*.csv")))
    assert proc.returncode == 130 and took < 2.0, (proc.returncode, took, err[-800:])
    assert "run the same command again to resume" in err and "Traceback" not in err, err
    assert 3 <= kept < 100
    again = cli(*args, "--out", str(out), timeout=300)
    assert again.returncode == 0, again.stderr[-800:]
    assert f"{kept} kept from an earlier start" in again.stdout
    whole = cli(*args, "--out", str(tmp_path / "whole"), timeout=300)
    assert whole.returncode == 0
    assert (out / "runs.csv").read_text() == (tmp_path / "whole" / "runs.csv").read_text()


def test_defect_10_a_huge_monte_carlo_starts_at_once_with_progress(tmp_path):
    proc = interruptible(["sweep", "paper", "--out", str(tmp_path / "big"), "--controller", "baseline",
                          "--no-figures", "--monte-carlo", "1000000000", "--vary", "master.masses_kg=scale(0.9,1.1)",
                          "--workers", "1"])
    try:
        t0 = time.perf_counter()
        wait_for(lambda: bool(list((tmp_path / "big" / "chunks").glob("chunk_*.csv"))), proc, 60)
        started = time.perf_counter() - t0
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    assert "sweep: 1000000000 runs" in err, err[-500:]
    assert proc.returncode == 130 and "run the same command again to resume" in err, err[-500:]
    assert started < 30


def test_defect_11_a_folder_named_like_a_shipped_scenario_does_not_hide_it(tmp_path):
    (tmp_path / "paper").mkdir()
    p = cli("run", "paper", "--controller", "baseline", "--no-figures", "--out", str(tmp_path / "o"), cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-800:]
    assert "scenarios/paper.toml" in p.stdout          # says which file it read


def test_defect_12_an_unwritable_output_folder_fails_before_computing():
    t0 = time.perf_counter()
    p = cli("reproduce", "--out", "/proc/nope")
    one_line_error(p, "cannot write to the output folder /proc/nope")
    assert "[1/4]" not in p.stderr + p.stdout and time.perf_counter() - t0 < 30


def test_defect_13_a_malformed_urdf_is_one_line(tmp_path):
    pytest.importorskip("pinocchio")
    bad = tmp_path / "bad.urdf"
    bad.write_text('<robot name="x"><link name="a"/><joint name="j" type="revolute">\n')
    _, source = read_scenario_data("device3d")
    sc = tmp_path / "s.toml"
    text = Path(source).read_text().replace('urdf = "device3_slave"', f'urdf = "{bad}"', 1)
    assert str(bad) in text, "the device3d scenario names its URDF differently"
    sc.write_text(text)
    one_line_error(cli("run", str(sc), "--no-figures", "--out", str(tmp_path / "o")), "cannot read URDF")


def test_defect_13_huge_masses_are_refused_without_warnings(paper_data):
    data, source = paper_data
    data["master"]["masses_kg"] = [1e200, 1.0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sc = None
        try:
            sc = parse_scenario(data, source)
        except ScenarioError as err:
            assert "master" in str(err)
        if sc is not None:
            with pytest.raises(ScenarioError, match="controllers.wdob: its parameters are not finite"):
                sc.controller("wdob")


def test_result_files_are_written_atomically(paper, tmp_path, monkeypatch):
    """A write that fails half-way leaves the previous trajectory whole and no temporary file."""
    from dataclasses import replace

    from bilateral.sim.engine import simulate
    from bilateral.sim.result import Result
    res = simulate(paper.system, paper.controller("baseline"), replace(paper.options, duration_s=0.05))
    res.save(tmp_path / "r")
    before = (tmp_path / "r" / "trajectory.csv").read_text()

    def half_then_fail(path, table, **kw):
        with open(path, "w") as fh:
            fh.write("t,q_m_1\n0.0,")
        raise OSError("disk full")
    monkeypatch.setattr("bilateral.sim.result.np.savetxt", half_then_fail)
    with pytest.raises(OSError, match="disk full"):
        res.save(tmp_path / "r")
    assert (tmp_path / "r" / "trajectory.csv").read_text() == before
    assert sorted(p.name for p in (tmp_path / "r").iterdir()) == ["result.json", "trajectory.csv"]
    assert Result.load(tmp_path / "r").t.size == res.t.size


def test_fuzz_a_thousand_mutations_each_accepted_or_refused_with_one_line():
    res = fuzz_scenarios.campaign(1000, 8, seed=20261216, names=["paper", "device3d", "redundant"]
                                  if _have("pinocchio") else ["paper"], timeout=120, out=io.StringIO())
    assert not res["bad"], "\n".join(map(str, res["bad"][:10]))
    assert res["cases"]["accepted"] > 100 and res["cases"]["refused"] > 300
    assert not res["run_bad"], res["run_bad"]
    assert sum(res["runs"].values()) == 8


def _have(module):
    try:
        __import__(module)
        return True
    except ImportError:
        return False


@pytest.mark.parametrize("engine", ["python", "generated"])
def test_an_adaptive_run_that_cannot_go_on_stops_with_its_cause(paper, engine):
    """Nothing hangs on an adaptive run either: a tolerance float64 cannot meet collapses the step size, and the
    steps tried are bounded by max_steps; both stop the run with the time and the cause."""
    from dataclasses import replace

    from bilateral.sim.engine import simulate
    if engine == "generated":
        pytest.importorskip("numba")
    ctl = paper.controller("baseline")
    base = replace(paper.options, duration_s=0.2, integrator="dopri5")
    res = simulate(paper.system, ctl, replace(base, rtol=1e-300, atol=1e-300), engine=engine)
    assert res.metadata["stop_code"] == "STEP_SIZE" and "step size collapsed" in res.stop_reason
    # max_step_s 0.05 s admits max_steps = 30 beforehand (4 steps at least); rtol 1e-8 needs many more
    res = simulate(paper.system, ctl, replace(base, max_step_s=0.05, rtol=1e-8, max_steps=30), engine=engine)
    assert res.metadata["stop_code"] == "WORK" and "more than max_steps = 30 steps" in res.stop_reason
    assert 0.0 < res.metadata["stop_time_s"] < 0.2


def test_a_misspelt_key_of_a_uniform_draw_is_refused(tmp_path):
    one_line_error(cli("sweep", "paper", "--out", str(tmp_path / "s"), "--monte-carlo", "3",
                       "--vary", "master.mass_kg=uniform(1,2)"), "unknown key master.mass_kg")


def dying_chunk(args):
    """A chunk function whose worker dies on the last chunk, after the others (as a crash in compiled code)."""
    from bilateral.studies import sweep
    if args[3][0] >= 4:
        time.sleep(1.0)
        os._exit(9)
    return sweep.run_chunk_of_the_package(args)


def test_a_worker_that_dies_ends_the_sweep_with_one_line_keeping_chunks(tmp_path, monkeypatch):
    from bilateral.studies import sweep
    monkeypatch.setattr(sweep, "run_chunk_of_the_package", sweep.run_chunk, raising=False)
    monkeypatch.setattr(sweep, "run_chunk", dying_chunk)      # forked workers inherit the patched module
    spec = sweep.SweepSpec(_short_scenario(tmp_path, 0.2), ("baseline",), (), 6, 1,
                           (sweep.parse_vary("master.masses_kg=scale(0.9,1.1)"),), chunk_size=2)
    t0 = time.perf_counter()
    with pytest.raises(sweep.SweepError, match="a worker process died while running chunk 2"):
        sweep.run_sweep(spec, tmp_path / "dies", workers=2, figures=False)
    assert time.perf_counter() - t0 < 60
    kept = sorted(p.name for p in (tmp_path / "dies" / "chunks").iterdir())
    assert kept == ["chunk_00000.csv", "chunk_00001.csv"]             # what finished is kept


def test_a_plain_interruption_says_interrupted(monkeypatch, capsys):
    from bilateral import cli as cli_module

    def interrupted(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(cli_module, "load_scenario", interrupted)
    assert cli_module.main(["run", "paper", "--no-figures"]) == 130
    assert "bilateral: interrupted" in capsys.readouterr().err


def test_ctrl_c_during_a_study_keeps_the_runs_done(monkeypatch, tmp_path, capsys):
    """``bilateral study``: Ctrl-C after two runs; their rows are in study.csv and the message says so (exit 130)."""
    import csv

    from bilateral import cli as cli_module
    from bilateral.studies import effects
    calls = []

    def run_one(task):
        calls.append(task)
        if len(calls) == 3:
            raise KeyboardInterrupt
        scenario, panel, value, name, _ = task
        return {"panel": panel, "value": value, "controller": name, "status": "stable", "stop_time_s": "",
                "e_P_last_rms_m": 1e-3, "e_F_last_rms_N": 0.1, "plant": "project", "reason": ""}
    monkeypatch.setattr(effects, "_run_one", run_one)
    assert cli_module.main(["study", "rate", "--processes", "1", "--out", str(tmp_path)]) == 130
    err = capsys.readouterr().err
    assert "interrupted: 2 of the study's" in err and "study.csv" in err
    with open(tmp_path / "study.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["value"], r["controller"]) for r in rows] == [(str(t[2]), t[3]) for t in calls[:2]]
    assert all(r["study"] == "rate" for r in rows)
