"""The simulator on the paper scenario: analytic error dynamics, convergence, modes, stops."""

import copy
import importlib.util

import numpy as np
import pytest

from bilateral.sim.engine import simulate
from bilateral.sim.options import SimulationOptions
from bilateral.sim.result import Result
from bilateral.studies.scenario import load_scenario, parse_scenario, read_scenario_data


def scenario_with(**overrides):
    data, src = read_scenario_data("paper")
    data = copy.deepcopy(data)
    for key, value in overrides.items():
        d = data
        *parents, last = key.split("__")
        for p in parents:
            d = d[p]
        d[last] = value
    return parse_scenario(data, src)


@pytest.mark.parametrize("name", ["proposed", "baseline"])
def test_disturbance_free_errors_follow_the_analytic_solution(paper_study, name):
    """On [0, 2): e_F(t) = e_F(0) e^{−k_F t}, e_P(t) = e_P(0)(1 + 20 t) e^{−20 t} (k_PD = 40, k_PP = 400)."""
    res = paper_study.results[name]
    sel = res.t < 2.0
    t = res.t[sel][:, None]
    e_P, e_F = res["e_P"][sel], res["e_F"][sel]
    np.testing.assert_allclose(e_F, e_F[0] * np.exp(-20.0 * t), rtol=0, atol=1e-6)
    np.testing.assert_allclose(e_P, e_P[0] * (1 + 20 * t) * np.exp(-20 * t), rtol=0, atol=1e-8)
    assert np.abs(e_P[0]).max() > 0.05 and np.abs(e_F[0]).max() > 5   # the check is not vacuous


def test_ndob_error_matches_the_analytic_solution_of_eq32(paper_study, paper):
    """ė_d = −L e_d − ḋ solved in closed form for the Table 3 disturbances (with the jumps)."""
    res = paper_study.results["proposed"]
    t = res.t
    for side, a, b, c in (("m", np.array([10.0, 10.0]), np.array([-5.0, 5.0]), 10.0),
                          ("s", np.array([20.0, 20.0]), np.array([-10.0, 10.0]), 20.0)):
        L, w = 100.0, 2.0
        e_sim = res[f"d_hat_{side}"] - res[f"d_{side}"]

        def particular(tt):      # e_p for ḋ = b w cos(w t)
            A = -b * w * L / (L ** 2 + w ** 2)
            B = -b * w ** 2 / (L ** 2 + w ** 2)
            return A * np.cos(w * tt) + B * np.sin(w * tt)
        e2 = -(a + b * np.sin(2 * w))                      # jump of d at t = 2⁺ (d̂ is continuous)
        pred = np.zeros_like(e_sim)
        mid = (t > 2) & (t <= 4)
        tt = t[mid][:, None]
        pred[mid] = particular(tt) + (e2 - particular(2.0)) * np.exp(-L * (tt - 2))
        e4 = particular(4.0) + (e2 - particular(2.0)) * np.exp(-L * 2.0)
        e4p = e4 - (c - (a + b * np.sin(4 * w)))           # jump at t = 4⁺
        late = t > 4
        pred[late] = e4p * np.exp(-L * (t[late][:, None] - 4))
        assert np.abs(pred).max() > 10
        # RK4 at h = 1 ms with L = 100: a few 1e-7 of the jump size right after a jump
        np.testing.assert_allclose(e_sim, pred, rtol=0, atol=1e-6 * np.abs(pred).max())


def test_halving_the_step_changes_trajectories_by_less_than_1e_7(paper):
    for name in paper.run:
        ctl = paper.controller(name)
        runs = [simulate(paper.system, ctl, SimulationOptions(max_step_s=h)) for h in (1e-3, 5e-4)]
        assert all(r.completed for r in runs)
        diff = max(np.abs(runs[0][k] - runs[1][k]).max() for k in ("x_m", "x_s"))
        assert diff < 1e-7, (name, diff)


