"""The bilateral benchmark: ``bilateral bench`` runs the suite :data:`VERSION` and writes one table.

The suite crosses its **cases** (:data:`CASES`: free motion, the paper's contact, a stiff and a soft wall in
MuJoCo, a human-arm operator, ``device3d``, ``redundant``) with its **network profiles** (:data:`NETWORKS_MS`: the
one-way delay of each direction, with jitter of :data:`JITTER_SHARE` of the delay and :data:`LOSS` of the packets
lost in bursts of :data:`BURST`, from 10 ms on) and every registered controller. Every run is the case's scenario
as a 1 kHz digital controller for :data:`DURATION_S` seconds (a centralised controller at the master's site, a
site-local law's halves at both). Per run (``bench.csv``):

==================== ===========================================================================================
column               meaning
==================== ===========================================================================================
status               ``stable`` (every tick ran), ``unstable`` (the simulator's stop conditions ended the run:
                     ``stop_time_s`` and ``cause`` say when and why) or ``invalid`` (it could not be built)
e_P_rms_m, e_F_rms_N RMS of ‖e_P‖ = ‖x_m − α x_s‖ and ‖e_F‖ = ‖f_h + β f_e‖ over t ≥ :data:`SETTLE_S` (stable runs)
impedance_error      abs(k_felt / ((β/α) k_e) − 1): the stiffness the operator feels against the environment's,
                     scaled (:func:`~bilateral.studies.effects.felt_stiffness_ratio`, measured in the run; none
                     where the environment force hardly varies, as in free motion)
energy_generated_J   the largest net energy the teleoperator delivered out of its two ports, ``max_t ∫ (σ ẋ_mᵀ
                     f_h + σ ẋ_sᵀ f_e) dt`` (0 for one that only absorbed; a passive teleoperator delivers at most
                     what it stored at the start: a coupling's spring holds ½ K ‖x_m − α x_s‖² when the robots
                     start apart, as the paper's do, 5° off)
max_stiffness_N_m    the stiffest environment of the grid :data:`~bilateral.studies.analyse.ZWIDTH_STIFFNESS_N_M`
                     the controller renders stably at the profile's round trip, with every softer one stable too
                     (the Z-width, from the linearised loop of :mod:`bilateral.analysis`: whole-tick delays, no
                     jitter or loss; only for the cases on the project's plant, which CasADi traces)
==================== ===========================================================================================

The **score** of a stable run is the geometric mean of its two RMS errors (free of their units); in each cell
(case × network) the controllers are ranked by it, every unstable run after every stable one (a later stop
ranking higher). **Hidden variants** (``--variants N --seed S``) redraw, per variant and case, the robots' masses
(×:data:`VARIANT_MASS`), the environment's stiffness and damping (×:data:`VARIANT_ENVIRONMENT`, log-uniform) and
every delay (×:data:`VARIANT_DELAY`), and report how far each cell's ranking holds: Kendall's τ against the
shipped case's, and each controller's mean rank shift.

Results do not depend on the worker count: each run is seeded by its scenario, the rows are written in the
suite's order, and the wall times are kept out of the table (``bench.json`` has them).
"""

from __future__ import annotations

import csv
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bilateral._files import atomic_path
from bilateral.control import CONTROLLERS
from bilateral.sim.options import SimulationError
from bilateral.sim.plants import PlantError
from bilateral.sim.result import RunStatus
from bilateral.studies.pool import WorkerDied, run_dask, run_local
from bilateral.studies.scenario import ScenarioError, load_scenario, read_scenario_data

#: the suite's version: a change of its cases, networks, metrics or their definitions is a new version
VERSION = "bench-v1"
#: every run: this long, as a digital controller at this rate (s, Hz)
DURATION_S = 4.0
RATE_HZ = 1000.0
#: the RMS errors are taken over t ≥ this (s): the start's transient left out
SETTLE_S = 0.5
#: the network profiles: one-way delay of each direction, ms
NETWORKS_MS = (0.0, 10.0, 50.0, 100.0, 200.0, 500.0)
#: from 10 ms on: the jitter bound as a share of the one-way delay, the loss probability, the bursts' mean length
JITTER_SHARE = 0.2
LOSS = 0.02
BURST = 4.0

