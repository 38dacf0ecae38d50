"""The predicted transmitted impedance against a simulated small-amplitude sinusoidal test, every controller.

For each controller whose loop is stable at its least delay, ``bilateral analyse`` predicts Z_t = F_h / V_h (the
impedance the operator feels, r × r; :mod:`bilateral.analysis.transparency`) at five frequencies. The simulator
then runs the loop with its signals frozen and a 0.1 N sinusoid added to the operator's exogenous force on one
axis at a time, and Z_t is fitted from the settled response (:func:`bilateral.studies.analyse.simulated_impedance`).
Printed per controller and frequency: |Z_t| predicted, the ratio to the environment's scaled impedance, and the
relative error ‖Z_sim − Z_pred‖ / ‖Z_pred‖ (Frobenius).

    python benchmarks/transparency_check.py                 # paper
    python benchmarks/transparency_check.py --scenario device3d --controllers proposed 4ch
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from bilateral.control import CONTROLLERS
from bilateral.studies.analyse import CHECK_HZ, analyse, simulated_impedance
from bilateral.studies.pool import run_local


def run_one(task):
    scenario, name, hz = task
    try:
        return simulated_impedance(scenario, name, hz)
    except Exception as err:           # reported in the table
        return f"{type(err).__name__}: {err}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--controllers", nargs="*", default=list(CONTROLLERS))
    ap.add_argument("--processes", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    a = analyse(args.scenario, args.controllers, families=("split",), max_round_trip_ms=2.0)
    stable = {n: c for n, c in a.controllers.items() if c.transparency is not None}
    print(f"{args.scenario}: {len(stable)} of {len(a.controllers)} controllers stable at their least delay "
          f"(analysed in {time.perf_counter() - t0:.1f} s); not tested: "
          f"{', '.join(n for n in a.controllers if n not in stable) or 'none'}")
    tasks = [(args.scenario, n, hz) for n in stable for hz in CHECK_HZ]
    t1 = time.perf_counter()
    sim: dict = {}
    run_local(run_one, range(len(tasks)), tasks.__getitem__, max(1, min(args.processes, len(tasks))),
              lambda i, z: sim.__setitem__(i, z))
    print(f"{len(tasks)} sinusoidal tests (two runs each) in {time.perf_counter() - t1:.0f} s")
    print(f"{'controller':>10s} {'Hz':>5s} {'|Z_t| N·s/m':>12s} {'Z_t/Z_e (x)':>18s} {'error':>9s}")
    worst = 0.0
    for i, (_, n, hz) in enumerate(tasks):
        tr = stable[n].transparency
        k = int(np.argmin(np.abs(tr["hz"] - hz)))
        Zp = tr["Z_t"][k]
        ratio = tr["ratio"][k, 0]
        if isinstance(sim[i], str):
            print(f"{n:>10s} {hz:5g} {np.abs(Zp[0, 0]):12.4g} {ratio.real:+8.3f}{ratio.imag:+8.3f}j  {sim[i]}")
            continue
        err = float(np.linalg.norm(sim[i] - Zp) / np.linalg.norm(Zp))
        worst = max(worst, err)
        print(f"{n:>10s} {hz:5g} {np.abs(Zp[0, 0]):12.4g} {ratio.real:+8.3f}{ratio.imag:+8.3f}j {err:9.2e}")
    print(f"largest relative error {worst:.2e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
