"""The chain of one tick around a robot: what its sensors read and what its actuators apply.

One robot's site runs, per tick k of period T, the functions of this module
(:mod:`bilateral.models.sensors` and :mod:`bilateral.models.actuators` give the
parts). The simulator traces them into its kernels for both robots
(:mod:`bilateral.control.realistic`), a simulated device calls them on its own
robot (:mod:`bilateral.realtime.devices`), and both take the same numbers.

:func:`sense`
    the encoders, the velocity estimate, the force sensor (bias, noise and
    low-pass) and the measurement delay. It gives the robot's **packet** of the
    tick, ``[q̃, v, f̃, τ_a]`` (3n + r values): the readings, and the torque the
    actuators applied over the tick that ended at the reading (what the robot's
    site knows when it reads). With a delay of d ticks it is the packet of tick
    k − d.
:func:`actuate`
    the torque command saturated per joint, then the first-order lag: the
    torque applied over the tick (zero-order hold), and per joint whether the
    command was clipped.

The joints' friction is the plant's (:func:`bilateral.models.system.robot_acceleration`).

State (a flat array, :func:`layout`): the last encoder reading and velocity
estimate (where the velocity is estimated), the force filter (where filtered),
the torque applied over the last tick, and the packets of the last d ticks
(newest first). :func:`initial_state` starts every filter at rest at the initial
reading (``q̃₋₁ = q̃₀``, ``v₋₁ = q̇(0)``, ``f̃₋₁ = f(0) + bias``), with the torque
``τ₋₁`` that held the robot before tick 0 and the delay's packets full of that
rest packet.

Everything here works on numbers and on traced values alike (:mod:`bilateral.models.ops`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from bilateral.models.actuators import saturate
from bilateral.models.ops import absolute, greater, select
from bilateral.models.sensors import filter_factor, lowpass_step, quantise, velocity_step


class Chain(NamedTuple):
    """One robot's sensors and actuators as the functions take them (flags, sizes and the delay are structure)."""

    n: int
    r: int
    rate: float               #: the tick rate, Hz
    step: np.ndarray          #: encoder Δ per joint (1 where exact)
    quantised: tuple          #: per joint: is it quantised
    velocity: str             #: "exact", "backward_difference" or "filtered"
    a_v: float                #: pole of the filtered derivative, exp(−g T)
    noisy: bool
    noise: np.ndarray         #: σ of the force noise per axis
    bias: np.ndarray          #: force bias per axis
    force_filtered: bool
    a_f: float                #: pole of the force low-pass
    delay: int                #: measurement delay, ticks
    limit: np.ndarray         #: torque limits (0 where unlimited)
    limited: tuple            #: per joint: is its torque limited
    lagged: bool
    a_lag: float              #: pole of the actuator lag

    @property
    def ideal(self) -> bool:
        """Exact readings at once and every command applied as given."""
        return (not any(self.quantised) and self.velocity == "exact" and not self.noisy and not np.any(self.bias)
                and not self.force_filtered and not self.delay and not any(self.limited) and not self.lagged)


def chain_of(sensors, actuator, n: int, r: int, rate_hz: float) -> Chain:
    """The :class:`Chain` of a robot's :class:`~bilateral.models.sensors.Sensors` and
    :class:`~bilateral.models.actuators.Actuator` at the tick rate ``rate_hz``."""
    T = 1.0 / rate_hz
    step, quantised = sensors.encoder(n)
    return Chain(n, r, float(rate_hz), step, quantised, sensors.velocity,
                 filter_factor(sensors.velocity_cutoff_rad_s, T) if sensors.velocity == "filtered" else 0.0,
                 sensors.noisy, np.broadcast_to(sensors.force_noise_N, (r,)).astype(float),
                 np.broadcast_to(sensors.force_bias_N, (r,)).astype(float), sensors.force_cutoff_rad_s > 0,
                 filter_factor(sensors.force_cutoff_rad_s, T), int(sensors.delay_ticks),
                 np.broadcast_to(actuator.torque_limit_Nm, (n,)).astype(float), actuator.limited(n),
                 actuator.lag_time_constant_s > 0, actuator.lag_factor(T))


def packet_width(c: Chain) -> int:
    """Values of a packet ``[q̃, v, f̃, τ_a]``."""
    return 3 * c.n + c.r


