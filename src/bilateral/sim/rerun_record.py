"""A run as a rerun recording (``run.rrd``, opened by the rerun viewer: ``bilateral view DIR``).

On the timeline ``t`` (the run's time, s) it holds

* ``signals/<signal>/<i>``: every component of every signal of the run, as scalars (every row);
* ``errors/…``, ``energy/…``, ``safety/…``, ``timing/…``: the derived panels of :func:`bilateral.sim.scene.panels`
  (the errors' norms, the energies from the start, a real run's safety modes and loop timing);
* ``world/master``, ``world/slave`` at :data:`~bilateral.sim.scene.SCENE_RATE_HZ`: each arm as the line through
  its joints (given the robots), its end effector and its contact force as an arrow
  (:data:`~bilateral.sim.scene.FORCE_SCALE_M_PER_N`);

and the run's metadata and scenario as text documents (``run/metadata``, ``run/scenario``). Needs the
``rerun-sdk`` package (``bilateral[viz]``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from bilateral._files import atomic_path
from bilateral.sim.scene import FORCE_SCALE_M_PER_N, arms, as3, has_scene, panels, scene_rows

#: the recording's application id (the viewer groups recordings by it)
APPLICATION = "bilateral"
COLORS = {"master": (51, 102, 230), "slave": (230, 77, 51)}


def require_rerun():
    """The ``rerun`` package, or a one-line error naming the extra that brings it."""
    try:
        import rerun
    except ImportError:
        raise ImportError('rerun recordings need the rerun-sdk package (pip install "bilateral[viz]")') from None
    return rerun


def log_scalars(rr, rec, t, columns: dict) -> None:
    """Each ``{entity: (T,) values}`` as one column of scalars on the timeline ``t`` (s)."""
    times = rr.TimeColumn("t", duration=np.asarray(t, float))
    for entity, values in columns.items():
        rr.send_columns(entity, indexes=[times], columns=rr.Scalars.columns(scalars=np.asarray(values, float)),
                        recording=rec)


def signal_columns(result) -> dict:
    """``{signals/<name>/<i>: (T,) values}`` of every numeric signal component."""
    out = {}
    for name, v in result.signals.items():
        v = np.asarray(v)
        if v.dtype.kind not in "fiub":
            continue
        v = v.reshape(v.shape[0], -1).astype(float)
        for i in range(v.shape[1]):
            out[f"signals/{name}/{i + 1}"] = v[:, i]
    return out


def log_side(rr, rec, side: str, x, f, arm=None) -> None:
    """One robot's part of the 3-D scene at the recording's current time: its end effector, its contact force
    as an arrow from it and, where given, its arm through its joints ((j, 3) points)."""
    c = COLORS[side]
    rr.log(f"world/{side}/end_effector", rr.Points3D([as3(x)], radii=0.025, colors=[c]), recording=rec)
    rr.log(f"world/{side}/force", rr.Arrows3D(origins=[as3(x)], vectors=[FORCE_SCALE_M_PER_N * as3(f)], colors=[c]),
           recording=rec)
    if arm is not None:
        rr.log(f"world/{side}/arm", rr.LineStrips3D([arm], radii=0.015, colors=[c]), recording=rec)


def log_scene(rr, rec, t: float, x_m, x_s, f_h, f_e, arm_m=None, arm_s=None) -> None:
    """One instant of the 3-D scene (module docstring)."""
    rr.set_time("t", duration=float(t), recording=rec)
    log_side(rr, rec, "master", x_m, f_h, arm_m)
    log_side(rr, rec, "slave", x_s, f_e, arm_s)


def write_rerun(result, path, robots=None) -> Path:
    """``result`` as a rerun recording at ``path`` (module docstring); ``robots``: (master, slave) whose
    ``joint_positions(q)`` draw the arms."""
    rr = require_rerun()
    path = Path(path)
    with atomic_path(path) as tmp:
        rec = rr.RecordingStream(APPLICATION, recording_id=f"bilateral-{result.metadata.get('controller', 'run')}")
        rec.save(str(tmp))
        meta = {k: v for k, v in result.metadata.items()}
        rr.log("run/metadata", rr.TextDocument(json.dumps(meta, indent=1, default=str), media_type="text/plain"),
               static=True, recording=rec)
        if result.scenario is not None:
            rr.log("run/scenario", rr.TextDocument(json.dumps(result.scenario, indent=1, default=str)), static=True,
                   recording=rec)
        log_scalars(rr, rec, result.t, {**signal_columns(result), **panels(result)})
        if has_scene(result):
            for k in scene_rows(result.t):
                log_scene(rr, rec, float(result.t[k]), *(result.signals[n][k] for n in ("x_m", "x_s", "f_h", "f_e")),
                          *arms(result, robots, int(k)))
        rec.flush()
        rec.disconnect()
    return path


__all__ = ["write_rerun", "require_rerun", "log_scalars", "log_scene", "log_side", "signal_columns", "APPLICATION"]