#: the human-arm operator (the ``human-arm`` case): the hand's stiffness and damping holding a handle (within the
#: ranges measured for human arms, a few hundred N/m and 5-30 N·s/m), and the motion it intends: a circle of this
#: radius at this frequency, started at the hand's initial position
HUMAN_ARM_STIFFNESS_N_M = 400.0
HUMAN_ARM_DAMPING_NS_M = 20.0
HUMAN_ARM_RADIUS_M = 0.1
HUMAN_ARM_FREQUENCY_HZ = 0.5

#: the MuJoCo walls of the ``stiff-wall`` and ``soft-wall`` cases: stiffness (N/m) and damping (N·s/m)
STIFF_WALL = (20000.0, 200.0)
SOFT_WALL = (200.0, 10.0)

#: hidden variants: factor ranges of the robots' masses (uniform), of the environment's stiffness and damping
#: (log-uniform) and of every delay (uniform)
VARIANT_MASS = (0.7, 1.3)
VARIANT_ENVIRONMENT = (0.5, 2.0)
VARIANT_DELAY = (0.7, 1.3)


def human_arm_overrides(stiffness_N_m: float = HUMAN_ARM_STIFFNESS_N_M, damping_Ns_m: float = HUMAN_ARM_DAMPING_NS_M,
                        radius_m: float = HUMAN_ARM_RADIUS_M, frequency_hz: float = HUMAN_ARM_FREQUENCY_HZ) -> dict:
    """The operator of eq. (3) as a human arm: its own impedance (K_h, B_h) pulling the hand along the circle
    ``x_d(t) = x⁰ + r (cos ωt − 1, sin ωt)`` it intends. With the spring anchored at x⁰, ``f_h = K_h (x_d − x) +
    B_h (ẋ_d − ẋ)`` is eq. (3) with ``f_h^r = K_h (x_d − x⁰) + B_h ẋ_d``, a sinusoid per axis (the hand's own mass
    is left to the master's)."""
    w = 2.0 * math.pi * frequency_hz
    amp = radius_m * math.hypot(stiffness_N_m, damping_Ns_m * w)
    lead = math.degrees(math.atan2(damping_Ns_m * w, stiffness_N_m))
    force = {"start_s": 0.0, "kind": "sinusoid", "offset": [-stiffness_N_m * radius_m, 0.0],
             "amplitude": [amp, amp], "frequency_hz": [frequency_hz, frequency_hz], "phase_deg": [90.0 + lead, lead]}
    return {"operator.stiffness_N_m": stiffness_N_m, "operator.damping_Ns_m": damping_Ns_m,
            "operator.anchor": "initial", "operator.exogenous_force": [force]}


@dataclass(frozen=True)
class Case:
    """One scenario of the suite: a shipped scenario and the keys that make it the case."""

    name: str
    scenario: str
    description: str
    overrides: dict = field(default_factory=dict)

    def keys(self) -> dict:
        """The scenario keys of the case's run (before a network or a variant)."""
        return {"simulation.mode": "sampled", "simulation.rate_hz": RATE_HZ, "simulation.duration_s": DURATION_S,
                "phases": [{"name": "bench", "start_s": 0.0, "end_s": DURATION_S}], **self.overrides}


def _wall(k_b) -> dict:
    return {"environment.stiffness_N_m": k_b[0], "environment.damping_Ns_m": k_b[1]}


CASES = {c.name: c for c in (
    Case("free-motion", "paper", "the paper's arms and operator, nothing at the slave (K_e = B_e = 0)",
         {"environment.stiffness_N_m": 0.0, "environment.damping_Ns_m": 0.0}),
    Case("contact", "paper", "the paper's Section 5: operator and environment contact, Table 3's disturbances"),
    Case("stiff-wall", "paper-mujoco-wall", f"the paper's arms on MuJoCo, the slave against a {STIFF_WALL[0]:g} N/m wall",
         _wall(STIFF_WALL)),
    Case("soft-wall", "paper-mujoco-wall", f"the paper's arms on MuJoCo, the slave against a {SOFT_WALL[0]:g} N/m wall",
         _wall(SOFT_WALL)),
    Case("human-arm", "paper", f"a human arm ({HUMAN_ARM_STIFFNESS_N_M:g} N/m, {HUMAN_ARM_DAMPING_NS_M:g} N·s/m) "
         f"drawing a {HUMAN_ARM_RADIUS_M:g} m circle at {HUMAN_ARM_FREQUENCY_HZ:g} Hz; the paper's environment",
         human_arm_overrides()),
    Case("device3d", "device3d", "two 3-DOF URDF arms (the shipped device3d)"),
    Case("redundant", "redundant", "a 2-link master, a 3-link redundant slave (the shipped redundant)"),
)}