def test_integration_is_fourth_order_and_lands_on_switching_times():
    """A switching time off the output grid (2.0005 s): the error still falls as h⁴ (a smeared jump gives h¹)."""
    sc = scenario_with(master__disturbance=[
        {"start_s": 0.0, "kind": "constant", "value": [0.0, 0.0]},
        {"start_s": 0.2005, "kind": "constant", "value": [15.0, -10.0]}],
        simulation__duration_s=0.4, phases=[])
    ctl = sc.controller("proposed")
    runs = {h: simulate(sc.system, ctl, SimulationOptions(duration_s=0.4, max_step_s=h))
            for h in (1e-3, 5e-4, 2.5e-4)}
    e1 = np.abs(runs[1e-3]["x_s"] - runs[2.5e-4]["x_s"]).max()
    e2 = np.abs(runs[5e-4]["x_s"] - runs[2.5e-4]["x_s"]).max()
    assert e1 / e2 > 10     # 4th order: (2⁴ − 1)/(1 − 2⁻⁴)... ≈ 17; 1st order would give ≈ 3


def test_sampled_mode_holds_torques_and_steps_the_observer_with_forward_euler(paper):
    from bilateral.control.ndob import ndob_derivative
    ctl = paper.controller("proposed")
    rate = 500.0
    res = simulate(paper.system, ctl, SimulationOptions(mode="sampled", rate_hz=rate, duration_s=3.0))
    assert res.completed and res.metadata["rate_hz"] == rate
    np.testing.assert_allclose(np.diff(res.t), 1 / rate, rtol=1e-9)
    m = paper.system.master
    L = ctl.params.L_m
    # z_k = d̂_k − p_k; z_{k+1} = z_k + T ż(z_k, measurements at tick k, τ_k)
    for k in (10, 700, 1000, 1200):
        tm_k = m.terms(res["q_m"][k], res["qd_m"][k])
        tm_k1 = m.terms(res["q_m"][k + 1], res["qd_m"][k + 1])
        z_k = res["d_hat_m"][k] + L * (tm_k.M @ res["qd_m"][k])
        z_k1 = res["d_hat_m"][k + 1] + L * (tm_k1.M @ res["qd_m"][k + 1])
        zdot = ndob_derivative(res["d_hat_m"][k], L, tm_k, res["tau_m"][k], res["f_h"][k], paper.system.sigma)
        np.testing.assert_allclose(z_k1, z_k + zdot / rate, rtol=1e-10, atol=1e-9)


def test_sampled_mode_approaches_continuous_as_the_rate_grows(paper):
    ctl = paper.controller("proposed")
    cont = simulate(paper.system, ctl, SimulationOptions(duration_s=3.0))
    errs = []
    for rate in (500.0, 5000.0):
        res = simulate(paper.system, ctl, SimulationOptions(mode="sampled", rate_hz=rate, duration_s=3.0))
        common = np.intersect1d(np.round(res.t, 9), np.round(cont.t, 9))
        a = res["x_s"][np.isin(np.round(res.t, 9), common)]
        b = cont["x_s"][np.isin(np.round(cont.t, 9), common)]
        errs.append(np.abs(a - b).max())
    assert errs[1] < errs[0] / 5, errs


def test_literal_anchor_stops_at_the_singularity_and_keeps_the_rows():
    sc = load_scenario("paper", {"operator.anchor": "origin", "environment.anchor": "origin"})
    for name in sc.run:
        res = simulate(sc.system, sc.controller(name), sc.options)
        assert not res.completed
        assert "singular" in res.stop_reason and "Jacobian" in res.stop_reason
        assert res.t[-1] < 1.3 and len(res.t) > 10
        assert all(np.all(np.isfinite(v)) for v in res.signals.values())
        # the rows end at the detection time
        assert abs(res.metadata["stop_time_s"] - res.t[-1]) < 1e-12


def test_runaway_joint_speed_stops_the_run(paper):
    res = simulate(paper.system, paper.controller("baseline"), SimulationOptions(max_joint_speed_rad_s=0.2))
    assert not res.completed and "runaway" in res.stop_reason and "rad/s" in res.stop_reason


