"""The paper's claims (Section 5.3, Theorems 2-4), checked on the runs of its scenario.

Each claim is turned into numbers with the thresholds below (the paper gives
none, so they are named here and printed with every verdict):

- *converges to zero* in a phase: ‖e_P‖ < ``CONVERGED_E_P_M`` and
  ‖e_F‖ < ``CONVERGED_E_F_N`` at the phase end;
- *bounded region* (not zero): the run completed the phase, and the phase-end
  errors are above those thresholds;
- *much smaller* / *large*: a factor of at least ``MUCH_SMALLER`` between
  tail maxima (max over the phase's last second);
- *similar torques*: the largest peak abs(τ) of the four controllers is at most
  ``SIMILAR_TORQUE_RATIO`` times the smallest, per robot (same order of magnitude);
- Theorem 2 / eq. (32): with constant disturbances the NDOB error obeys
  ``e_d(t) = e_d(t₀) e^{−L_c (t − t₀)}``, compared over ``THEOREM_WINDOW_S``
  after the phase start (relative deviation < ``THEOREM_REL_TOL``), and
  ‖d̂ − d‖ < ``ESTIMATE_CONVERGED_NM`` at the phase end;
- Theorems 3-4 / eq. (39) with no disturbance: e_P and e_F follow the analytic
  solutions of ``ë + k_PD ė + k_PP e = 0`` and ``ė = −k_F e`` (deviation
  below ``ANALYTIC_E_P_M``, ``ANALYTIC_E_F_N``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from bilateral.studies.metrics import phase_window

CONVERGED_E_P_M = 1e-6
CONVERGED_E_F_N = 1e-4
MUCH_SMALLER = 5.0
SIMILAR_TORQUE_RATIO = 10.0
THEOREM_WINDOW_S = 0.1
THEOREM_REL_TOL = 1e-3
ANALYTIC_E_P_M = 1e-6
ANALYTIC_E_F_N = 1e-4
ESTIMATE_CONVERGED_NM = 1e-4

PHASES = ("disturbance-free", "time-varying", "constant")
COMPOSITE = ("proposed", "mdob", "wdob")


@dataclass(frozen=True)
class Claim:
    """One claim: what the paper says, whether it holds here (None: not checked), and the numbers."""

    section: str
    text: str
    holds: bool | None
    evidence: str

    def line(self) -> str:
        verdict = {True: "holds", False: "does not hold", None: "not checked"}[self.holds]
        return f"[{verdict}] {self.section}: {self.text} — {self.evidence}"


def _get(metrics, ctl, phase, key):
    try:
        return metrics[ctl]["phases"][phase][key]
    except (KeyError, TypeError):
        return None


def _converged(metrics, ctl, phase):
    p, f = _get(metrics, ctl, phase, "e_P_end"), _get(metrics, ctl, phase, "e_F_end")
    if p is None or f is None:
        return None, f"{ctl}: phase not reached"
    return (p < CONVERGED_E_P_M and f < CONVERGED_E_F_N), f"{ctl} end ‖e_P‖={p:.2e} m ‖e_F‖={f:.2e} N"


def _completed(metrics, ctl, phase):
    covered = _get(metrics, ctl, phase, "covered_s")
    return covered is not None and metrics[ctl]["status"] == "completed"


def check_claims(scenario, results: dict, metrics: dict) -> list[Claim]:
    """Check every claim for which the needed controllers and phases are present."""
    names = {p.name: p for p in scenario.phases}
    have = [c for c in ("proposed", "mdob", "wdob", "baseline") if c in metrics]
    claims = []
    if not all(p in names for p in PHASES) or len(have) < 4:
        return [Claim("Section 5.3", "the paper's comparison", None,
                      "needs the four controllers and the phases " + ", ".join(PHASES))]
    free, varying, const = PHASES

    def both_converge(ctls, phase):
        res = [_converged(metrics, c, phase) for c in ctls]
        ok = all(r[0] for r in res) if all(r[0] is not None for r in res) else False
        return ok, "; ".join(r[1] for r in res)

    def bounded_not_zero(ctls, phase):
        res = [_converged(metrics, c, phase) for c in ctls]
        ok = all(r[0] is False and _completed(metrics, c, phase) for c, r in zip(ctls, res))
        return ok, "; ".join(r[1] for r in res)

    ok, ev = both_converge(("proposed", "baseline"), free)
    claims.append(Claim("t ≤ 2", "proposed and baseline drive e_P, e_F to zero", ok, ev))
    ok, ev = bounded_not_zero(("mdob", "wdob"), free)
    claims.append(Claim("t ≤ 2", "MDOB and WDOB reach only a bounded region", ok, ev))
    vals = [(_get(metrics, c, free, "e_P_rms"), _get(metrics, c, free, "e_F_rms")) for c in ("mdob", "wdob")]
    if None in vals[0] + vals[1]:
        claims.append(Claim("t ≤ 2", "MDOB responds better than WDOB", None, "phase not reached"))
    else:
        ok = vals[0][0] < vals[1][0] and vals[0][1] < vals[1][1]
        claims.append(Claim("t ≤ 2", "MDOB responds better than WDOB", ok,
                            f"RMS ‖e_P‖ {vals[0][0]:.2e} vs {vals[1][0]:.2e} m, "
                            f"RMS ‖e_F‖ {vals[0][1]:.2e} vs {vals[1][1]:.2e} N"))

    def tail(c, phase, e):
        return _get(metrics, c, phase, f"{e}_tail_max")

    # time-varying phase
    ok = all(_completed(metrics, c, varying) for c in COMPOSITE)
    ratios, ev = [], []
    for c in ("mdob", "wdob"):
        for e in ("e_P", "e_F"):
            a, b = tail("proposed", varying, e), tail(c, varying, e)
            if a is None or b is None:
                ratios.append(0.0)
                continue
            ratios.append(b / a if a > 0 else np.inf)
            ev.append(f"{c}/proposed {e} {b / a:.1f}×")
    ok = ok and min(ratios) >= MUCH_SMALLER
    claims.append(Claim("2 < t ≤ 4", f"composite controllers stay bounded, the proposed one in a much smaller "
                                     f"region (tail max ≥ {MUCH_SMALLER:g}× smaller)", ok, ", ".join(ev)))
    ev, ok = [], True
    for e in ("e_P", "e_F"):
        vals = {c: tail(c, varying, e) for c in have}
        if None in vals.values():
            ok = None
            continue
        biggest = max(vals, key=vals.get)
        ratio = vals["baseline"] / vals["proposed"]
        ok = ok and biggest == "baseline" and ratio >= MUCH_SMALLER
        ev.append(f"{e} tail max baseline {vals['baseline']:.2e} (largest: {biggest}, {ratio:.0f}× proposed)")
    claims.append(Claim("2 < t ≤ 4", "the baseline's bounds are large", ok, ", ".join(ev)))

    # constant phase
    ok, ev = both_converge(("proposed",), const)
    claims.append(Claim("4 < t ≤ 6", "proposed drives e_P, e_F to zero", ok, ev))
    ok, ev = bounded_not_zero(("mdob", "wdob"), const)
    claims.append(Claim("4 < t ≤ 6", "MDOB and WDOB stay in a bounded region", ok, ev))
    ev, ok = [], _converged(metrics, "baseline", const)[0] is False
    for e in ("e_P", "e_F"):
        vals = {c: _get(metrics, c, const, f"{e}_end") for c in have}
        if None in vals.values():
            ok = None
            continue
        biggest = max(vals, key=vals.get)
        runner_up = max(v for c, v in vals.items() if c != "baseline")
        ok = ok and biggest == "baseline"
        ev.append(f"{e} end baseline {vals['baseline']:.2e} (largest: {biggest}; "
                  f"{vals['baseline'] / runner_up:.1f}× the next)")
    claims.append(Claim("4 < t ≤ 6", "the baseline keeps a large offset (does not converge; largest of the four)",
                        ok, ", ".join(ev)))

    # torques
    ev, ok = [], True
    for side, robot in (("m", "master"), ("s", "slave")):
        peaks = {c: max(v for v in (_get(metrics, c, p, f"tau_{side}_peak") for p in PHASES) if v is not None)
                 for c in have}
        ratio = max(peaks.values()) / min(peaks.values())
        ok = ok and ratio <= SIMILAR_TORQUE_RATIO
        ev.append(f"{robot} peak |τ| " + ", ".join(f"{c} {v:.0f}" for c, v in peaks.items())
                  + f" N·m (ratio {ratio:.1f})")
    claims.append(Claim("Fig. 8", f"the four controllers' torques are of similar size "
                                  f"(ratio ≤ {SIMILAR_TORQUE_RATIO:g})", ok, "; ".join(ev)))

    claims.append(_theorem2(scenario, results.get("proposed"), names[const]))
    claims.append(_theorem34(scenario, results.get("proposed"), names[free]))
    return claims


def ndob_deviation(scenario, result, phase, window_s=THEOREM_WINDOW_S):
    """Eq. (32) with constant d on ``phase``: the NDOB error should be ``e_d(t₀) e^{−L_c (t − t₀)}``.

    Returns ``(relative deviation over window_s after the first row past the phase
    start, ‖d̂ − d‖ master and slave at the phase end)``. Deviation is relative to
    ``max |e_d(t₀)|``.
    """
    ctl = scenario.controller("proposed")
    ctl = getattr(ctl, "inner", ctl)        # inside sensors, actuators, a network: the law's own gains
    t = result.t
    i0 = int(np.searchsorted(t, phase.start_s + 1e-12))   # first row after the switch
    sel = (t >= t[i0]) & (t <= t[i0] + window_s + 1e-12)
    dev, ends = [], []
    for side, L in (("m", ctl.params.L_m), ("s", ctl.params.L_s)):
        e = result[f"d_hat_{side}"] - result[f"d_{side}"]
        pred = e[i0] * np.exp(-np.outer(t[sel] - t[i0], L))
        scale = np.abs(e[i0]).max()
        dev.append(float(np.abs(e[sel] - pred).max() / scale) if scale > 0 else 0.0)
        ends.append(float(np.linalg.norm(e[phase_window(t, phase.start_s, phase.end_s)][-1])))
    return max(dev), ends[0], ends[1]


def closed_loop_deviation(scenario, result, phase, controller="proposed"):
    """Eq. (39) with no disturbance on ``phase``: e_P against the solution of
    ``ë + k_PD ė + k_PP e = 0`` and e_F against ``e_F(t₀) e^{−k_F (t − t₀)}``.

    The initial ė_P comes from the recorded joint speeds. Returns the max absolute
    deviations ``(e_P in m, e_F in N)`` over the phase.
    """
    ctl, sys = scenario.controller(controller), scenario.system
    g = getattr(ctl, "inner", ctl).params.gains
    t = result.t
    sel = phase_window(t, phase.start_s, phase.end_s)
    i0 = int(np.argmax(sel))
    tt = t[sel] - t[i0]
    e0 = result["e_P"][i0]
    ed0 = (sys.master.J(result["q_m"][i0]) @ result["qd_m"][i0]
           - sys.alpha * (sys.slave.J(result["q_s"][i0]) @ result["qd_s"][i0]))
    A = np.array([[0.0, 1.0], [-g.k_PP, -g.k_PD]])
    step = expm(A * (tt[1] - tt[0])) if tt.size > 1 else np.eye(2)
    w, pred_P = np.vstack([e0, ed0]), []
    for _ in tt:                       # uniform rows: propagate with one matrix exponential
        pred_P.append(w[0].copy())
        w = step @ w
    pred_F = result["e_F"][i0] * np.exp(-g.k_F * tt)[:, None]
    return (float(np.abs(result["e_P"][sel] - np.array(pred_P)).max()),
            float(np.abs(result["e_F"][sel] - pred_F).max()))


def _theorem2(scenario, result, phase):
    text = "NDOB error obeys (32) with constant disturbances and vanishes"
    if result is None or "d_hat_m" not in result.signals:
        return Claim("Theorem 2", text, None, "no NDOB estimates in the proposed run")
    if result.t[-1] < phase.start_s + THEOREM_WINDOW_S:
        return Claim("Theorem 2", text, None, "phase not reached")
    dev, end_m, end_s = ndob_deviation(scenario, result, phase)
    ok = dev < THEOREM_REL_TOL and max(end_m, end_s) < ESTIMATE_CONVERGED_NM
    return Claim("Theorem 2", text, ok, f"relative deviation from (32) {dev:.1e} over "
                 f"{THEOREM_WINDOW_S:g} s; ‖d̂ − d‖ at {phase.end_s:g} s: master {end_m:.1e}, "
                 f"slave {end_s:.1e} N·m")


def _theorem34(scenario, result, phase):
    text = "closed loop obeys (39): analytic e_P, e_F with no disturbance"
    if result is None:
        return Claim("Theorems 3-4", text, None, "no proposed run")
    dP, dF = closed_loop_deviation(scenario, result, phase)
    ok = dP < ANALYTIC_E_P_M and dF < ANALYTIC_E_F_N
    return Claim("Theorems 3-4", text, ok, f"max deviation on [{phase.start_s:g}, {phase.end_s:g}] s: "
                 f"e_P {dP:.1e} m, e_F {dF:.1e} N")
