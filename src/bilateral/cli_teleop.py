"""``bilateral teleop``: both sites as two processes (or one site), then the merged result and the timing (glue)."""

from __future__ import annotations

import importlib
import json
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

from bilateral.realtime.build import teleop_settings
from bilateral.realtime.lockstep import run_lockstep
from bilateral.realtime.merge import MergeError, merge_logs
from bilateral.realtime.process import EXIT, run_site, timing_text
from bilateral.studies.scenario import ScenarioError, load_scenario


def _value(text: str):
    """A ``--set`` value as TOML reads it (a number, a boolean, a list, a quoted string), else the text itself."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _scenario(args):
    over = {}
    for item in args.set:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise ScenarioError(f"--set takes KEY=VALUE (got {item!r})")
        over[key.strip()] = _value(text.strip())
    if args.rate_hz:
        over["simulation.rate_hz"] = args.rate_hz
    over["simulation.mode"] = "sampled"
    return load_scenario(args.scenario, over)


def _settings(args, sc):
    return teleop_settings(sc, transport=args.transport, master_endpoint=args.master_endpoint,
                           slave_endpoint=args.slave_endpoint, watchdog_s=args.watchdog_s,
                           key_file=getattr(args, "key_file", None))


def teleop_key(args) -> int:
    """``bilateral teleop-key FILE``: a new shared key for two sites."""
    from bilateral.realtime.auth import AuthError, write_key
    path = args.file
    try:
        write_key(path)
    except AuthError as err:
        print(f"bilateral: error: {err}", file=sys.stderr)
        return 2
    print(f"wrote a new shared key to {path}: give both sites this file (--key-file {path}), over a channel you trust")
    return 0


def teleop(args) -> int:
    from bilateral.models.settings import SettingError
    from bilateral.realtime.auth import AuthError
    from bilateral.realtime.devices import DeviceError
    from bilateral.realtime.transport import TransportError
    try:
        return _teleop(args)
    except (TransportError, DeviceError, AuthError, SettingError, ImportError) as err:
        print(f"bilateral: error: {err}", file=sys.stderr)
        return 2


#: the longest run ``bilateral teleop`` takes (``--duration``): a day
MAX_DURATION_S = 86_400.0


def _teleop(args) -> int:
    from bilateral.models.settings import SettingError
    if args.duration is not None and args.duration > MAX_DURATION_S:
        raise SettingError("duration", f"--duration must be at most {MAX_DURATION_S:g} s (a day; got {args.duration:g})")
    from bilateral.studies.records import check_formats
    args.formats = check_formats(getattr(args, "formats", ()))   # a missing extra refuses before any motor moves
    sc = _scenario(args)
    settings = _settings(args, sc)
    if (args.master_endpoint or args.slave_endpoint) and settings.transport != "zenoh":
        raise SettingError("transport", f"--master-endpoint and --slave-endpoint are Zenoh's; the {settings.transport} "
                                        "transport takes teleop.master_udp and teleop.slave_udp (--set)")
    if settings.transport == "inprocess":             # (the run is kept in memory: ticks × its row)
        ticks = round((args.duration or sc.options.duration_s) * sc.options.rate_hz) + 1
        _check_memory(ticks)
    out = Path(args.out or Path("results") / f"{sc.name}-teleop")
    out.mkdir(parents=True, exist_ok=True)
    compiled = not args.python
    if settings.transport == "inprocess":
        if args.site:
            print("bilateral: error: --site needs a network transport (zenoh or udp)", file=sys.stderr)
            return 2
        t0 = time.perf_counter()
        res, sites = run_lockstep(sc, args.controller, settings=settings, compiled=compiled, out_dir=out,
                                  ticks=None if args.duration is None else int(round(args.duration * sc.options.rate_hz)) + 1)
        res.save(out / args.controller, args.formats, robots=(sc.system.master, sc.system.slave))
        print(f"lock-step run of both sites in {time.perf_counter() - t0:.1f} s: {res.metadata['status']}"
              + (f" ({res.stop_reason})" if res.stop_reason else ""))
        _outputs(res, sc, args.controller, out, figures=not args.no_figures)
        return 0 if res.completed else 1
    view = _start_view(args, out)
    try:
        if args.site:
            return run_site(sc, args.site, args.controller, out, settings=settings, duration_s=args.duration,
                            compiled=compiled, device=_device_factory(args.device))
        if args.device:
            print("bilateral: error: --device needs --site (the device is one site's)", file=sys.stderr)
            return 2
        return _both(args, sc, settings, out)
    finally:
        _end_view(view)


#: how long the live view may take to stream what is left after the sites' end, s
VIEW_GRACE_S = 30.0


def _start_view(args, out: Path):
    """The live view's process (:mod:`bilateral.studies.live`), at the lowest priority (None without ``--view``)."""
    if not (getattr(args, "view", False) or getattr(args, "view_save", None) or getattr(args, "view_web", False)):
        return None
    from bilateral.sim.rerun_record import require_rerun
    require_rerun()                        # (a missing extra refuses before any motor moves)
    cmd = [sys.executable, "-m", "bilateral.studies.live", str(out)]
    if args.site:
        cmd += ["--sites", args.site]
    if args.view_save:
        cmd += ["--save", args.view_save]
    elif args.view_web:
        cmd.append("--web")
    for f in ("master.timing.json", "slave.timing.json"):    # (an earlier run's summary would end the view at once)
        (out / f).unlink(missing_ok=True)
    return subprocess.Popen(cmd, stdin=subprocess.DEVNULL)