def layout(c: Chain) -> list:
    """``(name, size)`` of the parts of the chain's state, in order."""
    return [("enc", c.n if c.velocity != "exact" else 0), ("vel", c.n if c.velocity == "filtered" else 0),
            ("force", c.r if c.force_filtered else 0), ("applied", c.n), ("delayed", c.delay * packet_width(c))]


def state_size(c: Chain) -> int:
    return sum(size for _, size in layout(c))


def split(v, parts) -> dict:
    """``v`` cut into the named parts of ``parts`` (a layout: ``(name, size)`` in order)."""
    out, o = {}, 0
    for name, size in parts:
        out[name] = v[o:o + size]
        o += size
    return out


def join(values: dict, parts) -> np.ndarray:
    """The flat array of the named parts (the inverse of :func:`split`)."""
    return np.concatenate([np.zeros(0)] + [values[name] for name, size in parts if size])


def unpack(c: Chain, packet) -> tuple:
    """``(q̃, v, f̃, τ_a)`` of a packet."""
    n, r = c.n, c.r
    return packet[:n], packet[n:2 * n], packet[2 * n:2 * n + r], packet[2 * n + r:3 * n + r]


def rest_packet(c: Chain, q0, qd0, f0, tau0) -> np.ndarray:
    """The packet of a robot at rest at its initial state: exact encoders but quantised, its initial speed, the
    force with the sensor's bias, and the torque ``tau0`` that held it before tick 0."""
    q0 = np.asarray(q0, dtype=float)
    return np.concatenate((quantise(q0, c.step, c.quantised), np.asarray(qd0, dtype=float),
                           np.asarray(f0, dtype=float) + c.bias, np.asarray(tau0, dtype=float)))


def initial_state(c: Chain, q0, qd0, f0, tau0) -> np.ndarray:
    """The chain's state before tick 0 (module docstring)."""
    p = rest_packet(c, q0, qd0, f0, tau0)
    qt, v, ft, tau = unpack(c, p)
    return join({"enc": qt, "vel": v, "force": ft, "applied": tau, "delayed": np.tile(p, c.delay)}, layout(c))


def sense(c: Chain, state, q, qd, f, w=None):
    """One tick of the sensors: the packet ``[q̃, v, f̃, τ_a]`` (module docstring) and the chain's next state.

    ``q, qd`` are the joints' true angles and speeds, ``f`` the true contact
    force, ``w`` the tick's unit force noise (r values; only where the sensor is
    noisy, :func:`bilateral.models.noise.sensor_noise`).
    """
    parts = layout(c)
    s = split(state, parts)
    nxt = dict(s)
    qt = quantise(q, c.step, c.quantised) if any(c.quantised) else q
    if c.velocity == "exact":
        v = qd
    else:
        filtered = c.velocity == "filtered"
        v = velocity_step(s["enc"], s["vel"] if filtered else 0.0, qt, c.rate, c.a_v)
        nxt["enc"] = qt
        if filtered:
            nxt["vel"] = v
    u = f + c.bias + c.noise * w if c.noisy else f + c.bias
    if c.force_filtered:
        ft = lowpass_step(s["force"], u, c.a_f)
        nxt["force"] = ft
    else:
        ft = u
    now = np.concatenate((qt, v, ft, s["applied"]))
    if not c.delay:
        return now, join(nxt, parts)
    w_p = packet_width(c)
    held = s["delayed"]
    nxt["delayed"] = np.concatenate((now, held[:(c.delay - 1) * w_p]))
    return held[(c.delay - 1) * w_p:c.delay * w_p], join(nxt, parts)


def actuate(c: Chain, state, tau_c):
    """One tick of the actuators: the applied torque ``τ_a``, per joint 1.0 where ``τ_c`` was clipped (else 0.0),
    and the chain's next state (module docstring)."""
    parts = layout(c)
    s = split(state, parts)
    sat = saturate(tau_c, c.limit, c.limited)
    tau_a = lowpass_step(s["applied"], sat, c.a_lag) if c.lagged else sat
    over = select(greater(absolute(tau_c), c.limit), np.ones(c.n), np.zeros(c.n))
    flags = np.array([over[i] if c.limited[i] else 0.0 for i in range(c.n)], dtype=over.dtype)
    return tau_a, flags, join(dict(s, applied=tau_a), parts)
