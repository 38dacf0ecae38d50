"""Five studies of what real-world effects do to the controllers: ``bilateral study NAME``.

Each study takes a scenario (``--scenario``; the paper's, Section 5, by default)
run as a digital controller at 1 kHz (``simulation.mode = "sampled"``) on its own
plant (``simulation.plant``: the project's, or MuJoCo's), changes **one** effect
over a range with every other effect as the scenario has it, and runs every
registered controller (the paper's four and the site-local laws of
:mod:`bilateral.control.coupling`) at every value:

============== ===================================================================================
study          what is varied
============== ===================================================================================
delay          the round-trip network delay, 0-1,000 ms, split equally between the two
               directions; a centralised controller runs at the master's site
               (``network.placement``), a site-local law's halves at both. Two panels: a
               constant delay, and the same delay with jitter and bursty loss
               (:data:`JITTER_SHARE` of the one-way delay, :data:`LOSS` lost in bursts of
               :data:`BURST` packets)
mismatch       the controller's masses (both robots, ``mass_scale`` 0.5-1.5) and, separately,
               the contact stiffnesses it assumes (``controllers.model``, 0.5-1.5 × the true ones)
noise          the force sensors' noise σ on both sites, 0-1 N per axis, unfiltered
rate           the controller rate, 250 Hz-10 kHz (the plant steps at most 1 ms between ticks)
torque-limit   every joint's torque limit, as a fraction (0.3-1.5) of that joint's peak abs(τ) in
               the controller's own ideal run
============== ===================================================================================

For each run the table (``study.csv``) holds the stability verdict, the RMS
of ‖e_P‖ and ‖e_F‖ over the run's last second, the **transparency** error
(``RMS ‖f_h + β f_e‖ / RMS ‖β f_e‖`` over that second: 0 when the operator feels
the environment's force exactly, 1 when the error is as large as the force) and,
for a site-local law, the least observed energy W of its two ports (J: below zero,
the channel gave out energy it had not received), and the **felt stiffness**: the
stiffness the operator feels over that second against the environment's, scaled
(:func:`felt_stiffness_ratio`: 1 when the operator feels the environment as it is,
below 1 softer, above 1 stiffer). A run is **unstable** when the
simulator's stop conditions end it (a runaway joint speed, a near-singular
Jacobian, a non-finite state; :class:`~bilateral.sim.options.StopCode`): the
figure marks, per controller, the first value at which it stops being stable.
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bilateral._files import atomic_path
from bilateral.control import CONTROLLERS
from bilateral.sim.engine import simulate
from bilateral.sim.options import SimulationError
from bilateral.sim.plants import PlantError, require_plant
from bilateral.sim.result import RunStatus
from bilateral.studies.pool import WorkerDied, run_local
from bilateral.studies.scenario import ScenarioError, load_scenario

#: the base of every study: the paper's scenario as a 1 kHz digital controller
BASE = {"simulation.mode": "sampled", "simulation.rate_hz": 1000.0}

#: the last stretch of a run whose RMS errors the studies report, s
LAST_S = 1.0
#: the delay study's second panel: the jitter bound as a share of the one-way delay, the loss, its bursts' length
JITTER_SHARE = 0.2
LOSS = 0.05
BURST = 4.0


@dataclass(frozen=True)
class EffectStudy:
    """One study: a parameter, its values, and the scenario overrides of each value (see the module docstring)."""

    name: str
    parameter: str       #: axis label, with unit
    values: tuple
    panels: tuple = ("",)   #: sub-studies sharing the axis (mismatch: masses, stiffness)
    log_x: bool = False
    symlog_x: float = 0.0   #: > 0: a symmetric-log axis, linear below this value (a range from 0 over decades)

    def overrides(self, panel: str, value: float, controller: str, peaks=None) -> dict:
        """The scenario keys of one run (``peaks``: the controller's ideal peak abs(τ) per joint, torque-limit only)."""
        v = float(value)
        if self.name == "delay":
            one_way = {"delay_s": v / 2e3}
            if panel == "jitter and loss":
                one_way.update(jitter_bound_s=JITTER_SHARE * v / 2e3, loss_probability=LOSS, loss_burst_packets=BURST)
            return {"network": {"placement": "master", "measurements": one_way, "commands": one_way}}
        if self.name == "mismatch" and panel == "masses":
            return {"master.controller_model": {"mass_scale": v}, "slave.controller_model": {"mass_scale": v}}
        if self.name == "mismatch":
            return {"controllers.model": {"operator_stiffness_N_m": v * 1500.0,
                                          "environment_stiffness_N_m": v * 1000.0}}
        if self.name == "noise":
            return {"master.sensors": {"force_noise_N": v}, "slave.sensors": {"force_noise_N": v}}
        if self.name == "rate":
            return {"simulation.rate_hz": v}
        if self.name == "torque-limit":
            pm, ps = peaks
            return {"master.actuator": {"torque_limit_Nm": [v * x for x in pm]},
                    "slave.actuator": {"torque_limit_Nm": [v * x for x in ps]}}
        raise ValueError(f"unknown study {self.name!r}")


STUDIES = {
    "delay": EffectStudy("delay", "round-trip delay [ms]",
                         (0, 2, 4, 6, 8, 10, 12, 16, 20, 30, 50, 100, 200, 500, 1000),
                         panels=("constant", "jitter and loss"), symlog_x=10.0),
    "mismatch": EffectStudy("mismatch", "controller's value / true value", (0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3,
                                                                       1.4, 1.5), panels=("masses", "stiffness")),
    "noise": EffectStudy("noise", "force noise σ [N]", (0.0, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0)),
    "rate": EffectStudy("rate", "controller rate [Hz]", (250, 500, 1000, 2000, 5000, 10000), log_x=True),
    "torque-limit": EffectStudy("torque-limit", "torque limit / ideal peak |τ|", (0.3, 0.5, 0.7, 0.8, 0.9, 1.0, 1.2, 1.5)),
}


class StudyError(ValueError):
    """A study that cannot be run as asked; the message says why."""


#: below this spread of the environment force along its main direction (N, RMS) a run has no contact to feel
MIN_CONTACT_FORCE_N = 1e-3
#: the felt stiffness is reported only where both sides' fits explain at least this share of their force's variance
MIN_FIT_R2 = 0.9


def _axis_fit(t, x, f):
    """Least squares of ``f ≈ k x + b ẋ + m ẍ + c`` (ẋ, ẍ by central differences): ``(k, R²)``."""
    v = np.gradient(x, t)
    a = np.gradient(v, t)
    A = np.column_stack((x, v, a, np.ones_like(x)))
    coef = np.linalg.lstsq(A, f, rcond=None)[0]
    spread = float(np.var(f))
    r2 = 1.0 - float(np.var(f - A @ coef)) / spread if spread > 0 else 0.0
    return float(coef[0]), r2


def felt_stiffness_ratio(t, x_m, x_s, f_h, f_e, alpha: float, beta: float):
    """The stiffness the operator feels, as a share of the environment's scaled one (1: transparent).

    Along ``u``, the main direction in which the environment force varies (its first principal axis), the slave
    side's stiffness ``k_e`` is the least-squares fit of ``f_e·u`` on ``x_s·u`` (with its speed, acceleration and
    a constant: the environment's damping, the arm's inertia and the contact's rest point do not bias it) and the
    master side's ``k_h`` that of ``f_h·u`` on ``x_m·u``. A transparent teleoperator (``f_h = −β f_e``,
    ``x_m = α x_s``) has ``k_h = −(β/α) k_e``, so the ratio is ``−(α/β) k_h / k_e``. It measures what the
    operator feels per unit of motion, where the transparency error measures the force itself. ``None`` where the
    environment force hardly varies (free motion: nothing to feel), or where either fit explains less than
    :data:`MIN_FIT_R2` of its force's variance (a contact made and lost within the window, a force that no
    stiffness, damping and mass along u account for): there is then no one stiffness to compare."""
    fc = f_e - f_e.mean(axis=0)
    if np.sqrt(np.mean(np.sum(fc ** 2, axis=1))) < MIN_CONTACT_FORCE_N:
        return None
    u = np.linalg.svd(fc, full_matrices=False)[2][0]
    k_e, r2_e = _axis_fit(t, x_s @ u, f_e @ u)
    k_h, r2_h = _axis_fit(t, x_m @ u, f_h @ u)
    if not (abs(k_e) > 0 and min(r2_e, r2_h) >= MIN_FIT_R2):
        return None
    return -(alpha / beta) * k_h / k_e


def _run_one(task):
    """One run of a study: ``(scenario, panel, value, controller, overrides)`` → a table row."""
    scenario, panel, value, name, overrides = task
    row = {"panel": panel, "value": value, "controller": name}
    try:
        sc = load_scenario(scenario, {**BASE, **overrides})
        res = simulate(sc.system, sc.controller(name), sc.options, notify=lambda _: None,
                       plant_settings=sc.plant_settings)
    except (ScenarioError, SimulationError, PlantError) as err:
        return {**row, "status": RunStatus.INVALID, "stop_time_s": "", "e_P_last_rms_m": "", "e_F_last_rms_N": "",
                "transparency": "", "felt_stiffness": "", "energy_min_J": "", "reason": str(err), "plant": ""}
    row["plant"] = res.metadata["plant"]
    stable = res.completed
    last = res.t >= res.t[-1] - LAST_S + 1e-12
    rms = {}
    for sig in ("e_P", "e_F"):
        norms = np.linalg.norm(res[sig][last], axis=1)
        rms[sig] = float(np.sqrt(np.mean(norms ** 2))) if stable else ""
    felt = float(np.sqrt(np.mean(np.sum((sc.system.beta * res["f_e"][last]) ** 2, axis=1))))
    transparency = rms["e_F"] / felt if stable and felt > 0 else ""
    stiffness = felt_stiffness_ratio(res.t[last], res["x_m"][last], res["x_s"][last], res["f_h"][last],
                                     res["f_e"][last], sc.system.alpha, sc.system.beta) if stable else None
    ports = [res[k][:, 4] for k in ("passivity_m", "passivity_s") if k in res.signals]
    energy = float(min(p.min() for p in ports)) if ports and len(ports[0]) else ""
    return {**row, "status": "stable" if stable else "unstable",
            "stop_time_s": "" if stable else float(res.metadata["stop_time_s"]),
            "e_P_last_rms_m": rms["e_P"], "e_F_last_rms_N": rms["e_F"], "transparency": transparency,
            "felt_stiffness": "" if stiffness is None else stiffness, "energy_min_J": energy, "reason": res.stop_reason or ""}


def ideal_peaks(name: str, scenario: str = "paper") -> tuple:
    """Per joint, the peak abs(τ) of controller ``name``'s ideal 1 kHz run of the scenario (master, slave)."""
    sc = load_scenario(scenario, BASE)
    res = simulate(sc.system, sc.controller(name), sc.options, notify=lambda _: None, plant_settings=sc.plant_settings)
    return (np.abs(res["tau_m"]).max(axis=0).tolist(), np.abs(res["tau_s"]).max(axis=0).tolist())


def tasks_of(study: EffectStudy, controllers, scenario: str = "paper") -> list:
    peaks = {name: ideal_peaks(name, scenario) for name in controllers} if study.name == "torque-limit" else {}
    return [(scenario, panel, v, name, study.overrides(panel, v, name, peaks.get(name)))
            for panel in study.panels for v in study.values for name in controllers]


def run_effect_study(name: str, out_dir, *, controllers=None, processes=None, progress=None,
                     scenario: str = "paper", formats=()) -> dict:
    """Run study ``name`` (:data:`STUDIES`) on ``scenario`` (the paper's by default; its plant runs every run),
    write ``study.csv`` (and it also in ``formats``: :func:`bilateral.studies.records.table_formats`) and
    ``study.png`` into ``out_dir``.

    Returns ``{"rows": [...], "table": path, "figure": path, "limits": {...}}``
    where ``limits[(panel, controller)]`` is ``(largest stable value, first
    unstable value)`` along the study's values (None where there is none).
    """
    if name not in STUDIES:
        raise StudyError(f"unknown study {name!r}; choose from {', '.join(STUDIES)}")
    study = STUDIES[name]
    controllers = tuple(controllers or CONTROLLERS)
    from bilateral.studies.records import check_formats, table_formats
    formats = check_formats(formats, tables=True)
    try:
        base = load_scenario(scenario, BASE)
        require_plant(base.options.plant)            # every run needs it: refused before the first
    except (ScenarioError, PlantError) as err:
        raise StudyError(str(err)) from None
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tasks = tasks_of(study, controllers, scenario)
    workers = max(1, min(processes or os.cpu_count() or 1, len(tasks)))
    done: dict = {}
    table = out / "study.csv"

    def finished(i, row):
        row["study"] = name
        done[i] = row
        if progress:
            progress(len(done), len(tasks))
    try:
        if workers == 1:
            for i, t in enumerate(tasks):
                finished(i, _run_one(t))
        else:
            run_local(_run_one, range(len(tasks)), tasks.__getitem__, workers, finished)
    except KeyboardInterrupt:
        _write_table(table, [done[i] for i in sorted(done)])
        raise StudyInterrupted(f"interrupted: {len(done)} of the study's {len(tasks)} runs are done and kept in "
                               f"{table} (no figure)") from None
    except WorkerDied as died:
        _write_table(table, [done[i] for i in sorted(done)])
        raise StudyError(f"a worker process died while running {tasks[died.index][3]} at {tasks[died.index][2]} "
                         f"(a crash in compiled code, or out of memory?); the {len(done)} runs done are kept in "
                         f"{table}") from None
    rows = [done[i] for i in range(len(tasks))]
    _write_table(table, rows)
    table_formats(table, formats)
    limits = stability_limits(study, rows, controllers)
    figure = plot_effect_study(study, rows, controllers, out / "study.png")
    return {"rows": rows, "table": table, "figure": figure, "limits": limits}


#: the columns of ``study.csv``
COLUMNS = ["study", "panel", "value", "controller", "status", "stop_time_s", "e_P_last_rms_m", "e_F_last_rms_N",
           "transparency", "felt_stiffness", "energy_min_J", "plant", "reason"]


class StudyInterrupted(KeyboardInterrupt):
    """Ctrl-C during a study; the message says what was kept."""


def _write_table(table: Path, rows: list) -> None:
    with atomic_path(table) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)