def test_non_finite_state_stops_the_run(paper):
    class Broken:
        """A controller that returns NaN torques after 0.1 s."""
        name, signal_names, signal_sizes, state_size = "broken", (), (), 0

        def __init__(self, inner):
            self.inner, self.master, self.slave = inner, inner.master, inner.slave

        def init(self, *a):
            return np.zeros(0)

        def evaluate(self, state, meas, tm, ts):
            tau_m, tau_s, sd, sig = self.inner.evaluate(state, meas, tm, ts)
            if meas.t > 0.1:
                tau_m = tau_m * np.nan
            return tau_m, tau_s, sd, sig

    res = simulate(paper.system, Broken(paper.controller("baseline")), SimulationOptions(duration_s=1.0))
    assert not res.completed and "non-finite" in res.stop_reason
    assert 0.09 < res.t[-1] <= 0.101
    assert all(np.all(np.isfinite(v)) for v in res.signals.values())


def test_result_saves_and_loads(tmp_path, paper):
    res = simulate(paper.system, paper.controller("proposed"), SimulationOptions(duration_s=0.2),
                   scenario=paper.data)
    res.save(tmp_path / "run")
    back = Result.load(tmp_path / "run")
    np.testing.assert_array_equal(back.t, res.t)
    for k in res.signals:
        np.testing.assert_array_equal(back[k], res[k])
    assert back.metadata["mode"] == "continuous" and back.metadata["version"]
    assert back.scenario["system"]["beta"] == 0.5
    header = (tmp_path / "run" / "trajectory.csv").read_text().splitlines()[0].split(",")
    for col in ("t", "q_m_1", "q_s_2", "x_m_1", "x_s_2", "f_h_1", "f_e_2", "tau_m_1", "tau_s_2", "e_P_1",
                "e_F_2", "d_m_1", "d_s_2", "d_hat_m_1", "d_hat_s_2"):
        assert col in header
    assert res.t[0] == 0.0 and res.t[-1] == pytest.approx(0.2) and len(res.t) == 201


def test_dopri5_reaches_the_core_accuracy_and_agrees_with_rk4(paper):
    """Adaptive Dormand-Prince: tightening its tolerances tenfold changes x by < 1e-7 m, and it matches RK4."""
    from dataclasses import replace

    from bilateral.sim.engine import simulate
    for name in ("proposed", "wdob"):
        ctl = paper.controller(name)
        rk4 = simulate(paper.system, ctl, paper.options)
        runs = [simulate(paper.system, ctl, replace(paper.options, integrator="dopri5", rtol=rtol, atol=rtol * 1e-2,
                                                    max_step_s=0.05))
                for rtol in (1e-6, 1e-7)]
        x = [np.hstack([r["x_m"], r["x_s"]]) for r in (rk4, *runs)]
        assert all(r.completed and r.t.shape == rk4.t.shape for r in runs)
        assert np.abs(x[1] - x[2]).max() < 1e-7, name
        assert np.abs(x[1] - x[0]).max() < 1e-7, name


def test_dopri5_reference_and_fast_engines_agree(paper):
    pytest.importorskip("numba", reason='the fast engines need the optional extra: pip install "bilateral[fast]"')
    from dataclasses import replace

    from bilateral.sim.engine import simulate
    opts = replace(paper.options, duration_s=2.5, integrator="dopri5", max_step_s=0.05)
    ctl = paper.controller("proposed")
    fast, ref = simulate(paper.system, ctl, opts), simulate(paper.system, ctl, opts, engine="python")
    assert fast.metadata["engine"] == "generated"
    assert max(np.abs(fast[k] - ref[k]).max() for k in ref.signals) < 1e-10


def test_dopri5_lands_on_switching_times(paper):
    """A step never crosses a switching time: the row at t = 2 s sees the disturbance-free piece."""
    from dataclasses import replace

    from bilateral.sim.engine import simulate
    opts = replace(paper.options, duration_s=3.0, integrator="dopri5", max_step_s=0.5, rtol=1e-5, atol=1e-7)
    res = simulate(paper.system, paper.controller("proposed"), opts)
    i2 = int(np.argmin(np.abs(res.t - 2.0)))
    assert np.all(res["d_m"][i2] == 0.0) and np.any(res["d_m"][i2 + 1] != 0.0)
    # up to the switch the estimate of the zero disturbance stays at integration-error level (1e-5 at
    # rtol 1e-5); a step straddling the 10 N·m jump would have pulled it to order 1 before t = 2 s
    assert np.abs(res["d_hat_m"][: i2 + 1]).max() < 1e-3
    assert np.abs(res["d_hat_m"][i2 + 200]).max() > 1.0


