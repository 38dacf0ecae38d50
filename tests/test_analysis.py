"""The linearised sampled loop (bilateral.analysis): its Jacobian is the simulator's own tick's, the delay states
appended by the registers are the ones the simulator keeps, the two stability tests agree, and a predicted delay
margin is where the simulation starts to diverge."""

import numpy as np
import pytest

pytest.importorskip("casadi")

from bilateral.analysis.linear import MARGINAL_TOLERANCE, expand, feeding_states, linearise, tick_map  # noqa: E402
from bilateral.analysis.margins import WindingTest, delay_margin, radius_at  # noqa: E402
from bilateral.studies.scenario import parse_scenario, read_scenario_data  # noqa: E402


def scenario(name="paper", meas_ticks=0, cmd_ticks=0, rate_hz=1000.0, duration=0.5, constant=True):
    """The scenario sampled at ``rate_hz`` with constant delays; ``constant``: every signal a constant (its value at
    t = 0), so that the simulator's tick is the time-invariant map the analysis linearises."""
    data, source = read_scenario_data(name)
    data["simulation"].update(mode="sampled", rate_hz=rate_hz, duration_s=duration)
    data["phases"] = [{"name": "all", "start_s": 0.0, "end_s": duration}]
    if constant and name == "paper":
        data["operator"]["exogenous_force"] = [{"start_s": 0.0, "kind": "constant", "value": [-5.0, 10.0]}]
        for side, value in (("master", [10.0, 10.0]), ("slave", [20.0, 20.0])):
            data[side]["disturbance"] = [{"start_s": 0.0, "kind": "constant", "value": value}]
    if meas_ticks or cmd_ticks:
        data["network"] = {"placement": "master", "measurements": {"delay_s": meas_ticks / rate_hz},
                           "commands": {"delay_s": cmd_ticks / rate_hz}}
    return parse_scenario(data, source)


def simulator_tick(sc, ctl, e, y):
    """The state after one tick of the simulator's own loop (``run_rows``, the reference path) from state ``y``."""
    from bilateral.sim import loop
    from bilateral.sim.engine import build_plant, loop_options, reference_params, signal_layout, tableaus_of
    pl = build_plant(sc.system, sc.options, ctl)
    opt = loop_options(sc.options, bool(getattr(ctl, "discrete", False)))
    width = sum(signal_layout(sc.system, ctl).values())
    rows = 2
    T, D = np.empty(rows), np.empty((rows, width))
    E = np.tile(np.asarray(e, dtype=float), (rows, 1)) if np.size(e) else np.zeros((rows, 0))
    info = np.zeros(8)
    work = loop.loop_work(pl, y.size, width, opt.stages)
    loop.work_views(work, y.size, opt.stages, pl.r)[3][:] = y
    loop.run_rows(loop.ReferenceSteps(*tableaus_of(sc.options)), reference_params(sc.system, ctl), pl, opt, y.size,
                  0, 1, T, D, E, info, work)
    assert info[0] == 0, info
    return loop.work_views(work, y.size, opt.stages, pl.r)[3].copy()


@pytest.mark.parametrize("name,meas,cmd", [("proposed", 0, 0), ("proposed", 1, 1), ("mdob", 0, 0),
                                           ("pp-tdpa", 1, 1), ("4ch", 1, 1)])
def test_the_jacobian_is_that_of_the_simulators_own_tick(name, meas, cmd):
    sc = scenario(meas_ticks=meas, cmd_ticks=cmd)
    ctl = sc.controller(name)
    loop = linearise(sc.system, ctl, sc.options)
    tm = tick_map(sc.system, ctl, sc.options)
    rng = np.random.default_rng(1)
    y = loop.point + 1e-3 * rng.standard_normal(loop.size)        # a state off the equilibrium
    from bilateral.analysis.linear import evaluate
    A, F = evaluate(tm, y)
    assert np.allclose(F, simulator_tick(sc, ctl, tm.e, y), rtol=1e-12, atol=1e-12)
    h = 1e-6
    fd = np.empty_like(A)
    for i in range(y.size):
        dy = np.zeros(y.size)
        dy[i] = h
        fd[:, i] = (simulator_tick(sc, ctl, tm.e, y + dy) - simulator_tick(sc, ctl, tm.e, y - dy)) / (2 * h)
    assert np.abs(fd - A).max() <= 1e-6 * max(1.0, np.abs(A).max())
    keep = feeding_states(A)
    lam = np.sort(np.abs(np.linalg.eigvals(A[np.ix_(keep, keep)])))
    lam_fd = np.sort(np.abs(np.linalg.eigvals(fd[np.ix_(keep, keep)])))
    assert np.allclose(lam, lam_fd, atol=1e-5)