def stability_limits(study: EffectStudy, rows, controllers) -> dict:
    """Per (panel, controller): the largest value at which the run is stable before the first unstable one
    (going away from the ideal value: up for delay, noise; both ways for mismatch; down for rate and limits)."""
    out = {}
    for panel in study.panels:
        for name in controllers:
            status = {r["value"]: r["status"] for r in rows if r["panel"] == panel and r["controller"] == name}
            out[(panel, name)] = _limit(study, status)
    return out


def _limit(study: EffectStudy, status: dict):
    """(An invalid run, one that could not be built, is no evidence either way: its value is left out.)"""
    ideal = {"delay": 0, "noise": 0.0, "rate": 10000, "torque-limit": 1.5}.get(study.name, 1.0)
    status = {v: st for v, st in status.items() if st != RunStatus.INVALID}
    if not status:
        return None, None
    values = sorted(status)
    if study.name == "mismatch":         # both directions from 1.0: (lowest stable, highest stable)
        lo = hi = None
        for v in sorted((v for v in values if v <= ideal), reverse=True):
            if status[v] != "stable":
                break
            lo = v
        for v in (v for v in values if v >= ideal):
            if status[v] != "stable":
                break
            hi = v
        return lo, hi
    order = values if ideal == values[0] else values[::-1]
    last_stable, first_unstable = None, None
    for v in order:
        if status[v] == "stable":
            last_stable = v
        else:
            first_unstable = v
            break
    return last_stable, first_unstable


