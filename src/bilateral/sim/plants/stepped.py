"""Sampled mode on a plant that steps itself (MuJoCo): the simulation loop's tick with the plant outside it.

Per tick k the plant's state and contact forces are measured, the controller's
law gives the row and the torques (the loop's own :func:`~bilateral.sim.loop.law_row`:
the same columns, the same law), the loop's checks run on the row
(:func:`~bilateral.sim.loop.row_stops`), and the plant steps to the next tick
under the torques, held (zero-order hold). The controller's state takes one
forward-Euler step per tick, or is copied where its law returns the next state
(the realistic controller).
"""

from __future__ import annotations

import numpy as np

from bilateral.control.base import Measurement
from bilateral.models.numeric import all_finite
from bilateral.models.robots.base import model_terms, smallest_singular_value
from bilateral.sim.loop import STOP_NON_FINITE, Info, law_row, row_stops


def stepped_plants(system, options, settings=None) -> tuple:
    """The master's and the slave's plant of ``options.plant`` (MuJoCo), built from ``system``."""
    from bilateral.sim.plants.mujoco import robot_plant
    return tuple(robot_plant(system, robot, options.rate_hz, settings) for robot in ("master", "slave"))


def stepped_measurement(plants, t: float, force_rate: bool, e) -> tuple:
    """``(y of the plants, Measurement)`` at time t: their state, contact forces and ḟ^r (analytic where
    ``force_rate`` and a contact (3) has a profile, else zero), with this tick's external inputs ``e``."""
    (q_m, qd_m), (q_s, qd_s) = plants[0].state(), plants[1].state()
    rates = []
    for p in plants:
        rate = p.force_rate(t) if force_rate else None
        rates.append(np.zeros(p.r) if rate is None else np.asarray(rate, dtype=float))
    meas = Measurement(t, q_m, qd_m, q_s, qd_s, plants[0].contact_force(), plants[1].contact_force(), rates[0],
                       rates[1], e)
    return np.concatenate((q_m, qd_m, q_s, qd_s)), meas


def run_stepped(lp, pl, opt, plants, state, T, D, E, info, force_rate: bool, progress=None) -> None:
    """The rows of a sampled run on ``plants`` into ``T``, ``D`` (as :func:`~bilateral.sim.loop.run_rows`: ``info``
    the stop code, robot, value and time and the rows written). ``lp`` is the law's parameters (the reference
    path's), ``pl`` the loop's :class:`~bilateral.sim.loop.Plant` of the system (the robot models, the scaling),
    ``state`` the controller's state at tick 0."""
    rows = opt.rows
    a = D.shape[1] - 2
    sq = np.zeros((pl.r, pl.r))
    chunk = max(1, rows // 20)
    for k in range(rows):
        t = k / opt.rate
        y_p, meas = stepped_measurement(plants, t, force_rate, E[k])
        y = np.concatenate((y_p, state))
        tm = model_terms(pl.model_m, meas.q_m, meas.qd_m)
        ts = model_terms(pl.model_s, meas.q_s, meas.qd_s)
        d_m, d_s = plants[0].disturbance_at(t), plants[1].disturbance_at(t)
        row, cdot, tau_m, tau_s, J_m, J_s = law_row(lp, pl, y, tm, ts, meas, d_m, d_s)
        sv_m, sv_s = smallest_singular_value(J_m), smallest_singular_value(J_s)
        if not (all_finite(row) and np.isfinite(sv_m) and np.isfinite(sv_s)):
            info[Info.CODE], info[Info.ROBOT], info[Info.TIME] = STOP_NON_FINITE, -1.0, t
            return
        T[k] = t
        D[k, :a] = row
        D[k, a], D[k, a + 1] = sv_m, sv_s
        info[Info.ROWS] = k + 1
        if row_stops(opt, pl, info, t, sv_m, sv_s, J_m, J_s, meas.qd_m, meas.qd_s, sq) or k == rows - 1:
            return
        state = np.asarray(cdot, dtype=float) if opt.discrete else state + np.asarray(cdot, dtype=float) / opt.rate
        t_next = (k + 1) / opt.rate
        for p, tau in zip(plants, (tau_m, tau_s)):
            p.applied = np.asarray(tau, dtype=float)
            p.advance(t_next)
        if progress is not None and (k + 1) % chunk == 0:
            progress((k + 1) / rows)
