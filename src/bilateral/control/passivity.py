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

The functions are pure (they return the port's next state) and written with
:mod:`bilateral.models.ops`, so that the simulator traces them into its kernels
and a site runs the same kernels: the passivity layer of the site-local laws
(:mod:`bilateral.control.sitelocal`) calls :func:`port_step` at each site.
The power of a port may be scaled (``scale``): a scaled teleoperator counts
both ports in the same units (the slave's).
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np

from bilateral.models.ops import greater, is_traced, maximum, minimum, select

#: a port's state: its energies in and out, the energy its controller dissipated, the last damping and W
PORT = IntEnum("PORT", ["E_IN", "E_OUT", "DISSIPATED", "DAMPING", "W"], start=0)


def port_state() -> np.ndarray:
    """A port's state at rest (every energy zero)."""
    return np.zeros(len(PORT))


def observe(port, power, T: float) -> np.ndarray:
    """The passivity observer: the port's next state with this tick's power into the channel (W) added to E_in
    (positive) or E_out (negative)."""
    return _array([port[PORT.E_IN] + maximum(power, 0.0) * T, port[PORT.E_OUT] + maximum(-power, 0.0) * T,
                   port[PORT.DISSIPATED], port[PORT.DAMPING], port[PORT.W]])


def _array(values) -> np.ndarray:
    return np.array(values, dtype=object if any(is_traced(v) for v in values) else float)


def observed_energy(port, peer_e_in):
    """``W = E_in_peer − E_out``: the energy the channel may still give out at this port."""
    return peer_e_in - port[PORT.E_OUT]


def port_step(port, force, velocity, peer_e_in, T: float, cap: float, impedance: bool = True, scale: float = 1.0):
    """One tick of a port under its passivity controller: ``(next port state, corrected output, γ)``.

    The channel applies ``force`` to a device moving at ``velocity``; the port's
    power into the channel is ``P = −scale · force · velocity``. With impedance
    causality (the port outputs the force) the output is ``f − γ v``; with
    admittance causality (it outputs the velocity) ``v − γ f``. γ ≥ 0 is the
    least damping that keeps ``W = E_in_peer − E_out ≥ 0`` after the tick, at
    most ``cap`` (a capped controller leaves W < 0: the state's W says so); γ = 0
    while the channel is passive. The observer is stepped with the power that
    results and the dissipated energy ``scale γ ‖by‖² T`` is kept.
    """
    by = velocity if impedance else force           # what the damping multiplies
    bb = scale * (by @ by)
    power = -scale * (force @ velocity)
    w = peer_e_in - port[PORT.E_OUT] - maximum(-power, 0.0) * T        # W after this tick, uncontrolled
    need = greater(-w, 0.0) * greater(bb, 0.0)
    gamma = need * minimum(-w / (T * maximum(bb, 1e-300)), cap)
    gamma = select(greater(need, 0.5), gamma, 0.0)
    out = (force if impedance else velocity) - gamma * by
    power = power + gamma * bb
    e_in = port[PORT.E_IN] + maximum(power, 0.0) * T
    e_out = port[PORT.E_OUT] + maximum(-power, 0.0) * T
    return _array([e_in, e_out, port[PORT.DISSIPATED] + gamma * bb * T, gamma, peer_e_in - e_out]), out, gamma


def impedance_controller(port, force, velocity, peer_e_in, T: float, alpha_max: float):
    """:func:`port_step` at an impedance-causality port: ``(next state, f − α v, α)``."""
    return port_step(port, force, velocity, peer_e_in, T, alpha_max, True)


def admittance_controller(port, force, velocity, peer_e_in, T: float, beta_max: float):
    """:func:`port_step` at an admittance-causality port: ``(next state, v − β f, β)``."""
    return port_step(port, force, velocity, peer_e_in, T, beta_max, False)


__all__ = ["PORT", "port_state", "observe", "observed_energy", "port_step", "impedance_controller",
           "admittance_controller"]