class BenchError(ValueError):
    """A benchmark that cannot be run as asked; the message says why."""


class BenchInterrupted(KeyboardInterrupt):
    """Ctrl-C during a benchmark; the message says what was kept."""


def network_overrides(one_way_ms: float, scale: float = 1.0) -> dict:
    """The keys of a network profile (a variant's ``scale`` on its delay and jitter)."""
    d = scale * one_way_ms / 1e3
    if d <= 0:
        return {}
    ch = {"delay_s": d, "jitter_bound_s": JITTER_SHARE * d, "loss_probability": LOSS, "loss_burst_packets": BURST}
    return {"network": {"placement": "master", "measurements": dict(ch), "commands": dict(ch)}}


def _robot_models(scenario: str) -> dict:
    data, _ = read_scenario_data(scenario)
    return {side: data.get(side, {}) for side in ("master", "slave")}


def variant_overrides(case: Case, variant: int, seed: int) -> tuple[dict, float]:
    """The keys of hidden variant ``variant`` (≥ 1) of ``case`` and its delay factor, drawn from ``seed``: the
    robots' masses (a planar arm's ``masses_kg``, a URDF arm's ``mass_scale``), the environment's stiffness and
    damping, the delays. The draw depends only on (seed, variant, case): any subset of the suite, on any number
    of workers, runs the same variants."""
    index = list(CASES).index(case.name)
    rng = np.random.default_rng([int(seed), int(variant), index])
    out = {}
    for side, table in _robot_models(case.scenario).items():
        f = float(rng.uniform(*VARIANT_MASS))
        if "masses_kg" in table:
            out[f"{side}.masses_kg"] = [f * float(m) for m in table["masses_kg"]]
        else:
            out[f"{side}.mass_scale"] = f * float(table.get("mass_scale", 1.0))
    base = load_scenario(case.scenario, case.keys()).system.environment
    lo, hi = np.log(VARIANT_ENVIRONMENT)
    out["environment.stiffness_N_m"] = float(base.stiffness_N_m * np.exp(rng.uniform(lo, hi)))
    out["environment.damping_Ns_m"] = float(base.damping_Ns_m * np.exp(rng.uniform(lo, hi)))
    return out, float(rng.uniform(*VARIANT_DELAY))


@dataclass(frozen=True)
class Task:
    """One run of the suite (``variant`` 0: the shipped case)."""

    case: str
    network_ms: float
    controller: str
    variant: int = 0
    overrides: tuple = ()           #: (key, value) pairs: the case's, the network's, the variant's
    engine: str = "auto"


def tasks_of(cases, networks, controllers, variants: int = 0, seed: int = 0, engine: str = "auto") -> list[Task]:
    """Every run of the suite's selection, in the table's order: variant, case, network, controller."""
    out = []
    for v in range(variants + 1):
        for cname in cases:
            case = CASES[cname]
            extra, delay_scale = variant_overrides(case, v, seed) if v else ({}, 1.0)
            for d in networks:
                keys = {**case.keys(), **network_overrides(d, delay_scale), **extra}
                for name in controllers:
                    out.append(Task(cname, float(d), name, v, tuple(keys.items()), engine))
    return out


def energy_generated(res) -> float:
    """``max_t`` of the net energy the two robots delivered through their contacts (J), ≥ 0."""
    from bilateral.sim.energy import energy_increments
    if len(res.t) < 2:
        return 0.0
    inc = energy_increments(res)
    out = np.cumsum(inc["operator_port"] + inc["environment_port"])
    return float(max(0.0, out.max()))


