"""Time-domain passivity (TDPA) of the channel between the two sites: observers and controllers per port.

The channel between master and slave (the network, the delays and whatever
coupling law runs across it) is a two-port N. At each port, per tick of length
T, the power *into* N is ``P(k)`` (positive: the site gives energy to the
channel; for a port where N applies the force f to a device moving at v,
``P = −f·v``). Each port keeps its energy in and out (Ryu and Hannaford's
passivity observer, split by the sign of the power):

    E_in(k)  = T Σ_{j≤k} max(P(j), 0),        E_out(k) = T Σ_{j≤k} max(−P(j), 0)

and sends ``E_in`` to the other site in its packets. The two-port form (Artigas
et al.): N is passive when the energy that leaves it at a port never exceeds
the energy that entered it at the other, as far as this site knows — the
peer's newest ``E_in``, one delay old:

    W(k) = E_in_peer(k − d) − E_out(k) ≥ 0                                  (observed energy of the port)

A port whose W would go negative this tick gets its **passivity controller**:
a variable damping that dissipates the excess, with impedance causality (the
port outputs a force: ``f ← f − α v``, ``α = −W / (T ‖v‖²)``) or admittance
causality (the port outputs a velocity: ``v ← v − β f``, ``β = −W / (T ‖f‖²)``),
each capped (``alpha_max`` / ``beta_max``: a capped controller leaves W < 0,
and says so in its return). While N is passive the damping is exactly zero.

The functions work on a port's state array (:data:`PORT`) so that they compile
with the site's tick (numba's subset, as :mod:`bilateral.realtime.tick`).
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np

#: a port's state: its energies in and out, the energy its controller dissipated, the last damping and W
PORT = IntEnum("PORT", ["E_IN", "E_OUT", "DISSIPATED", "DAMPING", "W"], start=0)


def port_state() -> np.ndarray:
    """A port's state at rest (every energy zero)."""
    return np.zeros(len(PORT))


def observe(port: np.ndarray, power: float, T: float) -> None:
    """The passivity observer: the tick's power into the channel (W s⁻¹ = N·m/s) added to E_in or E_out."""
    if power > 0.0:
        port[PORT.E_IN] += power * T
    else:
        port[PORT.E_OUT] -= power * T


def observed_energy(port: np.ndarray, peer_e_in: float) -> float:
    """``W = E_in_peer − E_out``: the energy the channel may still give out at this port."""
    return peer_e_in - port[PORT.E_OUT]


def _damp(port: np.ndarray, force: np.ndarray, velocity: np.ndarray, out: np.ndarray, by: np.ndarray,
          peer_e_in: float, T: float, cap: float) -> float:
    """The passivity controller of either causality: ``out ← out − γ by`` (``out`` the port's output, ``by`` its
    input) with the γ ≥ 0 (at most ``cap``) that keeps W ≥ 0; the observer stepped with the power that results."""
    bb = 0.0
    fv = 0.0
    for j in range(force.shape[0]):
        bb += by[j] * by[j]
        fv += force[j] * velocity[j]
    power = -fv                                   # into the channel: −f·v
    w = peer_e_in - port[PORT.E_OUT] - max(-power, 0.0) * T     # W after this tick, uncontrolled
    gamma = 0.0
    if w < 0.0 and bb > 0.0:
        gamma = min(-w / (T * bb), cap)
        for j in range(out.shape[0]):
            out[j] -= gamma * by[j]
        power += gamma * bb                       # −(out − γ by)·by: f·v less γ ‖by‖²
        port[PORT.DISSIPATED] += gamma * bb * T
    observe(port, power, T)
    port[PORT.DAMPING] = gamma
    port[PORT.W] = peer_e_in - port[PORT.E_OUT]
    return gamma


def impedance_controller(port: np.ndarray, force: np.ndarray, velocity: np.ndarray, peer_e_in: float, T: float,
                         alpha_max: float) -> float:
    """This tick at an impedance-causality port (the channel applies ``force`` to a device moving at
    ``velocity``): the damping α ≥ 0 that keeps W ≥ 0, applied to ``force`` in place (``f ← f − α v``), the
    observer stepped with the power that results. Returns α (capped at ``alpha_max``)."""
    return _damp(port, force, velocity, force, velocity, peer_e_in, T, alpha_max)


def admittance_controller(port: np.ndarray, force: np.ndarray, velocity: np.ndarray, peer_e_in: float, T: float,
                          beta_max: float) -> float:
    """This tick at an admittance-causality port (the channel sets ``velocity`` of a device that pushes back with
    ``force``): the damping β ≥ 0 that keeps W ≥ 0, applied to ``velocity`` in place (``v ← v − β f``). Returns
    β (capped at ``beta_max``)."""
    return _damp(port, force, velocity, velocity, force, peer_e_in, T, beta_max)


__all__ = ["PORT", "port_state", "observe", "observed_energy", "impedance_controller", "admittance_controller"]