def _end_view(view) -> None:
    if view is None:
        return
    try:
        view.wait(timeout=VIEW_GRACE_S)
    except subprocess.TimeoutExpired:
        view.terminate()
        view.wait(timeout=5)


def _check_memory(ticks: int, row_bytes: int = 4096) -> None:
    """Refuse a lock-step run whose rows (both sites' and the merged run's, ``row_bytes`` each at most) would not
    fit in half of this machine's memory."""
    from bilateral.models.settings import SettingError
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return
    if ticks * row_bytes > total / 2:
        raise SettingError("duration", f"a lock-step run of {ticks} ticks needs up to {ticks * row_bytes / 1e9:.0f} GB "
                                       f"in memory; this machine has {total / 1e9:.0f} GB (shorten --duration)")


def _both(args, sc, settings, out: Path) -> int:
    """Start the two site processes, wait for them, merge their logs."""
    base = [sys.executable, "-m", "bilateral.cli", "teleop", args.scenario, "--controller", args.controller,
            "--out", str(out), "--transport", settings.transport]
    for item in args.set:
        base += ["--set", item]
    for flag, v in (("--rate-hz", args.rate_hz), ("--duration", args.duration), ("--master-endpoint", args.master_endpoint),
                    ("--slave-endpoint", args.slave_endpoint), ("--watchdog-s", args.watchdog_s)):
        if v is not None:
            base += [flag, str(v)]
    if args.python:
        base.append("--python")
    else:
        _prepare(sc, args.controller, settings)
    import tempfile
    keys = None
    if not settings.key_file:             # a fresh shared key for this run, in a directory only this user reads
        from bilateral.realtime.auth import write_key
        keys = tempfile.TemporaryDirectory(prefix="bilateral-key-")
        base += ["--key-file", str(write_key(Path(keys.name) / "run.key"))]
    elif args.key_file:
        base += ["--key-file", args.key_file]
    procs = {}
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)      # Ctrl-C reaches the sites (same process group)
    old_term = signal.signal(signal.SIGTERM, lambda *a: [p.send_signal(signal.SIGTERM) for p in procs.values()])
    try:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        for site in ("slave", "master"):
            procs[site] = subprocess.Popen(base + ["--site", site], env=env)
        codes = {site: p.wait() for site, p in procs.items()}
    finally:
        signal.signal(signal.SIGINT, old)
        signal.signal(signal.SIGTERM, old_term)
        if keys is not None:
            keys.cleanup()
    names = {v: k for k, v in EXIT.items()}
    for site in ("master", "slave"):
        f = out / f"{site}.timing.json"
        if codes[site] < 0:                 # killed by a signal: what a shell reports, 128 + its number
            print(f"{site}: killed by {signal.Signals(-codes[site]).name}")
            codes[site] = 128 - codes[site]
        if f.exists():
            s = json.loads(f.read_text())
            print(f"{site}: {s['outcome']}" + (f" ({s['detail']})" if s.get("detail") else "")
                  + f"; {timing_text(s)}; dropped {sum(s['dropped'].values())} {s['dropped'] or ''}")
        else:
            print(f"{site}: exited with status {codes[site]} ({names.get(codes[site], 'error')}) and no timing summary")
    if (out / "master.log").exists() and (out / "slave.log").exists():
        try:
            res = _merge(out / "master.log", out / "slave.log", sc, args.controller, out, codes=codes,
                         figures=not args.no_figures, formats=args.formats)
        except MergeError as e:
            print(f"bilateral teleop: {e}; the site logs are in {out}", file=sys.stderr)
            return _exit_status(codes) or 1
        if not res.completed and not any(codes.values()):
            return 1                        # (both sites ran their plan, yet the merged run is not complete)
    return _exit_status(codes)