#: the columns of ``bench.csv``
COLUMNS = ["version", "variant", "case", "network_ms", "controller", "status", "stop_time_s", "cause", "e_P_rms_m",
           "e_F_rms_N", "score", "impedance_error", "energy_generated_J", "max_stiffness_N_m", "plant"]


def run_task(task: Task) -> tuple[dict, float]:
    """One run: its table row and its wall time (s)."""
    from bilateral.sim.engine import simulate
    from bilateral.studies.effects import felt_stiffness_ratio
    t0 = time.perf_counter()
    row = {c: "" for c in COLUMNS}
    row.update(version=VERSION, variant=task.variant, case=task.case, network_ms=task.network_ms,
               controller=task.controller)
    try:
        sc = load_scenario(CASES[task.case].scenario, dict(task.overrides))
        res = simulate(sc.system, sc.controller(task.controller), sc.options, notify=lambda _: None,
                       plant_settings=sc.plant_settings, engine=task.engine)
    except (ScenarioError, SimulationError, PlantError) as err:
        row.update(status=RunStatus.INVALID.value, cause=str(err))
        return row, time.perf_counter() - t0
    row["plant"] = res.metadata.get("plant", "")
    row["energy_generated_J"] = energy_generated(res)
    if not res.completed:
        row.update(status="unstable", stop_time_s=float(res.metadata.get("stop_time_s", res.t[-1])),
                   cause=res.stop_reason or "")
        return row, time.perf_counter() - t0
    tail = res.t >= SETTLE_S - 1e-12
    rms = {}
    for sig in ("e_P", "e_F"):
        n = np.linalg.norm(res[sig][tail], axis=1)
        rms[sig] = float(np.sqrt(np.mean(n ** 2)))
    ratio = felt_stiffness_ratio(res.t[tail], res["x_m"][tail], res["x_s"][tail], res["f_h"][tail], res["f_e"][tail],
                                 sc.system.alpha, sc.system.beta)
    row.update(status="stable", e_P_rms_m=rms["e_P"], e_F_rms_N=rms["e_F"], score=math.sqrt(rms["e_P"] * rms["e_F"]),
               impedance_error="" if ratio is None else abs(ratio - 1.0))
    return row, time.perf_counter() - t0


# ---------------------------------------------------------------------------------------------------- Z-width


def zwidth_cases(cases) -> list[str]:
    """The cases whose Z-width the analysis can compute: those on the project's plant."""
    out = []
    for c in cases:
        sc = load_scenario(CASES[c].scenario, CASES[c].keys())
        if sc.options.plant == "project":
            out.append(c)
    return out


def zwidth_task(args) -> list[dict]:
    """``(case, controller, networks)`` → the Z-width rows of one controller on one case at 1 kHz."""
    case, name, networks = args
    from bilateral.studies.analyse import margin_sweep, z_width
    keys = {k: v for k, v in CASES[case].keys().items() if not k.startswith("simulation.")}
    rows = margin_sweep(CASES[case].scenario, [name], "zwidth", overrides=keys, zwidth_rates_hz=(RATE_HZ,),
                        max_round_trip_ms=2.0 * max(max(networks), 1.0), processes=1)
    return [{"case": case, **r} for r in z_width(rows, tuple(2.0 * d for d in networks))]


# ---------------------------------------------------------------------------------------------------- ranking


def rank_key(row: dict):
    """Stable runs by their score; then unstable ones, a later stop first; then invalid ones."""
    if row["status"] == "stable":
        return (0, float(row["score"]))
    if row["status"] == "unstable":
        return (1, -float(row["stop_time_s"]))
    return (2, 0.0)


def rankings(rows) -> dict:
    """``{(variant, case, network_ms): {controller: rank}}`` (1: best; ties share the better rank)."""
    cells: dict = {}
    for r in rows:
        cells.setdefault((int(r["variant"]), r["case"], float(r["network_ms"])), []).append(r)
    out = {}
    for key, rs in cells.items():
        keys = {r["controller"]: rank_key(r) for r in rs}
        out[key] = {n: 1 + sum(1 for m in keys.values() if m < k) for n, k in keys.items()}
    return out


