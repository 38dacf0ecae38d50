"""Speed figures P1-P4, measured side by side in one process run.

    python benchmarks/bench_speed.py [--repeats N] [--mc-runs N] [--only P1,P2,P3,P4,P5,P6]

P1  one 6 s paper run per controller, continuous mode, on the default engine
    (``generated``: kernels traced from the equation functions), against a
    straightforward implementation contained here: scipy ``solve_ivp`` (RK45) on
    a numpy right-hand side made of the package's equation functions. Its
    tolerance is the loosest of a ladder (rtol 1e-4 … 1e-9) whose trajectory
    agrees with the package's RK4 run to 1e-7 m (the core issue's accuracy); the
    package's adaptive run (dopri5) is chosen by the same rule. Both agreements
    are printed.
    The ``casadi`` engine (the same kernels on CasADi's virtual machine) is
    timed too.
P2  ``bilateral reproduce`` from the shell (four controllers, metrics, figures).
P3  Monte Carlo throughput through ``bilateral sweep`` (the Python API it calls):
    the paper scenario, proposed controller, sampled at 1 kHz, with randomised
    plant masses (±20 %), disturbance amplitudes (±50 %) and initial slave pose
    (±5°), on all local cores; per-phase metrics and the results table included.
P6  Monte Carlo of ``paper-realistic`` through the sweep: the proposed controller
    with sensor noise, network jitter and losses drawn per run (each draw its own
    ``simulation.seed``), the controller's model error of the scenario, and plant
    masses varied ±20 % on top; all local cores. The issue's target: 10,000 runs
    in under 2 minutes on 2 cores. The same 200 runs are also made on one
    process in chunks of 7 and compared with the parallel result (identical).
P4  controller tick latency: readings in, torques out (the site's command kernel: what
    stands between a reading and the torque it produces), and the whole tick (the
    command, the torques applied, the observer step: the step kernel runs after the
    torques are sent); 2-DOF closed form and the largest shipped URDF model, arm7
    (read by models/robots/chain.py), called from Python; p50 / p99 / max.
P5  one 6 s device3d run (3-DOF URDF pair) on the default engine, warm and
    with a cold kernel cache, against the fastest of solve_ivp's RK45 and LSODA
    on the reference right-hand side (Pinocchio terms) with every row signal.

Times are min / median / max over repeats after a warm-up; compile time (a
cold cache) is reported separately, as the first call.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace

import numpy as np


def stats(xs):
    return f"min {min(xs):.4g}  median {statistics.median(xs):.4g}  max {max(xs):.4g}"


def _ivp_run(sc, ctl, rtol, atol, method="RK45", signals=False):
    """The straightforward implementation: solve_ivp on a numpy right-hand side, stopping at switching times.

    The right-hand side is the package's reference ``derivative`` (robot terms from the robot objects:
    the closed form, or Pinocchio for URDF robots). Rows at the scenario's output rate; with ``signals``,
    every recorded signal is then evaluated at every row (what a run of the package records).
    """
    from scipy.integrate import solve_ivp

    from bilateral.sim.engine import build_plant, reference_params
    from bilateral.sim.loop import derivative, measure, record_row
    opt = sc.options
    pl, lp = build_plant(sc.system, opt, ctl), reference_params(sc.system, ctl)
    e = np.zeros(0)
    y0 = np.concatenate([sc.system.q_m0, sc.system.qd_m0, sc.system.q_s0, sc.system.qd_s0])
    tm, ts, meas = measure(pl, 0.0, 0.0, y0, e)
    y = np.concatenate([y0, ctl.init(meas, tm, ts)])
    n_plant = 2 * (sc.system.master.n + sc.system.slave.n)
    zero = np.zeros(0)
    out, nfev = [], 0
    T, rate = opt.duration_s, opt.output_rate_hz
    edges = [0.0, *[b for b in sc.system.breakpoints if 0 < b < T], T]
    for a, b in zip(edges[:-1], edges[1:]):
        tp = 0.5 * (a + b)
        te = np.arange(round(a * rate), round(b * rate) + 1) / rate
        sol = solve_ivp(lambda t, yy: derivative(lp, pl, t, tp, yy, e, n_plant, True, zero, zero),
                        (a, b), y, method=method, rtol=rtol, atol=atol, t_eval=te)
        y = sol.y[:, -1]
        nfev += sol.nfev
        out.append(sol.y[:, :-1] if b < T else sol.y)
    rows = np.hstack(out).T
    if signals:
        from bilateral.sim.engine import signal_layout
        width = sum(signal_layout(sc.system, ctl).values()) - 2 + (rows.shape[1] - n_plant) + pl.n_m + pl.n_s \
            + pl.r * (pl.n_m + pl.n_s)
        buf = np.empty(width)
        for k, row in enumerate(rows):
            record_row(lp, pl, k / rate, row, e, buf)
    return rows, nfev


def _fastest_ivp(sc, ctl, x_ref, positions, repeats, signals=False):
    """The fastest of RK45 and LSODA at the loosest tolerance of a ladder that agrees with ``x_ref`` to 1e-7 m."""
    ladder = [(1e-4, 1e-6), (1e-5, 1e-7), (1e-6, 1e-8), (1e-7, 1e-9), (1e-8, 1e-10), (1e-9, 1e-11)]
    best = None
    for method in ("RK45", "LSODA"):
        for rtol, atol in ladder:
            rows, nfev = _ivp_run(sc, ctl, rtol, atol, method)
            dev = float(np.abs(positions(sc, rows) - x_ref).max())
            if dev < 1e-7:
                break
        times = []
        for _ in range(max(3, repeats)):
            t0 = time.perf_counter()
            _ivp_run(sc, ctl, rtol, atol, method, signals)
            times.append(time.perf_counter() - t0)
        print(f"    solve_ivp {method} rtol {rtol:g} ({nfev} evaluations, max |x - x_ours| {dev:.1e} m): "
              f"{stats(times)} s")
        if best is None or statistics.median(times) < statistics.median(best[1]):
            best = (method, times)
    return best


def _positions(sc, rows):
    m, s = sc.system.master, sc.system.slave
    xm = np.array([m.h(r[0:m.n]) for r in rows])
    xs = np.array([s.h(r[2 * m.n:2 * m.n + s.n]) for r in rows])
    return np.hstack([xm, xs])


def p5(repeats):
    """device3d (3-DOF URDF pair) on the default engine against Pinocchio + solve_ivp."""
    from bilateral.sim import kernels
    from bilateral.sim.engine import simulate
    from bilateral.studies.scenario import load_scenario
    sc = load_scenario("device3d")
    print("P5: one 6 s device3d run (3-DOF URDF pair), default engine vs Pinocchio + solve_ivp with every row signal")
    for name in sc.run:
        ctl = sc.controller(name)
        with tempfile.TemporaryDirectory() as d:            # a cold kernel cache (the loop itself stays compiled)
            old = os.environ.get("BILATERAL_CACHE_DIR")
            os.environ["BILATERAL_CACHE_DIR"] = d
            kernels._LOADED.clear()
            t0 = time.perf_counter()
            res = simulate(sc.system, ctl, sc.options, notify=lambda m: None)
            cold = time.perf_counter() - t0
            warm = []
            for _ in range(max(3, repeats)):
                t0 = time.perf_counter()
                res = simulate(sc.system, ctl, sc.options)
                warm.append(time.perf_counter() - t0)
            if old is None:
                del os.environ["BILATERAL_CACHE_DIR"]
            else:
                os.environ["BILATERAL_CACHE_DIR"] = old
            kernels._LOADED.clear()
        x = np.hstack([res["x_m"], res["x_s"]])
        print(f"  {name:<9s} {res.metadata['engine']}: {stats(warm)} s; first run with a cold kernel cache {cold:.1f} s")
        method, slow = _fastest_ivp(sc, ctl, x, _positions, 1, signals=True)
        print(f"  {'':<9s} -> {statistics.median(slow) / statistics.median(warm):.0f}x the fastest "
              f"(solve_ivp {method}, median over median)")


def p1(repeats):
    from bilateral.sim.engine import simulate
    from bilateral.studies.scenario import load_scenario
    sc = load_scenario("paper")
    print("P1: one 6 s paper run, continuous mode; generated engine vs scipy solve_ivp (the faster of RK45, LSODA)")
    ladder = [(1e-4, 1e-6), (1e-5, 1e-7), (1e-6, 1e-8), (1e-7, 1e-9), (1e-8, 1e-10), (1e-9, 1e-11)]
    for name in sc.run:
        ctl = sc.controller(name)
        t0 = time.perf_counter()
        res = simulate(sc.system, ctl, sc.options)
        first = time.perf_counter() - t0
        fast = []
        for _ in range(max(5, repeats)):
            t0 = time.perf_counter()
            res = simulate(sc.system, ctl, sc.options)
            fast.append(time.perf_counter() - t0)
        comp = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            simulate(sc.system, ctl, sc.options, engine="casadi")
            comp.append(time.perf_counter() - t0)
        x = np.hstack([res["x_m"], res["x_s"]])
        for a_rtol, a_atol in ladder:                # the same rule for the package's adaptive run
            adaptive = replace(sc.options, integrator="dopri5", rtol=a_rtol, atol=a_atol, max_step_s=0.05)
            res_a = simulate(sc.system, ctl, adaptive)
            if np.abs(np.hstack([res_a["x_m"], res_a["x_s"]]) - x).max() < 1e-7:
                break
        dp = []
        for _ in range(max(5, repeats)):
            t0 = time.perf_counter()
            res_a = simulate(sc.system, ctl, adaptive)
            dp.append(time.perf_counter() - t0)
        method, slow = _fastest_ivp(sc, ctl, x, _positions, repeats)
        dev_a = float(np.abs(np.hstack([res_a["x_m"], res_a["x_s"]]) - x).max())
        ivp = statistics.median(slow)

        def ratio(ours):       # median over median, and min over min (less sensitive to a busy machine)
            return f"{ivp / statistics.median(ours):.0f}x (min/min {min(slow) / min(ours):.0f}x)"
        print(f"  {name:<9s} the fastest straightforward run: solve_ivp {method}")
        print(f"  {'':<9s} {res.metadata['engine']}, RK4 1 ms: {stats(fast)} s -> {ratio(fast)}"
              f"  (first call, loading or compiling the kernels: {first:.2f} s)")
        print(f"  {'':<9s} {res_a.metadata['engine']}, dopri5 rtol {a_rtol:g} (max |x - x_rk4| {dev_a:.1e} m): "
              f"{stats(dp)} s -> {ratio(dp)}")
        print(f"  {'':<9s} casadi (the kernels on CasADi's virtual machine), RK4: median {statistics.median(comp):.3f} s"
              f" -> {ivp / statistics.median(comp):.1f}x")


def p2(repeats):
    print("P2: `bilateral reproduce` wall time from the shell (after one warm-up run: compiled kernels cached)")
    with tempfile.TemporaryDirectory() as d:
        subprocess.run(["bilateral", "reproduce", "--out", d], capture_output=True, text=True)
    times = []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            p = subprocess.run(["bilateral", "reproduce", "--out", d], capture_output=True, text=True)
            times.append(time.perf_counter() - t0)
        if p.returncode != 0:
            print("  reproduce failed:", p.stderr[-500:])
    print(f"  {stats(times)} s (exit status {p.returncode})")


MC_VARY = ["master.masses_kg=scale(0.8,1.2)", "slave.masses_kg=scale(0.8,1.2)",
           "master.disturbance[1].offset=scale(0.5,1.5)", "master.disturbance[1].amplitude=scale(0.5,1.5)",
           "master.disturbance[2].value=scale(0.5,1.5)", "slave.disturbance[1].offset=scale(0.5,1.5)",
           "slave.disturbance[1].amplitude=scale(0.5,1.5)", "slave.disturbance[2].value=scale(0.5,1.5)",
           "slave.initial_joint_angles_deg=offset(-5,5)"]


def p3(runs):
    from bilateral.studies.sweep import SweepSpec, parse_vary, run_sweep
    workers = os.cpu_count() or 1
    print(f"P3: Monte Carlo through the sweep, {runs} runs of the paper scenario (proposed, sampled 1 kHz), "
          f"{workers} processes")
    spec = SweepSpec("paper", ("proposed",), grid=(("simulation.mode", ("sampled",)),), monte_carlo=runs, seed=1,
                     vary=tuple(parse_vary(v) for v in MC_VARY))
    warm = SweepSpec("paper", ("proposed",), grid=(("simulation.mode", ("sampled",)),), monte_carlo=2, seed=1,
                     vary=spec.vary)
    with tempfile.TemporaryDirectory() as d:
        run_sweep(warm, os.path.join(d, "warm"), workers=1, figures=False)     # kernels compiled once, on disk
        t0 = time.perf_counter()
        out = run_sweep(spec, os.path.join(d, "mc"), workers=workers, figures=False)
        el = time.perf_counter() - t0
    ok = sum(r["status"] == "completed" for r in out.rows)
    rms = [r["disturbance-free.e_P_rms"] for r in out.rows if r["status"] == "completed"]
    print(f"  {runs} runs in {el:.2f} s: {runs / el * 60:.0f} runs/min (10,000 runs: {10000 / runs * el:.1f} s);"
          f" {ok} completed; RMS e_P, disturbance-free phase: median {np.median(rms):.3e} m")


MC_REALISTIC_VARY = ["master.masses_kg=scale(0.8,1.2)", "slave.masses_kg=scale(0.8,1.2)"]


def p6(runs):
    import csv

    from bilateral.studies.sweep import SweepSpec, parse_vary, run_sweep
    workers = os.cpu_count() or 1
    print(f"P6: Monte Carlo through the sweep, {runs} runs of paper-realistic (proposed; noise, jitter, losses and "
          f"plant masses drawn per run), {workers} processes")
    vary = tuple(parse_vary(v) for v in MC_REALISTIC_VARY)

    def spec(n, chunk=20):
        return SweepSpec("paper-realistic", ("proposed",), monte_carlo=n, seed=1, vary=vary, chunk_size=chunk)

    def table(path):
        with open(path, newline="") as fh:
            return list(csv.DictReader(fh))

    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        run_sweep(spec(2), os.path.join(d, "warm"), workers=1, figures=False)   # kernels compiled once, on disk
        print(f"  first run (kernels compiled or loaded): {time.perf_counter() - t0:.1f} s")
        t0 = time.perf_counter()
        out = run_sweep(spec(runs), os.path.join(d, "mc"), workers=workers, figures=False)
        el = time.perf_counter() - t0
        same = min(runs, 200)
        one = run_sweep(spec(same, chunk=7), os.path.join(d, "one"), workers=1, figures=False)
        identical = table(one.table) == table(out.table)[:same] if same == runs else \
            table(one.table) == [r for r in table(out.table) if int(r["variant"]) < same]
    ok = [r for r in out.rows if r["status"] == "completed"]
    rms = [r["constant.e_P_rms"] for r in ok]
    print(f"  {runs} runs in {el:.2f} s: {runs / el * 60:.0f} runs/min (10,000 runs: {10000 / runs * el:.1f} s); "
          f"{len(ok)} completed; RMS e_P, constant phase: median {np.median(rms):.3e} m, "
          f"90th percentile {np.percentile(rms, 90):.3e} m")
    print(f"  the first {same} runs on 1 process in chunks of 7: {'identical' if identical else 'DIFFERENT'}")


def _latency(f, calls):
    lat = []
    for _ in range(calls):
        t0 = time.perf_counter_ns()
        f()
        lat.append((time.perf_counter_ns() - t0) / 1e3)
    return f"p50 {np.percentile(lat, 50):.1f} us, p99 {np.percentile(lat, 99):.1f} us, max {max(lat):.1f} us"


def p4(calls):
    """The controller site's tick: its command and its step (observers), the two kernels of
    :mod:`bilateral.realtime.native`, called from Python; checked against the reference tick (the equations)."""
    from bilateral.control.tick import Readings, tick_command, tick_observe, tick_params
    from bilateral.realtime.native import _tick_kernels
    from bilateral.studies.scenario import load_scenario
    print(f"P4: controller tick latency over {calls} ticks: readings to torques (the command kernel), and the whole "
          "tick (the command, then the step with the torques applied); p50 / p99 / max")
    sc = load_scenario("paper")
    rng = np.random.default_rng(0)

    def reads_at(n_m, n_s, r, q_m, q_s):
        return (Readings(q_m + rng.normal(0, 1e-3, n_m), rng.normal(0, 0.1, n_m), rng.normal(0, 5, r),
                         q_s + rng.normal(0, 1e-3, n_s), rng.normal(0, 0.1, n_s), rng.normal(0, 5, r)),
                (np.zeros(r), np.zeros(r)))

    def bench(label, c, model_m, model_s, system, rs):
        ref = tick_params(c, rate_hz=1000.0, force_channel="analytic")
        t0 = time.perf_counter()
        _, command, step, handed = _tick_kernels(ref._replace(ctl_m=model_m, ctl_s=model_s), c.master.n, c.slave.n, None)
        first = time.perf_counter() - t0
        nm, ns = c.master.n, c.slave.n
        us = [np.concatenate(a + b) for a, b in rs]
        dev = 0.0
        for (a, b), u in list(zip(rs, us))[:20]:
            st = rng.normal(0, 1, c.state_size)
            tau_m, tau_s, aux = tick_command(ref, st, 0.1, a, b)
            obs = np.concatenate((tau_m, tau_s))
            want = tick_observe(ref, aux, tau_m, tau_s)
            out = command._out(st, u, 0.1)
            got = step._out(st, np.concatenate((u, out[nm + ns + len(aux.sig):], obs, [1.0])), 0.1)
            dev = max(dev, float(np.abs(out[:nm + ns] - obs).max()), float(np.abs(got - want).max()) if want.size else 0.0)
        ui = iter(us * 2)
        state = [np.zeros(c.state_size)]
        k = us[0].size
        u2 = np.zeros(k + handed + nm + ns + 1)
        nsig = sum(int(x) for _, x in c.law.signals(c.params))

        def one():                 # the command, the torques applied (here: as commanded), the step
            u2[:k] = next(ui)
            out = command._out(state[0], u2[:k], 0.1)
            u2[k:k + handed] = out[nm + ns + nsig:]
            u2[k + handed:k + handed + nm + ns] = out[:nm + ns]
            u2[-1] = 1.0
            state[0] = step._out(state[0], u2, 0.1)
        ci = iter(us * 2)

        def to_torques():          # readings in, torques out: the command alone
            command._out(state[0], next(ci), 0.1)
        one()
        to_torques()
        print(f"  {label}: readings to torques {_latency(to_torques, calls)}")
        print(f"  {' ' * len(label)}  whole tick {_latency(one, calls)}")
        print(f"    agrees with the reference tick to {dev:.1e}; trace + compile (or load) {first:.1f} s")
    bench("2-DOF closed form, generated tick", sc.controller("proposed"), sc.system.master.params,
          sc.system.slave.params, sc.system, [reads_at(2, 2, 2, sc.system.q_m0, sc.system.q_s0) for _ in range(calls)])
    try:
        from bench_robots import arm7_system
        from bilateral.control import build_controller
        sys7 = arm7_system()
    except ImportError as err:
        print(f"  URDF: skipped ({err})")
        return
    c7 = build_controller("proposed", sys7)
    bench("7-DOF URDF arm pair, generated tick (URDF chain model)", c7, sys7.master.traceable_model(),
          sys7.slave.traceable_model(), sys7, [reads_at(7, 7, 3, sys7.q_m0, sys7.q_s0) for _ in range(calls)])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--mc-runs", type=int, default=2000)
    ap.add_argument("--calls", type=int, default=20000)
    ap.add_argument("--only", default="P1,P2,P3,P4,P5,P6")
    args = ap.parse_args()
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}")
    todo = set(args.only.upper().split(","))
    if "P1" in todo:
        p1(args.repeats)
    if "P2" in todo:
        p2(args.repeats)
    if "P3" in todo:
        p3(args.mc_runs)
    if "P4" in todo:
        p4(args.calls)
    if "P5" in todo:
        p5(args.repeats)
    if "P6" in todo:
        p6(args.mc_runs)


if __name__ == "__main__":
    main()
