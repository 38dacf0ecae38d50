"""What a recording of a run shows, whatever its format (MCAP: :mod:`bilateral.sim.mcap_record`; rerun:
:mod:`bilateral.sim.rerun_record`): the 3-D scene's instants and geometry, and the panels derived from the rows.

* The **scene**, at :data:`SCENE_RATE_HZ`: both arms as the lines through their joints (a robot's
  ``joint_positions``: the planar arms and URDF chains have it, each in its own base frame), the end effectors
  and the contact forces f_h, f_e as arrows from them (N → m by :data:`FORCE_SCALE_M_PER_N`).
* The **panels**, every row: the norms of the errors ‖e_P‖, ‖e_F‖; the energies from the start
  (:func:`~bilateral.sim.energy.cumulative_energies`: each actuator's work, each port's energy, and a
  site-local law's observed port energies where it has them); the safety modes of a real run (``mode_m``,
  ``mode_s``); and the loop timing of a real run where its merge kept it.
"""

from __future__ import annotations

import numpy as np

#: the rate of the 3-D scene's instants (the panels have every row), Hz
SCENE_RATE_HZ = 50.0
#: the length of a force arrow per newton, m
FORCE_SCALE_M_PER_N = 0.01
#: the loop-timing signals of a real run's trajectory (:func:`bilateral.realtime.merge.merge_logs`), µs
TIMING = ("jitter_us_m", "jitter_us_s", "compute_us_m", "compute_us_s", "round_trip_us")


def scene_rows(t) -> np.ndarray:
    """The row indices of the scene's instants: one every ``1 / SCENE_RATE_HZ`` seconds of ``t``."""
    t = np.asarray(t, float)
    if t.size < 2:
        return np.arange(t.size)
    every = max(1, int(round(1.0 / (SCENE_RATE_HZ * float(np.median(np.diff(t)))))))
    return np.arange(0, t.size, every)


def as3(v) -> np.ndarray:
    """A point or vector of 1-3 components as three (the planar arms in the z = 0 plane)."""
    v = np.asarray(v, float).ravel()
    out = np.zeros(3)
    out[:min(3, v.size)] = v[:3]
    return out


def arms(result, robots, k: int) -> tuple:
    """``(master, slave)``: each arm's joints as (j, 3) points at row ``k`` (None without a robot or its
    ``joint_positions``)."""
    out = [None, None]
    if robots is not None:
        for i, (rb, q) in enumerate(zip(robots, ("q_m", "q_s"))):
            fn = getattr(rb, "joint_positions", None)
            if fn is not None and q in result.signals:
                out[i] = np.asarray([as3(p) for p in np.asarray(fn(result.signals[q][k]), float)])
    return tuple(out)


def has_scene(result) -> bool:
    return all(k in result.signals for k in ("x_m", "x_s", "f_h", "f_e"))


def panels(result) -> dict:
    """``{panel/name: (T,) array}`` of the derived panels (module docstring)."""
    from bilateral.sim.energy import cumulative_energies
    out = {}
    for e in ("e_P", "e_F"):
        if e in result.signals:
            out[f"errors/{e}_norm"] = np.linalg.norm(result.signals[e], axis=1)
    if all(k in result.signals for k in ("q_m", "q_s", "tau_m", "tau_s", "x_m", "x_s", "f_h", "f_e")):
        for k, v in cumulative_energies(result).items():
            out[f"energy/{k}"] = v
    for side in ("m", "s"):
        if f"passivity_{side}" in result.signals:          # a site-local law's observed port energy W
            out[f"energy/observed_port_{side}"] = np.asarray(result.signals[f"passivity_{side}"])[:, 4]
        if f"mode_{side}" in result.signals:
            out[f"safety/mode_{side}"] = np.asarray(result.signals[f"mode_{side}"], float).ravel()
    for name in TIMING:
        if name in result.signals:
            out[f"timing/{name}"] = np.asarray(result.signals[name], float).ravel()
    return out