def ranking_report(rows) -> dict:
    """How far the shipped cases' rankings hold in the hidden variants: per cell and variant Kendall's τ between
    the variant's ranking and the shipped one; per controller its mean rank (shipped, variants) and mean absolute
    rank shift; the share of cells whose best controller stays the best."""
    from scipy.stats import kendalltau
    ranks = rankings(rows)
    shipped = {k[1:]: v for k, v in ranks.items() if k[0] == 0}
    taus, same_best, shifts = [], [], {}
    per = {}
    for (v, case, net), rk in sorted(ranks.items()):
        if v == 0 or (case, net) not in shipped:
            continue
        ref = shipped[(case, net)]
        names = sorted(set(ref) & set(rk))
        if len(names) < 2:
            continue
        a, b = [ref[n] for n in names], [rk[n] for n in names]
        tau = kendalltau(a, b).statistic if len(set(a)) > 1 and len(set(b)) > 1 else float("nan")
        taus.append(tau)
        per.setdefault((case, net), []).append(tau)
        best_ref = {n for n in names if ref[n] == 1}
        same_best.append(bool(best_ref & {n for n in names if rk[n] == 1}))
        for n in names:
            shifts.setdefault(n, []).append(abs(rk[n] - ref[n]))
    controllers = {}
    for n in shifts:
        ship = [rk[n] for rk in shipped.values() if n in rk]
        var = [rk[n] for k, rk in ranks.items() if k[0] > 0 and n in rk]
        controllers[n] = {"mean_rank_shipped": float(np.mean(ship)), "mean_rank_variants": float(np.mean(var)),
                          "mean_rank_shift": float(np.mean(shifts[n]))}
    finite = [t for t in taus if math.isfinite(t)]
    return {"kendall_tau_mean": float(np.mean(finite)) if finite else None,
            "kendall_tau_min": float(np.min(finite)) if finite else None,
            "best_kept": float(np.mean(same_best)) if same_best else None, "cells": len(per),
            "per_cell": {f"{c} @ {n:g} ms": float(np.nanmean(t)) if any(map(math.isfinite, t)) else None
                         for (c, n), t in per.items()},
            "controllers": controllers}


# ---------------------------------------------------------------------------------------------------- the run


@dataclass
class BenchOutcome:
    rows: list
    zwidth: list
    table: Path
    files: list
    wall_s: float
    ranking: dict | None = None


def _select(name, given, allowed, kind):
    chosen = tuple(given) if given else tuple(allowed)
    for g in chosen:
        if g not in allowed:
            raise BenchError(f"unknown {kind} {g!r} in {name}; choose from {', '.join(map(str, allowed))}")
    return chosen


def _write_rows(path: Path, rows, columns) -> None:
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)


def _pool(fn, items, workers, client, finished):
    if client is not None:
        run_dask(client, fn, range(len(items)), items.__getitem__, finished)
    elif workers == 1:
        for i, it in enumerate(items):
            finished(i, fn(it))
    else:
        run_local(fn, range(len(items)), items.__getitem__, workers, finished)


