"""Per-tick controller cost and 6 s run wall time for robots of growing size.

    python benchmarks/bench_robots.py [--repeats N]

Pairs: the paper's 2-DOF closed form, the same arms as URDF (Pinocchio), the
3-DOF device pair (URDF) and a 7-DOF arm pair (URDF, redundant for r = 3, with
the null-space posture controller). For each: the cost of one controller tick
of the proposed controller (both robots' model terms + the control law +
observer derivative; median of many calls) and the wall time of a 6 s
continuous-mode run (RK4, 1 ms step) on the default engine (with numba:
``generated`` (CasADi kernels, URDF robots through their chain model); reference
Python otherwise), after a warm-up run. Needs the pinocchio extra. The fast
controller step is measured by bench_speed.py (P4).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np

from bilateral.control import build_controller
from bilateral.models.interaction import Contact
from bilateral.models.signals import Piecewise
from bilateral.models.system import TeleoperationSystem
from bilateral.sim.engine import build_plant, reference_params, simulate
from bilateral.sim.loop import call_law, measure
from bilateral.sim.options import SimulationOptions
from bilateral.studies.scenario import load_scenario, parse_scenario, read_scenario_data


def arm7_system():
    from bilateral.models.robots.urdf import URDFRobot
    m = URDFRobot("arm7", "ee", "xyz", name="master")
    s = URDFRobot("arm7", "ee", "xyz", name="slave")
    q0 = np.radians([0.0, 30.0, 0.0, -60.0, 0.0, 45.0, 0.0])
    fh = Piecewise.from_pieces([(0.0, [15.0, 3.0, 8.0], [-10.0, 8.0, -5.0], [np.pi, np.pi, 2 * np.pi],
                                 [np.pi / 2, 0.0, np.pi / 2])])
    z3, z7 = np.zeros(3), np.zeros(7)
    d = Piecewise.from_pieces([(0.0, z7, z7, z7, z7), (2.0, np.full(7, 2.0), np.full(7, 1.0), np.full(7, 2.0), z7),
                               (4.0, np.full(7, 2.0), z7, z7, z7)])
    return TeleoperationSystem(m, s, Contact(50.0, 500.0, fh), Contact(30.0, 800.0, Piecewise.constant(z3)), d, d,
                               q_m0=q0, q_s0=q0 + np.radians([2, -2, 1, 2, 0, -1, 1]), alpha=1.0, beta=0.5)


def paper_as_urdf():
    """The paper scenario with both arms loaded from their shipped URDF files."""
    data, source = read_scenario_data("paper")
    for side in ("master", "slave"):
        t = data[side]
        for key in ("masses_kg", "lengths_m"):
            t.pop(key)
        t.update(model="urdf", urdf=f"planar2link_{side}", task_axes="xy", gravity_m_s2=[0.0, -9.81, 0.0])
    return parse_scenario(data, source)


def pairs():
    yield "2-DOF closed form", load_scenario("paper").system
    yield "2-DOF URDF", paper_as_urdf().system
    yield "3-DOF device pair (URDF)", load_scenario("device3d").system
    yield "7-DOF arm pair (URDF)", arm7_system()


def tick_cost(system, controller, calls):
    """Reference-path (plain Python) cost of one tick: both robots' terms + the law."""
    y = np.concatenate([system.q_m0, system.qd_m0 + 0.1, system.q_s0, system.qd_s0 - 0.1])
    _, _, meas = measure(build_plant(system, SimulationOptions()), 0.0, 0.0, y, np.zeros(0))
    lp = reference_params(system, controller)
    state = controller.init(meas, *(r.terms(q, qd) for r, q, qd in ((system.master, meas.q_m, meas.qd_m),
                                                                      (system.slave, meas.q_s, meas.qd_s))))
    times = []
    for _ in range(calls):
        t0 = time.perf_counter()
        tm = system.master.terms(meas.q_m, meas.qd_m)
        ts = system.slave.terms(meas.q_s, meas.qd_s)
        call_law(lp, state, meas, tm, ts)
        times.append(time.perf_counter() - t0)
    return np.percentile(times, [50, 99]) * 1e6


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--calls", type=int, default=5000)
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}")
    print("proposed controller; tick = both robots' model terms + control law + observer derivative")
    print(f"{'pair':<26s} {'n_m/n_s/r':>9s} {'tick p50 [us]':>14s} {'tick p99 [us]':>14s} "
          f"{'6 s run min [s]':>16s} {'median [s]':>11s}")
    for label, system in pairs():
        ctl = build_controller("proposed", system)
        p50, p99 = tick_cost(system, ctl, args.calls)
        opts = SimulationOptions(duration_s=6.0)
        simulate(system, ctl, SimulationOptions(duration_s=0.01))     # warm-up: load or compile the kernels
        runs = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            res = simulate(system, ctl, opts)
            runs.append(time.perf_counter() - t0)
        status = f"  [{res.metadata['engine']}]" + ("" if res.completed else f"  (stopped: {res.stop_reason})")
        dims = f"{system.master.n}/{system.slave.n}/{system.master.r}"
        print(f"{label:<26s} {dims:>9s} {p50:14.1f} {p99:14.1f} {min(runs):16.2f} "
              f"{statistics.median(runs):11.2f}{status}")


if __name__ == "__main__":
    main()
