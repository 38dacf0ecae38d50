"""The package as a user gets it: built as a wheel, installed (not editable) into a fresh virtual environment.

Every shipped scenario runs from that installation (its scenario files and
URDF models must be inside the wheel), and ``bilateral run device3d`` works
from the command line. The environment sees this interpreter's packages
(``--system-site-packages``), so nothing is downloaded but the build backend.
"""

import subprocess
import sys
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = """
import bilateral, dataclasses, sys
from bilateral.studies.scenario import load_scenario, shipped_scenarios
assert bilateral.__file__.startswith(sys.prefix), bilateral.__file__
names = shipped_scenarios()
assert {"paper", "device3d", "redundant"} <= set(names), names
for name in names:
    sc = load_scenario(name)
    options = dataclasses.replace(sc.options, duration_s=0.05)
    for ctl in sc.run:
        res = bilateral.simulate(sc.system, sc.controller(ctl), options)
        assert res.completed, (name, ctl, res.stop_reason)
        print(name, ctl, res.metadata["engine"])
"""


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    d = tmp_path_factory.mktemp("wheel")
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", str(ROOT), "-w", str(d)],
                           capture_output=True, text=True)
    assert build.returncode == 0, build.stderr[-2000:]
    wheel = next(d.glob("bilateral-*.whl"))
    env_dir = d / "venv"
    venv.create(env_dir, system_site_packages=True, with_pip=False)
    python = env_dir / "bin" / "python"
    inst = subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "-q", "--no-deps",
                           "--no-index", str(wheel)], capture_output=True, text=True)
    assert inst.returncode == 0, inst.stderr[-2000:]
    return env_dir, d


def test_every_shipped_scenario_runs_from_the_wheel(installed):
    pytest.importorskip("pinocchio", reason="device3d and redundant need the URDF robots")
    env_dir, d = installed
    run = subprocess.run([str(env_dir / "bin" / "python"), "-c", SCRIPT], cwd=d, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr[-3000:]
    assert "device3d proposed" in run.stdout and "redundant baseline" in run.stdout


def test_the_command_line_runs_device3d_from_the_wheel(installed):
    pytest.importorskip("pinocchio", reason="device3d needs the URDF robots")
    env_dir, d = installed
    run = subprocess.run([str(env_dir / "bin" / "bilateral"), "run", "device3d", "--no-figures", "--out", "out"],
                         cwd=d, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr[-3000:]
    assert (d / "out" / "metrics.json").exists() and (d / "out" / "proposed" / "trajectory.csv").exists()
