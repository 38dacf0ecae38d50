"""``bilateral analyse SCENARIO``: the scenario's sampled loop linearised, its eigenvalues and delay margins.

For each controller the scenario runs as a digital controller at its rate
(``simulation.mode = "sampled"``, on the project's equations even where the
scenario's plant is MuJoCo: the analysis needs the traced models) and is
linearised twice (:mod:`bilateral.analysis.linear`):

* **without a network** (a centralised controller only: a site-local law
  always exchanges packets, one tick each way at least): its eigenvalues, the
  loop's spectral radius;
* **with each channel one tick long** (``network.placement = "master"``: a
  centralised law at the master's site, a site-local law's halves at both), from
  which every delay is built exactly (:mod:`bilateral.analysis.margins`).

It reports, per controller, the spectral radius, the dominant eigenvalues as
continuous-time equivalents (``s = rate · ln z``: growth rate and frequency) and
the delay margins of the three families (measurements late, commands late, both
— the delay study's split), searched to ``max_round_trip_ms``. A scenario's own
``[network]`` (jitter, loss) is replaced by these constant delays: the linear
analysis has no loss or jitter.
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bilateral._files import atomic_path
from bilateral.control import CONTROLLERS
from bilateral.studies.scenario import ScenarioError, load_scenario

#: the round trip the margins are searched to by default (the delay study's largest), ms
MAX_ROUND_TRIP_MS = 1000.0
#: dominant eigenvalues reported per controller
DOMINANT = 6


def analysis_overrides(rate_hz: float | None = None, ticks: int | None = None, rate_of=None) -> dict:
    """The overrides of an analysed scenario: sampled, the project's plant, and (``ticks``) a network with each
    channel ``ticks`` ticks long."""
    o = {"simulation.mode": "sampled", "simulation.plant": "project"}
    if rate_hz is not None:
        o["simulation.rate_hz"] = float(rate_hz)
    if ticks is not None:
        one = {"delay_s": ticks / float(rate_of)}
        o["network"] = {"placement": "master", "measurements": dict(one), "commands": dict(one)}
    return o


@dataclass
class ControllerAnalysis:
    """What :func:`analyse` found for one controller."""

    name: str
    kind: str                             #: "centralised" or "site-local"
    ideal: object | None                  #: the :class:`~bilateral.analysis.linear.LinearLoop` without a network
    delayed: object                       #: with each channel one tick long
    margins: dict                         #: family → :class:`~bilateral.analysis.margins.Margin`
    radius: float                         #: the loop's spectral radius at its least delay
    dominant: list                        #: the dominant eigenvalues there (complex z)
    seconds: float                        #: wall time of this controller's analysis
    notes: list = field(default_factory=list)

    def row(self) -> dict:
        from bilateral.analysis.linear import MARGINAL_TOLERANCE
        loop = self.ideal or self.delayed
        return {"controller": self.name, "kind": self.kind, "operating_point": loop.at,
                "residual": loop.residual, "spectral_radius": self.radius,
                "stable": bool(self.radius <= 1.0 + MARGINAL_TOLERANCE),
                "dominant_eigenvalues": [[float(z.real), float(z.imag)] for z in self.dominant],
                "dominant_s_plane": [[float(s.real), float(s.imag)] for s in continuous(self.dominant, loop.rate_hz)],
                "margins": {f: margin_record(m) for f, m in self.margins.items()}, "notes": list(self.notes),
                "seconds": self.seconds}


def margin_record(m) -> dict:
    return {"ticks": m.ticks, "ms": None if m.ticks is None else 1e3 * m.ticks / m.rate_hz,
            "every_delay": m.every_delay, "searched_ticks": m.searched, "least_ticks": m.least,
            "radius": _finite(m.radius), "radius_before": _finite(m.radius_before), "method": m.method,
            "text": m.describe()}


def _finite(x):
    return None if x is None or not math.isfinite(x) else float(x)


def continuous(z, rate_hz: float) -> np.ndarray:
    """``s = rate · ln z``: a discrete eigenvalue as the continuous one it samples (real part: growth, 1/s)."""
    z = np.asarray(z, dtype=complex)
    with np.errstate(divide="ignore"):
        return rate_hz * np.log(z)


@dataclass
class Analysis:
    """:func:`analyse`'s result: the scenario, the settings and one :class:`ControllerAnalysis` per controller."""

    scenario: str
    source: str
    rate_hz: float
    at: str
    time_s: float
    max_round_trip_ms: float
    controllers: dict
    seconds: float = 0.0

    def record(self) -> dict:
        return {"scenario": self.scenario, "source": self.source, "rate_hz": self.rate_hz, "operating_point": self.at,
                "signals_frozen_at_s": self.time_s, "max_round_trip_ms": self.max_round_trip_ms,
                "seconds": self.seconds, "controllers": {n: c.row() for n, c in self.controllers.items()}}