def test_record_row_writes_row_values_into_one_buffer_in_order(paper):
    """record_row's buffer (what the loop reads) is row, ċ, τ_m, τ_s, J_m, J_s of row_values, at a random state."""
    from bilateral.sim.engine import build_plant, reference_params, signal_layout
    from bilateral.sim.loop import loop_work, record_row, row_values, work_views

    rng = np.random.default_rng(3)
    ctl = paper.controller("proposed")
    pl = build_plant(paper.system, paper.options)
    lp = reference_params(paper.system, ctl)
    y = np.concatenate([paper.system.q_m0, paper.system.qd_m0, paper.system.q_s0, paper.system.qd_s0,
                        np.zeros(ctl.state_size)]) + 0.1 * rng.standard_normal(8 + ctl.state_size)
    width = sum(signal_layout(paper.system, ctl).values())
    work = loop_work(pl, y.size, width, 7)
    buf = work_views(work, y.size, 7, pl.r)[-2]
    record_row(lp, pl, 2.5, y, np.zeros(0), buf)
    parts = row_values(lp, pl, 2.5, 2.5, y, np.zeros(0))
    assert parts[0].size == width - 2                   # the two singular values are appended by the loop
    expected = np.concatenate([p.ravel() for p in parts])
    n_plant = 8                                          # then room for the plant state after a fused tick
    assert buf.size == expected.size + n_plant and np.array_equal(buf[:expected.size], expected)


def test_a_fused_sampled_tick_is_the_row_then_one_plant_step(paper):
    """sampled_tick (one kernel per tick in sampled mode) gives exactly record_row's values and fixed_step's plant
    state; the loop uses it only where one step spans the tick and no switching time falls inside."""
    from bilateral.sim.engine import build_plant, reference_params, tableaus_of
    from bilateral.sim.loop import fixed_step, one_step_tick, row_values, sampled_tick

    rng = np.random.default_rng(5)
    ctl = paper.controller("proposed")
    pl = build_plant(paper.system, paper.options)
    lp = reference_params(paper.system, ctl)
    tab = tableaus_of(paper.options)[0]
    y = np.concatenate([paper.system.q_m0, paper.system.qd_m0, paper.system.q_s0, paper.system.qd_s0,
                        np.zeros(ctl.state_size)]) + 0.1 * rng.standard_normal(8 + ctl.state_size)
    t, h = 2.5, 1e-3
    fused = sampled_tick(tab, lp, pl, t, t + h / 2, h, y, np.zeros(0))
    parts = row_values(lp, pl, t, t, y, np.zeros(0))
    _, _, tau_m, tau_s, _, _ = parts
    step = fixed_step(tab, lp, pl, t, t + h / 2, h, y[:8], np.zeros(0), 8, False, tau_m, tau_s)
    assert all(np.array_equal(a, b) for a, b in zip(fused, parts + (step,)))
    assert one_step_tick(pl, 2.5, 2.501, 1e-3)
    assert not one_step_tick(pl, 2.0, 2.001, 1e-3)          # a switching time at 2 s: row and step differ in pieces
    assert not one_step_tick(pl, 2.5, 2.502, 1e-3)          # two plant steps per tick


def test_an_integrator_is_one_tableau(paper):
    """A third integrator given only as a tableau (Heun's second-order method) runs on every engine and
    converges at its order: halving the step divides the error by about 4."""
    from dataclasses import replace

    from bilateral.sim import integrators
    from bilateral.sim.engine import simulate
    heun = integrators.Tableau("heun", c=(0.0, 1.0), A=((), (1.0,)), b=(0.5, 0.5), order=2)
    integrators.INTEGRATORS["heun"] = heun
    try:
        ctl = paper.controller("baseline")
        base = replace(paper.options, duration_s=1.0, integrator="heun")
        # RK4 at 0.5 ms: its error (~1e-11) is far below Heun's at 0.5-1 ms (~1e-6)
        ref = simulate(paper.system, ctl, replace(base, integrator="rk4", max_step_s=5e-4), engine="python")
        errs = []
        for h in (1e-3, 5e-4):
            run = simulate(paper.system, ctl, replace(base, max_step_s=h), engine="python")
            errs.append(np.abs(run["x_m"] - ref["x_m"]).max())
        assert 3.0 < errs[0] / errs[1] < 5.0, errs
        for engine in ("casadi", "generated"):
            if __import__("importlib").util.find_spec("casadi" if engine == "casadi" else "numba") is None:
                continue
            fast = simulate(paper.system, ctl, replace(base, max_step_s=1e-3), engine=engine)
            slow = simulate(paper.system, ctl, replace(base, max_step_s=1e-3), engine="python")
            assert max(np.abs(fast[k] - slow[k]).max() for k in slow.signals) < 1e-10, engine
    finally:
        del integrators.INTEGRATORS["heun"]


