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
import os
import sys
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


#: the scenario keys of the exogenous signals and where the system keeps each (its Piecewise)
SIGNAL_KEYS = {"operator.exogenous_force": ("operator", "exogenous_force"),
               "environment.exogenous_force": ("environment", "exogenous_force"),
               "master.disturbance": ("disturbance_master",), "slave.disturbance": ("disturbance_slave",)}


def frozen_signal_overrides(scenario, time_s: float = 0.0) -> dict:
    """Overrides that make each exogenous signal of ``scenario`` (a name, a path or a loaded
    :class:`~bilateral.studies.scenario.Scenario`) one constant piece holding its value at ``time_s``: the
    time-invariant loop the analysis linearises, to simulate beside it."""
    sc = load_scenario(scenario) if isinstance(scenario, (str, Path)) else scenario
    out = {}
    for key, attrs in SIGNAL_KEYS.items():
        obj = sc.system
        for a in attrs:
            obj = getattr(obj, a)
        value = np.asarray(obj.value(time_s), dtype=float).ravel()
        out[key] = [{"start_s": 0.0, "kind": "constant", "value": value.tolist()}]
    return out


#: the simulated impedance test: settling time before the fit, least periods fitted, least fitted time (s)
SETTLE_S = 1.5
FIT_PERIODS = 4
FIT_MIN_S = 1.0


def simulated_impedance(scenario, controller: str, frequency_hz: float, amplitude_N: float = 0.1, *,
                        time_s: float = 0.0, overrides: dict | None = None, engine: str = "auto") -> np.ndarray:
    """The transmitted impedance ``Z_t = F_h / V_h`` measured in simulation (r × r, complex): the loop with its
    signals frozen at ``time_s`` (:func:`frozen_signal_overrides`), the operator's exogenous force given a
    sinusoid of ``amplitude_N`` at ``frequency_hz`` on one axis at a time, and, once it has settled, the
    responses of F_h = −σ f_h and V_h = J q̇ at that frequency fitted by least squares
    (:mod:`bilateral.analysis.transparency` for the variables)."""
    from bilateral.models.robots.base import model_terms
    from bilateral.sim.engine import simulate
    sc0 = load_scenario(scenario, {**(overrides or {}), **analysis_overrides()})
    frozen = frozen_signal_overrides(sc0, time_s)
    f0 = frozen["operator.exogenous_force"][0]["value"]
    r = len(f0)
    w = 2 * math.pi * frequency_hz
    duration = SETTLE_S + max(FIT_PERIODS / frequency_hz, FIT_MIN_S)
    F, V = np.zeros((r, r), dtype=complex), np.zeros((r, r), dtype=complex)
    for axis in range(r):
        amp = [amplitude_N if i == axis else 0.0 for i in range(r)]
        ov = {**(overrides or {}), **analysis_overrides(), **frozen, "simulation.duration_s": duration,
              "phases": [{"name": "all", "start_s": 0.0, "end_s": duration}],
              "operator.exogenous_force": [{"start_s": 0.0, "kind": "sinusoid", "offset": f0, "amplitude": amp,
                                            "frequency_hz": [frequency_hz] * r}]}
        sc = load_scenario(scenario, ov)
        res = simulate(sc.system, sc.controller(controller), sc.options, notify=lambda _: None, engine=engine)
        if not res.completed:
            raise ScenarioError(f"{controller}: the impedance test at {frequency_hz:g} Hz stopped: {res.stop_reason}")
        fit = res.t > SETTLE_S
        t = res.t[fit]
        n = sc.system.master.n
        q, qd = res["q_m"][fit], res["qd_m"][fit]
        v = np.array([np.asarray(model_terms(sc.system.master, q[k], qd[k]).J) @ qd[k] for k in range(len(t))])
        basis = np.column_stack([np.ones_like(t), t - t.mean(), np.cos(w * t), np.sin(w * t)])
        for rows, out in ((-sc.system.sigma * res["f_h"][fit], F), (v, V)):
            coef = np.linalg.lstsq(basis, rows, rcond=None)[0]
            out[:, axis] = coef[2] - 1j * coef[3]         # c cos + s sin = Re((c − j s) e^{jωt})
        del n
    return F @ np.linalg.inv(V)


#: the part of each phase after its start that the simulated supremum of ‖w1‖ leaves out (the bound is ultimate)
BOUND_SETTLE_S = 1.0


