"""Predicted delay margins against simulation, one tick either side, for every controller on one scenario.

For each controller ``bilateral analyse`` predicts the split delay margin d* (both directions d ticks: the delay
study's round trip 2 d). This script then simulates the loop at d* − 1 and d* ticks each way, twice:

* **as the delay study runs it** (the scenario's own signals, its phases; the verdict: the simulator's stop
  conditions within the run), and
* **with the signals frozen** at their values at t = 0 (the time-invariant loop the analysis linearised), where the
  growth rate of the joint speeds' envelope in its linear regime (:func:`envelope_rate`) is measured beside the
  predicted one,
  σ = rate · ln ρ (1/s; ρ the spectral radius of the delayed loop).

A controller stable at every delay is simulated at the largest delay searched (500 ticks each way at 1 kHz); one
unstable without any delay is simulated without one.

    python benchmarks/margin_check.py                     # paper
    python benchmarks/margin_check.py --scenario device3d --csv device3d_margins.csv
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import sys
import time

import numpy as np

from bilateral.control import CONTROLLERS
from bilateral.studies.analyse import analyse, frozen_signal_overrides
from bilateral.studies.effects import BASE
from bilateral.studies.pool import run_local

#: the envelope's windows (s), the time it is fitted over (s), the start of the fit (s), the rounding floor (relative
#: to the envelope's largest) and the largest speed (rad/s) still counted as the linear regime
WINDOW_S = 0.1
SPAN_S = 1.5
SETTLE_S = 0.5
FLOOR = 1e-9
LINEAR_RAD_S = 1.0


def network(ticks: int, rate_hz: float) -> dict:
    if ticks == 0:
        return {}
    one = {"delay_s": ticks / rate_hz}
    return {"network": {"placement": "master", "measurements": dict(one), "commands": dict(one)}}


def envelope_rate(t, speeds) -> float | None:
    """The growth rate (1/s) of the envelope of ‖q̇‖ in its linear regime: the log of its maxima over windows of
    WINDOW_S fitted against time over the last SPAN_S of the windows after SETTLE_S where it lies between the
    rounding floor (FLOOR × its largest) and LINEAR_RAD_S (beyond, the run has left the linearisation)."""
    edges = np.arange(0.0, t[-1] + WINDOW_S, WINDOW_S)
    centres, maxima = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        sel = (t > a) & (t <= b)
        if sel.any():
            centres.append(0.5 * (a + b))
            maxima.append(float(speeds[sel].max()))
    centres, maxima = np.array(centres), np.array(maxima)
    ok = (centres > SETTLE_S) & (maxima > FLOOR * maxima.max()) & (maxima < LINEAR_RAD_S)
    if ok.sum() < 4:
        return None
    c, m = centres[ok], maxima[ok]
    keep = c >= c[-1] - SPAN_S
    if keep.sum() < 4:
        return None
    return float(np.polyfit(c[keep], np.log(m[keep]), 1)[0])


def run_one(task):
    """``(scenario, controller, ticks, frozen)`` → verdict, stop time, envelope growth rate."""
    from bilateral.sim.engine import simulate
    from bilateral.studies.scenario import load_scenario
    scenario, name, ticks, frozen, rate = task
    ov = {**BASE, **network(ticks, rate)}
    if frozen:
        ov.update(frozen_signal_overrides(scenario))
    sc = load_scenario(scenario, ov)
    res = simulate(sc.system, sc.controller(name), sc.options, notify=lambda _: None)
    speeds = np.linalg.norm(np.concatenate([res["qd_m"], res["qd_s"]], axis=1), axis=1)
    return {"status": "stable" if res.completed else "unstable",
            "stop_s": None if res.completed else res.metadata["stop_time_s"],
            "growth": envelope_rate(res.t, speeds) if len(res.t) > 10 else None}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--controllers", nargs="*", default=list(CONTROLLERS))
    ap.add_argument("--processes", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--csv", help="also write the table here")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    a = analyse(args.scenario, args.controllers)
    t_an = time.perf_counter() - t0
    rate = a.rate_hz
    from bilateral.analysis.margins import radius_at, radius_of
    plan, tasks = [], []
    for name, c in a.controllers.items():
        m = c.margins["split"]
        if m.ticks is None:
            ds = [m.searched]
        elif m.ticks == 0:
            ds = [0]
        else:
            ds = [d for d in (m.ticks - 1, m.ticks) if d >= m.least]
        for d in ds:
            if d == 0:
                rho = radius_of(c.ideal)
            elif d <= 60:
                rho = radius_at(c.delayed, d, d)
            else:
                rho = None                 # too large for the eigenvalues here; the winding test says stable
            predicted = "unstable" if (m.ticks is not None and d >= m.ticks) else "stable"
            plan.append((name, d, predicted, rho))
            for frozen in (False, True):
                tasks.append((args.scenario, name, d, frozen, rate))
    t1 = time.perf_counter()
    out: dict = {}
    run_local(run_one, range(len(tasks)), tasks.__getitem__, max(1, min(args.processes, len(tasks))),
              lambda i, row: out.__setitem__(i, row))
    rows = []
    print(f"{args.scenario}: analysis of {len(a.controllers)} controllers in {t_an:.1f} s; {len(tasks)} runs in "
          f"{time.perf_counter() - t1:.0f} s")
    print(f"{'controller':>10s} {'ticks':>6s} {'RTT ms':>7s} {'predicted':>10s} {'ρ':>9s} {'σ 1/s':>8s} "
          f"{'study run':>18s} {'frozen run':>18s} {'σ sim 1/s':>10s}")
    for k, (name, d, predicted, rho) in enumerate(plan):
        study, frozen = out[2 * k], out[2 * k + 1]
        sigma = None if rho is None else rate * math.log(rho)

        def verdict(r):
            return r["status"] if r["stop_s"] is None else f"unstable {r['stop_s']:.2f} s"
        g = frozen["growth"]
        print(f"{name:>10s} {d:6d} {2e3 * d / rate:7g} {predicted:>10s} "
              f"{'-' if rho is None else f'{rho:9.6f}':>9s} {'-' if sigma is None else f'{sigma:8.3f}':>8s} "
              f"{verdict(study):>18s} {verdict(frozen):>18s} {'-' if g is None else f'{g:10.3f}':>10s}")
        rows.append({"controller": name, "ticks": d, "round_trip_ms": 2e3 * d / rate, "predicted": predicted,
                     "radius": rho, "sigma_predicted": sigma, "study_run": study["status"],
                     "study_stop_s": study["stop_s"], "frozen_run": frozen["status"],
                     "frozen_stop_s": frozen["stop_s"], "sigma_simulated": g})
    if args.csv:
        with open(args.csv, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