def analyse(scenario="paper", controllers=None, *, at: str = "equilibrium", time_s: float = 0.0,
            rate_hz: float | None = None, max_round_trip_ms: float = MAX_ROUND_TRIP_MS, overrides: dict | None = None,
            progress: Callable | None = None) -> Analysis:
    """Linearise ``scenario``'s loop for each of ``controllers`` (default: every registered one) and find its
    delay margins (module docstring). ``overrides``: dotted keys applied to the scenario first. ``progress``
    is called with ``(controller, done, total)`` as each finishes."""
    from bilateral.analysis.linear import LinearisationError, linearise
    from bilateral.analysis.margins import FAMILIES, delay_margin, radius_of
    from bilateral.control.sitelocal import SiteLocalController
    t_all = time.perf_counter()
    names = list(controllers or CONTROLLERS)
    for n in names:
        if n not in CONTROLLERS:
            raise ScenarioError(f"unknown controller {n!r}; choose from {', '.join(CONTROLLERS)}")
    if max_round_trip_ms <= 0 or not math.isfinite(max_round_trip_ms):
        raise ScenarioError(f"the largest round trip must be a finite number of ms > 0 (got {max_round_trip_ms})")
    base = {**(overrides or {}), **analysis_overrides(rate_hz)}
    sc0 = load_scenario(scenario, base)
    rate = sc0.options.rate_hz
    sc1 = load_scenario(scenario, {**(overrides or {}), **analysis_overrides(rate_hz, 1, rate)})
    out = {}
    for i, name in enumerate(names):
        t0 = time.perf_counter()
        notes = []
        try:
            delayed_ctl = sc1.controller(name)
            site_local = isinstance(delayed_ctl, SiteLocalController)
            delayed = linearise(sc1.system, delayed_ctl, sc1.options, at=at, time_s=time_s)
            ideal = None if site_local else linearise(sc0.system, sc0.controller(name), sc0.options, at=at,
                                                      time_s=time_s)
        except LinearisationError as err:
            raise ScenarioError(f"{name}: {err}") from None
        for loop in (ideal, delayed):
            if loop is not None:
                notes += [n for n in loop.notes if n not in notes]
        margins = {}
        for fam in FAMILIES:
            split_family = fam == "split"
            most = int(math.floor(max_round_trip_ms * 1e-3 * rate / (2 if split_family else 1) + 1e-9))
            margins[fam] = delay_margin(delayed, fam, ideal=ideal, max_ticks=max(most, delayed.min_delay))
        least = ideal if ideal is not None else delayed
        A = least.A if ideal is not None else delayed.with_delays(1, 1)
        from bilateral.analysis.linear import feeding_states
        keep = feeding_states(A)
        lam = np.linalg.eigvals(A[np.ix_(keep, keep)]) if keep.size else np.zeros(0, dtype=complex)
        order = np.argsort(-np.abs(lam))
        dominant = [z for z in lam[order] if z.imag >= 0][:DOMINANT]
        radius = radius_of(ideal) if ideal is not None else float(np.abs(lam).max(initial=0.0))
        out[name] = ControllerAnalysis(name, "site-local" if site_local else "centralised", ideal, delayed, margins,
                                       radius, dominant, time.perf_counter() - t0, notes)
        if progress is not None:
            progress(name, i + 1, len(names))
    return Analysis(sc0.name, sc0.source, rate, at, time_s, max_round_trip_ms, out, time.perf_counter() - t_all)


# -- the table, the files, the figure -------------------------------------------------------------------

def _margin_cell(m) -> str:
    if m.ticks is None:
        return "every delay" if m.every_delay else f"> {m.searched}"
    return str(m.ticks)


def format_analysis(a: Analysis) -> str:
    """The terminal table: per controller its spectral radius, slowest mode and the three delay margins (ticks)."""
    lines = [f"{a.scenario}: the sampled loop at {a.rate_hz:g} Hz linearised at its {a.at} (signals frozen at "
             f"t = {a.time_s:g} s); delay margins: the first unstable one-way delay in ticks (1 tick = "
             f"{1e3 / a.rate_hz:g} ms; split: both ways, the round trip twice it)",
             f"{'controller':>10s} {'kind':>11s} {'ρ':>9s} {'slowest mode':>22s} {'meas.':>11s} {'commands':>11s} "
             f"{'split':>11s} {'split RTT':>12s}"]
    for c in a.controllers.values():
        s = continuous(c.dominant[:1], a.rate_hz)
        mode = f"{s[0].real:+.3g}/s {abs(s[0].imag) / (2 * math.pi):.3g} Hz" if s.size else "-"
        sp = c.margins["split"]
        rtt = f"{2e3 * sp.ticks / a.rate_hz:g} ms" if sp.ticks is not None else "-"
        lines.append(f"{c.name:>10s} {c.kind:>11s} {c.radius:9.6f} {mode:>22s} {_margin_cell(c.margins['measurements']):>11s} "
                     f"{_margin_cell(c.margins['commands']):>11s} {_margin_cell(sp):>11s} {rtt:>12s}")
        for n in c.notes:
            lines.append(f"{'':>10s} note: {n}")
    return "\n".join(lines)