def _merge(master_log: Path, slave_log: Path, sc, controller: str, out: Path, *, codes=None, figures=True,
           formats=()):
    """The two site logs merged into ``out/<controller>`` (the trajectory also in ``formats``), with
    ``metrics.json`` and figures; printed."""
    res = merge_logs(master_log, slave_log, sc, sc.controller(controller))
    if codes is not None:
        res.metadata["exit_status"] = codes
    res.save(out / controller, formats, robots=(sc.system.master, sc.system.slave))
    print(f"merged the site logs: {res.metadata['teleop']['ticks']} ticks, {res.metadata['status']}"
          + (f" ({res.stop_reason})" if res.stop_reason else "") + f"; wrote {out / controller}")
    _outputs(res, sc, controller, out, figures=figures)
    return res


def _outputs(res, sc, controller: str, out: Path, *, figures: bool) -> None:
    """``metrics.json`` and the figures of a teleoperation run, as a simulated run's (and its metrics printed)."""
    from bilateral.studies.study import study_of, write_outputs
    _print_metrics(res, sc)
    study = write_outputs(study_of(sc, {controller: res}), out, figures=figures)
    print(f"wrote {out}/metrics.json" + (f" and {len(study.figures)} figures" if study.figures else ""))


def teleop_merge(args) -> int:
    """``bilateral teleop-merge DIR``: the two site logs of one run (the two-shell form) merged, with the same
    outputs as ``bilateral teleop``; logs of different runs are refused in one line."""
    from bilateral.realtime.recording import read_log
    from bilateral.studies.scenario import ScenarioError, scenario_of_log
    out = Path(args.dir)
    master_log, slave_log = out / "master.log", Path(args.slave_log) if args.slave_log else out / "slave.log"
    for p in (master_log, slave_log):
        if not p.is_file():
            print(f"bilateral: error: no site log {p} (each site writes <site>.log into its --out)", file=sys.stderr)
            return 2
    try:
        head = read_log(master_log)[0]
        sc = scenario_of_log(head, str(master_log))
        from bilateral.studies.records import check_formats
        res = _merge(master_log, slave_log, sc, head["controller"], out, figures=not args.no_figures,
                     formats=check_formats(args.formats))
    except ImportError as err:            # an extra a chosen format needs
        print(f"bilateral: error: {err}", file=sys.stderr)
        return 2
    except (MergeError, ScenarioError, KeyError, ValueError, OSError) as err:
        what = f"no {err} in its header" if isinstance(err, KeyError) else str(err)
        print(f"bilateral: error: cannot merge {master_log} and {slave_log}: {what}", file=sys.stderr)
        return 2
    return 0 if res.completed else 1


def _exit_status(codes: dict) -> int:
    """The run's exit status from its sites': 0 only when both are 0; else the master's if it failed, else the
    slave's."""
    return next((c for c in (codes.get("master", 0), codes.get("slave", 0)) if c), 0)


def _prepare(sc, controller: str, settings) -> None:
    """Build the two sites' compiled parts here, once, before the site processes start: they load them from the
    cache instead of both compiling them at once (on a first run, long enough to miss the handshake's timeout)."""
    import tempfile
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bilateral-prepare-") as tmp:
        run_lockstep(sc, controller, settings=settings, compiled=True, ticks=1, out_dir=tmp,
                     notify=lambda msg: print(f"bilateral: {msg}", file=sys.stderr, flush=True))
    if time.perf_counter() - t0 > 5.0:
        print(f"bilateral: the sites' compiled tick is ready ({time.perf_counter() - t0:.0f} s; cached for the next "
              "runs)", file=sys.stderr, flush=True)


def _device_factory(text: str | None):
    """``module:factory`` → the factory (imported here), or None."""
    if not text:
        return None
    from bilateral.realtime.devices import DeviceError
    mod, sep, name = text.partition(":")
    if not sep or not mod or not name:
        raise DeviceError(f"--device takes MODULE:FACTORY (got {text!r})")
    try:
        factory = getattr(importlib.import_module(mod), name)
    except (ImportError, AttributeError) as err:
        raise DeviceError(f"--device {text}: {err}") from None
    return factory