def theorem4_report(scenario="paper", *, overrides: dict | None = None, engine: str = "auto") -> list[dict]:
    """Per phase of ``scenario``: the ultimate bound (50) on ‖w1‖ = ‖[e_P, ė_P, e_F]‖ of the proposed controller
    (:mod:`bilateral.analysis.bounds`, from its gains and the phase's disturbance-rate bounds) beside the
    supremum of ‖w1‖ in its simulated run (the scenario as it is) after :data:`BOUND_SETTLE_S` of the phase."""
    from bilateral.analysis.bounds import derivative_bound, feedback_matrix_bound, theorem4_bound
    from bilateral.sim.engine import simulate
    sc = load_scenario(scenario, overrides)
    S = sc.system
    ctl = sc.controller("proposed")
    law = getattr(ctl, "inner", ctl).params
    g = law.gains
    lam = feedback_matrix_bound(S.master, S.slave, S.alpha, S.beta, S.operator.damping_Ns_m,
                                S.environment.damping_Ns_m, extra=[(S.q_m0, S.q_s0)])
    res = simulate(S, ctl, sc.options, engine=engine)        # a first run says what it compiles
    settled = np.zeros(res.t.size, dtype=bool)
    for ph in sc.phases:
        settled |= (res.t > ph.start_s + BOUND_SETTLE_S) & (res.t <= ph.end_s)
    w1 = np.full(res.t.size, np.nan)
    for k in np.flatnonzero(settled):               # ė_P = J_m q̇_m − α J_s q̇_s at the rows compared
        ed = np.asarray(S.master.J(res["q_m"][k]), float) @ res["qd_m"][k] - \
            S.alpha * (np.asarray(S.slave.J(res["q_s"][k]), float) @ res["qd_s"][k])
        w1[k] = np.linalg.norm(np.concatenate([res["e_P"][k], ed, res["e_F"][k]]))
    rows = []
    for ph in sc.phases:
        k_dm = derivative_bound(S.disturbance_master, ph.start_s, ph.end_s)
        k_ds = derivative_bound(S.disturbance_slave, ph.start_s, ph.end_s)
        b = theorem4_bound(g.k_PD, g.k_PP, g.k_F, law.L_m, law.L_s, lam, k_dm, k_ds, S.master.r)
        sel = (res.t > ph.start_s + BOUND_SETTLE_S) & (res.t <= ph.end_s)
        sup = float(w1[sel].max()) if sel.any() else None
        end = float(w1[sel][-1]) if sel.any() else None          # at the phase's end: decaying towards a bound 0
        rows.append({"phase": ph.name, "start_s": ph.start_s, "end_s": ph.end_s, "k_dm": k_dm, "k_ds": k_ds,
                     "bound_w1": b.w1, "simulated_sup_w1": sup, "simulated_end_w1": end,
                     "ratio": (sup / b.w1) if sup and b.w1 else None,
                     "lambda_Fx2": lam, "epsilon_star": b.epsilon_star, "completed": res.completed,
                     "ideal_loop": sc.realism is None and sc.options.mode == "continuous"})
    return rows


def format_theorem4(rows) -> str:
    lines = ["the ultimate bound (50) of Theorem 3 on ‖w1‖ = ‖[e_P, ė_P, e_F]‖ (proposed controller; Q_c = Q_o = I, "
             "ε → ε*) against its simulated supremum after the first "
             f"{BOUND_SETTLE_S:g} s of each phase",
             f"{'phase':>18s} {'k_dm':>9s} {'k_ds':>9s} {'bound (50)':>11s} {'simulated':>11s} {'ratio':>9s} "
             f"{'at its end':>11s}"]
    for r in rows:
        sim = "-" if r["simulated_sup_w1"] is None else f"{r['simulated_sup_w1']:.3g}"
        ratio = "-" if r["ratio"] is None else f"{r['ratio']:.2g}"
        bound = f"{r['bound_w1']:.3g}" + (" (→0)" if r["bound_w1"] == 0 else "")
        end = "-" if r.get("simulated_end_w1") is None else f"{r['simulated_end_w1']:.3g}"
        lines.append(f"{r['phase']:>18s} {r['k_dm']:9.3g} {r['k_ds']:9.3g} {bound:>11s} {sim:>11s} {ratio:>9s} "
                     f"{end:>11s}")
    if rows and not rows[0].get("ideal_loop", True):
        lines.append("note: (50) bounds the ideal continuous loop of Theorem 3; this scenario's run is sampled or has "
                     "sensors, actuators or a network, which the bound does not cover")
    return "\n".join(lines)


#: what the analysis says where it left the encoders' quantisation out
QUANTISER_NOTE = ("the {} encoders' quantisation is left out (its derivative is zero almost everywhere): the "
                  "quantiser is taken as its small-signal gain, 1")