def test_the_equilibrium_is_a_fixed_point_of_the_tick():
    sc = scenario()
    loop = linearise(sc.system, sc.controller("proposed"), sc.options)
    assert loop.at == "equilibrium" and loop.residual < 1e-10
    tm = tick_map(sc.system, sc.controller("proposed"), sc.options)
    assert np.allclose(simulator_tick(sc, sc.controller("proposed"), tm.e, loop.point), loop.point, atol=1e-10)
    # at rest: the joint speeds are zero, and the NDOB's estimates are the constant disturbances
    n = sc.system.master.n
    assert np.abs(loop.point[n:2 * n]).max() < 1e-9


@pytest.mark.parametrize("name,meas,cmd", [("proposed", 3, 2), ("proposed", 0, 4), ("pp", 3, 5), ("wave", 2, 2)])
def test_appended_delay_states_are_the_ones_the_simulator_keeps(name, meas, cmd):
    """The registers of the one-tick trace, lengthened, have the eigenvalues of the loop traced with the delays (at
    the initial state: the wave law's equilibria form a line, and Newton's method may stop at two points of it)."""
    one = scenario(meas_ticks=1, cmd_ticks=1)
    built = linearise(one.system, one.controller(name), one.options, at="initial").with_delays(meas, cmd)
    sc = scenario(meas_ticks=meas, cmd_ticks=cmd)
    direct = linearise(sc.system, sc.controller(name), sc.options, at="initial")
    assert built.shape == direct.A.shape or name == "proposed"     # a channel of no delay has no register
    lam_b = np.linalg.eigvals(built[np.ix_(*2 * [feeding_states(built)])])
    lam_d = np.linalg.eigvals(direct.A[np.ix_(*2 * [feeding_states(direct.A)])])
    big_b = np.sort(np.abs(lam_b[np.abs(lam_b) > 0.05]))      # below: the delay lines' zero eigenvalues, which
    big_d = np.sort(np.abs(lam_d[np.abs(lam_d) > 0.05]))      # rounding scatters to ~1e-3 (nilpotent blocks)
    assert big_b.size == big_d.size and np.allclose(big_b, big_d, atol=1e-9)


def test_expanding_a_register_to_one_tick_reorders_nothing_else():
    sc = scenario(meas_ticks=1, cmd_ticks=1)
    loop = linearise(sc.system, sc.controller("proposed"), sc.options)
    regs = loop.registers
    order = np.concatenate([np.setdiff1d(np.arange(loop.size), np.concatenate(
        [np.arange(r.offset, r.offset + r.width) for r in regs]))] + [np.arange(r.offset, r.offset + r.width)
                                                                       for r in regs])
    assert np.array_equal(expand(loop.A, regs, [1, 1]), loop.A[np.ix_(order, order)])


@pytest.mark.parametrize("name", ["proposed", "wave", "mdob"])
def test_the_winding_count_agrees_with_the_eigenvalues(name):
    sc = scenario(meas_ticks=1, cmd_ticks=1)
    loop = linearise(sc.system, sc.controller(name), sc.options)
    test = WindingTest(loop, "split", 60)
    ds = list(range(1, 41, 3))
    counts = test.unstable_counts(ds)
    for d, count in zip(ds, counts):     # None: a root too near the circle (the margin then asks the eigenvalues)
        A = loop.with_delays(d, d)
        keep = feeding_states(A)
        lam = np.abs(np.linalg.eigvals(A[np.ix_(keep, keep)]))
        assert count is None or count == int(np.sum(lam > 1 + MARGINAL_TOLERANCE)), (d, count)
    assert sum(c is not None for c in counts) >= 0.7 * len(ds)


