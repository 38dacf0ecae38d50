"""The chain of one tick around a robot: what its sensors read and what its actuators apply.

One robot's site runs, per tick k of period T, the functions of this module;
the effects themselves are :mod:`bilateral.models.sensors` (one tick of the
sensors, :func:`~bilateral.models.sensors.read_sensors`) and
:mod:`bilateral.models.actuators` (:func:`~bilateral.models.actuators.apply_actuators`),
so that a new effect is written in one of those two modules. The simulator traces them into its kernels for both robots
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

from bilateral.models.actuators import ActuatorParams, apply_actuators
from bilateral.models.sensors import SensorParams, read_sensors, rest_reading, sensor_layout


class Chain(NamedTuple):
    """One robot's sensors and actuators as the functions take them (:meth:`Sensors.params
    <bilateral.models.sensors.Sensors.params>`, :meth:`Actuator.params <bilateral.models.actuators.Actuator.params>`)."""

    sensors: SensorParams
    actuators: ActuatorParams

    @property
    def n(self) -> int:
        return self.sensors.n

    @property
    def r(self) -> int:
        return self.sensors.r

    @property
    def rate(self) -> float:
        return self.sensors.rate

    @property
    def noisy(self) -> bool:
        return self.sensors.noisy

    @property
    def delay(self) -> int:
        return self.sensors.delay

    @property
    def limit(self) -> np.ndarray:
        return self.actuators.limit

    @property
    def limited(self) -> tuple:
        return self.actuators.limited

    @property
    def ideal(self) -> bool:
        """Exact readings at once and every command applied as given."""
        return self.sensors.ideal and self.actuators.ideal


def chain_of(sensors, actuator, n: int, r: int, rate_hz: float) -> Chain:
    """The :class:`Chain` of a robot's :class:`~bilateral.models.sensors.Sensors` and
    :class:`~bilateral.models.actuators.Actuator` at the tick rate ``rate_hz``."""
    return Chain(sensors.params(n, r, rate_hz), actuator.params(n, rate_hz))


def packet_width(c: Chain) -> int:
    """Values of a packet ``[q̃, v, f̃, τ_a]``."""
    return 3 * c.n + c.r


def layout(c: Chain) -> list:
    """``(name, size)`` of the parts of the chain's state, in order."""
    return sensor_layout(c.sensors) + [("applied", c.n), ("delayed", c.delay * packet_width(c))]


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
    """The packet of a robot at rest at its initial state (:func:`~bilateral.models.sensors.rest_reading`) with the
    torque ``tau0`` that held it before tick 0."""
    return np.concatenate(rest_reading(c.sensors, q0, qd0, f0) + (np.asarray(tau0, dtype=float),))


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
    reading, filters = read_sensors(c.sensors, s, q, qd, f, w)
    nxt = dict(s, **filters)
    now = np.concatenate(reading + (s["applied"],))
    if not c.delay:
        return now, join(nxt, parts)
    w_p = packet_width(c)
    held = s["delayed"]
    nxt["delayed"] = np.concatenate((now, held[:(c.delay - 1) * w_p]))
    return held[(c.delay - 1) * w_p:c.delay * w_p], join(nxt, parts)


def actuate(c: Chain, state, tau_c):
    """One tick of the actuators (:func:`~bilateral.models.actuators.apply_actuators`): the applied torque
    ``τ_a``, per joint 1.0 where ``τ_c`` was clipped (else 0.0), and the chain's next state."""
    parts = layout(c)
    s = split(state, parts)
    tau_a, flags = apply_actuators(c.actuators, s["applied"], tau_c)
    return tau_a, flags, join(dict(s, applied=tau_a), parts)