def small_signal_overrides(scenario, overrides: dict | None = None) -> tuple[dict, list]:
    """Overrides that make the scenario's quantising encoders exact (a quantiser's derivative is zero almost
    everywhere, which would cut every loop through it), and the robots they concern."""
    from bilateral.studies.reader import get_key
    from bilateral.studies.scenario import read_scenario_data, set_key
    data, _ = read_scenario_data(scenario) if isinstance(scenario, (str, Path)) else (scenario.data, None)
    data = json.loads(json.dumps(data))
    for k, v in (overrides or {}).items():
        set_key(data, k, v)
    out, robots = {}, []
    for side in ("master", "slave"):
        try:
            counts = get_key(data, f"{side}.sensors.encoder_counts")
        except ScenarioError:
            continue
        if np.any(np.asarray(counts, dtype=float) > 0):
            out[f"{side}.sensors.encoder_counts"] = 0
            robots.append(side)
    return out, robots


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
    transparency: dict | None = None      #: :func:`transparency_of` at the least delay

    def row(self) -> dict:
        from bilateral.analysis.linear import MARGINAL_TOLERANCE
        loop = self.ideal or self.delayed
        return {"controller": self.name, "kind": self.kind, "operating_point": loop.at,
                "residual": loop.residual, "spectral_radius": self.radius,
                "stable": bool(self.radius <= 1.0 + MARGINAL_TOLERANCE),
                "dominant_eigenvalues": [[float(z.real), float(z.imag)] for z in self.dominant],
                "dominant_s_plane": [[float(s.real), float(s.imag)] for s in continuous(self.dominant, loop.rate_hz)],
                "margins": {f: margin_record(m) for f, m in self.margins.items()}, "notes": list(self.notes),
                "transparency": transparency_record(self.transparency), "seconds": self.seconds}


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
            progress: Callable | None = None, transparency: bool = True, families=None,
            processes: int | None = None) -> Analysis:
    """Linearise ``scenario``'s loop for each of ``controllers`` (default: every registered one) and find its
    delay margins (module docstring). ``overrides``: dotted keys applied to the scenario first. ``progress``
    is called with ``(controller, done, total)`` as each finishes. ``transparency=False`` skips the two-port;
    ``families``: the delay families to search (default all three). ``processes`` = 2 (the default where the
    system can fork and has two cores) analyses every other controller in a forked child."""
    t_all = time.perf_counter()
    names = list(controllers or CONTROLLERS)
    for n in names:
        if n not in CONTROLLERS:
            raise ScenarioError(f"unknown controller {n!r}; choose from {', '.join(CONTROLLERS)}")
    if max_round_trip_ms <= 0 or not math.isfinite(max_round_trip_ms):
        raise ScenarioError(f"the largest round trip must be a finite number of ms > 0 (got {max_round_trip_ms})")
    small, quantised = small_signal_overrides(scenario, overrides)
    overrides = {**(overrides or {}), **small}
    base = {**overrides, **analysis_overrides(rate_hz)}
    sc0 = load_scenario(scenario, base)
    rate = sc0.options.rate_hz
    sc1 = load_scenario(scenario, {**(overrides or {}), **analysis_overrides(rate_hz, 1, rate)})
    args = (sc0, sc1, at, time_s, max_round_trip_ms, transparency, families)
    theirs = names[1::2] if (processes or _default_processes()) > 1 and len(names) > 3 else []
    child = _share_in_child(theirs, args) if theirs else None
    out = {}
    done = 0
    try:
        for name in names:
            if name in theirs:
                continue
            out[name] = _analyse_one(name, *args)
            done += 1
            if progress is not None:
                progress(name, done, len(names))
    except BaseException:
        if theirs:
            child.cancel()                 # no child left computing after an error or Ctrl-C
        raise
    if theirs:
        got = child()
        for name in theirs:
            if isinstance(got.get(name), str):
                raise ScenarioError(got[name])
            out[name] = got[name] if name in got else _analyse_one(name, *args)
            done += 1
            if progress is not None:
                progress(name, done, len(names))
    out = {n: out[n] for n in names}
    if quantised:
        for c in out.values():
            c.notes.append(QUANTISER_NOTE.format(", ".join(quantised)))
    return Analysis(sc0.name, sc0.source, rate, at, time_s, max_round_trip_ms, out, time.perf_counter() - t_all)


#: the frequencies of the transparency's curves (Hz): from this to the lesser of TOP_HZ and 0.45 · rate, log-spaced
BOTTOM_HZ = 0.1
TOP_HZ = 100.0
CURVE_POINTS = 60
#: the frequencies the table and the JSON report the impedance ratio at (Hz), and the simulated test's
CHECK_HZ = (0.5, 1.0, 2.0, 5.0, 10.0)


def transparency_of(loop, system) -> dict:
    """The loop's transmitted impedance against the environment's and Llewellyn's criterion per task axis over
    frequency (:mod:`bilateral.analysis.transparency`); an unstable loop has none (its steady response does not
    exist): ``None``."""
    from bilateral.analysis.linear import MARGINAL_TOLERANCE, feeding_states
    from bilateral.analysis.transparency import (
        environment_impedance,
        hybrid_matrix,
        llewellyn,
        port_responses,
        transmitted_impedance,
        two_port_of,
    )
    keep = feeding_states(loop.A)
    if keep.size and np.abs(np.linalg.eigvals(loop.A[np.ix_(keep, keep)])).max() > 1 + MARGINAL_TOLERANCE:
        return None
    tp = two_port_of(loop, system)
    top = min(TOP_HZ, 0.45 * loop.rate_hz)
    hz = np.unique(np.concatenate([np.geomspace(BOTTOM_HZ, top, CURVE_POINTS), [f for f in CHECK_HZ if f < top]]))
    w = 2 * np.pi * hz
    P = port_responses(tp, w)
    Zt = transmitted_impedance(P, tp.r, tp.sigma)
    Ze = (tp.beta / tp.alpha) * environment_impedance(tp, w)
    H = hybrid_matrix(P, tp.r, tp.sigma)
    axes = range(tp.r)
    return {"hz": hz, "Z_t": Zt, "Z_e_scaled": Ze, "ratio": np.stack([Zt[:, i, i] / Ze for i in axes], axis=1),
            "H": H, "llewellyn": [llewellyn(H, tp.r, i) for i in axes]}


def transparency_record(tr) -> dict | None:
    """The JSON of :func:`transparency_of`: the ratio per axis at :data:`CHECK_HZ`, Llewellyn's least η."""
    if tr is None:
        return None
    at = [int(np.argmin(np.abs(tr["hz"] - f))) for f in CHECK_HZ if f <= tr["hz"][-1]]
    return {"hz": [float(tr["hz"][i]) for i in at],
            "ratio": [[[float(tr["ratio"][i, a].real), float(tr["ratio"][i, a].imag)] for a in
                       range(tr["ratio"].shape[1])] for i in at],
            "Z_t": [[[float(v.real), float(v.imag)] for v in tr["Z_t"][i].ravel()] for i in at],
            "llewellyn_eta_min": [float(np.nanmin(L["eta"])) for L in tr["llewellyn"]],
            "absolutely_stable_share": [float(np.mean(L["absolutely_stable"])) for L in tr["llewellyn"]]}



def _default_processes() -> int:
    return 2 if hasattr(os, "fork") and sys.platform == "linux" and (os.cpu_count() or 1) > 1 else 1