def test_a_predicted_delay_margin_is_where_the_simulation_diverges():
    """The proposed controller on the paper's plant (constant signals, 3 s): stable one tick below its predicted
    split margin, diverging at it, as fast as the predicted eigenvalue says."""
    from bilateral.sim.engine import simulate
    one = scenario(meas_ticks=1, cmd_ticks=1)
    loop = linearise(one.system, one.controller("proposed"), one.options)
    ideal_sc = scenario()
    ideal = linearise(ideal_sc.system, ideal_sc.controller("proposed"), ideal_sc.options)
    m = delay_margin(loop, "split", ideal=ideal, max_ticks=40)
    assert m.ticks is not None and m.radius > 1 + MARGINAL_TOLERANCE >= m.radius_before
    growth = np.log(m.radius) * loop.rate_hz                        # 1/s
    runs = {}
    for d in (m.ticks - 1, m.ticks):
        sc = scenario(meas_ticks=d, cmd_ticks=d, duration=3.0)
        runs[d] = simulate(sc.system, sc.controller("proposed"), sc.options, notify=lambda _: None)
    stable, unstable = runs[m.ticks - 1], runs[m.ticks]
    assert stable.completed

    def envelope_rate(res):
        """The growth rate (1/s) of the envelope of ‖e_P‖ from [1.5, 2] s to [2, 2.5] s."""
        e = np.linalg.norm(res["e_P"], axis=1)
        a = e[(res.t > 1.5) & (res.t <= 2.0)].max()
        b = e[(res.t > 2.0) & (res.t <= 2.5)].max()
        return np.log(b / a) / 0.5
    assert np.isclose(envelope_rate(stable), np.log(m.radius_before) * loop.rate_hz, rtol=0.3)
    if unstable.completed:
        assert np.isclose(envelope_rate(unstable), growth, rtol=0.3)
    else:
        assert unstable.metadata["stop_time_s"] > 0.5


def test_site_local_laws_have_a_least_delay_and_passive_ones_no_margin():
    sc = scenario(meas_ticks=1, cmd_ticks=1)
    loop = linearise(sc.system, sc.controller("pp"), sc.options)
    assert loop.min_delay == 1
    with pytest.raises(ValueError, match="whole number of ticks ≥ 1"):
        loop.with_delays(0, 1)
    m = delay_margin(loop, "split", max_ticks=500)
    assert m.ticks is None and m.every_delay
    assert radius_at(loop, 200, 200) < 1 + MARGINAL_TOLERANCE     # a delay far past the scan: still stable


def test_analyse_reports_every_controller_and_writes_its_files(tmp_path):
    from bilateral.studies.analyse import analyse, format_analysis, write_analysis
    a = analyse("paper", ["proposed", "pp", "4ch-rfob"], max_round_trip_ms=100)
    assert a.controllers["proposed"].margins["split"].ticks == 10     # 20 ms round trip (the delay study: 16-20)
    assert a.controllers["pp"].margins["split"].every_delay
    assert a.controllers["4ch-rfob"].margins["split"].ticks == 1      # the RFOB under the printed contact sign
    text = format_analysis(a)
    assert "proposed" in text and "every delay" in text
    paths = write_analysis(a, tmp_path)
    import json
    rec = json.loads((tmp_path / "analysis.json").read_text())
    assert rec["controllers"]["proposed"]["margins"]["split"]["ms"] == 10.0
    import importlib.util
    figures = 2 if importlib.util.find_spec("control") else 1      # the Bode figure needs python-control
    assert (tmp_path / "analysis_margins.png").stat().st_size > 10_000 and len(paths) == 2 + figures
    assert rec["controllers"]["4ch-rfob"]["transparency"] is None          # unstable: no steady response
    ratio = np.array(rec["controllers"]["proposed"]["transparency"]["ratio"])  # (frequency, axis, re/im)
    assert np.abs(ratio[0, :, 0] - 1).max() < 1e-3                           # transparent at 0.5 Hz (Theorem 4)


def test_llewellyn_on_textbook_two_ports():
    """A series resistance R and a shunt conductance G (an L-section): h = [[R, 1], [−1, G]], passive, so
    absolutely stable with η = 1 + 2 R G; the ideal teleoperator of (6) is lossless (η = 1); a negative resistance
    or a gain loop p = h12 h21 = 3 with R = G = 1 are not."""
    from bilateral.analysis.transparency import ideal_hybrid, llewellyn, llewellyn_two_port
    R, G = 2.0, 0.3
    w = np.geomspace(0.1, 100, 7)
    L = llewellyn_two_port(R + 0j * w, 1.0 + 0j * w, -1.0 + 0j * w, G + 0j * w)
    assert np.allclose(L["eta"], 1 + 2 * R * G) and L["absolutely_stable"].all()
    ideal = llewellyn(ideal_hybrid(1.0, 0.5, 2)[None], 2, axis=1)
    assert np.isclose(ideal["eta"][0], 1.0) and ideal["absolutely_stable"][0]
    assert not llewellyn_two_port(np.array([-1.0]), np.array([1.0]), np.array([-1.0]), np.array([1.0]))[
        "absolutely_stable"][0]
    bad = llewellyn_two_port(np.array([1.0]), np.array([3.0]), np.array([1.0]), np.array([1.0]))
    assert np.isclose(bad["eta"][0], (2 - 3) / 3) and not bad["absolutely_stable"][0]