CSV_COLUMNS = ("controller", "kind", "family", "margin_ticks", "margin_ms", "every_delay", "searched_ticks",
               "radius_at_margin", "radius_before", "method", "spectral_radius", "operating_point")


def write_analysis(a: Analysis, out_dir, figures: bool = True) -> list[Path]:
    """``analysis.json``, ``analysis.csv`` (one row per controller and family) and ``analysis_margins.png`` in
    ``out_dir``; returns the paths."""
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    paths = []
    with atomic_path(d / "analysis.json") as p:
        p.write_text(json.dumps(a.record(), indent=1))
    paths.append(d / "analysis.json")
    with atomic_path(d / "analysis.csv") as p:
        with open(p, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(CSV_COLUMNS)
            for c in a.controllers.values():
                for fam, m in c.margins.items():
                    w.writerow([c.name, c.kind, fam, "" if m.ticks is None else m.ticks,
                                "" if m.ticks is None else 1e3 * m.ticks / m.rate_hz, m.every_delay, m.searched,
                                "" if _finite(m.radius) is None else m.radius,
                                "" if _finite(m.radius_before) is None else m.radius_before, m.method, c.radius,
                                (c.ideal or c.delayed).at])
    paths.append(d / "analysis.csv")
    if figures:
        paths.append(plot_margins(a, d / "analysis_margins.png"))
    return paths


def plot_margins(a: Analysis, path) -> Path:
    """Left: each controller's delay margins (round trip, ms; an arrow: stable for every delay or to the end of
    the search). Right: its dominant eigenvalues as continuous-time equivalents (growth rate, frequency)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    names = list(a.controllers)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 0.45 * len(names) + 2.2), gridspec_kw={"width_ratios": [3, 2]})
    y = np.arange(len(names))[::-1]
    top = a.max_round_trip_ms
    fams = (("split", 2, "C0", "split (round trip)"), ("measurements", 1, "C1", "measurements late"),
            ("commands", 1, "C2", "commands late"))
    for k, (fam, factor, color, label) in enumerate(fams):
        for yi, n in zip(y, names):
            m = a.controllers[n].margins[fam]
            yy = yi + (1 - k) * 0.25
            if m.ticks is None:
                ax.barh(yy, top, height=0.22, color=color, alpha=0.35, label=label if yi == y[0] else None)
                ax.annotate("", (top * 1.02, yy), (top * 0.9, yy), arrowprops={"arrowstyle": "->", "color": color})
            else:
                ms = 1e3 * factor * m.ticks / a.rate_hz
                ax.barh(yy, max(ms, 0.3 * 1e3 / a.rate_hz), height=0.22, color=color,
                        label=label if yi == y[0] else None)
                ax.text(max(ms, 1e3 / a.rate_hz) * 1.05, yy, f"{ms:g}", va="center", fontsize=7)
    ax.set_xscale("symlog", linthresh=1e3 / a.rate_hz)
    ax.set_xlim(0, top * 1.6)
    ax.set_yticks(y, names)
    ax.set_xlabel("delay at which the loop first becomes unstable, ms (→: stable throughout)")
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(axis="x", alpha=0.3)
    for yi, n in zip(y, names):
        s = continuous(a.controllers[n].dominant, a.rate_hz)
        bx.scatter(s.real, np.full(s.size, yi), c=np.abs(s.imag) / (2 * np.pi), cmap="viridis", s=18,
                   vmin=0, vmax=50)
    bx.axvline(0, color="k", lw=0.8)
    bx.set_yticks(y, names)
    bx.set_xscale("symlog", linthresh=0.1)
    bx.set_xlabel("growth rate of the dominant modes at the least delay, 1/s (right of 0: unstable)")
    sm = plt.cm.ScalarMappable(cmap="viridis", norm=plt.Normalize(0, 50))
    fig.colorbar(sm, ax=bx, label="frequency, Hz")
    fig.suptitle(f"{a.scenario}: delay margins and dominant modes of the loop at {a.rate_hz:g} Hz "
                 f"({a.at}, signals at t = {a.time_s:g} s)", fontsize=10)
    fig.tight_layout()
    with atomic_path(Path(path)) as p:
        fig.savefig(p, dpi=110, format="png")
    plt.close(fig)
    return Path(path)


__all__ = ["Analysis", "ControllerAnalysis", "analyse", "format_analysis", "write_analysis", "plot_margins",
           "continuous", "MAX_ROUND_TRIP_MS"]