def _analyse_one(name, sc0, sc1, at, time_s, max_round_trip_ms, transparency, families) -> ControllerAnalysis:
    """One controller of :func:`analyse`."""
    from bilateral.analysis.linear import LinearisationError, feeding_states, linearise
    from bilateral.analysis.margins import FAMILIES, delay_margin, radius_of
    from bilateral.control.sitelocal import SiteLocalController
    rate = sc0.options.rate_hz
    t0 = time.perf_counter()
    notes = []
    try:
        delayed_ctl = sc1.controller(name)
        site_local = isinstance(delayed_ctl, SiteLocalController)
        delayed = linearise(sc1.system, delayed_ctl, sc1.options, at=at, time_s=time_s,
                            ports=site_local and transparency)
        ideal = None if site_local else linearise(sc0.system, sc0.controller(name), sc0.options, at=at,
                                                  ports=transparency, time_s=time_s)
    except LinearisationError as err:
        raise ScenarioError(f"{name}: {err}") from None
    for loop in (ideal, delayed):
        if loop is not None:
            notes += [n for n in loop.notes if n not in notes]
    channel = getattr(getattr(getattr(delayed_ctl, "inner", None), "params", None), "channel", None)
    if getattr(channel, "tdpa", False):
        notes.append(TDPA_NOTE)
    margins = {}
    for fam in (families or FAMILIES):
        split_family = fam == "split"
        most = int(math.floor(max_round_trip_ms * 1e-3 * rate / (2 if split_family else 1) + 1e-9))
        margins[fam] = delay_margin(delayed, fam, ideal=ideal, max_ticks=max(most, delayed.min_delay))
    least = ideal if ideal is not None else delayed
    A = least.A if ideal is not None else delayed.with_delays(1, 1)
    keep = feeding_states(A)
    lam = np.linalg.eigvals(A[np.ix_(keep, keep)]) if keep.size else np.zeros(0, dtype=complex)
    order = np.argsort(-np.abs(lam))
    dominant = [z for z in lam[order] if z.imag >= 0][:DOMINANT]
    radius = radius_of(ideal) if ideal is not None else float(np.abs(lam).max(initial=0.0))
    res = ControllerAnalysis(name, "site-local" if site_local else "centralised", ideal, delayed, margins,
                             radius, dominant, time.perf_counter() - t0, notes)
    if transparency:
        res.transparency = transparency_of(least, sc0.system if ideal is not None else sc1.system)
    res.seconds = time.perf_counter() - t0
    return res


def _share_in_child(names, args):
    """Analyse ``names`` in a forked child (beside this process, on the other core); the returned callable waits
    and gives ``{name: ControllerAnalysis (without its traced functions) or an error's text}`` (empty when the
    child could not run or failed: the caller then analyses them itself); ``.cancel()`` stops the child."""
    def work():
        got = {}
        for n in names:
            try:
                got[n] = _without_traces(_analyse_one(n, *args))
            except ScenarioError as err:
                got[n] = str(err)
        return got
    return _background(work, dict)


def _without_traces(c: ControllerAnalysis) -> ControllerAnalysis:
    """``c`` with its loops' traced functions dropped (CasADi functions do not cross a process boundary)."""
    import dataclasses
    return dataclasses.replace(c, ideal=None if c.ideal is None else dataclasses.replace(c.ideal, tick=None),
                               delayed=dataclasses.replace(c.delayed, tick=None))


def _background(fn, fallback):
    """``fn()`` in a forked child, its (picklable) value handed back through a temporary file. The returned
    callable waits for the child and gives the value, or ``fallback()`` where the child could not run or failed;
    its ``.cancel()`` stops the child."""
    import pickle
    import tempfile
    fd, tmp = tempfile.mkstemp(suffix=".pickle", prefix="bilateral-analyse-")
    os.close(fd)
    pid = _fork(lambda: Path(tmp).write_bytes(pickle.dumps(fn())))

    def result():
        try:
            if pid is not None and os.waitpid(pid, 0)[1] == 0:
                data = Path(tmp).read_bytes()
                if data:
                    return pickle.loads(data)
            return fallback()
        finally:
            Path(tmp).unlink(missing_ok=True)

    def cancel():
        if pid is not None:
            try:
                os.kill(pid, 9)
                os.waitpid(pid, 0)
            except OSError:
                pass
        Path(tmp).unlink(missing_ok=True)
    result.cancel = cancel
    return result


# -- sweeps: margins against the rate, each gain, the environment's stiffness (Z-width) -------------------------

#: what the analysis says of a law inside the TDPA (its passivity controller is a switch, idle at an equilibrium)
TDPA_NOTE = ("linearised with 1 mJ in the channel, where the TDPA is idle (its damping acts only when the observed "
             "energy would fall below zero): the bare law's linearisation; the layer's effect is nonlinear (simulate it)")

#: the sweeps of ``bilateral analyse --sweep``: the values of each
SWEEP_RATES_HZ = (250.0, 500.0, 1000.0, 2000.0, 5000.0, 10000.0)
GAIN_FACTORS = (0.25, 0.5, 1.0, 2.0, 4.0)
ZWIDTH_STIFFNESS_N_M = tuple(float(k) for k in np.geomspace(10.0, 1e6, 11))
ZWIDTH_RATES_HZ = (250.0, 1000.0, 10000.0)
#: the round trips (ms) the Z-width is read at
ZWIDTH_ROUND_TRIPS_MS = (0.0, 10.0, 50.0, 200.0)
#: the largest round trip the sweeps search the margins to, ms
SWEEP_MAX_ROUND_TRIP_MS = 400.0
SWEEPS = ("rate", "gains", "zwidth")


