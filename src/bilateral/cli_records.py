"""Command line of the run records: ``bilateral view DIR`` (open a run's recording) and ``bilateral replay SITE_LOG``
(a real run's inputs through the simulator's plant)."""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path


def add_records(sub) -> None:
    vp = sub.add_parser("view", help="open a run's recording (run.rrd in rerun's viewer; a trajectory without one is "
                                     "recorded first; run.mcap: what to open it with)")
    vp.add_argument("dir", help="a run's folder (trajectory.csv, run.rrd or run.mcap) or a folder of runs")
    vp.add_argument("--web", action="store_true", help="serve rerun's web viewer instead of the native one "
                                                       "(the default without a display)")
    vp.add_argument("--port", type=int, default=9090, help="the web viewer's port (default 9090)")
    vp.add_argument("--record-only", action="store_true", help="write the missing run.rrd files and stop")
    rp = sub.add_parser("replay", help="run a real run's recorded inputs through the simulator's plant: one-step-ahead "
                                       "residuals of the model against the readings, printed and plotted")
    rp.add_argument("log", help="a site's log of bilateral teleop (<out>/master.log or slave.log)")
    rp.add_argument("--truth", action="store_true", help="compare a simulated device's true state, not its readings")
    rp.add_argument("--instants", choices=("log", "ticks"), default="log",
                    help="step between the instants the log says the loop read and wrote (default) or at the ticks")
    rp.add_argument("--out", help="output folder (default: beside the log, replay-<site>)")
    rp.add_argument("--no-figures", action="store_true", help="skip the figure")


def _runs(root: Path) -> list[Path]:
    """The run folders at or under ``root`` (two levels): those with a trajectory or a recording."""
    marks = ("trajectory.csv", "run.rrd", "run.mcap")
    if any((root / m).exists() for m in marks):
        return [root]
    out = [d for d in sorted(root.iterdir()) if d.is_dir() and any((d / m).exists() for m in marks)]
    return out


def _record(run: Path) -> Path | None:
    """``run/run.rrd``, written from the trajectory where it is missing (the arms drawn from the run's scenario)."""
    rrd = run / "run.rrd"
    if rrd.exists() or not (run / "trajectory.csv").exists():
        return rrd if rrd.exists() else None
    from bilateral.sim.rerun_record import write_rerun
    from bilateral.sim.result import Result
    from bilateral.studies.scenario import ScenarioError, parse_scenario
    res = Result.load(run)
    robots = None
    if res.scenario:
        try:
            sc = parse_scenario(res.scenario, "<dict>")
            robots = (sc.system.master, sc.system.slave)
        except (ScenarioError, ValueError) as err:
            print(f"{run}: its scenario cannot be read here ({err}): the end effectors and forces only, no arms")
    write_rerun(res, rrd, robots)
    print(f"recorded {rrd}")
    return rrd


def view(args) -> int:
    root = Path(args.dir)
    if not root.is_dir():
        print(f"bilateral: error: {root} is not a folder", file=sys.stderr)
        return 2
    runs = _runs(root)
    if not runs:
        print(f"bilateral: error: no run under {root} (a folder with trajectory.csv, run.rrd or run.mcap)",
              file=sys.stderr)
        return 2
    try:
        import rerun  # noqa: F401
    except ImportError:
        mcaps = [r / "run.mcap" for r in runs if (r / "run.mcap").exists()]
        if mcaps:
            print("rerun is not installed (pip install \"bilateral[viz]\"); the MCAP recordings open in Foxglove "
                  "(app.foxglove.dev: Open local file) or with the mcap tools:")
            for m in mcaps:
                print(f"  {m}")
            return 0
        print('bilateral: error: viewing a run needs rerun-sdk (pip install "bilateral[viz]")', file=sys.stderr)
        return 2
    files = [f for f in (_record(r) for r in runs) if f is not None]
    if not files:
        print(f"bilateral: error: nothing to view under {root}", file=sys.stderr)
        return 2
    if args.record_only:
        return 0
    cmd = [_viewer()]
    headless = not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    if args.web or headless:
        cmd += ["--web-viewer", "--web-viewer-port", str(args.port), "--port", "auto"]
        print(f"serving rerun's web viewer at http://127.0.0.1:{args.port} with {len(files)} recording(s); Ctrl-C "
              "stops it", flush=True)
    sys.stdout.flush()
    os.execv(cmd[0], cmd + [str(f) for f in files])      # this process becomes the viewer: a signal ends it


def _viewer() -> str:
    """The rerun viewer's executable (the binary rerun-sdk ships, not its Python wrapper, which would outlive a
    signal to this process)."""
    try:
        import rerun_cli
        exe = Path(rerun_cli.__file__).parent / "rerun"
        if exe.is_file():
            return str(exe)
    except ImportError:
        pass
    return shutil.which("rerun") or "rerun"


def replay_cmd(args) -> int:
    from bilateral.studies.replay import ReplayError, format_replay, replay, write_replay
    try:
        rp = replay(args.log, truth=args.truth, instants=args.instants)
    except ReplayError as err:
        print(f"bilateral: error: {err}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else Path(args.log).parent / f"replay-{rp.site}"
    files = write_replay(rp, out, figures=not args.no_figures)
    print(format_replay(rp))
    print(f"wrote {', '.join(str(f) for f in files)}")
    return 0
