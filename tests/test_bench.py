"""The benchmark suite (bilateral.studies.bench): its cases are what they say, its metrics are right on runs whose
answer is known, its table does not depend on the worker count, its hidden variants are reproducible."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from bilateral.studies.bench import (
    CASES,
    NETWORKS_MS,
    VERSION,
    Task,
    energy_generated,
    human_arm_overrides,
    network_overrides,
    rank_key,
    rankings,
    run_bench,
    run_task,
    tasks_of,
    variant_overrides,
)
from bilateral.studies.scenario import load_scenario


def test_the_suite_is_what_its_version_says():
    assert VERSION == "bench-v1"
    assert set(CASES) == {"free-motion", "contact", "stiff-wall", "soft-wall", "human-arm", "device3d", "redundant"}
    assert NETWORKS_MS == (0.0, 10.0, 50.0, 100.0, 200.0, 500.0)
    for case in CASES.values():                     # every case is a valid scenario at every network profile
        for d in (0.0, 500.0):
            sc = load_scenario(case.scenario, {**case.keys(), **network_overrides(d)})
            assert sc.options.mode == "sampled" and sc.options.duration_s == 4.0
            placement = "none" if sc.realism is None else sc.realism.network.placement
            assert placement == ("none" if d == 0 else "master")
    free = load_scenario("paper", CASES["free-motion"].keys()).system.environment
    assert free.stiffness_N_m == 0 and free.damping_Ns_m == 0
    walls = [load_scenario("paper-mujoco-wall", CASES[c].keys()) for c in ("stiff-wall", "soft-wall")]
    assert [w.options.plant for w in walls] == ["mujoco", "mujoco"]
    assert walls[0].system.environment.stiffness_N_m == 100 * walls[1].system.environment.stiffness_N_m


def test_the_human_arm_pulls_the_hand_along_the_circle_it_intends():
    """f_h^r = K (x_d − x⁰) + B ẋ_d: at a hand that stays at x⁰ the operator force of (3) is K (x_d − x⁰) + B ẋ_d
    for the circle x_d = x⁰ + r (cos ωt − 1, sin ωt)."""
    K, B, r, f = 400.0, 20.0, 0.1, 0.5
    sc = load_scenario("paper", {**CASES["human-arm"].keys(), **human_arm_overrides(K, B, r, f)})
    w = 2 * math.pi * f
    for t in np.linspace(0.0, 3.0, 13):
        xd = r * np.array([math.cos(w * t) - 1.0, math.sin(w * t)])
        vd = r * w * np.array([-math.sin(w * t), math.cos(w * t)])
        assert np.allclose(sc.system.operator.exogenous_force.value(t), K * xd + B * vd, atol=1e-9)
    assert sc.system.operator.stiffness_N_m == K and sc.system.operator.damping_Ns_m == B


def test_free_motion_has_no_environment_force_and_its_metrics_are_finite():
    row, _ = run_task(Task("free-motion", 0.0, "proposed", 0, tuple(CASES["free-motion"].keys().items())))
    assert row["status"] == "stable" and row["plant"] == "project"
    assert row["impedance_error"] == ""                 # nothing to feel in free motion
    assert 0 < row["e_P_rms_m"] < 1e-3 and 0 < row["e_F_rms_N"] < 5
    assert row["score"] == pytest.approx(math.sqrt(row["e_P_rms_m"] * row["e_F_rms_N"]))


def test_a_delay_beyond_the_margin_is_an_unstable_run_with_its_time_and_cause():
    keys = {**CASES["contact"].keys(), **network_overrides(50.0)}
    row, _ = run_task(Task("contact", 50.0, "proposed", 0, tuple(keys.items())))
    assert row["status"] == "unstable" and 0 < row["stop_time_s"] < 4.0 and row["cause"]
    assert row["e_P_rms_m"] == "" and rank_key(row)[0] == 1


def test_energy_generated_is_the_peak_of_the_ports_outflow():
    """On a synthetic run: the robot delivers 1 J through its contact, then absorbs 3 J: the peak outflow is 1 J."""
    from bilateral.sim.result import Result
    t = np.linspace(0, 2, 5)
    x = np.array([[0.0, 0], [1, 0], [1, 0], [0, 0], [0, 0]])
    f = np.array([[1.0, 0], [1, 0], [0, 0], [3, 0], [3, 0]])       # σ ẋ·f: +1 J, then −3 J (paper sign σ = 1)
    z = np.zeros((5, 2))
    res = Result(t, {"q_m": z, "q_s": z, "tau_m": z, "tau_s": z, "x_m": x, "x_s": z, "f_h": f, "f_e": z},
                 scenario={"system": {"contact_sign": "paper"}}, metadata={"mode": "sampled"})
    assert energy_generated(res) == pytest.approx(1.0)


def test_rankings_put_stable_runs_first_and_share_ties():
    rows = [{"variant": 0, "case": "c", "network_ms": 0.0, "controller": n, "status": s, "score": sc, "stop_time_s": st}
            for n, s, sc, st in (("a", "stable", 0.2, ""), ("b", "stable", 0.1, ""), ("c", "unstable", "", 1.0),
                                 ("d", "unstable", "", 2.0), ("e", "stable", 0.1, ""))]
    assert rankings(rows)[(0, "c", 0.0)] == {"b": 1, "e": 1, "a": 3, "d": 4, "c": 5}


def test_hidden_variants_are_drawn_from_the_seed_alone():
    a = variant_overrides(CASES["device3d"], 2, 7)
    assert a == variant_overrides(CASES["device3d"], 2, 7)
    assert a != variant_overrides(CASES["device3d"], 2, 8) and a != variant_overrides(CASES["device3d"], 3, 7)
    keys, scale = a
    assert "master.mass_scale" in keys and 0.7 <= scale <= 1.3         # a URDF arm: its mass scale
    keys, _ = variant_overrides(CASES["contact"], 1, 7)
    assert len(keys["slave.masses_kg"]) == 2                              # a planar arm: its masses
    # the same variant in a subset of the suite as in the whole
    sub = tasks_of(["device3d"], [100.0], ["pp"], variants=2, seed=7)
    full = tasks_of(list(CASES), NETWORKS_MS, ["pp", "proposed"], variants=2, seed=7)
    key = [(t.case, t.network_ms, t.controller, t.variant, repr(t.overrides)) for t in (sub, full)[0]]
    assert set(key) <= {(t.case, t.network_ms, t.controller, t.variant, repr(t.overrides)) for t in full}


def test_the_table_is_the_same_for_one_worker_and_two(tmp_path):
    kw = dict(cases=["contact"], networks=[0.0, 10.0], controllers=["proposed", "pp-tdpa", "wave"],
              variants=1, seed=3, zwidth=True, figures=False)
    one = run_bench(tmp_path / "one", workers=1, **kw)
    two = run_bench(tmp_path / "two", workers=2, **kw)
    assert (tmp_path / "one" / "bench.csv").read_bytes() == (tmp_path / "two" / "bench.csv").read_bytes()
    assert (tmp_path / "one" / "bench.md").read_text() == (tmp_path / "two" / "bench.md").read_text()
    assert one.ranking == two.ranking and len(one.rows) == 12
    meta = json.loads((tmp_path / "two" / "bench.json").read_text())
    assert meta["version"] == VERSION and meta["workers"] == 2 and meta["runs"] == 12
    # the Z-width column: a centralised law loses stiff environments with the delay, a passive one keeps them
    z = {(r["controller"], r["network_ms"]): r["max_stiffness_N_m"] for r in one.rows if r["variant"] == 0
         and r["case"] == "contact"}
    assert z[("pp-tdpa", 0.0)] == z[("pp-tdpa", 10.0)] and float(z[("proposed", 0.0)]) > float(z[("proposed", 10.0)])


def test_bench_on_the_command_line_and_its_errors(tmp_path):
    def bench(*args):
        return subprocess.run([sys.executable, "-m", "bilateral.cli", "bench", "--out", str(tmp_path / "b"), *args],
                              capture_output=True, text=True, timeout=300)
    p = bench("--case", "contact", "--network", "0", "--controller", "baseline", "--no-zwidth", "--format", "mat")
    assert p.returncode == 0, p.stderr
    assert "bench-v1: 1 runs" in p.stdout and (tmp_path / "b" / "bench.png").exists()
    from scipy.io import loadmat
    assert loadmat(tmp_path / "b" / "bench.mat")["controller"].size == 1
    for args, says in ((["--case", "nowhere"], "invalid choice: 'nowhere'"),
                       (["--network", "30"], "unknown network profile (one-way ms) 30.0 in --network"),
                       (["--variants", "-1"], "--variants must be ≥ 0"),
                       (["--workers", "0"], "--workers must be ≥ 1")):
        p = bench(*args)
        assert p.returncode == 2 and "Traceback" not in p.stderr and says in p.stderr, (args, p.stderr)


def test_a_dask_cluster_gives_the_local_table(tmp_path):
    distributed = pytest.importorskip("dask.distributed", reason='needs the optional extra: pip install "bilateral[cluster]"')
    kw = dict(cases=["contact"], networks=[0.0, 100.0], controllers=["baseline", "pp"], zwidth=False, figures=False)
    run_bench(tmp_path / "local", workers=1, **kw)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl:
        with distributed.Client(cl) as client:
            out = run_bench(tmp_path / "dask", client=client, **kw)
    assert (tmp_path / "local" / "bench.csv").read_bytes() == (tmp_path / "dask" / "bench.csv").read_bytes()
    assert json.loads((tmp_path / "dask" / "bench.json").read_text())["workers"] == "dask" and len(out.rows) == 4