def gain_settings(name: str) -> list:
    """The positive numeric settings of controller ``name`` (its gains, impedances, cut-offs): ``(key, default)``."""
    from bilateral.models.settings import declared
    law = CONTROLLERS[name]
    out = []
    for field_name, default, spec in declared(law.settings):
        if spec.gt is None or spec.choices is not None or spec.whole:
            continue
        out.append((spec.key or field_name, default))
    return out


def _nominal(sc, name: str, key: str, default):
    v = sc.controller_options.get(name, {}).get(key, default)
    return np.asarray(v, dtype=float)


def _sweep_points(scenario, names, sweep: str, overrides, zwidth_rates_hz=ZWIDTH_RATES_HZ):
    """``(controller or None for all, label, overrides)`` of each point of ``sweep``."""
    sc = load_scenario(scenario, {**(overrides or {}), **analysis_overrides()})
    pts = []
    if sweep == "rate":
        for r in SWEEP_RATES_HZ:
            pts.append((None, {"rate_hz": r}, {"simulation.rate_hz": r}))
    elif sweep == "zwidth":
        for r in zwidth_rates_hz:
            for k in ZWIDTH_STIFFNESS_N_M:
                pts.append((None, {"rate_hz": r, "stiffness_N_m": k},
                            {"simulation.rate_hz": r, "environment.stiffness_N_m": k}))
    elif sweep == "gains":
        for n in names:
            for key, default in gain_settings(n):
                base = _nominal(sc, n, key, default)
                for f in GAIN_FACTORS:
                    v = base * f
                    pts.append((n, {"gain": key, "factor": f},
                                {f"controllers.{n}.{key}": v.tolist() if v.ndim else float(v)}))
    else:
        raise ScenarioError(f"unknown sweep {sweep!r}; choose from {', '.join(SWEEPS)}")
    return pts


def margin_sweep(scenario, controllers=None, sweep: str = "rate", *, at: str = "equilibrium", time_s: float = 0.0,
                 overrides: dict | None = None, max_round_trip_ms: float = SWEEP_MAX_ROUND_TRIP_MS,
                 progress: Callable | None = None, zwidth_rates_hz=ZWIDTH_RATES_HZ,
                 processes: int | None = None) -> list[dict]:
    """The split delay margin of each controller at every point of ``sweep`` (:data:`SWEEPS`): against the
    rate, against each gain (×:data:`GAIN_FACTORS`), or against the environment's stiffness at the rates
    ``zwidth_rates_hz`` (the Z-width: :func:`z_width`); ``processes`` as :func:`analyse`'s. A point the
    scenario refuses (a gain out of range) is a row with its reason. Traces are shared by every point of one
    structure (only the parameters change)."""
    names = list(controllers or CONTROLLERS)
    pts = _sweep_points(scenario, names, sweep, overrides, zwidth_rates_hz)
    rows = []
    for i, (only, label, ov) in enumerate(pts):
        todo = [only] if only else names
        rate = label.get("rate_hz")
        try:
            a = analyse(scenario, todo, at=at, time_s=time_s, rate_hz=rate, overrides={**(overrides or {}), **ov},
                        max_round_trip_ms=max_round_trip_ms, transparency=False, families=("split",),
                        processes=processes)
        except ScenarioError as err:
            rows += [{"controller": n, **label, "margin_ticks": None, "margin_round_trip_ms": None, "every_delay": None,
                      "radius": None, "reason": str(err)} for n in todo]
            continue
        for n, c in a.controllers.items():
            m = c.margins["split"]
            rows.append({"controller": n, **label, "rate_hz": a.rate_hz, "least_ticks": m.least,
                         "margin_ticks": m.ticks,
                         "margin_round_trip_ms": None if m.ticks is None else 2e3 * m.ticks / a.rate_hz,
                         "every_delay": m.every_delay, "searched_ms": 2e3 * m.searched / a.rate_hz,
                         "radius": c.radius, "reason": ""})
        if progress is not None:
            progress(i + 1, len(pts))
    return rows


def z_width(rows, round_trips_ms=ZWIDTH_ROUND_TRIPS_MS) -> list[dict]:
    """From a ``zwidth`` sweep: per controller, rate and round trip, the stiffest environment of the grid rendered
    stably with every softer one of the grid stable too (None: not even the softest). A site-local law is read at
    its least round trip (two ticks) where ``round_trips_ms`` asks for less."""
    out = []
    keys = sorted({(r["controller"], r["rate_hz"]) for r in rows}, key=lambda k: (list(CONTROLLERS).index(k[0]), k[1]))
    for name, rate in keys:
        pts = sorted((r for r in rows if r["controller"] == name and r["rate_hz"] == rate),
                     key=lambda r: r["stiffness_N_m"])
        for d in round_trips_ms:
            best = None
            for r in pts:
                m = r["margin_round_trip_ms"]
                least = 2e3 * r.get("least_ticks", 0) / rate            # a site-local law's least round trip
                stable = (r["margin_ticks"] is None and r["radius"] is not None
                          and (r["every_delay"] or r["searched_ms"] >= d)) or \
                    (m is not None and m > max(d, least))
                if not stable:
                    break
                best = r["stiffness_N_m"]
            out.append({"controller": name, "rate_hz": rate, "round_trip_ms": d, "max_stiffness_N_m": best})
    return out


def write_sweep(rows, sweep: str, out_dir, figures: bool = True) -> list[Path]:
    """``analysis_sweep_<sweep>.csv`` (and, for the Z-width, ``analysis_zwidth.csv``) and the sweep's figure."""
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    paths = [d / f"analysis_sweep_{sweep}.csv"]
    cols = list(dict.fromkeys(k for r in rows for k in r))
    _write_rows(paths[0], cols, rows)
    if sweep == "zwidth":
        zw = z_width(rows)
        paths.append(d / "analysis_zwidth.csv")
        _write_rows(paths[-1], list(zw[0]), zw)
    if figures:
        paths.append(plot_sweep(rows, sweep, d / f"analysis_sweep_{sweep}.png"))
    return paths


