"""``bilateral teleop-merge DIR``: the two-shell form's two site logs merged into the same outputs as a simulated
run (trajectory, metrics.json, figures); logs of different runs refused in one line."""

import json
import shutil

import numpy as np
import pytest

from bilateral import cli
from bilateral.realtime.lockstep import run_lockstep
from bilateral.sim.result import Result
from bilateral.studies.scenario import load_scenario


def logs(out, controller="proposed", ticks=201, **over):
    sc = load_scenario("paper", {"simulation.mode": "sampled", **over})
    res, _ = run_lockstep(sc, controller, ticks=ticks, out_dir=out, compiled=False)
    return res


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    return out, logs(out)


def test_the_merge_of_a_runs_logs_is_the_run_with_its_metrics_and_figures(run_dir, tmp_path, capsys):
    src, res = run_dir
    out = tmp_path / "merge"
    shutil.copytree(src, out)
    assert cli.main(["teleop-merge", str(out)]) == 0
    text = capsys.readouterr().out
    assert "merged the site logs: 201 ticks, completed" in text and "metrics.json and" in text
    merged = Result.load(out / "proposed")
    assert np.array_equal(merged["q_s"], res["q_s"]) and np.array_equal(merged["tau_m"], res["tau_m"])
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["scenario"] == "paper" and doc["controllers"]["proposed"]["status"] == "completed"
    assert doc["controllers"]["proposed"]["phases"]["disturbance-free"]["e_P_rms"] > 0
    assert doc["teleop"]["proposed"]["ticks"] == 201
    assert list(out.glob("*.png"))


def test_a_scenario_changed_by_set_is_merged_with_its_changes(tmp_path, capsys):
    """The logs carry the scenario they ran (its data, with every --set): the merge needs no flag to rebuild it."""
    logs(tmp_path, ticks=101, **{"operator.stiffness_N_m": 900.0})
    assert cli.main(["teleop-merge", str(tmp_path), "--no-figures"]) == 0
    merged = Result.load(tmp_path / "proposed")
    ref = logs(tmp_path / "again", ticks=101, **{"operator.stiffness_N_m": 900.0})
    assert np.array_equal(merged["f_h"], ref["f_h"])


def test_logs_of_different_runs_are_refused_in_one_line(run_dir, tmp_path, capsys):
    src, _ = run_dir
    other = tmp_path / "other"
    logs(other, ticks=101)                       # another run's slave log in the same folder
    out = tmp_path / "mixed"
    out.mkdir()
    for f in ("master.log", "master.events.jsonl"):
        shutil.copy(src / f, out / f)
    for f in ("slave.log", "slave.events.jsonl"):
        shutil.copy(other / f, out / f)
    assert cli.main(["teleop-merge", str(out), "--no-figures"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "different runs: ticks 201 at the master, 101 at the slave" in err
    assert not (out / "proposed").exists()


def test_logs_of_two_sealed_runs_alike_are_told_apart_by_their_session(run_dir, tmp_path, capsys):
    src, _ = run_dir
    out = tmp_path / "sessions"
    shutil.copytree(src, out)
    for site, sid in (("master", "1111aaaa2222bbbb"), ("slave", "3333cccc4444dddd")):
        with open(out / f"{site}.events.jsonl", "a") as fh:
            fh.write(json.dumps({"site": site, "session": sid, "clock_s": 0.0}) + "\n")
    assert cli.main(["teleop-merge", str(out), "--no-figures"]) == 2
    err = capsys.readouterr().err
    assert "the master's session 1111aaaa2222bbbb, the slave's 3333cccc4444dddd" in err


@pytest.mark.parametrize("damage, says", [
    ("missing", "no site log"),
    ("empty", "the site logs share no tick"),
    ("garbage", "cannot merge"),
])
def test_a_missing_empty_or_garbage_log_is_one_line_and_nothing_is_written(run_dir, tmp_path, capsys, damage, says):
    src, _ = run_dir
    out = tmp_path / damage
    shutil.copytree(src, out)
    if damage == "missing":
        (out / "slave.log").unlink()
    elif damage == "empty":                       # the header only: a site that stopped before tick 0
        head = (out / "slave.log").read_bytes().split(b"\n", 1)[0]
        (out / "slave.log").write_bytes(head + b"\n")
    else:
        (out / "slave.log").write_bytes(b"\x00\x01 not a log")
    assert cli.main(["teleop-merge", str(out), "--no-figures"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and says in err and "Traceback" not in err
    assert not (out / "metrics.json").exists()