def _print_metrics(res, sc) -> None:
    from bilateral.studies.metrics import run_metrics
    m = run_metrics(res, sc.phases)
    for ph, v in m.items():
        if v.get("e_P_rms") is None:           # a phase the run did not reach
            print(f"  {ph:<22s} not reached")
            continue
        print(f"  {ph:<22s} RMS |e_P| {v['e_P_rms']:.3e} m   RMS |e_F| {v['e_F_rms']:.3e} N")


def _interrupt(signum, frame):
    raise KeyboardInterrupt(signal.Signals(signum).name)


def _stop_on_signals():
    """SIGINT and SIGTERM both end the link's run as Ctrl-C does, installed explicitly: a process started in the
    background of a non-interactive shell inherits SIGINT ignored, and Python would then keep ignoring it.
    Returns the handlers to restore."""
    return {s: signal.signal(s, _interrupt) for s in (signal.SIGINT, signal.SIGTERM)}


def link(args) -> int:
    """``bilateral link``: the link emulator (:mod:`bilateral.realtime.link`) until ``--duration``, Ctrl-C or
    SIGTERM; its counts at the end."""
    import math

    from bilateral.realtime.link import LinkEmulator, LinkProfile
    from bilateral.realtime.transport import TransportError
    try:
        prof = LinkProfile(delay_s=args.delay_ms / 1e3, jitter_s=args.jitter_ms / 1e3, loss=args.loss,
                           burst=args.burst, reorder=args.reorder)
        if args.tcp:
            if args.loss or args.reorder:
                raise ValueError("--tcp relays a stream: TCP resends what is lost and keeps the order (no --loss, "
                                 "--reorder)")
            return _tcp_link(args, prof)
        em = LinkEmulator(master=args.master, slave=args.slave, listen_to_slave=args.to_slave,
                          listen_to_master=args.to_master, to_slave=prof, to_master=prof, seed=args.seed)
    except (ValueError, TransportError) as err:
        print(f"bilateral: error: {err}", file=sys.stderr)
        return 2
    print(f"link: {args.to_slave} → {args.slave} and {args.to_master} → {args.master}: {args.delay_ms:g} ms + "
          f"[0, {args.jitter_ms:g}) ms, loss {args.loss:g} (bursts of {args.burst:g})", flush=True)
    old = _stop_on_signals()
    try:
        em.run(args.duration if args.duration is not None else math.inf)
    except KeyboardInterrupt:
        em.close()
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
    for name, s in em.stats().items():
        mean = sum(s.delays_s) / len(s.delays_s) * 1e3 if s.delays_s else float("nan")
        print(f"link {name}: {s.received} received, {s.lost} lost, {s.sent} sent, mean delay {mean:.2f} ms")
    return 0


def _tcp_link(args, prof) -> int:
    """``bilateral link --tcp``: two TCP relays (each delays both of its directions) until the end."""
    import math

    from bilateral.realtime.link import TcpRelay
    relays = {"to slave": TcpRelay(args.to_slave, args.slave, prof, seed=2 * args.seed + 1)}
    try:
        relays["to master"] = TcpRelay(args.to_master, args.master, prof, seed=2 * args.seed + 2)
    except Exception:
        relays["to slave"].stop()
        raise
    for r in relays.values():
        r.start()
    print(f"link (tcp): {args.to_slave} → {args.slave} and {args.to_master} → {args.master}: {args.delay_ms:g} ms + "
          f"[0, {args.jitter_ms:g}) ms each way", flush=True)
    t_end = time.monotonic() + (args.duration if args.duration is not None else math.inf)
    handlers = _stop_on_signals()
    try:
        while time.monotonic() < t_end:
            time.sleep(min(0.1, max(0.0, t_end - time.monotonic())))
    except KeyboardInterrupt:
        pass
    for sig, handler in handlers.items():
        signal.signal(sig, handler)
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)   # (a second Ctrl-C does not cut the counts short)
    try:
        for name, r in relays.items():
            r.stop()
            print(f"link {name} (tcp): {r.bytes['forward']} bytes forward, {r.bytes['back']} back")
    finally:
        signal.signal(signal.SIGINT, old)
    return 0
