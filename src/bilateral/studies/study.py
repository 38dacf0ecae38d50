"""Run a scenario with several controllers and write everything a study produces.

Writes ``DIR/<controller>/trajectory.csv`` (+ ``result.json``), ``DIR/metrics.json``
and the figures of :mod:`bilateral.studies.plots`. This is what the command line calls.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from bilateral._files import atomic_path
from bilateral.sim.engine import simulate
from bilateral.studies.metrics import run_metrics


class Progress:
    """A one-line progress bar on stderr (a plain start/end line when stderr is not a terminal)."""

    def __init__(self, label, stream=None, width=30):
        self.label, self.stream, self.width = label, stream or sys.stderr, width
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.t0 = time.perf_counter()
        if not self.tty:
            print(f"{label} ...", file=self.stream, flush=True)

    def __call__(self, fraction):
        if self.tty:
            n = int(round(fraction * self.width))
            print(f"\r{self.label} [{'#' * n}{'.' * (self.width - n)}] {100 * fraction:3.0f}%",
                  end="", file=self.stream, flush=True)

    def done(self, note=""):
        el = time.perf_counter() - self.t0
        end = f" done in {el:.2f} s{note}"
        if self.tty:
            print(f"\r{self.label} [{'#' * self.width}] 100%{end}", file=self.stream, flush=True)
        else:
            print(f"{self.label}{end}", file=self.stream, flush=True)


@dataclass
class Study:
    scenario: object
    results: dict = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)
    claims: list = field(default_factory=list)
    figures: list = field(default_factory=list)
    formats: tuple = ()                   #: the formats each trajectory was also written in, beside the CSV

    @property
    def all_completed(self) -> bool:
        return all(r.completed for r in self.results.values())


def run_study(scenario, controllers=None, out_dir=None, *, figures=True, claims=False, progress=True,
              engine="auto", formats=()) -> Study:
    """Simulate ``controllers`` (default: the scenario's ``controllers.run``) and write the outputs (each run's
    trajectory also in ``formats``: :data:`~bilateral.sim.result.FORMATS`)."""
    from bilateral.sim.result import check_formats
    formats = check_formats(formats)      # before any run: nothing computed is lost to a missing extra
    names = list(controllers or scenario.run)
    study = Study(scenario, formats=tuple(formats))
    out = Path(out_dir) if out_dir is not None else None
    for i, name in enumerate(names):
        ctl = scenario.controller(name)
        bar = Progress(f"[{i + 1}/{len(names)}] {name:<9s}") if progress else None
        res = simulate(scenario.system, ctl, scenario.options, scenario=scenario.data, progress=bar, engine=engine,
                       plant_settings=scenario.plant_settings)
        res.metadata["scenario_name"] = scenario.name
        if bar:
            bar.done("" if res.completed else f" — STOPPED: {res.stop_reason}")
        study.results[name] = res
        study.metrics[name] = result_metrics(res, scenario)
        if out is not None:
            res.save(out / name, formats, robots=(scenario.system.master, scenario.system.slave))  # at once
    return write_outputs(study, out, figures=figures, claims=claims)


def result_metrics(res, scenario) -> dict:
    """A run's entry of ``metrics.json``: its status, stop reason, wall time and per-phase metrics."""
    return {"status": res.metadata["status"], "stop_reason": res.stop_reason,
            "wall_time_s": res.metadata.get("wall_time_s"), "phases": run_metrics(res, scenario.phases)}


def study_of(scenario, results: dict) -> Study:
    """A :class:`Study` of runs made elsewhere (a teleoperation run's merged logs): their metrics computed."""
    study = Study(scenario)
    for name, res in results.items():
        study.results[name] = res
        study.metrics[name] = result_metrics(res, scenario)
    return study


def write_outputs(study: Study, out, *, figures=True, claims=False) -> Study:
    """A study's claims (``claims``), ``metrics.json`` and figures (``figures``) into ``out`` (None: nothing
    written): the same for simulated runs and for teleoperation runs."""
    scenario = study.scenario
    if claims:
        from bilateral.studies.claims import check_claims
        study.claims = check_claims(scenario, study.results, study.metrics)
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        first = next(iter(study.results.values()), None)
        doc = {"scenario": scenario.name, "mode": scenario.options.mode,
               "options": first.metadata.get("options") if first is not None else None,
               "controllers": study.metrics,
               "claims": [dict(section=c.section, text=c.text, holds=c.holds, evidence=c.evidence)
                          for c in study.claims]}
        if first is not None and "teleop" in first.metadata:
            doc["teleop"] = {name: r.metadata["teleop"] for name, r in study.results.items()}
        with atomic_path(out / "metrics.json") as tmp:
            tmp.write_text(json.dumps(doc, indent=2, default=str))
        if figures and study.results:
            from bilateral.studies.plots import plot_all
            study.figures = plot_all(study.results, scenario.phases, out)
    return study


def format_metrics_table(study: Study) -> str:
    """Per-phase metrics table, one line per controller."""
    cols = [("RMS|eP|", "e_P_rms", "m"), ("tail|eP|", "e_P_tail_max", "m"), ("end|eP|", "e_P_end", "m"),
            ("RMS|eF|", "e_F_rms", "N"), ("tail|eF|", "e_F_tail_max", "N"), ("end|eF|", "e_F_end", "N"),
            ("peak|tau_m|", "tau_m_peak", "Nm"), ("peak|tau_s|", "tau_s_peak", "Nm"),
            ("end|dhat-d|m", "d_err_m_end", "Nm"), ("end|dhat-d|s", "d_err_s_end", "Nm")]
    lines = ["tail = max over the phase's last second; end = value at the phase end"]
    for ph in study.scenario.phases:
        lo = "[" if ph.start_s <= 0 else "("
        lines.append(f"\nphase {ph.name} {lo}{ph.start_s:g}, {ph.end_s:g}] s")
        lines.append(f"{'controller':<10s}" + "".join(f"{c[0]:>13s}" for c in cols))
        for name, m in study.metrics.items():
            vals = m["phases"][ph.name]
            cells = []
            for _, key, _ in cols:
                v = vals.get(key)
                cells.append(f"{'-':>13s}" if v is None else
                             (f"{v:13.1f}" if key.startswith("tau") else f"{v:13.3e}"))
            lines.append(f"{name:<10s}" + "".join(cells))
    return "\n".join(lines)