@pytest.mark.parametrize("hz", [1.0, 5.0])
def test_the_predicted_transmitted_impedance_is_the_simulated_one(hz):
    from bilateral.analysis.transparency import port_responses, transmitted_impedance, two_port
    from bilateral.studies.analyse import analysis_overrides, frozen_signal_overrides, load_scenario, simulated_impedance
    sc = load_scenario("paper", {**analysis_overrides(), **frozen_signal_overrides("paper")})
    tp = two_port(sc.system, sc.controller("proposed"), sc.options)
    Zp = transmitted_impedance(port_responses(tp, [2 * np.pi * hz]), tp.r, tp.sigma)[0]
    Zs = simulated_impedance("paper", "proposed", hz)
    assert np.linalg.norm(Zs - Zp) <= 1e-4 * np.linalg.norm(Zp)


def test_the_hybrid_matrix_does_not_depend_on_the_terminations():
    """H is a property of the teleoperator: the operator's impedance (a termination) changed fivefold leaves it."""
    from bilateral.analysis.transparency import hybrid_matrix, port_responses, two_port
    from bilateral.studies.analyse import analysis_overrides, frozen_signal_overrides, load_scenario
    w = 2 * np.pi * np.array([0.5, 3.0])
    Hs = []
    for k_h in (1500.0, 7500.0):
        ov = {**analysis_overrides(), **frozen_signal_overrides("paper"), "operator.stiffness_N_m": k_h}
        sc = load_scenario("paper", ov)
        ctl = sc.controller("pp")
        tp = two_port(sc.system, ctl, sc.options)
        Hs.append(hybrid_matrix(port_responses(tp, w), tp.r, tp.sigma))
    # pp's law does not use the operator's impedance; its equilibrium moves with k_h, so H agrees to the
    # linearisation's dependence on the pose
    assert np.abs(Hs[0] - Hs[1]).max() <= 0.05 * np.abs(Hs[0]).max()


def test_the_ultimate_bound_of_theorem_3_holds_on_the_papers_phases():
    from bilateral.studies.analyse import theorem4_report
    rows = {r["phase"]: r for r in theorem4_report("paper")}
    tv = rows["time-varying"]
    assert np.isclose(tv["k_dm"], 10 * np.sqrt(2), rtol=1e-6) and np.isclose(tv["k_ds"], 20 * np.sqrt(2), rtol=1e-6)
    assert 0 < tv["simulated_sup_w1"] < tv["bound_w1"]
    for name in ("disturbance-free", "constant"):      # ḋ = 0: the region is the origin, the errors decay to it
        assert rows[name]["bound_w1"] == 0 and rows[name]["simulated_sup_w1"] < 1e-6


def test_the_rate_sweep_approaches_the_continuous_margin(monkeypatch):
    from bilateral.studies import analyse as an
    monkeypatch.setattr(an, "SWEEP_RATES_HZ", (500.0, 2000.0))
    rows = an.margin_sweep("paper", ["proposed"], "rate", max_round_trip_ms=60)
    ms = [r["margin_round_trip_ms"] for r in rows]
    assert ms[0] >= ms[1] > 16.0                      # finer ticks: the margin falls towards the continuous one


def test_a_tdpa_law_is_linearised_with_its_passivity_controller_idle():
    """With a reserve in the channel the TDPA's damping is off at the equilibrium: the loop's eigenvalues are the
    bare law's, at a soft environment too (at rest W = 0 would put its switch, at its cap, into the Jacobian)."""
    for k_e in (10.0, 1000.0):
        from bilateral.studies.analyse import analysis_overrides
        from bilateral.studies.scenario import load_scenario
        sc = load_scenario("paper", {**analysis_overrides(), "environment.stiffness_N_m": k_e})
        lam = {}
        for name in ("pp", "pp-tdpa"):
            loop = linearise(sc.system, sc.controller(name), sc.options)
            A = loop.A[np.ix_(*2 * [feeding_states(loop.A)])]
            lam[name] = np.sort(np.abs(np.linalg.eigvals(A)))[::-1][:8]
            damping = [loop.point[loop.labels.index(f"port_{t}[3]")] for t in "ms"] if name == "pp-tdpa" else []
            assert all(abs(g) < 1e-12 for g in damping)          # no damping (1e-21: the least-squares steps)
        assert np.allclose(lam["pp"], lam["pp-tdpa"], atol=1e-9)