def plot_effect_study(study: EffectStudy, rows, controllers, path) -> Path:
    """RMS ‖e_P‖ and ‖e_F‖ over the last second against the study's value, one line per controller (stable runs
    only), and below them a strip with one row per controller: a cross at every value where its run stopped
    (an unstable run has no error to draw, so none is drawn at an invented height)."""
    import matplotlib.pyplot as plt

    from bilateral.studies.plots import _margins, _save, _style
    npan = len(study.panels)
    fig, axs = plt.subplots(3, npan, figsize=(5.6 * npan, 5.4 + 0.16 * len(controllers)), squeeze=False,
                            sharex="col", gridspec_kw={"height_ratios": [3, 3, 0.4 + 0.12 * len(controllers)]})
    for j, panel in enumerate(study.panels):
        for i, (col, label) in enumerate((("e_P_last_rms_m", "RMS ‖e_P‖, last s [m]"),
                                          ("e_F_last_rms_N", "RMS ‖e_F‖, last s [N]"))):
            ax = axs[i, j]
            for name in controllers:
                pts = sorted((r["value"], r[col]) for r in rows
                             if r["panel"] == panel and r["controller"] == name and r["status"] == "stable")
                if pts:
                    x, y = zip(*pts)
                    ax.plot(x, np.maximum(y, 1e-12), marker="o", ms=3, lw=1.2, **_style(name))
            ax.set_yscale("log")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3, which="both")
        strip = axs[2, j]
        for k, name in enumerate(controllers):
            bad = [r["value"] for r in rows if r["panel"] == panel and r["controller"] == name
                   and r["status"] == "unstable"]
            if bad:
                strip.plot(bad, [k] * len(bad), "x", ms=6, mew=1.8, color=_style(name).get("color", "k"))
        strip.set_yticks(range(len(controllers)))
        strip.set_yticklabels(list(controllers) if j == 0 else [""] * len(controllers), fontsize=7)
        strip.set_ylim(len(controllers) - 0.5, -0.5)
        strip.grid(alpha=0.3, axis="x")
        if j == 0:
            strip.set_ylabel("× stopped", fontsize=8)
        for ax in axs[:, j]:
            if study.log_x:
                ax.set_xscale("log")
            elif study.symlog_x:
                ax.set_xscale("symlog", linthresh=study.symlog_x)
        values = [float(r["value"]) for r in rows if r["panel"] == panel]
        if values and not study.log_x:            # the strip's crosses at 0 must not open a negative axis
            axs[-1, j].set_xlim(min(values), max(values) * 1.15 if max(values) > 0 else None)
        axs[-1, j].set_xlabel(study.parameter + (f" ({panel})" if panel else ""))
    axs[0, 0].legend(loc="best", fontsize=8)
    fig.suptitle(f"study {study.name}: the paper at 1 kHz (lines: stable runs; ×: the run stopped)", fontsize=10)
    _margins(fig, 3, npan, wspace=0.9, left=1.1)
    _save(fig, path)
    plt.close(fig)
    return Path(path)


