"""Core speed figures: one 6 s paper run per controller, and a whole `bilateral reproduce`.

    python benchmarks/bench_core.py [--repeats N]

Prints min / median / max wall time per controller run (continuous mode, the
paper scenario, after one warm-up run) and the wall time of `bilateral
reproduce` (four controllers, metrics, figures) started from the shell.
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

from bilateral.sim.engine import simulate
from bilateral.studies.scenario import load_scenario


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--mode", default="continuous", choices=("continuous", "sampled"))
    args = ap.parse_args()
    sc = load_scenario("paper", {"simulation.mode": args.mode})
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}")
    print(f"paper scenario, {args.mode} mode, {sc.options.duration_s:g} s simulated, "
          f"RK4 step <= {sc.options.max_step_s:g} s")
    print(f"{'controller':<10s} {'min [s]':>9s} {'median [s]':>11s} {'max [s]':>9s}")
    for name in sc.run:
        ctl = sc.controller(name)
        simulate(sc.system, ctl, sc.options)             # warm-up
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            res = simulate(sc.system, ctl, sc.options)
            times.append(time.perf_counter() - t0)
            assert res.completed, res.stop_reason
        print(f"{name:<10s} {min(times):9.3f} {statistics.median(times):11.3f} {max(times):9.3f}")
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        p = subprocess.run(["bilateral", "reproduce", "--out", d, "--mode", args.mode], capture_output=True, text=True)
        wall = time.perf_counter() - t0
    print(f"bilateral reproduce ({args.mode}, 4 controllers, metrics, 5 figures): {wall:.2f} s wall, "
          f"exit status {p.returncode}")
    return 0 if p.returncode == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
