"""The live view of a real run (``bilateral teleop --view``): a process of its own follows both site logs as the
sites write them and streams them to rerun, so that the sites' loops are not touched.

The sites never talk to the viewer: they append their rows to their logs as they always do (every
``teleop.log_flush_s``: the view's latency) and this process, started at the lowest priority beside them, reads
what was appended (:class:`~bilateral.realtime.recording.LogFollower`) and logs, per site, on the timeline ``t``
(the tick's time): the readings q, the contact force, the torque applied, the safety mode and the loop timing
(jitter, compute, round trip, µs), and the 3-D scene of both arms (:mod:`bilateral.sim.rerun_record`) at
:data:`~bilateral.sim.scene.SCENE_RATE_HZ`. It ends when both sites have written their timing summary (or at
``timeout_s``). Where it goes: a rerun viewer it spawns (with a display), a web viewer it serves (without one,
or ``web``), or a file (``save``: an ``.rrd`` that grows with the run).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

#: how often the view looks for new rows, s
POLL_S = 0.1
SITES = ("master", "slave")


def _robots(header):
    """The (master, slave) robots of the log's scenario, for the arms (None where it cannot be read)."""
    from bilateral.studies.scenario import ScenarioError, scenario_of_log
    try:
        sc = scenario_of_log(header, "the site log")
    except (ValueError, ScenarioError):
        return None
    return sc.system.master, sc.system.slave


def stream(out_dir, rec, *, sites=SITES, timeout_s: float = 3600.0, poll_s: float = POLL_S) -> dict:
    """Follow the logs of ``sites`` in ``out_dir`` into the rerun recording ``rec`` until each has written its
    timing summary; returns the rows streamed per site."""
    import rerun as rr

    from bilateral.realtime.recording import LogFollower
    from bilateral.sim.rerun_record import log_side
    from bilateral.sim.scene import SCENE_RATE_HZ, as3
    out = Path(out_dir)
    follow = {s: LogFollower(out / f"{s}.log") for s in sites}
    rows = dict.fromkeys(sites, 0)
    robots, last_scene = None, dict.fromkeys(sites, -1.0)
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        done = all((out / f"{s}.timing.json").exists() for s in sites)
        for site, f in follow.items():
            cols = f.new_rows()
            if cols is None or not len(cols["tick"]):
                continue
            if robots is None:
                robots = _robots(f.header) or False
                if not robots:
                    print("live view: the log's scenario cannot be read here: no 3-D scene, the signals only",
                          file=sys.stderr, flush=True)
            t = cols["tick"][:, 0] / float(f.header["rate_hz"])
            times = rr.TimeColumn("t", duration=t)
            series = {"mode": cols["mode"][:, 0], "timing/jitter_us": 1e6 * cols["jitter"][:, 0],
                      "timing/compute_us": 1e6 * cols["compute"][:, 0], "timing/round_trip_us": 1e6 * cols["rtt"][:, 0]}
            for name in ("q", "force", "tau"):
                for i in range(cols[name].shape[1]):
                    series[f"{name}/{i + 1}"] = cols[name][:, i]
            for name, v in series.items():
                rr.send_columns(f"{site}/{name}", indexes=[times], columns=rr.Scalars.columns(scalars=v), recording=rec)
            if robots:
                rb = robots[0] if site == "master" else robots[1]
                for k in range(len(t)):
                    if t[k] - last_scene[site] < 1.0 / SCENE_RATE_HZ - 1e-9:
                        continue
                    last_scene[site] = t[k]
                    q = cols["q"][k]
                    rr.set_time("t", duration=float(t[k]), recording=rec)
                    arm = np.asarray([as3(p) for p in rb.joint_positions(q)]) if hasattr(rb, "joint_positions") else None
                    log_side(rr, rec, site, rb.h(q), cols["force"][k], arm)
            rows[site] += len(t)
        if done:                 # (the summaries come after the logs' last rows: every row was read above)
            break
        time.sleep(poll_s)
    for f in follow.values():
        f.close()
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bilateral.studies.live",
                                description="follow a teleop run's site logs into rerun (bilateral teleop --view)")
    p.add_argument("out", help="the run's output folder (where master.log and slave.log are written)")
    p.add_argument("--save", help="write the stream to this .rrd file instead of a viewer")
    p.add_argument("--web", action="store_true", help="serve a web viewer instead of spawning the native one")
    p.add_argument("--web-port", type=int, default=9090, help="the web viewer's port (default 9090)")
    p.add_argument("--sites", nargs="+", choices=SITES, default=list(SITES), help="the sites to follow (default both)")
    p.add_argument("--timeout", type=float, default=3600.0, help="give up after this long, s")
    args = p.parse_args(argv)
    try:
        os.nice(19)                     # the sites' loops first
    except OSError:
        pass
    from bilateral.sim.rerun_record import APPLICATION, require_rerun
    try:
        rr = require_rerun()
    except ImportError as err:
        print(f"bilateral view: {err}", file=sys.stderr)
        return 2
    rec = rr.RecordingStream(APPLICATION, recording_id=f"live-{Path(args.out).resolve().name}")
    if args.save:
        rec.save(args.save)
    elif args.web or not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        uri = rec.serve_grpc()
        rr.serve_web_viewer(web_port=args.web_port, open_browser=False, connect_to=uri)
        print(f"live view: open http://127.0.0.1:{args.web_port} (the rerun web viewer)", file=sys.stderr, flush=True)
    else:
        rec.spawn()
    rows = stream(args.out, rec, sites=tuple(args.sites), timeout_s=args.timeout)
    rec.flush()
    print("live view: streamed " + " and ".join(f"{n} {s} rows" for s, n in rows.items()), file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
