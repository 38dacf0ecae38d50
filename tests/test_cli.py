"""The command line end to end."""

import json
import subprocess
import sys

import pytest

from bilateral.cli import main

SHORT = """
name = "short"
[simulation]
duration_s = 0.3
[master]
masses_kg = [2.0, 1.0]
lengths_m = [1.0, 1.0]
initial_joint_angles_deg = [60.0, -60.0]
[slave]
masses_kg = [4.6, 2.3]
lengths_m = [1.0, 1.0]
initial_joint_angles_deg = [60.0, -55.0]
[operator]
damping_Ns_m = 120.0
stiffness_N_m = 1500.0
[[operator.exogenous_force]]
kind = "constant"
value = [5.0, 0.0]
[environment]
damping_Ns_m = 50.0
stiffness_N_m = 1000.0
[[phases]]
name = "all"
start_s = 0.0
end_s = 0.3
"""


def test_run_writes_trajectories_metrics_and_figures(tmp_path, capsys):
    sc = tmp_path / "short.toml"
    sc.write_text(SHORT)
    out = tmp_path / "out"
    assert main(["run", str(sc), "--out", str(out), "--controller", "proposed", "--controller", "wdob"]) == 0
    for name in ("proposed", "wdob"):
        lines = (out / name / "trajectory.csv").read_text().splitlines()
        assert lines[0].startswith("t,q_m_1,q_m_2") and len(lines) == 302
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["controllers"]) == {"proposed", "wdob"}
    assert metrics["controllers"]["proposed"]["phases"]["all"]["e_P_rms"] > 0
    assert (out / "fig5_positions.png").stat().st_size > 10_000
    text = capsys.readouterr().out
    assert "phase all" in text and "proposed" in text


def test_sampled_override(tmp_path):
    sc = tmp_path / "short.toml"
    sc.write_text(SHORT)
    out = tmp_path / "s"
    assert main(["run", str(sc), "--out", str(out), "--controller", "mdob", "--rate-hz", "200",
                 "--no-figures"]) == 0
    meta = json.loads((out / "mdob" / "result.json").read_text())["metadata"]
    assert meta["mode"] == "sampled" and meta["rate_hz"] == 200.0
    assert len((out / "mdob" / "trajectory.csv").read_text().splitlines()) == 62


@pytest.mark.parametrize("content, message", [
    (SHORT.replace("masses_kg = [4.6, 2.3]", "masses_kg = [4.6, -2.3]"), "slave.masses_kg[1] must be > 0"),
    (SHORT.replace("[simulation]", "[simulation]\nsolver = 'rk45'"), "unknown key simulation.solver"),
])
def test_bad_scenario_is_one_line_without_traceback(tmp_path, content, message):
    sc = tmp_path / "bad.toml"
    sc.write_text(content)
    p = subprocess.run([sys.executable, "-m", "bilateral.cli", "run", str(sc), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True)
    assert p.returncode == 2
    assert message in p.stderr and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1


def test_reproduce_with_literal_anchor_reports_the_singularity(tmp_path):
    out = tmp_path / "origin"
    p = subprocess.run([sys.executable, "-m", "bilateral.cli", "reproduce", "--anchor", "origin", "--out", str(out),
                        "--no-figures"], capture_output=True, text=True)
    assert p.returncode == 1
    assert "Traceback" not in p.stderr
    assert p.stderr.count("stopped early") == 4 and "Jacobian near-singular" in p.stderr
    for name in ("proposed", "mdob", "wdob", "baseline"):
        assert (out / name / "trajectory.csv").exists()      # what was computed is kept
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["controllers"]["mdob"]["status"] == "stopped"


def test_scenarios_lists_and_prints(capsys):
    assert main(["scenarios"]) == 0
    assert "paper" in capsys.readouterr().out
    assert main(["scenarios", "paper"]) == 0
    assert "[controllers.proposed]" in capsys.readouterr().out


def test_run_device3d_writes_three_axis_figures(tmp_path):
    pytest.importorskip("pinocchio", reason='needs the optional extra: pip install "bilateral[pinocchio]"')
    from importlib import resources
    src = resources.files("bilateral.studies").joinpath("scenarios", "device3d.toml").read_text()
    short = tmp_path / "d.toml"      # 0.3 s, without the phases (which end later)
    short.write_text(src.replace("duration_s = 4.5", "duration_s = 0.3").split("[[phases]]")[0])
    out = tmp_path / "dev"
    assert main(["run", str(short), "--out", str(out), "--controller", "proposed", "--controller", "baseline"]) == 0
    header = (out / "proposed" / "trajectory.csv").read_text().splitlines()[0]
    assert "x_m_3" in header and "tau_s_3" in header
    assert (out / "fig6_trajectories.png").stat().st_size > 10_000