def _write_rows(path: Path, cols, rows) -> None:
    with atomic_path(path) as p:
        with open(p, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=cols)
            w.writeheader()
            for r in rows:
                w.writerow({k: "" if r.get(k) is None else r.get(k) for k in cols})


def format_sweep(rows, sweep: str) -> str:
    """The sweep as a table: the split margin (round trip, ms) per controller and point."""
    if sweep == "zwidth":
        zw = z_width(rows)
        trips = sorted({r["round_trip_ms"] for r in zw})
        lines = ["Z-width: the stiffest environment (N/m) of the grid each controller renders stably (every softer "
                 "one stable too) at each rate and round trip", f"{'controller':>10s} {'rate Hz':>8s} " +
                 " ".join(f"{f'{d:g} ms':>10s}" for d in trips)]
        cell = {(r["controller"], r["rate_hz"], r["round_trip_ms"]): r["max_stiffness_N_m"] for r in zw}
        for name, rate in dict.fromkeys((r["controller"], r["rate_hz"]) for r in zw):
            vals = [cell[(name, rate, d)] for d in trips]
            lines.append(f"{name:>10s} {rate:8g} " + " ".join(f"{'-' if v is None else f'{v:.3g}':>10s}" for v in vals))
        return "\n".join(lines)
    label = "rate_hz" if sweep == "rate" else None
    lines = [f"split delay margin (round trip, ms; ∞: stable for every delay) against {'the rate' if label else 'each gain'}"]
    for r in rows:
        m = r["margin_round_trip_ms"]
        where = f"{r['rate_hz']:g} Hz" if label else f"{r['gain']} × {r['factor']:g}"
        text = r["reason"] or ("∞" if r["every_delay"] else (f"> {r['searched_ms']:g}" if m is None else f"{m:g}"))
        lines.append(f"{r['controller']:>10s} {where:>28s}  {text}")
    return "\n".join(lines)


def _style(name: str) -> dict:
    """A controller's line style from the registry (its label the controller's name, as in the tables)."""
    st = dict(getattr(CONTROLLERS.get(name), "style", None) or {})
    st["label"] = name
    return st


