"""Speed figures P1-P4, measured side by side in one process run.

    python benchmarks/bench_speed.py [--repeats N] [--mc-runs N] [--only P1,P2,P3,P4]

P1  one 6 s paper run per controller, continuous mode, compiled engine, against a
    straightforward implementation contained here: scipy ``solve_ivp`` (RK45) on a
    numpy right-hand side made of the package's equation functions, at tolerances
    that reach 1e-7 m agreement; the two trajectories are compared.
P2  ``bilateral reproduce`` from the shell (four controllers, metrics, figures).
P3  Monte Carlo throughput: the paper scenario, proposed controller, sampled at
    1 kHz, with randomised plant masses (±20 %), disturbance amplitudes (±50 %)
    and initial slave pose (±5°), on all local cores (process pool).
P4  controller step latency (measurements in, torques out, observer update):
    2-DOF closed form (compiled) and the largest shipped URDF model (Pinocchio
    terms + compiled law), p50 / p99 / max.

Times are min / median / max over repeats after a warm-up; compile time is
reported separately.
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
from concurrent.futures import ProcessPoolExecutor

import numpy as np


def stats(xs):
    return f"min {min(xs):.4g}  median {statistics.median(xs):.4g}  max {max(xs):.4g}"


def p1(repeats):
    from scipy.integrate import solve_ivp

    from bilateral.scenario import load_scenario
    from bilateral.simulate import _reference_params, build_plant, derivative, measure, simulate
    sc = load_scenario("paper")
    print("P1: one 6 s paper run, continuous mode; compiled engine vs scipy solve_ivp (RK45)")
    for name in sc.run:
        ctl = sc.controller(name)
        t0 = time.perf_counter()
        simulate(sc.system, ctl, sc.options, engine="compiled")
        compile_s = time.perf_counter() - t0
        fast = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            res = simulate(sc.system, ctl, sc.options, engine="compiled")
            fast.append(time.perf_counter() - t0)
        # the straightforward implementation: numpy RHS from the package's functions, solve_ivp
        pl, lp = build_plant(sc.system, sc.options), _reference_params(sc.system, ctl)
        y0 = np.concatenate([sc.system.q_m0, sc.system.qd_m0, sc.system.q_s0, sc.system.qd_s0])
        tm, ts, meas = measure(pl, 0.0, 0.0, y0)
        y0 = np.concatenate([y0, ctl.init(meas, tm, ts)])
        n_plant = 2 * (sc.system.master.n + sc.system.slave.n)
        zero = np.zeros(sc.system.master.n)
        slow, rows = [], None
        for _ in range(max(1, repeats // 2)):
            t0 = time.perf_counter()
            y, out = y0, []
            edges = [0.0, *[b for b in sc.system.breakpoints if 0 < b < 6.0], 6.0]
            for a, b in zip(edges[:-1], edges[1:]):      # stop at the switching times
                tp = 0.5 * (a + b)
                te = np.arange(round(a * 1000), round(b * 1000) + 1) / 1000.0
                sol = solve_ivp(lambda t, yy: derivative(lp, pl, t, tp, yy, n_plant, True, zero, zero),
                                (a, b), y, method="RK45", rtol=1e-9, atol=1e-11, t_eval=te)
                y = sol.y[:, -1]
                out.append(sol.y[:, :-1] if b < 6.0 else sol.y)
            slow.append(time.perf_counter() - t0)
            rows = np.hstack(out).T
        q = np.hstack([res["q_m"], res["q_s"]])
        ref_q = np.hstack([rows[:, 0:2], rows[:, 4:6]])
        dev = np.abs(q - ref_q).max()
        print(f"  {name:<9s} compiled: {stats(fast)} s (first call incl. compile/load {compile_s:.2f} s)")
        print(f"  {'':<9s} solve_ivp: {stats(slow)} s;  ratio (median) {statistics.median(slow) / statistics.median(fast):.1f}x;"
              f"  max |q - q_ivp| = {dev:.1e} rad")


def p2(repeats):
    print("P2: `bilateral reproduce` wall time from the shell")
    times = []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            p = subprocess.run(["bilateral", "reproduce", "--out", d], capture_output=True, text=True)
            times.append(time.perf_counter() - t0)
        if p.returncode != 0:
            print("  reproduce failed:", p.stderr[-500:])
    print(f"  {stats(times)} s (exit status {p.returncode})")


def _mc_chunk(args):
    seeds, = args
    from bilateral.scenario import load_scenario
    from bilateral.simulate import simulate
    out = []
    for seed in seeds:
        rng = np.random.default_rng(seed)
        mm = (np.array([2.0, 1.0]) * rng.uniform(0.8, 1.2, 2)).tolist()
        ms = (np.array([4.6, 2.3]) * rng.uniform(0.8, 1.2, 2)).tolist()
        k = rng.uniform(0.5, 1.5)
        qs = (np.array([60.0, -55.0]) + rng.uniform(-5, 5, 2)).tolist()
        ov = {"simulation.mode": "sampled", "simulation.rate_hz": 1000.0, "master.masses_kg": mm,
              "slave.masses_kg": ms, "slave.initial_joint_angles_deg": qs}
        sc = load_scenario("paper", ov)
        for side in ("master", "slave"):
            d = sc.data[side]["disturbance"]
            for piece in d[1:]:
                for key in ("offset", "amplitude", "value"):
                    if key in piece:
                        piece[key] = [v * k for v in piece[key]]
        from bilateral.scenario import parse_scenario
        sc = parse_scenario(sc.data, sc.source)
        res = simulate(sc.system, sc.controller("proposed"), sc.options)
        out.append(float(np.sqrt(np.mean(np.sum(res["e_P"] ** 2, axis=1)))))
    return out


def p3(runs):
    workers = os.cpu_count() or 1
    print(f"P3: Monte Carlo, {runs} runs of the paper scenario (proposed, sampled 1 kHz), {workers} processes")
    chunks = [list(range(i, runs, workers)) for i in range(workers)]
    with ProcessPoolExecutor(workers) as ex:
        list(ex.map(_mc_chunk, [([0],)] * workers))           # warm-up: import, load compiled code
        t0 = time.perf_counter()
        res = [x for part in ex.map(_mc_chunk, [(c,) for c in chunks]) for x in part]
        el = time.perf_counter() - t0
    print(f"  {runs} runs in {el:.2f} s: {runs / el * 60:.0f} runs/min "
          f"(10,000 runs would take {10000 / runs * el:.0f} s); RMS e_P over runs: median {np.median(res):.2e} m")


def p4(calls):
    from bilateral.controllers.base import Measurement
    from bilateral.fast import call_law_compiled, controller_step_compiled
    from bilateral.scenario import load_scenario
    print(f"P4: controller step latency over {calls} ticks (p50 / p99 / max)")
    sc = load_scenario("paper")
    ctl, s = sc.controller("proposed"), sc.system
    lp, mm, ms = ctl.params, s.master.params, s.slave.params
    rng = np.random.default_rng(0)

    def meas_at(n_m, n_s, r, q_m, q_s):
        return Measurement(0.1, q_m + rng.normal(0, 1e-3, n_m), rng.normal(0, 0.1, n_m),
                           q_s + rng.normal(0, 1e-3, n_s), rng.normal(0, 0.1, n_s),
                           rng.normal(0, 5, r), rng.normal(0, 5, r), np.zeros(r), np.zeros(r))
    state = np.zeros(ctl.state_size)
    meas = meas_at(2, 2, 2, s.q_m0, s.q_s0)
    controller_step_compiled(lp, mm, ms, state, meas, 1e-3)
    lat = []
    for _ in range(calls):
        meas = meas_at(2, 2, 2, s.q_m0, s.q_s0)
        t0 = time.perf_counter_ns()
        tau_m, tau_s, state = controller_step_compiled(lp, mm, ms, state, meas, 1e-3)
        lat.append((time.perf_counter_ns() - t0) / 1e3)
    print(f"  2-DOF closed form (compiled): p50 {np.percentile(lat, 50):.1f} us, p99 {np.percentile(lat, 99):.1f} us,"
          f" max {max(lat):.1f} us")
    try:
        from bench_robots import arm7_system
        from bilateral.controllers import build_controller
        sys7 = arm7_system()
    except ImportError as err:
        print(f"  URDF: skipped ({err})")
        return
    c7 = build_controller("proposed", sys7)
    lp7, state = c7.params, np.zeros(c7.state_size)
    meas = meas_at(7, 7, 3, sys7.q_m0, sys7.q_s0)
    tm, ts = sys7.master.terms(meas.q_m, meas.qd_m), sys7.slave.terms(meas.q_s, meas.qd_s)
    call_law_compiled(lp7, state, meas, tm, ts)
    lat = []
    for _ in range(calls):
        meas = meas_at(7, 7, 3, sys7.q_m0, sys7.q_s0)
        t0 = time.perf_counter_ns()
        tm, ts = sys7.master.terms(meas.q_m, meas.qd_m), sys7.slave.terms(meas.q_s, meas.qd_s)
        tau_m, tau_s, sd, _ = call_law_compiled(lp7, state, meas, tm, ts)
        state = state + 1e-3 * sd
        lat.append((time.perf_counter_ns() - t0) / 1e3)
    print(f"  7-DOF URDF arm pair (Pinocchio terms + compiled law): p50 {np.percentile(lat, 50):.1f} us, "
          f"p99 {np.percentile(lat, 99):.1f} us, max {max(lat):.1f} us")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--mc-runs", type=int, default=200)
    ap.add_argument("--calls", type=int, default=20000)
    ap.add_argument("--only", default="P1,P2,P3,P4")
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


if __name__ == "__main__":
    main()
