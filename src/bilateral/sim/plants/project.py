"""The project's plant of one robot: eq. (1) with its contact (3), disturbance and friction, stepped by a tableau.

The simulation loop integrates both robots at once (:func:`bilateral.sim.loop.plant_derivative`);
a device integrates its own robot with the same functions and the same
integrator (:func:`robot_step`): under held torques the two robots do not
interact, so the steps are the loop's, component for component.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from bilateral.models.interaction import contact_force
from bilateral.models.ops import mv
from bilateral.models.robots.base import model_terms
from bilateral.models.system import robot_acceleration
from bilateral.sim.integrators import rk_step


class RobotPlant(NamedTuple):
    """One robot of the plant as numbers (traceable): its model, contact (3) impedance and anchor, σ, friction."""

    n: int
    r: int
    model: object            #: what ``model_terms`` takes: the robot object, or its traceable parameters
    b: float
    k: float
    anchor: np.ndarray
    sigma: float
    friction: object         #: :class:`~bilateral.models.actuators.JointFriction` or None


def robot_plant(system, robot: str, traceable: bool = False) -> RobotPlant:
    """The :class:`RobotPlant` of the master or the slave of a :class:`~bilateral.models.system.TeleoperationSystem`
    (``traceable``: its model's traceable parameters, what the kernels take)."""
    m = robot == "master"
    rb = system.master if m else system.slave
    contact = system.operator if m else system.environment
    model = rb.traceable_model() if traceable else rb
    return RobotPlant(rb.n, rb.r, model, contact.damping_Ns_m, contact.stiffness_N_m,
                      np.asarray(system.anchor_h if m else system.anchor_e, dtype=float), system.sigma,
                      system.friction_master if m else system.friction_slave)


def piece_value(c, t):
    """``offset + amplitude · sin(ω t + φ)`` of a piece's coefficients ``c = (offset, amplitude, ω, φ)``
    (as :func:`~bilateral.models.signals.piecewise_value`)."""
    return c[0] + c[1] * np.sin(c[2] * t + c[3])


def piece_rate(c, t):
    """The analytic time derivative ``amplitude · ω cos(ω t + φ)`` of a piece."""
    return c[1] * c[2] * np.cos(c[2] * t + c[3])


def robot_force(pl: RobotPlant, t, y, fr):
    """The contact force (3) of one robot at (t, y); ``fr`` the coefficients of the f^r piece that holds."""
    n = pl.n
    tt = model_terms(pl.model, y[:n], y[n:])
    return contact_force(piece_value(fr, t), tt.x, mv(tt.J, y[n:]), pl.b, pl.k, pl.anchor)


def robot_derivative(pl: RobotPlant, t, y, tau, fr, d):
    """[q̇, q̈] of one robot under torque ``τ``: eq. (1) with contact (3) and friction; ``fr``, ``d`` the
    coefficients of the pieces of f^r and d that hold."""
    n = pl.n
    q, qd = y[:n], y[n:]
    tt = model_terms(pl.model, q, qd)
    f = contact_force(piece_value(fr, t), tt.x, mv(tt.J, qd), pl.b, pl.k, pl.anchor)
    return np.concatenate((qd, robot_acceleration(tt, tau, piece_value(d, t), f, pl.sigma, pl.friction, qd)))


def robot_step(tab, pl: RobotPlant, t, h, y, tau, fr, d):
    """One step of length h of the fixed-step tableau ``tab`` of one robot from (t, y) under the held torque τ."""
    return rk_step(tab, lambda s, x: robot_derivative(pl, s, x, tau, fr, d), t, h, y)[0]
