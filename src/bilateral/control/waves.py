"""Wave variables (Niemeyer and Slotine): a channel that stays passive for any constant delay.

Per task (or joint) axis, with the wave impedance ``b > 0`` (N·s/m), a velocity
ẋ and a force F travel as the waves

    u = (b ẋ + F) / √(2b)      (master → slave)          v = (b ẋ − F) / √(2b)      (slave → master)

so that the power ẋ·F = ½ (‖u‖² − ‖v‖²) at either end. The master site reads its
robot's velocity ẋ_m and the wave v_m that arrived from the slave, and gives
its robot the force and the slave its wave

    F_m = b ẋ_m − √(2b) v_m,          u_m = √(2b) ẋ_m − v_m                     (impedance at the master)

The slave site reads the force F_s its robot meets and the wave u_s that
arrived from the master, and gives its robot the velocity to follow and the
master its wave

    ẋ_sd = (√(2b) u_s − F_s) / b,     v_s = u_s − √(2/b) F_s                   (admittance at the slave)

With u_s(k) = u_m(k − d) and v_m(k) = v_s(k − d), the energy that entered the
channel by tick k is the energy of the waves still in transit, ½ T Σ over the
last d ticks of (‖u_m‖² + ‖v_s‖²) ≥ 0: passive for every constant delay d.
``wave_filter`` (a first-order low-pass of an arriving wave, gain ≤ 1 at every
frequency) keeps it passive and smooths what a jittered or lossy link makes of
the waves.
"""

from __future__ import annotations

import math

import numpy as np


def master_wave(qd_m: np.ndarray, v_in: np.ndarray, b: float) -> tuple:
    """``(F_m, u_m)``: the force on the master and its outgoing wave, from its velocity and the arriving wave."""
    r = math.sqrt(2.0 * b)
    return b * qd_m - r * v_in, r * qd_m - v_in


def slave_wave(force_s: np.ndarray, u_in: np.ndarray, b: float) -> tuple:
    """``(ẋ_sd, v_s)``: the velocity the slave follows and its outgoing wave, from the force it meets and the
    arriving wave."""
    r = math.sqrt(2.0 * b)
    return (r * u_in - force_s) / b, u_in - math.sqrt(2.0 / b) * force_s


def wave_power(u, v):
    """``½ (‖u‖² − ‖v‖²)``: the power the waves carry into the channel at an end (= ẋ·F)."""
    return 0.5 * (u @ u - v @ v)


def wave_filter(state, wave, a: float):
    """One step of ``y ← a y + (1 − a) w`` (0 ≤ a < 1) on an arriving wave: the filter's next output y."""
    return a * state + (1.0 - a) * wave


__all__ = ["master_wave", "slave_wave", "wave_power", "wave_filter"]
