"""The plant is a layer: ``simulation.plant`` is honoured by every entry point, or refused by every one in one line.

Without MuJoCo (simulated here by hiding the module from a subprocess), ``run``, ``sweep``, ``study`` and
``teleop`` of ``paper-mujoco-wall`` stop before their first run with one line and exit status 2, as does the
Python API. With MuJoCo, their runs ran on MuJoCo, as their results say.
"""

import csv
import json
import subprocess
import sys

import pytest

from bilateral.sim.engine import simulate
from bilateral.sim.plants import PlantError
from bilateral.studies.scenario import load_scenario

HIDE = "import sys; sys.modules['mujoco'] = None; from bilateral.cli import main; sys.exit(main(sys.argv[1:]))"


def _cli(args, cwd, hide=False):
    cmd = [sys.executable, "-c", HIDE] if hide else [sys.executable, "-m", "bilateral.cli"]
    return subprocess.run(cmd + args, cwd=cwd, capture_output=True, text=True, timeout=600)


@pytest.mark.parametrize("args", [
    ["run", "paper-mujoco-wall", "--no-figures"],
    ["sweep", "paper-mujoco-wall", "--set", "controllers.proposed.k_F=1,2", "--controller", "proposed",
     "--no-figures"],
    ["study", "delay", "--scenario", "paper-mujoco-wall"],
    ["teleop", "paper-mujoco-wall", "--transport", "inprocess", "--duration", "0.1"],
], ids=["run", "sweep", "study", "teleop"])
def test_without_mujoco_every_entry_point_refuses_the_mujoco_plant_in_one_line(tmp_path, args):
    p = _cli(args + ["--out", str(tmp_path / "out")], tmp_path, hide=True)
    assert p.returncode == 2, p.stderr[-2000:]
    lines = [x for x in p.stderr.splitlines() if x.strip()]
    assert lines and lines[-1].startswith("bilateral: error:") and "MuJoCo" in lines[-1], p.stderr[-2000:]
    assert "Traceback" not in p.stderr
    assert not list((tmp_path / "out").rglob("trajectory.csv"))           # nothing ran on another plant


def test_without_mujoco_the_api_refuses_the_mujoco_plant(monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco", None)
    sc = load_scenario("paper-mujoco-wall")
    with pytest.raises(PlantError, match=r"needs MuJoCo: pip install \"bilateral\[mujoco\]\""):
        simulate(sc.system, sc.controller("proposed"), sc.options)


def test_with_mujoco_sweep_study_and_run_ran_on_mujoco(tmp_path):
    pytest.importorskip("mujoco", reason="the MuJoCo plant needs the optional extra: pip install 'bilateral[mujoco]'")
    from bilateral.studies.scenario import read_scenario_data
    text = open(read_scenario_data("paper-mujoco-wall")[1]).read()
    short = tmp_path / "wall.toml"                     # the shipped scenario, 0.3 s long, one phase
    short.write_text(text[:text.index("[[phases]]")].replace("duration_s = 6.0", "duration_s = 0.3")
                     + text[text.index("[mujoco]"):])
    p = _cli(["sweep", str(short), "--set", "controllers.proposed.k_F=10,20", "--controller", "proposed",
              "--no-figures", "--workers", "1", "--out", "sw"], tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    rows = list(csv.DictReader(open(tmp_path / "sw" / "runs.csv")))
    assert len(rows) == 2 and {r["plant"] for r in rows} == {"mujoco"} and {r["status"] for r in rows} == {"completed"}
    sc = load_scenario(str(short))
    res = simulate(sc.system, sc.controller("proposed"), sc.options, plant_settings=sc.plant_settings)
    assert res.metadata["plant"] == "mujoco" and res.completed
    assert abs(res["f_e"][:, 0]).max() > 0.5 and (res["f_e"][:, 1] == 0).all()     # the wall pushes along x only
    p = _cli(["run", "paper-mujoco-wall", "--controller", "baseline", "--no-figures", "--out", "run"], tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    meta = json.loads((tmp_path / "run" / "baseline" / "result.json").read_text())["metadata"]
    assert meta["plant"] == "mujoco" and meta["status"] == "completed"