def test_result_to_pandas_has_the_csv_columns(paper):
    pd = pytest.importorskip("pandas", reason="Result.to_pandas needs pandas")
    from dataclasses import replace

    from bilateral.sim.engine import simulate
    res = simulate(paper.system, paper.controller("baseline"), replace(paper.options, duration_s=0.01), engine="python")
    df = res.to_pandas()
    assert isinstance(df, pd.DataFrame) and list(df.columns) == res.columns()[1:]
    assert np.array_equal(df.index.to_numpy(), res.t) and np.array_equal(df.to_numpy(), res.table()[:, 1:])


def test_a_trajectory_written_as_mat_and_parquet_reads_back_as_the_csv(tmp_path):
    """``Result.save(..., formats)``: MATLAB's file (read by scipy's reader) and Parquet (read by pyarrow) hold
    the CSV's numbers exactly, with the metadata beside them."""
    import json

    from scipy.io import loadmat

    sc = load_scenario("paper", {"simulation.duration_s": 0.2, "phases": [{"name": "all", "start_s": 0, "end_s": 0.2}]})
    res = simulate(sc.system, sc.controller("proposed"), sc.options, notify=lambda _: None)
    formats = ("mat", "parquet") if importlib.util.find_spec("pyarrow") else ("mat",)
    res.save(tmp_path, formats)
    back = Result.load(tmp_path)
    m = loadmat(tmp_path / "trajectory.mat")
    assert np.array_equal(m["t"].ravel(), back.t) and np.array_equal(m["e_F"], back["e_F"])
    assert json.loads(str(m["metadata_json"][0]))["metadata"]["status"] == "completed"
    if "parquet" in formats:
        import pyarrow.parquet as pq
        t = pq.read_table(tmp_path / "trajectory.parquet")
        assert t.column_names == back.columns()
        assert np.array_equal(t.column("tau_s_2").to_numpy(), back["tau_s"][:, 1])
        assert json.loads(t.schema.metadata[b"bilateral"])["metadata"]["controller"] == "proposed"
    with pytest.raises(ValueError, match="unknown format 'xlsx'"):
        res.save(tmp_path, ("xlsx",))