def run_bench(out_dir, *, cases=None, networks=None, controllers=None, variants: int = 0, seed: int = 0,
              workers: int | None = None, client=None, zwidth: bool = True, figures: bool = True, formats=(),
              engine: str = "auto", progress=None) -> BenchOutcome:
    """Run the suite (or a selection of its cases, network profiles and controllers) and write ``bench.csv``,
    ``bench.json``, ``bench.md`` (the tables), ``bench.png`` and, with ``variants``, ``ranking.json``.

    ``workers`` local processes (default: every core), or a Dask ``client``; ``progress(done, total)`` after
    each run. Ctrl-C keeps the finished runs in ``bench.csv`` (:class:`BenchInterrupted`)."""
    t0 = time.perf_counter()
    cases = _select("--case", cases, tuple(CASES), "case")
    networks = tuple(float(d) for d in _select("--network", [float(n) for n in networks or ()], NETWORKS_MS,
                                              "network profile (one-way ms)"))
    controllers = _select("--controller", controllers, tuple(CONTROLLERS), "controller")
    if variants < 0:
        raise BenchError(f"--variants must be ≥ 0 (got {variants})")
    from bilateral.studies.records import check_formats, table_formats
    formats = check_formats(formats, tables=True)
    if zwidth:
        try:
            import casadi  # noqa: F401
        except ImportError:
            raise BenchError('the Z-width column needs CasADi: pip install "bilateral[analysis]" (or --no-zwidth)') \
                from None
    try:
        tasks = tasks_of(cases, networks, controllers, variants, seed, engine)
        ztasks = [(c, n, networks) for c in zwidth_cases(cases) for n in controllers] if zwidth else []
    except (ScenarioError, PlantError) as err:
        raise BenchError(str(err)) from None
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    table = out / "bench.csv"
    workers = max(1, min(workers or os.cpu_count() or 1, len(tasks) + len(ztasks)))
    done: dict = {}
    walls: dict = {}
    zdone: dict = {}
    total = len(tasks) + len(ztasks)

    def finished(i, result):
        done[i], walls[i] = result
        if progress:
            progress(len(done) + len(zdone), total)

    def zfinished(i, result):
        zdone[i] = result
        if progress:
            progress(len(done) + len(zdone), total)
    try:
        _pool(run_task, tasks, workers, client, finished)
        _pool(zwidth_task, ztasks, workers, client, zfinished)
    except KeyboardInterrupt:
        _write_rows(table, [done[i] for i in sorted(done)], COLUMNS)
        raise BenchInterrupted(f"interrupted: {len(done)} of the benchmark's {len(tasks)} runs are done and kept in "
                               f"{table} (no Z-width, no figure)") from None
    except WorkerDied as died:
        _write_rows(table, [done[i] for i in sorted(done)], COLUMNS)
        raise BenchError(f"a worker process died while running item {died.index} (a crash in compiled code, or out "
                         f"of memory?); the {len(done)} runs done are kept in {table}") from None
    rows = [done[i] for i in range(len(tasks))]
    zrows = [r for i in range(len(ztasks)) for r in zdone[i]]
    stiff = {(r["case"], r["controller"], r["round_trip_ms"] / 2.0): r["max_stiffness_N_m"] for r in zrows}
    for r in rows:
        if int(r["variant"]) == 0:
            k = stiff.get((r["case"], r["controller"], float(r["network_ms"])), "")
            r["max_stiffness_N_m"] = "none" if k is None else k
    _write_rows(table, rows, COLUMNS)
    files = [table, *table_formats(table, formats)]
    wall = time.perf_counter() - t0
    ranking = ranking_report(rows) if variants else None
    meta = {"version": VERSION, "cases": {c: CASES[c].description for c in cases}, "networks_ms": list(networks),
            "controllers": list(controllers), "variants": variants, "seed": seed, "runs": len(tasks),
            "zwidth_cases": sorted({r["case"] for r in zrows}), "wall_s": wall, "workers": workers if client is None
            else "dask", "run_wall_s": {"sum": float(sum(walls.values())), "max": float(max(walls.values(), default=0))},
            "duration_s": DURATION_S, "rate_hz": RATE_HZ, "settle_s": SETTLE_S, "jitter_share": JITTER_SHARE,
            "loss": LOSS, "burst": BURST}
    with atomic_path(out / "bench.json") as tmp:
        tmp.write_text(json.dumps(meta, indent=2))
    files.append(out / "bench.json")
    if ranking is not None:
        with atomic_path(out / "ranking.json") as tmp:
            tmp.write_text(json.dumps(ranking, indent=2))
        files.append(out / "ranking.json")
    md = out / "bench.md"
    with atomic_path(md) as tmp:
        tmp.write_text(markdown_tables(rows, cases, networks, controllers, ranking))
    files.append(md)
    if figures:
        files.append(plot_bench(rows, cases, networks, controllers, out / "bench.png"))
    return BenchOutcome(rows, zrows, table, files, wall, ranking)


# ---------------------------------------------------------------------------------------------------- tables


def _g(v, digits=2) -> str:
    return f"{float(v):.{digits}g}" if v not in ("", None) else "–"


