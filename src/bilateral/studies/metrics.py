"""Per-phase metrics: pure functions of a :class:`~bilateral.sim.result.Result`.

For each phase ``(start, end]`` (the first phase of a run includes t = 0):

- ``e_P_rms``, ``e_P_max``: RMS and max of ‖e_P‖ (m) over the phase;
- ``e_P_tail_rms``, ``e_P_tail_max``: the same over its last ``tail_s`` seconds;
- ``e_P_end``: ‖e_P‖ at the phase end; likewise ``e_F_*`` (N);
- ``tau_m_peak``, ``tau_s_peak``: peak abs(τ) over joints and the phase (N·m);
- where the controller has an NDOB: ``d_err_m_*``, ``d_err_s_*`` for ‖d̂ − d‖ (N·m);
- energy over the phase (J), the first ingredient of a passivity analysis:
  ``energy_actuator_m``, ``energy_actuator_s``, the work of each site's
  actuators ``∫ τᵀ q̇ dt`` (the energy its controller injected); ``energy_net``,
  their sum, the net energy the teleoperator generated; ``energy_operator_port``,
  ``energy_environment_port``, the energy each robot delivered through its
  contact, ``∫ σ ẋᵀ f dt`` (σ the contact sign of eq. (1)). The robots' own
  energy balance is ``ΔE_robot = W_actuator − ∫ q̇ᵀ d dt − W_port`` (minus
  friction losses). In sampled mode a torque is held over each tick, so the
  actuator work is exact on the rows: ``Σ τ_kᵀ (q_{k+1} − q_k)``; otherwise
  both integrals are trapezoids on the rows;
- with actuator limits (:mod:`bilateral.control.realistic`): ``saturated_m_s``,
  ``saturated_s_s``, per joint the time its command exceeded the limit (s).

A phase the run did not reach (it stopped earlier) has ``None`` values and
``covered_s`` tells how much of it was simulated.
"""

from __future__ import annotations

import numpy as np

from bilateral.sim.energy import energy_increments

TAIL_S = 1.0


def _stats(prefix, values, tail):
    """RMS, max, tail RMS, tail max and end value of ``values``; ``tail`` is the index where the tail starts."""
    if values.size == 0:
        return {f"{prefix}_{k}": None for k in ("rms", "max", "tail_rms", "tail_max", "end")}
    v, vt = values, values[tail:]
    return {f"{prefix}_rms": float(np.sqrt(np.dot(v, v) / v.size)), f"{prefix}_max": float(v.max()),
            f"{prefix}_tail_rms": float(np.sqrt(np.dot(vt, vt) / vt.size)) if vt.size else None,
            f"{prefix}_tail_max": float(vt.max()) if vt.size else None, f"{prefix}_end": float(v[-1])}


def phase_window(t, start_s, end_s):
    """Boolean mask of the rows in ``(start_s, end_s]`` (``[0, end_s]`` for a phase starting at 0)."""
    lo = (t >= start_s) if start_s <= 0 else (t > start_s + 1e-12)
    return lo & (t <= end_s + 1e-12)


def _row_norms(x):
    """Euclidean norm of each row (faster than ``np.linalg.norm(axis=1)`` for a few columns)."""
    return np.sqrt(np.einsum("ij,ij->i", x, x))


def _row_max_abs(x):
    m = np.zeros(x.shape[0])
    for j in range(x.shape[1]):
        np.maximum(m, np.abs(x[:, j]), out=m)
    return m


def _norms(result) -> dict:
    """Row norms and peak torques of a run, computed once for all its phases."""
    out = {"e_P": _row_norms(result["e_P"]), "e_F": _row_norms(result["e_F"])}
    out["energy"] = energy_increments(result) if len(result.t) > 1 else {}
    out["period"] = float(result.t[1] - result.t[0]) if len(result.t) > 1 else 0.0   # rows of a sampled run: ticks
    for side in ("m", "s"):
        out[f"tau_{side}"] = _row_max_abs(result[f"tau_{side}"])
        if f"d_hat_{side}" in result.signals:
            out[f"d_err_{side}"] = _row_norms(result[f"d_hat_{side}"] - result[f"d_{side}"])
    return out


def phase_metrics(result, start_s, end_s, tail_s=TAIL_S, norms=None) -> dict:
    """Metrics of one phase (see the module docstring); ``norms`` of :func:`_norms` may be passed in."""
    norms = _norms(result) if norms is None else norms
    t = result.t
    idx = np.flatnonzero(phase_window(t, start_s, end_s))     # t increases: the phase is one range
    rows = slice(idx[0], idx[-1] + 1) if idx.size else slice(0, 0)
    tail = int(np.searchsorted(t[rows], end_s - tail_s + 1e-12, side="right"))
    out = {"covered_s": float(t[idx[-1]] - start_s) if idx.size else 0.0}
    out.update(_stats("e_P", norms["e_P"][rows], tail))
    out.update(_stats("e_F", norms["e_F"][rows], tail))
    for side in ("m", "s"):
        tau = norms[f"tau_{side}"][rows]
        out[f"tau_{side}_peak"] = float(tau.max()) if tau.size else None
    for side in ("m", "s"):
        if f"d_err_{side}" in norms:
            out.update(_stats(f"d_err_{side}", norms[f"d_err_{side}"][rows], tail))
    # energy over the row intervals inside the phase (interval k → k+1 with both rows in the phase, or
    # the interval that leads into the phase's first row when the phase does not start at 0)
    a = max(rows.start - 1, 0) if rows.stop > rows.start and start_s > 0 else rows.start
    b = max(rows.stop - 1, a)
    for key, inc in norms["energy"].items():
        out[f"energy_{key}"] = float(inc[a:b].sum()) if b > a else None
    for side in ("m", "s"):
        name = f"saturated_{side}"
        if name in result.signals:
            flags = result[name][rows]
            out[f"{name}_s"] = [float(v) for v in flags.sum(axis=0) * norms["period"]]
    return out


def run_metrics(result, phases, tail_s=TAIL_S) -> dict:
    """``{phase name: phase metrics}`` for every phase of a scenario."""
    norms = _norms(result)
    return {p.name: phase_metrics(result, p.start_s, p.end_s, tail_s, norms) for p in phases}
