"""The energy a run's robots exchanged: the work of each site's actuators and the energy through each contact.

Pure functions of a :class:`~bilateral.sim.result.Result` (the metrics of :mod:`bilateral.studies.metrics`, the
benchmark's energy generated and the recordings' energy panels use them).
"""

from __future__ import annotations

import numpy as np


def energy_increments(result) -> dict:
    """Per row interval k → k+1, the actuator work of each robot and the energy through each contact port (J):
    ``actuator_m``, ``actuator_s`` (``∫ τᵀ q̇ dt``, exact on the rows of a sampled run, whose torques are held
    over each tick; trapezoids otherwise), ``operator_port``, ``environment_port`` (``∫ σ ẋᵀ f dt``, the energy
    each robot delivered through its contact, σ the contact sign of eq. (1)) and ``net`` (the actuators' sum).
    The ``energy_*`` metrics of :mod:`bilateral.studies.metrics` are sums of these over a phase."""
    from bilateral.models.interaction import CONTACT_SIGNS
    sign = CONTACT_SIGNS[((result.scenario or {}).get("system") or {}).get("contact_sign", "paper")]
    held = result.metadata.get("mode") == "sampled"
    out = {}
    for side, port, f in (("m", "operator_port", "f_h"), ("s", "environment_port", "f_e")):
        q, tau = result[f"q_{side}"], result[f"tau_{side}"]
        dq = np.diff(q, axis=0)
        if held:
            out[f"actuator_{side}"] = np.einsum("ij,ij->i", tau[:-1], dq)
        else:
            out[f"actuator_{side}"] = 0.5 * np.einsum("ij,ij->i", tau[:-1] + tau[1:], dq)
        x, fc = result[f"x_{side}"], result[f]
        out[port] = sign * 0.5 * np.einsum("ij,ij->i", fc[:-1] + fc[1:], np.diff(x, axis=0))
    out["net"] = out["actuator_m"] + out["actuator_s"]
    return out


def cumulative_energies(result) -> dict:
    """``{name: (T,) array}``: each of :func:`energy_increments` summed from the run's start (0 at t = 0), J."""
    if len(result.t) < 2:
        return {}
    return {k: np.concatenate(([0.0], np.cumsum(v))) for k, v in energy_increments(result).items()}