def test_parquet_without_pyarrow_is_one_line_before_any_run(monkeypatch, capsys, tmp_path):
    import builtins

    from bilateral.cli import main
    real = builtins.__import__

    def no_pyarrow(name, *a, **k):
        if name.startswith("pyarrow"):
            raise ImportError("No module named 'pyarrow'")
        return real(name, *a, **k)
    monkeypatch.setattr(builtins, "__import__", no_pyarrow)
    assert main(["run", "paper", "--controller", "proposed", "--format", "parquet", "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip() == 'bilateral: error: Parquet needs pyarrow (pip install "bilateral[records]")'
    assert not (tmp_path / "proposed").exists()            # refused before running


def test_a_run_recorded_as_mcap_is_read_back_by_the_mcap_reader(tmp_path):
    """``run.mcap``: the mcap package's own reader finds every row on /signals with the run's numbers, the panels
    (the errors' norms, the energies from the start) on /panels, the 3-D scene at its rate, and the run's
    metadata."""
    pytest.importorskip("mcap")
    import json

    from mcap.reader import make_reader

    from bilateral.sim.mcap_record import SCENE_RATE_HZ
    sc = load_scenario("paper", {"simulation.duration_s": 0.2, "phases": [{"name": "all", "start_s": 0, "end_s": 0.2}]})
    res = simulate(sc.system, sc.controller("proposed"), sc.options, notify=lambda _: None)
    res.save(tmp_path, ("mcap",), robots=(sc.system.master, sc.system.slave))
    with open(tmp_path / "run.mcap", "rb") as fh:
        reader = make_reader(fh)
        schemas = {s.name for s in reader.get_summary().schemas.values()}
        topics = {"/signals": [], "/panels": [], "/scene": []}
        for schema, channel, message in reader.iter_messages():
            topics[channel.topic].append(json.loads(message.data))
        rows, panels, scenes = topics.values()
        fh.seek(0)
        meta = {m.name: m.metadata for m in make_reader(fh).iter_metadata()}
    assert schemas == {"bilateral.Signals", "bilateral.Panels", "foxglove.SceneUpdate"}
    assert len(rows) == res.t.size and np.allclose([r["e_P"] for r in rows], res["e_P"], rtol=0, atol=0)
    from bilateral.studies.metrics import run_metrics
    assert len(panels) == res.t.size
    assert np.allclose([p["errors/e_F_norm"] for p in panels], np.linalg.norm(res["e_F"], axis=1))
    whole = run_metrics(res, sc.phases)["all"]            # the energy panel ends at the run's energy metric
    assert panels[0]["energy/actuator_m"] == 0 and np.isclose(panels[-1]["energy/actuator_m"],
                                                                whole["energy_actuator_m"], rtol=1e-12)
    assert len(scenes) == int(np.ceil(res.t.size / round(1000.0 / SCENE_RATE_HZ)))
    tip = scenes[-1]["entities"][0]["lines"][0]["points"][0]
    k = (len(scenes) - 1) * round(1000.0 / SCENE_RATE_HZ)
    assert np.allclose([tip["x"], tip["y"]], res["x_m"][k])
    assert json.loads(meta["run"]["status"]) == "completed"
    arm = scenes[-1]["entities"][1]["lines"][1]["points"]        # the slave, drawn through its joints
    pts = np.array([[p["x"], p["y"], p["z"]] for p in arm])
    assert np.allclose(pts[0], 0) and np.allclose(pts[-1, :2], res["x_s"][k])
    assert np.isclose(np.linalg.norm(pts[1]), sc.system.slave.lengths_m[0])


def test_a_run_recorded_for_rerun_is_loaded_back_by_the_rerun_sdk(tmp_path):
    """``run.rrd``: the rerun SDK's own reader finds the recording, every signal component as a column of scalars
    with the run's numbers on the timeline t, the panels, and both arms in the 3-D scene at its rate."""
    pytest.importorskip("rerun")
    import rerun.chunk

    from bilateral.sim.scene import SCENE_RATE_HZ
    sc = load_scenario("paper", {"simulation.duration_s": 0.2, "phases": [{"name": "all", "start_s": 0, "end_s": 0.2}]})
    res = simulate(sc.system, sc.controller("proposed"), sc.options, notify=lambda _: None)
    res.save(tmp_path, ("rerun",), robots=(sc.system.master, sc.system.slave))
    reader = rerun.chunk.RrdReader(str(tmp_path / "run.rrd"))
    assert [s.application_id for s in reader.recordings()] == ["bilateral"]
    values, rows = {}, {}
    for ch in reader.stream():
        rows[ch.entity_path] = rows.get(ch.entity_path, 0) + ch.num_rows
        if ch.entity_path in ("/signals/e_P/2", "/errors/e_F_norm"):
            b = ch.to_record_batch()
            t = np.asarray(b.column("t").cast("int64")) * 1e-9
            v = np.array([x[0] for x in b.column("Scalars:scalars").to_pylist()])
            values[ch.entity_path] = (t, v)
    t, v = values["/signals/e_P/2"]
    assert np.allclose(t, res.t, atol=1e-9) and np.array_equal(v, res["e_P"][:, 1])
    assert np.allclose(values["/errors/e_F_norm"][1], np.linalg.norm(res["e_F"], axis=1))
    n_scene = int(np.ceil(res.t.size / round(1000.0 / SCENE_RATE_HZ)))
    for side in ("master", "slave"):
        for part in ("arm", "end_effector", "force"):
            assert rows[f"/world/{side}/{part}"] == n_scene
    assert {"/energy/actuator_m", "/energy/environment_port", "/run/metadata"} <= set(rows)