def _cell(r) -> str:
    if r is None:
        return ""
    if r["status"] == "stable":
        return f"{1e3 * float(r['e_P_rms_m']):.3g} / {float(r['e_F_rms_N']):.3g}"
    if r["status"] == "unstable":
        return f"✗ {float(r['stop_time_s']):.2f} s"
    return "invalid"


def summary(rows, controllers) -> list[dict]:
    """Per controller over the shipped cells: stable runs, mean rank, cells won, largest energy generated."""
    ranks = {k: v for k, v in rankings(rows).items() if k[0] == 0}
    out = []
    for n in controllers:
        mine = [r for r in rows if int(r["variant"]) == 0 and r["controller"] == n]
        rk = [v[n] for v in ranks.values() if n in v]
        out.append({"controller": n, "stable": sum(r["status"] == "stable" for r in mine), "runs": len(mine),
                    "mean_rank": float(np.mean(rk)) if rk else None, "best": sum(1 for x in rk if x == 1),
                    "energy_max_J": max((float(r["energy_generated_J"]) for r in mine
                                         if r["energy_generated_J"] != ""), default=None)})
    return out


def markdown_tables(rows, cases, networks, controllers, ranking=None) -> str:
    """The benchmark as Markdown: a summary per controller, then per case its cells (RMS ‖e_P‖ in mm / RMS ‖e_F‖
    in N, or ✗ and the stop time), its impedance errors, energies generated and Z-widths."""
    shipped = [r for r in rows if int(r["variant"]) == 0]
    by = {(r["case"], float(r["network_ms"]), r["controller"]): r for r in shipped}
    nets = " | ".join(f"{d:g} ms" for d in networks)
    rule = "|".join(["---"] * (len(networks) + 1))
    lines = [f"# {VERSION}", "", f"{len(shipped)} runs: {len(cases)} cases × {len(networks)} network profiles (one-way "
             f"delay; jitter {JITTER_SHARE:g} × the delay, {100 * LOSS:g} % loss in bursts of {BURST:g} from 10 ms on) × "
             f"{len(controllers)} controllers, {DURATION_S:g} s each at {RATE_HZ:g} Hz; errors over t ≥ {SETTLE_S:g} s.",
             "", "## Summary", "", "| controller | stable | mean rank | cells won | most energy generated [J] |",
             "|---|---|---|---|---|"]
    for s in summary(rows, controllers):
        lines.append(f"| {s['controller']} | {s['stable']} of {s['runs']} | {_g(s['mean_rank'], 3)} | {s['best']} | "
                     f"{_g(s['energy_max_J'])} |")
    if ranking:
        lines += ["", f"Hidden variants: Kendall's τ of each cell's ranking against the shipped one, mean "
                  f"{_g(ranking['kendall_tau_mean'])} (least {_g(ranking['kendall_tau_min'])}); the best controller "
                  f"stays the best in {_g(100 * ranking['best_kept'], 3)} % of the cells.", "",
                  "| controller | mean rank, shipped | mean rank, variants | mean rank shift |", "|---|---|---|---|"]
        for n, c in ranking["controllers"].items():
            lines.append(f"| {n} | {c['mean_rank_shipped']:.2f} | {c['mean_rank_variants']:.2f} | "
                         f"{c['mean_rank_shift']:.2f} |")
    for c in cases:
        lines += ["", f"## {c}", "", CASES[c].description + ".", "",
                  "RMS ‖e_P‖ [mm] / RMS ‖e_F‖ [N] (✗: the run stopped, at that time):", "",
                  f"| controller | {nets} |", f"|{rule}|"]
        for n in controllers:
            lines.append(f"| {n} | " + " | ".join(_cell(by.get((c, d, n))) for d in networks) + " |")
        for col, label in (("impedance_error", "impedance error |k_felt / ((β/α) k_e) − 1|"),
                           ("energy_generated_J", "energy generated [J]"),
                           ("max_stiffness_N_m", "largest stable environment stiffness [N/m] (linearised)")):
            vals = [[by.get((c, d, n), {}).get(col, "") for d in networks] for n in controllers]
            if all(v in ("", None) for vs in vals for v in vs):
                continue
            lines += ["", label + ":", "", f"| controller | {nets} |", f"|{rule}|"]
            for n, vs in zip(controllers, vals):
                lines.append(f"| {n} | " + " | ".join("none" if v == "none" else _g(v) for v in vs) + " |")
    return "\n".join(lines) + "\n"