def format_limits(study: EffectStudy, limits: dict, rows=()) -> str:
    """The stability limits as lines of text, one per panel and controller; then, where ``rows`` has runs that
    could not be built (invalid), how many and the first reason."""
    lines = []
    bad = [r for r in rows if r.get("status") == RunStatus.INVALID]
    if bad:
        lines.append(f"  ({len(bad)} of {len(rows)} runs invalid, left out: {bad[0]['controller']} at "
                     f"{_show(bad[0]['value'])}: {bad[0]['reason']})")
    for (panel, name), (a, b) in limits.items():
        where = f" ({panel})" if panel else ""
        if study.name == "mismatch":
            lines.append(f"  {name:<9s}{where}: stable from {_show(a)} to {_show(b)} × the true value")
        elif b is None:
            lines.append(f"  {name:<9s}{where}: stable at every value, to {_show(a)} ({study.parameter})")
        elif a is None:
            lines.append(f"  {name:<9s}{where}: unstable already at {_show(b)} ({study.parameter})")
        else:
            lines.append(f"  {name:<9s}{where}: stable at {_show(a)}, unstable at {_show(b)} ({study.parameter})")
    return "\n".join(lines)


def _show(v):
    if v is None:
        return "none of the values"
    return f"{v:g}" if isinstance(v, (int, float)) and math.isfinite(v) else str(v)
