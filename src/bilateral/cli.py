"""Command line: ``bilateral reproduce``, ``bilateral run``, ``bilateral scenarios``."""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from bilateral._version import __version__
from bilateral.control import CONTROLLERS
from bilateral.realtime.transport import TRANSPORTS
from bilateral.sim.engine import ENGINES, EngineError
from bilateral.sim.options import MODES, SimulationError
from bilateral.sim.plants import PlantError
from bilateral.sim.result import FORMATS
from bilateral.studies.effects import STUDIES, StudyError
from bilateral.studies.scenario import ScenarioError, load_scenario, read_scenario_data, shipped_scenarios


def _positive(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return v


def _parser():
    p = argparse.ArgumentParser(prog="bilateral", description="Nonlinear bilateral teleoperation control.")
    p.add_argument("--version", action="version", version=f"bilateral {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp):
        sp.add_argument("--format", action="append", choices=FORMATS, default=[], dest="formats",
                        help="also write each run's trajectory as Parquet (bilateral[records]), MATLAB .mat, an MCAP "
                             "recording (run.mcap, bilateral[viz]: Foxglove, the mcap tools) or a rerun recording "
                             "(run.rrd, bilateral[viz]: bilateral view), beside the CSV (repeatable)")
        sp.add_argument("--mode", choices=MODES, help="continuous (default of the scenario) or sampled")
        sp.add_argument("--rate-hz", type=_positive, help="controller rate in sampled mode")
        sp.add_argument("--no-figures", action="store_true", help="skip the figures")
        engine(sp)

    def engine(sp):
        sp.add_argument("--engine", choices=ENGINES, default="auto",
                        help="simulation engine (default auto: generated where a C compiler and the fast "
                             "extra are there, else casadi, else python; a named engine never falls back)")

    rp = sub.add_parser("reproduce", help="run the paper's study with all four controllers and check its claims")
    rp.add_argument("--out", default="results", help="output directory (default: results)")
    rp.add_argument("--anchor", choices=("initial", "origin"),
                    help="spring anchor of eq. (3) for operator and environment (NOTES item 1)")
    common(rp)

    cp = sub.add_parser("cache", help="show or empty the kernel cache")
    cp.add_argument("action", choices=("info", "clear"))

    run = sub.add_parser("run", help="run any scenario file")
    run.add_argument("scenario", help="a scenario TOML file, or the name of a shipped scenario")
    run.add_argument("--controller", action="append", choices=list(CONTROLLERS),
                     help="controller to run (repeatable; default: the scenario's controllers.run)")
    run.add_argument("--out", help="output directory (default: results/<scenario name>)")
    run.add_argument("--claims", action="store_true",
                     help="also judge the paper's claims on this scenario (e.g. paper-realistic), as reproduce does")
    common(run)

    st = sub.add_parser("study", help="one of five studies of real-world effects on all four controllers "
                                      "(delay, mismatch, noise, rate, torque-limit), figure and CSV")
    st.add_argument("name", choices=list(STUDIES) + ["all"])
    st.add_argument("--scenario", default="paper",
                    help="the scenario the study varies (default paper; its simulation.plant runs every run)")
    st.add_argument("--out", help="output directory (default: results/study-<name>)")
    st.add_argument("--processes", type=int, help="worker processes (default: all cores)")
    st.add_argument("--format", action="append", choices=("parquet", "mat"), default=[], dest="formats",
                    help="also write study.csv as Parquet (bilateral[records]) or MATLAB .mat (repeatable)")

    sw = sub.add_parser("sweep", help="run many variants of a scenario (grid and/or Monte Carlo), resumable")
    sw.add_argument("scenario", help="a scenario TOML file, or the name of a shipped scenario")
    sw.add_argument("--set", action="append", default=[], metavar="KEY=V1,V2,...",
                    help="grid over these values of KEY (repeatable: Cartesian product)")
    sw.add_argument("--monte-carlo", type=int, default=0, metavar="N", help="N random draws (per grid point)")
    sw.add_argument("--seed", type=int, default=0, help="seed of the Monte Carlo draws")
    sw.add_argument("--vary", action="append", default=[], metavar="KEY=DIST(a,b)",
                    help="draw KEY from uniform(a,b), normal(m,s), scale(a,b) or offset(a,b) (repeatable)")
    sw.add_argument("--controller", action="append", choices=list(CONTROLLERS),
                    help="controller to run (repeatable; default: the scenario's controllers.run)")
    sw.add_argument("--out", help="output directory (default: results/<scenario>-sweep)")
    sw.add_argument("--workers", type=int, help="local processes (default: all cores)")
    sw.add_argument("--chunk-size", type=int, default=20, help="variants per chunk written to disk (default 20)")
    sw.add_argument("--cluster", metavar="ADDRESS", help="run on this Dask scheduler (e.g. tcp://host:8786)")
    sw.add_argument("--no-figures", action="store_true", help="skip the summary figures")
    sw.add_argument("--format", action="append", choices=("parquet", "mat"), default=[], dest="formats",
                    help="also write runs.csv as MATLAB .mat, or insist on Parquet (written anyway where pyarrow "
                         "is installed; repeatable)")
    engine(sw)

    tp = sub.add_parser("teleop", help="run a scenario for real: a master-site and a slave-site process exchanging "
                        "packets at the scenario's rate (or one site, --site, for two machines)")
    tp.add_argument("scenario", help="a scenario TOML file, or the name of a shipped scenario")
    tp.add_argument("--site", choices=("master", "slave"), help="run only this site (the other runs elsewhere)")
    tp.add_argument("--controller", choices=list(CONTROLLERS), default="proposed", help="default: proposed")
    tp.add_argument("--transport", choices=list(TRANSPORTS),
                    help="default: the scenario's teleop.transport (zenoh); inprocess: both sites in lock-step")
    tp.add_argument("--rate-hz", type=_positive, help="the sites' rate (default: the scenario's simulation.rate_hz)")
    tp.add_argument("--duration", type=_positive, help="seconds (default: the scenario's duration_s)")
    tp.add_argument("--master-endpoint", help="Zenoh endpoint the master listens on (e.g. tcp/192.168.1.10:7447)")
    tp.add_argument("--slave-endpoint", help="Zenoh endpoint the slave listens on")
    tp.add_argument("--watchdog-s", type=_positive, help="the watchdog's timeout (default 0.005 s)")
    tp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="set a scenario key, e.g. teleop.watchdog_s=0.01 (repeatable)")
    tp.add_argument("--device", metavar="MODULE:FACTORY",
                    help="with --site: this site's device, a factory (scenario, site, clock) -> Device (default: "
                         "the simulated robot)")
    tp.add_argument("--key-file", metavar="FILE",
                    help="the sites' shared key (the same file at both sites; make one with `bilateral teleop-key "
                         "FILE`); without --site, a fresh key is made for the run")
    tp.add_argument("--python", action="store_true", help="controller and simulated plants in Python (no compiled kernels)")
    tp.add_argument("--out", help="output directory (default: results/<scenario>-teleop)")
    tp.add_argument("--no-figures", action="store_true", help="skip the figures of the merged run")
    tp.add_argument("--format", action="append", choices=FORMATS, default=[], dest="formats",
                    help="also write the merged trajectory as Parquet (bilateral[records]), MATLAB .mat, MCAP or "
                         "rerun (bilateral[viz])")
    tp.add_argument("--view", action="store_true",
                    help="stream the run live to rerun (bilateral[viz]) from a process that follows the site logs: the "
                         "native viewer with a display, else a web viewer; the sites' loops are not touched")
    tp.add_argument("--view-web", action="store_true", help="with --view: serve the web viewer (port 9090)")
    tp.add_argument("--view-save", metavar="FILE.rrd", help="with --view: stream into this file instead of a viewer")

    mp = sub.add_parser("teleop-merge", help="merge the two site logs of one run (the two-shell --site form): the "
                                             "trajectory, metrics.json and figures, as for a simulated run")
    mp.add_argument("dir", help="the folder with master.log and slave.log (both sites' --out)")
    mp.add_argument("--slave-log", help="the slave's log, if not DIR/slave.log (e.g. copied from its host)")
    mp.add_argument("--no-figures", action="store_true", help="skip the figures")
    mp.add_argument("--format", action="append", choices=FORMATS, default=[], dest="formats",
                    help="also write the merged trajectory as Parquet (bilateral[records]), MATLAB .mat or MCAP "
                         "(bilateral[viz])")

    lp = sub.add_parser("link", help="a link emulator between two UDP sites: delay, jitter, loss, bursts "
                                     "(the sites send to it: teleop.udp_to_slave, teleop.udp_to_master)")
    lp.add_argument("--master", default="127.0.0.1:47001", help="the master site's address (teleop.master_udp)")
    lp.add_argument("--slave", default="127.0.0.1:47002", help="the slave site's address (teleop.slave_udp)")
    lp.add_argument("--to-slave", default="127.0.0.1:47401",
                    help="where the emulator takes the master's packets (the master's teleop.udp_to_slave)")
    lp.add_argument("--to-master", default="127.0.0.1:47402",
                    help="where the emulator takes the slave's packets (the slave's teleop.udp_to_master)")
    lp.add_argument("--delay-ms", type=float, default=0.0, help="one-way delay, each direction")
    lp.add_argument("--jitter-ms", type=float, default=0.0, help="extra delay, uniform on [0, this)")
    lp.add_argument("--loss", type=float, default=0.0, help="fraction of the packets lost, each direction")
    lp.add_argument("--burst", type=float, default=1.0, help="mean length of a run of losses (1: independent)")
    lp.add_argument("--reorder", action="store_true", help="let jitter reorder the packets")
    lp.add_argument("--tcp", action="store_true",
                    help="relay TCP (Zenoh's tcp/ links: give the sites' endpoints as --master/--slave and "
                         "teleop.zenoh_connect_to_slave/_master); delay and jitter only")
    lp.add_argument("--seed", type=int, default=0)
    lp.add_argument("--duration", type=_positive, help="seconds (default: until Ctrl-C)")

    kp = sub.add_parser("teleop-key", help="write a new shared key for two sites (teleop --site ... --key-file FILE)")
    kp.add_argument("file", help="where to write it (readable by its owner only; never overwritten)")

    an = sub.add_parser("analyse", help="linearise a scenario's sampled loop: eigenvalues and exact delay margins "
                                        "of every controller (table, JSON, CSV, figure)")
    an.add_argument("scenario", help="a scenario TOML file, or the name of a shipped scenario")
    an.add_argument("--controller", action="append", choices=list(CONTROLLERS),
                    help="controller to analyse (repeatable; default: every registered one)")
    an.add_argument("--at", choices=("equilibrium", "initial"), default="equilibrium",
                    help="linearise at the equilibrium next to the initial state (default) or at the initial state")
    an.add_argument("--time", type=float, default=0.0, metavar="S",
                    help="freeze the exogenous signals (f^r, disturbances) at their values at this time (default 0)")
    an.add_argument("--rate-hz", type=_positive, help="controller rate (default: the scenario's simulation.rate_hz)")
    an.add_argument("--max-round-trip-ms", type=_positive, default=1000.0,
                    help="search the delay margins up to this round trip (default 1000)")
    an.add_argument("--out", help="output directory (default: results/<scenario name>-analysis)")
    an.add_argument("--no-figures", action="store_true", help="skip the figures")
    an.add_argument("--sweep", action="append", choices=("rate", "gains", "zwidth"), default=[],
                    help="also the split delay margin against the rate (250 Hz-10 kHz), against each gain "
                         "(x0.25-x4) or against the environment's stiffness at 250 Hz, 1 kHz and 10 kHz "
                         "(the Z-width); repeatable")
    an.add_argument("--no-bound", action="store_true",
                    help="skip the ultimate bound (50) of Theorem 3 (a simulated run of the proposed controller)")

    from bilateral.cli_bench import add_bench
    from bilateral.cli_records import add_records
    add_bench(sub, engine)
    add_records(sub)

    sc = sub.add_parser("scenarios", help="list the shipped scenarios, or print one")
    sc.add_argument("name", nargs="?", help="print this shipped scenario (TOML) to copy and edit")
    return p


def _overrides(args):
    o = {}
    if getattr(args, "mode", None):
        o["simulation.mode"] = args.mode
    if getattr(args, "rate_hz", None):
        o["simulation.rate_hz"] = args.rate_hz
        if not args.mode:
            o["simulation.mode"] = "sampled"
    if getattr(args, "anchor", None):
        o["operator.anchor"] = o["environment.anchor"] = args.anchor
    return o


def _report(study, out, claims):
    from bilateral.studies.study import format_metrics_table
    sc = study.scenario
    opt = sc.options
    mode = f"sampled at {opt.rate_hz:g} Hz" if opt.mode == "sampled" else f"continuous (RK4, step ≤ {opt.max_step_s:g} s)"
    print(f"\nscenario {sc.name} ({sc.source}): {mode}")
    print(format_metrics_table(study))
    if claims:
        print("\nclaims of the paper (Section 5.3, Theorems 2-4):")
        for c in study.claims:
            print("  " + c.line())
    stopped = {n: r for n, r in study.results.items() if not r.completed}
    also = "".join(f", trajectory.{f}" for f in study.formats)
    print(f"\nwrote {out}/<controller>/trajectory.csv{also}, {out}/metrics.json"
          + (f" and {len(study.figures)} figures" if study.figures else ""))
    for n, r in stopped.items():
        print(f"run {n} stopped early at {r.stop_reason}", file=sys.stderr)
    return 0 if not stopped else 1


def _sweep(args) -> int:
    from bilateral.studies.scenario import load_scenario
    from bilateral.studies.study import Progress
    from bilateral.studies.sweep import SweepError, SweepSpec, parse_set, parse_vary, run_sweep
    t0 = time.perf_counter()
    try:
        sc = load_scenario(args.scenario)
        if args.chunk_size < 1 or (args.workers is not None and args.workers < 1) or args.monte_carlo < 0:
            raise SweepError("--chunk-size and --workers must be >= 1, --monte-carlo >= 0")
        if args.seed < 0:
            raise SweepError(f"--seed must be >= 0 (got {args.seed})")
        spec = SweepSpec(args.scenario, tuple(args.controller or sc.run),
                         tuple((k, tuple(v)) for k, v in map(parse_set, args.set)), args.monte_carlo, args.seed,
                         tuple(parse_vary(v) for v in args.vary), args.chunk_size)
        out = args.out or str(Path("results") / f"{sc.name}-sweep")
        from bilateral.studies.pool import connect_dask
        client = connect_dask(args.cluster, SweepError) if args.cluster else None
        bar = None

        def progress(done, total):
            nonlocal bar
            bar = bar or Progress(f"sweep: {total} runs")
            bar(done / total if total else 1.0)
        outcome = run_sweep(spec, out, workers=args.workers, client=client, progress=progress,
                            figures=not args.no_figures, engine=args.engine, formats=args.formats)
        if bar:
            bar.done()
    except SweepError as err:
        print(f"bilateral: error: {err}", file=sys.stderr)
        return 2
    invalid = [r for r in outcome.rows if r["status"] == "invalid"]
    stopped = sum(1 for r in outcome.rows if r["status"] not in ("completed", "invalid"))
    print(f"{len(outcome.rows)} runs ({outcome.ran_chunks} chunks run, {outcome.resumed_chunks} kept from "
          f"an earlier start); {stopped} stopped early" + (f", {len(invalid)} not run: their variant is not a "
                                                           f"valid scenario" if invalid else ""))
    print(f"wrote {outcome.table}" + (f", {outcome.parquet}" if outcome.parquet else "")
          + (f", {outcome.mat}" if outcome.mat else "")
          + (f" and {len(outcome.figures)} figures" if outcome.figures else ""))
    print(f"total wall time {time.perf_counter() - t0:.1f} s")
    if invalid:                   # a variant no scenario allows is the sweep's mistake, not a run's outcome
        print(f"bilateral: error: {len(invalid)} of {len(outcome.rows)} variants are not valid scenarios (the first, "
              f"variant {invalid[0]['variant']}: {invalid[0]['stop_reason']})", file=sys.stderr)
        return 1
    return 0


def _study(args) -> int:
    """``bilateral study NAME``: the study's runs, its table and figure, and each controller's stability limit."""
    from bilateral.studies.effects import format_limits, run_effect_study
    from bilateral.studies.study import Progress
    if args.processes is not None and args.processes < 1:
        print("bilateral: error: --processes must be >= 1", file=sys.stderr)
        return 2
    names = list(STUDIES) if args.name == "all" else [args.name]
    for name in names:
        if len(names) == 1 and args.out:
            out = args.out
        else:                                 # all five: one folder each under --out (default results/)
            out = str(Path(args.out or "results") / f"study-{name}")
        _check_writable(out)
        t0 = time.perf_counter()
        bar = None

        def progress(done, total):
            nonlocal bar
            bar = bar or Progress(f"study {name}: {total} runs")
            bar(done / total)
        outcome = run_effect_study(name, out, processes=args.processes, progress=progress, scenario=args.scenario,
                                   formats=args.formats)
        if bar:
            bar.done()
        print(f"study {name}: stability along the values (× marks in the figure)")
        print(format_limits(STUDIES[name], outcome["limits"], outcome["rows"]))
        print(f"wrote {outcome['table']} and {outcome['figure']} ({time.perf_counter() - t0:.1f} s)")
    return 0


#: the commands whose code lives in a module of its own, imported only when the command runs: (module, function)
ELSEWHERE = {"bench": ("cli_bench", "bench"), "view": ("cli_records", "view"), "replay": ("cli_records", "replay_cmd"),
             "teleop": ("cli_teleop", "teleop"), "link": ("cli_teleop", "link"),
             "teleop-merge": ("cli_teleop", "teleop_merge"), "teleop-key": ("cli_teleop", "teleop_key")}


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    import warnings
    warnings.showwarning = _one_line_warning       # a fallback of the engine is one line, not a traceback
    try:
        if args.command == "scenarios":
            if args.name:
                data, path = read_scenario_data(args.name)
                print(Path(path).read_text(), end="")
            else:
                for n in shipped_scenarios():
                    print(n)
            return 0
        if args.command == "sweep":
            return _sweep(args)
        if args.command == "study":
            return _study(args)
        if args.command == "cache":
            return _cache(args.action)
        if args.command == "analyse":
            return _analyse(args)
        if args.command in ELSEWHERE:
            import importlib
            module, name = ELSEWHERE[args.command]
            return getattr(importlib.import_module(f"bilateral.{module}"), name)(args)
        from bilateral.studies.study import run_study
        t0 = time.perf_counter()
        if args.command == "reproduce":
            scenario = load_scenario("paper", _overrides(args))
            _check_writable(args.out)
            study = run_study(scenario, None, args.out, figures=not args.no_figures, claims=True,
                              engine=args.engine, formats=tuple(dict.fromkeys(args.formats)))
            code = _report(study, args.out, True)
        else:
            scenario = load_scenario(args.scenario, _overrides(args))
            out = args.out or str(Path("results") / scenario.name)
            _check_writable(out)
            study = run_study(scenario, args.controller, out, figures=not args.no_figures, claims=args.claims,
                              engine=args.engine, formats=tuple(dict.fromkeys(args.formats)))
            code = _report(study, out, args.claims)
        print(f"total wall time {time.perf_counter() - t0:.1f} s")
        return code
    except (ScenarioError, EngineError, SimulationError, PlantError, StudyError) as err:
        print(f"bilateral: error: {err}", file=sys.stderr)
        return 2
    except ImportError as err:             # an optional extra a chosen output needs (the message names it)
        print(f"bilateral: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as err:       # a sweep says what it kept and how to resume
        print(f"\nbilateral: {str(err) or 'interrupted'}", file=sys.stderr)
        return 130
    except OSError as err:
        print(f"bilateral: error: {err}", file=sys.stderr)
        return 2


def _analyse(args) -> int:
    """``bilateral analyse SCENARIO``: the table on the terminal, then analysis.json / .csv and the figure."""
    from bilateral.studies.analyse import (
        FigureDrawer,
        analyse,
        format_analysis,
        format_sweep,
        format_theorem4,
        margin_sweep,
        theorem4_in_background,
        write_analysis,
        write_sweep,
    )
    t0 = time.perf_counter()
    name = load_scenario(args.scenario).name
    out = args.out or str(Path("results") / f"{name}-analysis")
    _check_writable(out)
    if not math.isfinite(args.time) or args.time < 0:
        raise ScenarioError(f"--time must be a finite time ≥ 0 s (got {args.time})")

    def progress(controller, done, total):
        print(f"bilateral: analysed {controller} ({done}/{total}, {time.perf_counter() - t0:.1f} s)",
              file=sys.stderr, flush=True)
    wants_bound = not args.no_bound and (not args.controller or "proposed" in args.controller)
    bound_rows = theorem4_in_background(args.scenario) if wants_bound else None   # on the other core
    drawer = FigureDrawer() if not args.no_figures else None                      # imports matplotlib meanwhile
    try:
        result = analyse(args.scenario, args.controller, at=args.at, time_s=args.time, rate_hz=args.rate_hz,
                         max_round_trip_ms=args.max_round_trip_ms, progress=progress)
    except BaseException:
        if drawer is not None:
            drawer.cancel()
        if bound_rows is not None:
            bound_rows.cancel()
        raise
    print(format_analysis(result))
    bound = None
    if bound_rows is not None:
        bound = bound_rows()
        print()
        print(format_theorem4(bound))
    paths = write_analysis(result, out, figures=not args.no_figures, bound=bound, drawer=drawer)
    for sweep in dict.fromkeys(args.sweep):
        from bilateral.studies.study import Progress
        bar = Progress(f"sweep {sweep}")
        rows = margin_sweep(args.scenario, args.controller, sweep, at=args.at, time_s=args.time,
                            progress=lambda done, total: bar(done / total))
        bar.done()
        print()
        print(format_sweep(rows, sweep))
        paths += write_sweep(rows, sweep, out, figures=not args.no_figures)
    print(f"wrote {', '.join(str(p) for p in paths)}")
    print(f"total wall time {time.perf_counter() - t0:.1f} s")
    return 0


def _check_writable(out) -> None:
    """Fail before computing anything when the output folder cannot be written (one line, the reason)."""
    import tempfile
    try:
        Path(out).mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as err:
        raise ScenarioError(f"cannot write to the output folder {out}: {err.strerror or err}") from None


def _cache(action: str) -> int:
    from bilateral.sim import cache
    if action == "clear":
        print(f"removed {cache.clear()} files from {cache.root()}")
        return 0
    i = cache.info()
    print(f"cache: {i['path']}")
    print(f"kernel libraries: {i['kernel_libraries']}, {i['kernel_bytes'] / 1e6:.1f} MB "
          f"(bound {i['max_bytes'] / 1e6:.0f} MB, BILATERAL_CACHE_MAX_MB; least recently used evicted past it)")
    print(f"compiled loop: {i['loop_files']} files, {i['loop_bytes'] / 1e6:.1f} MB")
    return 0


def _one_line_warning(message, category, filename, lineno, file=None, line=None):
    print(f"bilateral: warning: {message}", file=sys.stderr if file is None else file)


if __name__ == "__main__":
    sys.exit(main())
