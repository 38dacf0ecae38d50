"""`bilateral sweep`: grids, Monte Carlo, resumption, local and distributed runs agree."""

import csv
import subprocess
import sys
from importlib import resources

import pytest

from bilateral.studies.sweep import SweepError, SweepSpec, parse_set, parse_vary, run_sweep


@pytest.fixture
def short(tmp_path):
    """The paper scenario cut to 0.4 s with one phase."""
    src = resources.files("bilateral.studies").joinpath("scenarios", "paper.toml").read_text()
    text = src.replace("duration_s = 6.0", "duration_s = 0.4").split("[[phases]]")[0]
    text += '[[phases]]\nname = "all"\nstart_s = 0.0\nend_s = 0.4\n'
    p = tmp_path / "short.toml"
    p.write_text(text)
    return str(p)


def mc_spec(path, chunk=3, n=8):
    return SweepSpec(path, ("proposed", "wdob"), (parse_set("system.beta=0.5,1.0"),), n, 11,
                     (parse_vary("master.masses_kg=scale(0.8,1.2)"),
                      parse_vary("master.disturbance[1].amplitude=scale(0.5,1.5)"),
                      parse_vary("slave.initial_joint_angles_deg=offset(-5,5)")), chunk)


def read(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_grid_sweep_table_and_figures(short, tmp_path):
    spec = SweepSpec(short, ("proposed", "mdob"), (parse_set("system.beta=0.25,0.5,1.0"),
                                                    parse_set("controllers.proposed.k_F=10,20")), chunk_size=2)
    out = run_sweep(spec, tmp_path / "grid", workers=2)
    rows = read(out.table)
    assert len(rows) == 3 * 2 * 2
    assert {r["system.beta"] for r in rows} == {"0.25", "0.5", "1.0"}
    assert all(r["status"] == "completed" and float(r["all.e_P_rms"]) > 0 for r in rows)
    names = sorted(p.name for p in out.figures)
    assert names == ["sweep_distributions.png", "sweep_vs_controllers_proposed_k_F.png", "sweep_vs_system_beta.png"]
    # a different gain really changes the proposed controller's run, not the MDOB's
    by = {(r["controller"], r["system.beta"], r["controllers.proposed.k_F"]): float(r["all.e_F_rms"]) for r in rows}
    assert by[("proposed", "0.5", "10")] != by[("proposed", "0.5", "20")]          # (whole numbers as written)
    assert by[("mdob", "0.5", "10")] == by[("mdob", "0.5", "20")]


def test_monte_carlo_is_reproducible_and_independent_of_chunking(short, tmp_path):
    a = read(run_sweep(mc_spec(short, chunk=3), tmp_path / "a", workers=2, figures=False).table)
    b = read(run_sweep(mc_spec(short, chunk=16), tmp_path / "b", workers=1, figures=False).table)
    assert len(a) == 2 * 8 * 2 and a == b
    masses = {r["master.masses_kg[0]"] for r in a}
    assert len(masses) == 8 and all(1.6 <= float(m) <= 2.4 for m in masses)
    q = [float(r["slave.initial_joint_angles_deg[1]"]) for r in a]
    assert all(-60 <= v <= -50 for v in q)


def test_interrupted_sweep_resumes_and_loses_nothing(short, tmp_path):
    out_dir = tmp_path / "r"
    full = run_sweep(mc_spec(short), out_dir, workers=1, figures=False)
    before = read(full.table)
    chunks = sorted((out_dir / "chunks").glob("chunk_*.csv"))
    assert len(chunks) == 6
    chunks[2].unlink()
    chunks[5].unlink()                              # as if the sweep had stopped before these
    again = run_sweep(mc_spec(short), out_dir, workers=1, figures=False)
    assert (again.resumed_chunks, again.ran_chunks) == (4, 2)
    assert read(again.table) == before


def test_a_different_sweep_in_the_same_directory_is_refused(short, tmp_path):
    run_sweep(mc_spec(short, n=2), tmp_path / "x", workers=1, figures=False)
    with pytest.raises(SweepError, match="holds a different sweep"):
        run_sweep(mc_spec(short, n=3), tmp_path / "x", workers=1, figures=False)


@pytest.mark.parametrize("args, message", [
    (["--set", "system.gamma=1,2"], "unknown key system.gamma"),
    (["--monte-carlo", "2", "--vary", "system.delta=scale(0.5,2)"], "no value at 'system.delta'"),
    (["--monte-carlo", "3", "--vary", "master.masses_kg=lognormal(0,1)"], "unknown distribution 'lognormal'"),
    (["--monte-carlo", "3"], "--monte-carlo needs at least one --vary"),
    (["--set", "slave.masses_kg[1]=-1"], "slave.masses_kg[1] must be > 0"),
])
def test_bad_sweeps_are_one_line_errors(short, tmp_path, args, message):
    p = subprocess.run([sys.executable, "-m", "bilateral.cli", "sweep", short, "--out", str(tmp_path / "e"), *args],
                       capture_output=True, text=True)
    assert p.returncode == 2
    assert message in p.stderr and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1


def test_dask_cluster_gives_the_local_result(short, tmp_path):
    distributed = pytest.importorskip("dask.distributed", reason='needs the optional extra: pip install "bilateral[cluster]"')
    local = read(run_sweep(mc_spec(short), tmp_path / "local", workers=1, figures=False).table)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl:
        with distributed.Client(cl) as client:
            remote = read(run_sweep(mc_spec(short), tmp_path / "dask", client=client, figures=False).table)
    assert remote == local


def test_an_invalid_draw_is_recorded_not_fatal(short, tmp_path):
    spec = SweepSpec(short, ("baseline",), (), 6, 3, (parse_vary("slave.masses_kg[1]=normal(0.5,2.0)"),), 2)
    rows = read(run_sweep(spec, tmp_path / "inv", workers=1, figures=False).table)
    assert len(rows) == 6
    bad = [r for r in rows if r["status"] == "invalid"]
    good = [r for r in rows if r["status"] == "completed"]
    assert bad and good, [r["slave.masses_kg[1]"] for r in rows]
    assert all("slave.masses_kg[1] must be > 0" in r["stop_reason"] for r in bad)


def test_a_sweep_and_a_study_table_as_mat_read_back_as_the_csv(tmp_path):
    """``table_formats``: the runs' table as MATLAB columns (numbers as vectors with NaN for a blank, text as
    cells) and as Parquet, equal to the CSV."""
    import csv as _csv
    import importlib.util

    import numpy as np
    from scipy.io import loadmat

    from bilateral.studies.records import table_formats
    table = tmp_path / "study.csv"
    with open(table, "w", newline="") as fh:
        w = _csv.writer(fh)
        w.writerow(["controller", "value", "e_P_last_rms_m", "reason"])
        w.writerow(["proposed", 10, 1.5e-3, ""])
        w.writerow(["mdob", 20, "", "t = 1.2 s: runaway"])
    formats = ("mat", "parquet") if importlib.util.find_spec("pyarrow") else ("mat",)
    paths = table_formats(table, formats)
    m = loadmat(tmp_path / "study.mat")
    assert np.array_equal(m["value"].ravel(), [10.0, 20.0])
    assert m["e_P_last_rms_m"].ravel()[0] == 1.5e-3 and np.isnan(m["e_P_last_rms_m"].ravel()[1])
    assert [str(c[0]) for c in m["controller"].ravel()] == ["proposed", "mdob"]
    if "parquet" in formats:
        import pyarrow.parquet as pq
        t = pq.read_table(tmp_path / "study.parquet")
        assert t.column("value").to_pylist() == [10, 20] and t.column("e_P_last_rms_m").to_pylist()[1] is None
    assert len(paths) == len(formats)
