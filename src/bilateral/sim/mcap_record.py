"""A run as an MCAP recording (the format of rosbag2 and Foxglove's viewer): its signals and a 3-D scene.

:func:`write_mcap` writes, per row of a :class:`~bilateral.sim.result.Result`,

* on ``/signals`` (schema ``bilateral.Signals``, JSON): the time and every signal of the run (joints, end
  effectors, forces, torques, errors, estimates, a site-local law's port energies, ...), as plotted by any
  MCAP tool;
* on ``/panels`` (schema ``bilateral.Panels``, JSON): the derived panels of :func:`bilateral.sim.scene.panels`
  (the errors' norms, the energies from the start, a real run's safety modes and loop timing);
* on ``/scene`` (schema ``foxglove.SceneUpdate``, JSON), at :data:`~bilateral.sim.scene.SCENE_RATE_HZ`: both
  end effectors as spheres, the contact forces f_h, f_e as lines from them (N → m by
  :data:`~bilateral.sim.scene.FORCE_SCALE_M_PER_N`) and the arms (below), the planar ones in the z = 0 plane;

and the run's metadata (status, stop reason, engine, version, scenario) as MCAP metadata records. Given the
robots, the scene draws each arm as the line through its joints (``joint_positions``: the planar arms and URDF
chains have it), in its own base frame (master blue, slave red: where they overlap, the slave tracks). Needs the
``mcap`` package (``bilateral[viz]``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from bilateral._files import atomic_path
from bilateral.sim.scene import FORCE_SCALE_M_PER_N, SCENE_RATE_HZ, arms, as3, has_scene, panels, scene_rows


def require_mcap():
    """The ``mcap`` package, or a one-line error naming the extra that brings it."""
    try:
        import mcap.writer
    except ImportError:
        raise ImportError('MCAP recordings need the mcap package (pip install "bilateral[viz]")') from None
    return mcap.writer


SIGNALS_SCHEMA = {"type": "object", "title": "bilateral.Signals",
                  "description": "one row of a bilateral run: its time (s) and every signal (arrays)",
                  "properties": {"t": {"type": "number"}}, "additionalProperties": {"type": "array"}}
PANELS_SCHEMA = {"type": "object", "title": "bilateral.Panels",
                 "description": "one row's derived panels: error norms, energies, safety modes, loop timing",
                 "properties": {"t": {"type": "number"}}, "additionalProperties": {"type": "number"}}
SCENE_SCHEMA = {"type": "object", "title": "foxglove.SceneUpdate",
                "properties": {"deletions": {"type": "array"}, "entities": {"type": "array"}}}


def _stamp(t: float) -> dict:
    sec = int(np.floor(t))
    return {"sec": sec, "nsec": int(round((t - sec) * 1e9))}


def _point(v) -> dict:
    x, y, z = as3(v)
    return {"x": float(x), "y": float(y), "z": float(z)}


def _strip(points, color, thickness) -> dict:
    return {"type": 0, "pose": {"position": _point([0, 0, 0]), "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}},
            "thickness": thickness, "scale_invariant": False, "points": [_point(p) for p in points],
            "color": color, "colors": [], "indices": []}


def scene(t: float, x_m, x_s, f_h, f_e, arm_m=None, arm_s=None) -> dict:
    """The ``foxglove.SceneUpdate`` of one instant: the end effectors, the contact forces and, where given, each
    arm as the line through its joints (``arm_m``, ``arm_s``: (k, 3) points, a robot's ``joint_positions``)."""
    color = {"m": {"r": 0.2, "g": 0.4, "b": 0.9, "a": 1.0}, "s": {"r": 0.9, "g": 0.3, "b": 0.2, "a": 1.0}}
    ents = []
    for tag, x, f, arm in (("m", x_m, f_h, arm_m), ("s", x_s, f_e, arm_s)):
        p = _point(x)
        tip = as3(x) + FORCE_SCALE_M_PER_N * as3(f)
        ents.append({"timestamp": _stamp(t), "frame_id": "world", "id": f"{'master' if tag == 'm' else 'slave'}",
                     "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False, "metadata": [],
                     "spheres": [{"pose": {"position": p, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}},
                                  "size": {"x": 0.05, "y": 0.05, "z": 0.05}, "color": color[tag]}],
                     "lines": [_strip([[p["x"], p["y"], p["z"]], tip], color[tag], 0.01)]
                     + ([_strip(arm, color[tag], 0.03)] if arm is not None else [])})
    return {"deletions": [], "entities": ents}


def write_mcap(result, path, robots=None) -> Path:
    """``result`` as an MCAP file at ``path`` (module docstring); ``robots``: (master, slave) whose
    ``joint_positions(q)`` draw the arms in the scene (None: the end effectors and forces only)."""
    writer_mod = require_mcap()
    path = Path(path)
    names = list(result.signals)
    extra = panels(result)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        w = writer_mod.Writer(fh)
        w.start(profile="", library="bilateral")
        sig_schema = w.register_schema("bilateral.Signals", "jsonschema", json.dumps(SIGNALS_SCHEMA).encode())
        sig = w.register_channel("/signals", "json", sig_schema)
        pan_schema = w.register_schema("bilateral.Panels", "jsonschema", json.dumps(PANELS_SCHEMA).encode())
        pan = w.register_channel("/panels", "json", pan_schema)
        scn = None
        if has_scene(result):
            scn_schema = w.register_schema("foxglove.SceneUpdate", "jsonschema", json.dumps(SCENE_SCHEMA).encode())
            scn = w.register_channel("/scene", "json", scn_schema)
        instants = set(scene_rows(result.t).tolist())
        for k, t in enumerate(result.t):
            ns = int(round(float(t) * 1e9))
            row = {"t": float(t), **{n: result.signals[n][k].tolist() for n in names}}
            w.add_message(sig, log_time=ns, data=json.dumps(row).encode(), publish_time=ns, sequence=k)
            w.add_message(pan, log_time=ns, data=json.dumps({"t": float(t), **{n: float(v[k]) for n, v in
                                                                                 extra.items()}}).encode(),
                          publish_time=ns, sequence=k)
            if scn is not None and k in instants:
                s = scene(float(t), *(result.signals[n][k] for n in ("x_m", "x_s", "f_h", "f_e")),
                          *arms(result, robots, k))
                w.add_message(scn, log_time=ns, data=json.dumps(s).encode(), publish_time=ns, sequence=k)
        meta = result.metadata
        w.add_metadata("run", {k: json.dumps(v, default=str) for k, v in meta.items()})
        if result.scenario is not None:
            w.add_metadata("scenario", {"toml_data": json.dumps(result.scenario, default=str)})
        w.finish()
    return path


__all__ = ["write_mcap", "scene", "require_mcap", "SCENE_RATE_HZ", "FORCE_SCALE_M_PER_N"]