def plot_sweep(rows, sweep: str, path) -> Path:
    """The split margin against the sweep's variable per controller (log axes; ∞ drawn at the top with a marker)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    top = max([r.get("searched_ms") or 0 for r in rows] + [1.0]) * 1.5

    def y(r):
        if r["margin_round_trip_ms"] is not None:
            return max(r["margin_round_trip_ms"], 0.05)
        return top if r["radius"] is not None else np.nan
    if sweep == "gains":
        names = list(dict.fromkeys(r["controller"] for r in rows))
        cols = min(4, len(names))
        fig, axes = plt.subplots(-(-len(names) // cols), cols, figsize=(3.4 * cols, 2.8 * -(-len(names) // cols)),
                                 squeeze=False)
        for ax, n in zip(axes.ravel(), names):
            for g in dict.fromkeys(r["gain"] for r in rows if r["controller"] == n):
                pts = [r for r in rows if r["controller"] == n and r["gain"] == g]
                ax.plot([r["factor"] for r in pts], [y(r) for r in pts], "o-", ms=3, label=g)
            ax.set_xscale("log", base=2)
            ax.set_yscale("log")
            ax.set_title(n, fontsize=9)
            ax.axhline(top, color="0.6", lw=0.6, ls=":")
            ax.legend(fontsize=6)
            ax.grid(alpha=0.3)
        for ax in axes.ravel()[len(names):]:
            ax.axis("off")
        fig.supxlabel("gain / its scenario value")
        fig.supylabel("split delay margin, round trip ms (top line: every delay)")
    elif sweep == "zwidth":
        rates = sorted({r["rate_hz"] for r in rows})
        fig, axes = plt.subplots(1, len(rates), figsize=(4.6 * len(rates), 4.2), squeeze=False, sharey=True)
        for ax, rate in zip(axes[0], rates):
            for n in dict.fromkeys(r["controller"] for r in rows):
                pts = [r for r in rows if r["controller"] == n and r["rate_hz"] == rate]
                ax.plot([r["stiffness_N_m"] for r in pts], [y(r) for r in pts], marker="o", ms=3, **_style(n))
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.axhline(top, color="0.6", lw=0.6, ls=":")
            ax.set_title(f"{rate:g} Hz", fontsize=9)
            ax.set_xlabel("environment stiffness k_e, N/m")
            ax.grid(alpha=0.3)
        axes[0][0].set_ylabel("split delay margin, round trip ms (top line: every delay)")
        axes[0][-1].legend(fontsize=7)
        fig.suptitle("Z-width: at a round trip d, a controller renders stably the stiffnesses whose margin is above d",
                     fontsize=9)
    else:
        fig, ax = plt.subplots(figsize=(7, 4.5))
        for n in dict.fromkeys(r["controller"] for r in rows):
            pts = [r for r in rows if r["controller"] == n]
            ax.plot([r["rate_hz"] for r in pts], [y(r) for r in pts], marker="o", ms=3, **_style(n))
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.axhline(top, color="0.6", lw=0.6, ls=":")
        ax.set_xlabel("controller rate, Hz")
        ax.set_ylabel("split delay margin, round trip ms (top line: every delay)")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_path(Path(path)) as p:
        fig.savefig(p, dpi=110, format="png")
    plt.close(fig)
    return Path(path)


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
        sp = c.margins.get("split")
        rtt = f"{2e3 * sp.ticks / a.rate_hz:g} ms" if sp is not None and sp.ticks is not None else "-"
        cells = [_margin_cell(c.margins[f]) if f in c.margins else "-" for f in ("measurements", "commands", "split")]
        lines.append(f"{c.name:>10s} {c.kind:>11s} {c.radius:9.6f} {mode:>22s} {cells[0]:>11s} {cells[1]:>11s} "
                     f"{cells[2]:>11s} {rtt:>12s}")
        for n in c.notes:
            lines.append(f"{'':>10s} note: {n}")
    return "\n".join(lines)


CSV_COLUMNS = ("controller", "kind", "family", "margin_ticks", "margin_ms", "every_delay", "searched_ticks",
               "radius_at_margin", "radius_before", "method", "spectral_radius", "operating_point")


def write_analysis(a: Analysis, out_dir, figures: bool = True, bound=None, drawer=None) -> list[Path]:
    """``analysis.json`` (with ``bound``, :func:`theorem4_report`'s rows, under ``theorem4_bound``),
    ``analysis.csv`` (one row per controller and family) and the figures in ``out_dir``; returns the paths.
    ``drawer``: a :class:`FigureDrawer` started before the analysis (the figures drawn there; here if it fails)."""
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    paths = []
    record = a.record()
    if bound is not None:
        record["theorem4_bound"] = bound
    with atomic_path(d / "analysis.json") as p:
        p.write_text(json.dumps(record, indent=1))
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
    if figures and drawer is not None and drawer.send(a, d):   # a child that imported matplotlib meanwhile
        if drawer.wait():
            paths.append(d / "analysis_margins.png")
            if (d / "analysis_transparency.png").exists():
                paths.append(d / "analysis_transparency.png")
            return paths
    if figures:
        bode = None
        if any(c.transparency is not None for c in a.controllers.values()):
            try:
                import control  # noqa: F401
            except ImportError:
                import warnings
                warnings.warn('the transparency figure needs python-control (pip install "bilateral[analysis]"): '
                              "not drawn", stacklevel=2)
            else:
                bode = d / "analysis_transparency.png"
        pid = _fork(lambda: plot_transparency(a, bode)) if bode is not None else None   # two figures at once
        try:
            paths.append(plot_margins(a, d / "analysis_margins.png"))
        finally:
            status = os.waitpid(pid, 0)[1] if pid is not None else None
        if bode is not None:
            if status != 0 or not bode.exists():     # the child did not draw it (no fork, a failure): here
                plot_transparency(a, bode)
            paths.append(bode)
    return paths


class FigureDrawer:
    """A forked child that imports matplotlib and python-control while the analysis runs, then draws its two
    figures from the result sent through a pipe (:func:`write_analysis`): the imports (1.5 s) off the path."""

    def __init__(self):
        self.pid = None
        if _default_processes() < 2:
            return
        r, w = os.pipe()
        try:
            pid = os.fork()
        except OSError:
            os.close(r)
            os.close(w)
            return
        if pid == 0:
            os.close(w)
            code = 1
            try:
                code = self._child(r)
            finally:
                os._exit(code)
        os.close(r)
        self.pid, self.fd = pid, w

    @staticmethod
    def _child(r) -> int:
        import pickle

        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot  # noqa: F401
        try:
            import control  # noqa: F401
            bode = True
        except ImportError:
            bode = False
        with os.fdopen(r, "rb") as fh:
            data = fh.read()
        if not data:
            return 1
        a, d = pickle.loads(data)
        plot_margins(a, d / "analysis_margins.png")
        if bode and any(c.transparency is not None for c in a.controllers.values()):
            plot_transparency(a, d / "analysis_transparency.png")
        return 0

    def send(self, a: Analysis, d: Path) -> bool:
        """Hand the child the analysis (without its traced functions) and where to draw; False: no child."""
        import dataclasses
        import pickle
        if self.pid is None:
            return False
        light = dataclasses.replace(a, controllers={n: _without_traces(c) for n, c in a.controllers.items()})
        try:
            with os.fdopen(self.fd, "wb") as fh:
                fh.write(pickle.dumps((light, Path(d))))
        except OSError:
            return False
        return True

    def wait(self) -> bool:
        """True when the child drew the figures."""
        if self.pid is None:
            return False
        status = os.waitpid(self.pid, 0)[1]
        self.pid = None
        return status == 0

    def cancel(self) -> None:
        """Let the child go without drawing (nothing to draw: an error, ``--no-figures``)."""
        if self.pid is not None:
            try:
                os.close(self.fd)
            except OSError:
                pass
            os.waitpid(self.pid, 0)
            self.pid = None


def _fork(fn) -> int | None:
    """Run ``fn()`` in a forked child (exit status 0 when it returns); None where this system cannot fork."""
    if _default_processes() < 2:
        return None
    try:
        pid = os.fork()
    except OSError:
        return None
    if pid == 0:
        code = 1
        try:
            fn()
            code = 0
        finally:
            os._exit(code)
    return pid


def theorem4_in_background(scenario, **kw):
    """Start :func:`theorem4_report` in a forked child (it runs beside :func:`analyse` on the other core); the
    returned callable waits for it and gives its rows (computed here instead when the child could not run)."""
    return _background(lambda: theorem4_report(scenario, **kw), lambda: theorem4_report(scenario, **kw))


def plot_transparency(a: Analysis, path) -> Path:
    """Bode plot (python-control) of each stable controller's impedance ratio ``Z_t / ((β/α) Z_e)`` on the first
    task axis (1: transparent), and below it Llewellyn's η on that axis (≥ 1 with Re h11, Re h22 ≥ 0: absolutely
    stable)."""
    import matplotlib
    matplotlib.use("Agg")
    import control as ct
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(3, 1, figsize=(9, 10), sharex=True)
    from bilateral.analysis.transparency import as_frd
    names, frds = [], []
    for n, c in a.controllers.items():
        tr = c.transparency
        if tr is None:
            continue
        frds.append(as_frd(tr["ratio"][:, 0], 2 * np.pi * tr["hz"]))
        names.append(n)
    ct.bode_plot(frds, Hz=True, ax=axes[:2].reshape(2, 1), label=names, title="", wrap_phase=True)
    axes[0].axhline(1.0, color="k", lw=0.8, ls=":")
    axes[0].set_ylabel("|Z_t / ((β/α) Z_e)|")
    axes[1].set_ylabel("phase, deg")
    for n in names:
        tr = a.controllers[n].transparency
        axes[2].semilogx(tr["hz"], np.clip(tr["llewellyn"][0]["eta"], -5, 5), **_style(n))
    axes[2].axhline(1.0, color="k", lw=0.8, ls=":")
    axes[2].set_ylabel("Llewellyn η, axis x (clipped to ±5)")
    axes[2].set_xlabel("frequency, Hz")
    axes[2].grid(True, which="both", alpha=0.3)
    skipped = [n for n, c in a.controllers.items() if c.transparency is None]
    fig.suptitle(f"{a.scenario}: the impedance the operator feels against the environment's (scaled by (6)), "
                 f"at the least delay" + (f"; unstable, not shown: {', '.join(skipped)}" if skipped else ""),
                 fontsize=9)
    fig.subplots_adjust(left=0.1, right=0.97, bottom=0.06, top=0.95, hspace=0.15)
    with atomic_path(Path(path)) as p:
        fig.savefig(p, dpi=110, format="png")
    plt.close(fig)
    return Path(path)


def plot_margins(a: Analysis, path) -> Path:
    """Left: each controller's delay margins (round trip for the split family, one way for the others, ms; a pale
    bar to the edge: stable for every delay or to the end of the search). Right: its dominant eigenvalues as
    continuous-time equivalents (growth rate, 1/s; colour: frequency)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    names = list(a.controllers)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 0.42 * len(names) + 1.8), gridspec_kw={"width_ratios": [3, 2]})
    fig.subplots_adjust(left=0.09, right=0.93, bottom=0.55 / (0.42 * len(names) + 1.8) * 2.2, top=0.9, wspace=0.35)
    y = np.arange(len(names))[::-1]
    tick_ms = 1e3 / a.rate_hz
    top = a.max_round_trip_ms * 1.3
    fams = (("split", 2, "C0", "split (round trip)"), ("measurements", 1, "C1", "measurements late"),
            ("commands", 1, "C2", "commands late"))
    low = 0.25 * tick_ms
    for k, (fam, factor, color, label) in enumerate(fams):
        widths, alphas, ys, texts = [], [], [], []
        for yi, n in zip(y, names):
            m = a.controllers[n].margins.get(fam)
            if m is None:
                continue
            ms = top if m.ticks is None else max(factor * m.ticks * tick_ms, low * 1.01)
            widths.append(ms - low)
            alphas.append(0.3 if m.ticks is None else 1.0)
            ys.append(yi + (1 - k) * 0.27)
            texts.append("every delay" if m.every_delay else ("" if m.ticks is None else f"{factor * m.ticks * tick_ms:g}"))
        bars = ax.barh(ys, widths, left=low, height=0.25, color=color, label=label)
        for b, al, yy, tx in zip(bars, alphas, ys, texts):
            b.set_alpha(al)
            if tx and tx != "every delay":
                ax.text(low + b.get_width() * 1.06, yy, tx, va="center", fontsize=7)
    ax.set_xscale("log")
    ax.set_xlim(low, top * 1.5)
    ax.set_yticks(y, names)
    ax.set_xlabel("delay at which the loop first becomes unstable, ms (pale: stable throughout)")
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(axis="x", alpha=0.3)
    for yi, n in zip(y, names):
        s = continuous(a.controllers[n].dominant, a.rate_hz)
        sc = bx.scatter(s.real, np.full(s.size, yi), c=np.abs(s.imag) / (2 * np.pi), cmap="viridis", s=18,
                        vmin=0, vmax=50)
    bx.axvline(0, color="k", lw=0.8)
    bx.set_yticks(y, names)
    bx.set_xscale("symlog", linthresh=0.1)
    bx.set_xlabel("growth rate of the dominant modes, 1/s (right of 0: unstable)")
    fig.colorbar(sc, ax=bx, label="frequency, Hz")
    fig.suptitle(f"{a.scenario}: delay margins and dominant modes of the loop at {a.rate_hz:g} Hz "
                 f"({a.at}, signals at t = {a.time_s:g} s)", fontsize=10)
    with atomic_path(Path(path)) as p:
        fig.savefig(p, dpi=100, format="png")
    plt.close(fig)
    return Path(path)


__all__ = ["Analysis", "ControllerAnalysis", "analyse", "frozen_signal_overrides", "simulated_impedance",
           "margin_sweep", "z_width", "gain_settings", "SWEEPS", "write_sweep", "format_sweep", "plot_sweep",
           "theorem4_report", "format_theorem4", "theorem4_in_background", "FigureDrawer", "format_analysis",
           "write_analysis", "plot_margins", "plot_transparency", "continuous", "MAX_ROUND_TRIP_MS"]