def test_z_width_reads_the_stiffest_stable_environment():
    from bilateral.studies.analyse import z_width
    rows = [{"controller": "proposed", "rate_hz": 1000.0, "stiffness_N_m": k, "margin_ticks": m, "every_delay": False,
             "least_ticks": 0,
             "margin_round_trip_ms": None if m is None else 2.0 * m, "searched_ms": 400.0, "radius": 0.9}
            for k, m in ((10.0, 30), (100.0, 20), (1000.0, 4), (10000.0, 0))]
    zw = {r["round_trip_ms"]: r["max_stiffness_N_m"] for r in z_width(rows, (0.0, 10.0, 50.0))}
    assert zw == {0.0: 1000.0, 10.0: 100.0, 50.0: 10.0}
    site = [dict(r, controller="pp", least_ticks=1, margin_ticks=1, margin_round_trip_ms=2.0) for r in rows]
    assert all(r["max_stiffness_N_m"] is None for r in z_width(site, (0.0,)))   # unstable at its least delay


def test_analyse_without_casadi_is_one_line(monkeypatch, capsys):
    from bilateral.cli import main
    from bilateral.sim import trace

    def missing():
        raise trace.TracingError('CasADi is not installed (pip install "bilateral[fast]")')
    monkeypatch.setattr(trace, "require_casadi", missing)
    monkeypatch.setattr("bilateral.analysis.linear._TRACES", {})
    assert main(["analyse", "paper", "--controller", "proposed", "--no-figures", "--no-bound",
                 "--out", str(__import__("tempfile").mkdtemp())]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("bilateral: error: proposed:") and 'bilateral[analysis]' in err[-1]


def test_bad_input_to_analyse_is_one_line(capsys, tmp_path):
    from bilateral.cli import main
    assert main(["analyse", "nonesuch", "--out", str(tmp_path)]) == 2
    assert "no scenario file 'nonesuch'" in capsys.readouterr().err
    assert main(["analyse", "paper", "--controller", "proposed", "--time", "-1", "--out", str(tmp_path)]) == 2
    assert "--time must be" in capsys.readouterr().err


def test_the_two_port_goes_to_python_control_as_frequency_response_data():
    pytest.importorskip("control")
    from bilateral.analysis.transparency import as_frd, hybrid_matrix, port_responses, two_port
    from bilateral.studies.analyse import analysis_overrides, load_scenario
    sc = load_scenario("paper", analysis_overrides())
    tp = two_port(sc.system, sc.controller("proposed"), sc.options)
    w = 2 * np.pi * np.array([0.5, 2.0, 8.0])
    H = hybrid_matrix(port_responses(tp, w), tp.r, tp.sigma)
    frd = as_frd(H, w)
    assert (frd.noutputs, frd.ninputs) == (4, 4)
    assert np.allclose(np.moveaxis(frd.frequency_response(w).complex, -1, 0), H)


def test_an_error_in_analyse_leaves_no_child_behind(monkeypatch):
    """The controllers analysed in a forked child: when this process fails on its share the child is stopped."""
    import os

    from bilateral.studies import analyse as an
    real = an._analyse_one
    pids = []
    orig_fork = an._fork

    def fork(fn):
        pid = orig_fork(fn)
        pids.append(pid)
        return pid

    def failing(name, *args):
        if name == "proposed":
            raise an.ScenarioError("proposed: a failure on this side")
        return real(name, *args)
    monkeypatch.setattr(an, "_fork", fork)
    monkeypatch.setattr(an, "_analyse_one", failing)
    with pytest.raises(an.ScenarioError, match="a failure on this side"):
        an.analyse("paper", ["proposed", "pp", "wave", "4ch"], transparency=False, families=("split",))
    for pid in pids:
        if pid is not None:
            with pytest.raises(ChildProcessError):
                os.waitpid(pid, os.WNOHANG)          # already reaped: nothing left running


def test_quantising_encoders_are_linearised_as_their_small_signal_gain():
    """paper-realistic's 16-bit encoders: a quantiser's derivative is zero almost everywhere, which would cut the
    loop; the analysis takes them as exact, says so, and finds the loop's equilibrium and a finite margin."""
    from bilateral.studies.analyse import analyse
    a = analyse("paper-realistic", ["proposed"], transparency=False, families=("split",), max_round_trip_ms=100)
    c = a.controllers["proposed"]
    assert any("quantisation is left out" in n for n in c.notes)
    assert c.ideal.at == "equilibrium" and c.radius < 1 and c.margins["split"].ticks >= 1