def format_summary(rows, cases, networks, controllers, ranking=None) -> str:
    """The terminal's table: per controller its stable runs, mean rank and cells won; per case the best."""
    lines = [f"{VERSION}: {sum(int(r['variant']) == 0 for r in rows)} runs ({len(cases)} cases × {len(networks)} "
             f"networks × {len(controllers)} controllers)",
             f"  {'controller':<11s} {'stable':>9s} {'mean rank':>10s} {'won':>4s} {'energy out':>11s}"]
    for s in summary(rows, controllers):
        lines.append(f"  {s['controller']:<11s} {s['stable']:>4d} of {s['runs']:<3d} {_g(s['mean_rank'], 3):>10s} "
                     f"{s['best']:>4d} {_g(s['energy_max_J']):>9s} J")
    ranks = {k: v for k, v in rankings(rows).items() if k[0] == 0}
    stable = {(r["case"], float(r["network_ms"])) for r in rows if int(r["variant"]) == 0 and r["status"] == "stable"}
    for c in cases:
        best = []
        for d in networks:
            top = sorted(n for n, k in ranks.get((0, c, d), {}).items() if k == 1)
            best.append(f"{d:g} ms: {','.join(top) if (c, d) in stable else 'none stable'}")
        lines.append(f"  {c:<11s} best at " + "; ".join(best))
    if ranking:
        lines.append(f"  hidden variants: Kendall's τ {_g(ranking['kendall_tau_mean'])} on average (least "
                     f"{_g(ranking['kendall_tau_min'])}), the best stays the best in {_g(100 * ranking['best_kept'], 3)} "
                     "% of the cells")
    return "\n".join(lines)


def plot_bench(rows, cases, networks, controllers, path) -> Path:
    """One panel per case: controllers × network profiles coloured by the score (the geometric mean of the two RMS
    errors, log scale); a stopped run is a grey cell with ×."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    from bilateral.studies.plots import _save
    by = {(r["case"], float(r["network_ms"]), r["controller"]): r for r in rows if int(r["variant"]) == 0}
    scores = [float(r["score"]) for r in by.values() if r["status"] == "stable" and float(r["score"]) > 0]
    norm = LogNorm(min(scores, default=1e-6), max(scores, default=1.0))
    ncol = min(4, len(cases))
    nrow = math.ceil(len(cases) / ncol)
    fig, axs = plt.subplots(nrow, ncol, figsize=(3.0 * ncol + 2.2, (0.2 * len(controllers) + 1.3) * nrow + 0.6),
                            squeeze=False, layout="constrained")
    im = None
    for k, c in enumerate(cases):
        ax = axs[k // ncol, k % ncol]
        grid = np.full((len(controllers), len(networks)), np.nan)
        for i, n in enumerate(controllers):
            for j, d in enumerate(networks):
                r = by.get((c, d, n))
                if r is None:
                    continue
                if r["status"] == "stable" and float(r["score"]) > 0:
                    grid[i, j] = float(r["score"])
                else:
                    ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, color="0.85"))
                    ax.plot(j, i, "x", color="0.35", ms=5, mew=1.2)
        im = ax.imshow(grid, norm=norm, cmap="viridis", aspect="auto")
        ax.set_xticks(range(len(networks)))
        ax.set_xticklabels([f"{d:g}" for d in networks], fontsize=7)
        ax.set_yticks(range(len(controllers)))
        ax.set_yticklabels(list(controllers) if k % ncol == 0 else [""] * len(controllers), fontsize=7)
        ax.set_title(c, fontsize=9)
        ax.set_xlabel("one-way delay [ms]", fontsize=7)
    for k in range(len(cases), nrow * ncol):
        axs[k // ncol, k % ncol].axis("off")
    if im is not None:
        fig.colorbar(im, ax=axs, shrink=0.8, label="score [√(m·N)]")
    fig.suptitle(f"{VERSION}: score of every stable run (×: the run stopped)", fontsize=10)
    _save(fig, path)
    plt.close(fig)
    return Path(path)
