"""A site as its own process in real time: the handshake, the deadlines, signals, the live status, the log.

:func:`run_site` runs one site at its rate on the monotonic clock (absolute
deadlines ``epoch + k / rate``; the site sleeps until 0.15 ms before a deadline,
then spins), over a network transport (:data:`~bilateral.realtime.transport.TRANSPORTS`),
after a handshake that agrees on the epoch. It prints a live status line and
writes its log as it runs (``<out>/<site>.log``) and its timing at the end
(``<out>/<site>.timing.json``).
"""

from __future__ import annotations

import gc
import json
import math
import os
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np

from bilateral.realtime.auth import AuthError, SealedTransport, read_key, run_settings
from bilateral.realtime.build import (
    build_site,
    controller_tick,
    log_header,
    make_device,
    placement_of,
    rest_state,
    teleop_settings,
)
from bilateral.realtime.devices import CheckedDevice, Device, DeviceError
from bilateral.realtime.recording import SiteLog
from bilateral.realtime.settings import SITES, TeleopSettings
from bilateral.realtime.site import Site
from bilateral.realtime.transport import FaultyTransport, addresses, open_transport

#: how long before a deadline a site stops sleeping and spins (the scheduler's wake-up latency, with margin)
SPIN_S = 1.5e-4
#: idle time a site needs before a deadline to print its live status there (it takes up to ~0.2 ms)
IDLE_WORK_S = 4e-4
#: the sleep between two looks for the peer's packet while a site waits for it (sleeping, not spinning, leaves
#: the transport's own threads the CPU they need to deliver it)
POLL_SLEEP_S = 2e-5


def pin_cpu(cpu, site_name: str) -> None:
    """Keep this process on one CPU (``teleop.cpu``; default: the master on the first, the slave on the last): a
    loop that migrates between CPUs starts every tick with cold caches. Nothing where the OS cannot."""
    try:
        cpus = sorted(os.sched_getaffinity(0))
        if len(cpus) < 2 and cpu is None:
            return
        want = cpu if cpu is not None else (cpus[0] if site_name == "master" else cpus[-1])
        os.sched_setaffinity(0, {want})
    except (AttributeError, OSError, ValueError):
        pass


def realtime_priority(priority: int) -> str:
    """Put this process's threads under SCHED_FIFO at ``priority`` (1-99); returns why not (empty: done).

    The loop thread, and one below it the transport's workers (Zenoh's runtime, which delivers the packets the
    loop waits for): with the loop alone at real-time priority the workers waited behind it and everything else,
    and Zenoh's p99 round trip doubled; with the workers at the loop's priority, a killed peer's teardown (done
    by whichever of its threads exits last) held the loop for 9 ms. All of them sleep most of each tick, leaving
    the CPU to the rest of the machine; the kernel's real-time throttling (95 % of each second by default) bounds
    a thread that would not."""
    if not 1 <= priority <= 99:
        return f"a SCHED_FIFO priority is 1-99 (got {priority})"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except AttributeError:
        return "this platform has no SCHED_FIFO"
    except OSError as e:
        return f"SCHED_FIFO refused ({e.strerror}: it needs root or CAP_SYS_NICE)"
    try:      # the process's other threads too: the transport's workers deliver what the loop waits for
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tids = []
    me = threading.get_native_id()
    for tid in tids:           # one below the loop: a dying peer's teardown in one of them cannot hold the loop
        if tid != me:
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(max(1, int(priority) - 1)))
            except OSError:
                pass
    return ""


def tighten_timer_slack() -> None:
    """Ask Linux for 1 µs timer slack (default 50 µs) so that short sleeps end when asked; elsewhere nothing."""
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(29, 1000, 0, 0, 0)          # PR_SET_TIMERSLACK, in ns
    except (OSError, AttributeError):
        pass

#: exit statuses of a site process
EXIT = {"completed": 0, "peer stopped": 3, "peer lost": 4, "no peer": 5, "device fault": 6, "settings differ": 7,
        "ticks skipped": 8, "safe state": 9, "gave up": 10, "SIGINT": 130, "SIGTERM": 143}
#: the modes in which a site holds its robot rather than controlling it (its run is then not ``completed``)
HELD = ("safe", "resync", "damping", "brake")


def final_outcome(outcome: str, ticks_planned: int, ticks_run: int, ticks_held: int, last_cause: str) -> tuple:
    """``(outcome, detail)`` of a site's run: ``completed`` only when the site ran every tick of the plan and
    none of them held (:data:`HELD`); else ``safe state`` (the share of the run held, the last
    cause), then ``ticks skipped`` (missed deadlines the loop skipped), each named in ``detail``; or the outcome the
    loop ended with (a signal, the peer's end, a device fault; ``gave up`` with its cause)."""
    if outcome == "gave up":
        return outcome, last_cause
    if outcome != "completed":
        return outcome, ""
    why = []
    if ticks_held:
        why.append(f"in the safe state for {100 * ticks_held / ticks_planned:.1f} % of the run ({ticks_held} ticks; "
                   f"last cause: {last_cause or 'unknown'})")
    if ticks_run < ticks_planned:
        why.append(f"{ticks_planned - ticks_run} of {ticks_planned} ticks not run (missed deadlines)")
    if not why:
        return outcome, ""
    return ("safe state" if ticks_held else "ticks skipped"), "; ".join(why)


def _sealed(sc, site_name, controller_name, settings, placement, n_ticks) -> SealedTransport:
    """This site's authenticated transport (its inner transport set by the caller): the shared key of
    ``teleop.key_file`` (``--key-file``), which a site process cannot run without."""
    if not settings.key_file:
        raise AuthError("a site process needs the sites' shared key: --key-file FILE, the same file at both sites "
                        "(make one with `bilateral teleop-key FILE`)")
    key = read_key(settings.key_file)
    return SealedTransport(None, key, site_name, run_settings(sc, controller=controller_name, placement=placement,
                                                             ticks=n_ticks, transport=settings.transport))


def sleep_until(deadline: float, clock=time.monotonic, idle=None, every_s: float = 2e-4) -> None:
    """Sleep until ``SPIN_S`` before ``deadline``, then spin to it; ``idle(left)`` is called every ``every_s`` while
    sleeping, with the time left to the deadline (a remote site takes its command as it arrives: the round trip is
    then measured at receipt)."""
    while True:
        left = deadline - clock()
        if left <= 0:
            return
        if left > SPIN_S:
            if idle is None:
                time.sleep(left - SPIN_S)
            else:
                time.sleep(min(left - SPIN_S, every_s))
                idle(deadline - clock())


def _loopback(settings: TeleopSettings) -> bool:
    return all(("127.0.0.1" in a or "localhost" in a or "[::1]" in a) for a in addresses(settings))


def same_clock(settings: TeleopSettings) -> bool:
    """Do both sites read one monotonic clock (``teleop.same_clock``; auto: both addresses are loopback)?"""
    if settings.same_clock != "auto":
        return settings.same_clock == "yes"
    return _loopback(settings)


def host_liveness(settings: TeleopSettings) -> str:
    """Why the sites do not watch each other's process on this host (``teleop.host_liveness``); empty: they do."""
    from bilateral.realtime import liveness
    if settings.host_liveness == "no":
        return "teleop.host_liveness = \"no\""
    if settings.host_liveness == "auto" and not _loopback(settings):
        return "the sites' addresses are not both loopback"
    return liveness.available()


class _Stop:
    def __init__(self):
        self.cause: str | None = None

    def __call__(self, signum, frame):
        self.cause = signal.Signals(signum).name


def run_site(scenario, site_name: str, controller_name: str, out_dir, *, settings: TeleopSettings | None = None,
             duration_s: float | None = None, compiled: bool = True, status=None, plant: str | None = None,
             device=None) -> int:
    """One site in real time until the run's end, a signal or the peer's end; returns the exit status (:data:`EXIT`).

    Writes ``<out_dir>/<site>.log`` (and its events) as it runs and
    ``<out_dir>/<site>.timing.json`` at the end. ``device``: this site's device instead of the simulated one (a
    :class:`~bilateral.realtime.devices.Device`, or a factory called with ``(scenario, site, clock)``; the clock
    gives the run's time in s, 0 at tick 0).
    """
    settings = settings or teleop_settings(scenario)
    sc = scenario
    plant = plant or getattr(sc, "plant", "project")
    rate = sc.options.rate_hz
    period = 1.0 / rate
    duration = sc.options.duration_s if duration_s is None else duration_s
    n_ticks = int(round(duration * rate)) + 1
    placement = placement_of(sc)
    say = status or (lambda line: print(line, file=sys.stderr, flush=True))
    stop = _Stop()
    old = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    clock = time.monotonic
    tick, ctl = controller_tick(sc, controller_name, over_network=True)
    rest = rest_state(sc, ctl)
    epoch_box = [-1.0]

    def device_clock():
        e = epoch_box[0]
        return max(0.0, clock() - e) if e >= 0 else 0.0
    if device is not None:            # a real device: a factory called with (scenario, site, clock)
        robot = sc.system.master if site_name == "master" else sc.system.slave
        if callable(device) and not isinstance(device, Device):
            name = getattr(device, "__qualname__", repr(device))
            try:
                made = device(sc, site_name, device_clock)
            except Exception as err:
                raise DeviceError(f"the {site_name}'s device factory {name} raised {type(err).__name__}: "
                                  f"{err}") from None
        else:
            made = device
        dev = CheckedDevice(made, site_name, robot.n, robot.r)
    else:
        dev = make_device(sc, site_name, device_clock, compiled=compiled, plant=plant, realtime=True,
                          notify=lambda msg: say(f"{site_name}: {msg}"), rest_torque=rest[site_name][1])
    sealed = _sealed(sc, site_name, controller_name, settings, placement, n_ticks)
    sealed.inner = transport = open_transport(site_name, settings)
    transport = sealed
    alive = None
    why_not = host_liveness(settings)
    if not why_not:                   # a killed peer seen within a tick, not after the watchdog (liveness)
        from bilateral.realtime import liveness
        key = liveness.key_of(settings.transport, *addresses(settings))
        try:
            alive = liveness.Alive(key, site_name)
            watch = liveness.PeerWatch(key, SITES[1 - SITES.index(site_name)])
            transport = liveness.WatchedTransport(transport, watch)
        except OSError as e:
            say(f"{site_name}: the host liveness could not start ({e}); the watchdog alone watches the peer")
    elif settings.host_liveness == "yes":
        say(f"{site_name}: teleop.host_liveness: {why_not}; the watchdog alone watches the peer")
    if settings.fault_drop_fraction > 0 or settings.fault_spike_s > 0:
        transport = FaultyTransport(transport, lambda: clock() - epoch_box[0] if epoch_box[0] >= 0 else -1.0,
                                    drop_fraction=settings.fault_drop_fraction, spike_at_s=settings.fault_spike_at_s,
                                    spike_s=settings.fault_spike_s, seed=1 + SITES.index(site_name))
    site = build_site(sc, site_name, dev, transport, settings, placement=placement, tick=tick, rest=rest, clock=clock,
                      compiled=compiled, initial=False, notify=lambda msg: say(f"{site_name}: {msg}"))
    site.estimate_offset = not same_clock(settings)
    site.last_tick = n_ticks - 1
    out = Path(out_dir)
    site.log = SiteLog(out / f"{site_name}.log", log_header(sc, site_name, controller_name, settings, placement, dev,
                                                                 ticks=n_ticks),
                       site.log_columns(), settings.log_flush_s)
    pin_cpu(settings.cpu if settings.cpu >= 0 else None, site_name)
    warm_up(site)
    status_line(site)             # (its first call costs ~20 ms: not in the loop)
    tighten_timer_slack()
    if settings.realtime_priority > 0:       # (after the warm-up, which may compile: not at real-time priority)
        why = realtime_priority(int(settings.realtime_priority))
        if why:
            say(f"{site_name}: teleop.realtime_priority: {why}; the loop runs under the normal scheduler")
    gc.collect()
    gc.freeze()                   # no collector pauses inside the loop: its few cycles wait for the end
    gc.disable()
    outcome = "completed"
    device_error = ""
    t_start = clock()
    next_status = t_start + settings.status_interval_s
    k_hand = 0
    held = 0                      # ticks of the run in the safe state (safe, resync)
    deadline = t_start
    last_heard = t_start
    try:
        dev.enable()
        # -- the peer authenticated: the run's session keys, both sites' settings compared ----------------
        try:
            sealed.handshake(settings.connect_timeout_s, stop=lambda: stop.cause is not None)
        except AuthError as err:
            say(f"{site_name}: {err}")
            outcome = "settings differ" if sealed.mismatch else "no peer"
        if stop.cause:
            outcome = stop.cause
        if sealed.run_id:                 # both logs of this run carry its identity (the merge compares them)
            site.log.event(site=site_name, session=sealed.run_id, clock_s=clock())
        # -- the handshake: ticks on this site's own grid until tick 0 of the run is agreed --------------
        while outcome == "completed":
            if stop.cause:
                outcome = stop.cause
                break
            if site_name == "master" and site.epoch < 0 and site.heard >= 20:
                site.epoch = clock() + settings.start_delay_s
            if site.epoch >= 0:
                epoch_box[0] = site.epoch
                k0 = math.floor((clock() - site.epoch) * rate) + 1
                if k0 >= 0:
                    k0 = 0
                    break
                deadline = site.epoch + k0 * period
            else:
                k_hand += 1
                deadline = t_start + k_hand * period
            sleep_until(deadline)
            site._deadline = deadline
            site.begin(-1, clock())
            site.finish(clock())
            if site.heard:
                last_heard = max(last_heard, site.last_valid)
            if clock() - last_heard > settings.connect_timeout_s:
                outcome = "no peer"
                stale = site.receiver.dropped.get("stale", 0)
                if stale and not site.heard:
                    say(f"{site_name}: every one of the peer's {stale} packets arrived stale (older than the "
                        f"youngest by more than teleop.max_packet_age_s = {settings.max_packet_age_s:g} s)")
                break
        # -- the run -------------------------------------------------------------------------------
        if outcome == "completed":
            where = "a site-local half at each site" if site.is_local else f"controller at the {placement}"
            say(f"{site_name}: started ({settings.transport}, {rate:g} Hz, {where}; "
                f"clock offset to the master {1e6 * site.clock_offset:.0f} µs)")
            safe_since = None
            k = 0
            # (a half waits for nothing: it runs on the newest payload there is, as it runs in the simulation)
            wait = 0.0 if site.is_local else \
                settings.controller_wait_fraction if site.is_controller else settings.remote_wait_fraction
            site.defer_log = True

            def idle(left):
                nonlocal next_status
                if not site.is_controller:
                    site._drain()
                site.log_pending()
                if left > IDLE_WORK_S:            # the live status: only where it cannot make the next tick late
                    now = clock()
                    if now >= next_status:
                        next_status = now + settings.status_interval_s
                        say(status_line(site))
            while k < n_ticks:
                deadline = site.epoch + k * period
                sleep_until(deadline, idle=idle)
                woke = clock()
                if woke > deadline + period:            # more than a tick late: skip to the current tick
                    k_now = min(n_ticks - 1, int((woke - site.epoch) * rate))
                    for j in range(k, k_now):            # the lateness of every deadline, the skipped ones too
                        site.timing.jitter.append(woke - (site.epoch + j * period))
                    site.timing.missed += k_now - k
                    site.timing.skipped += k_now - k
                    if k_now - k >= settings.overrun_ticks:     # the loop cannot keep its rate: nobody controls
                        site.overrun(k_now - k)
                    k = k_now
                    deadline = site.epoch + k * period
                site._deadline = deadline
                site.timing.jitter.append(woke - deadline)
                site.begin(k, woke)
                wait_end = deadline + wait * period
                t_wait0 = clock()
                while not site.poll(clock()) and clock() < wait_end:
                    time.sleep(POLL_SLEEP_S)
                site._waited = clock() - t_wait0
                site.finish(clock())
                k += 1
                if stop.cause:
                    outcome = stop.cause
                    break
                if site.fault:
                    outcome = "device fault"
                    break
                if site.gave_up:
                    outcome = "gave up"
                    break
                if site.mode in HELD:
                    held += 1
                    safe_since = safe_since or clock()
                    if site.peer_mode == "stopped" and clock() - safe_since > 0.05:
                        outcome = "peer stopped"
                        break
                    if clock() - site.last_valid > settings.connect_timeout_s:
                        outcome = "peer lost"
                        break
                else:
                    safe_since = None
    except DeviceError as err:            # the device failed: the site stops; its logs and timing stay whole
        outcome, device_error = "device fault", str(err)
        say(f"{site_name}: {err}")
    finally:
        # -- the end: the safe state, the peer told, the log flushed -----------------------------------
        causes = [e["cause"] for e in site.events if e.get("to") in HELD and e.get("from") not in HELD
                  or e["cause"].startswith("gave up")]
        outcome, detail = final_outcome(outcome, n_ticks, site.timing.ticks, held,
                                        causes[-1] if causes else "")
        site.set_mode("stopped", outcome, clock())
        for _ in range(3):
            try:
                site._send(clock())
            except Exception:
                pass
            time.sleep(period)
        if alive is not None:
            alive.close()             # a normal end: the peer hears of it through the packets just sent
        try:
            dev.write(np.zeros(dev.n))
            dev.disable()
        except DeviceError as err:
            device_error = device_error or str(err)
            say(f"{site_name}: {err}")
        finally:
            site.log_pending()
            site.log.close()
            transport.close()
            for s, h in old.items():
                signal.signal(s, h)
        injected = getattr(transport, "dropped", 0)
        if device_error:
            detail = device_error if outcome == "device fault" else "; ".join(x for x in (detail, device_error) if x)
        elif outcome == "device fault":
            detail = site.fault or ""
        summary = dict(site.timing.summary(), site=site_name, outcome=outcome, detail=detail, ticks_planned=n_ticks,
                       transport=settings.transport,
                       injected_drops=injected, sent=site.seq,
                       rate_hz=rate, dropped=dict(site.receiver.dropped, **_nonzero(sealed.dropped),
                                    **_nonzero({"address": getattr(sealed.inner, "dropped_address", 0)})),
                       accepted=site.receiver.accepted, hellos=sealed.hellos,
                       events=site.events, clock_offset_s=site.clock_offset)
        (out / f"{site_name}.timing.json").write_text(json.dumps(summary, indent=1))
        gc.enable()
    say(f"{site_name}: {outcome}{f' ({detail})' if detail else ''} after {site.timing.ticks} of {n_ticks} ticks; "
        + timing_text(site.timing.summary()))
    return EXIT.get(outcome, 1)


def _nonzero(counts: dict) -> dict:
    return {k: v for k, v in counts.items() if v}


def warm_up(site: Site) -> None:
    """Call the compiled parts once before the clock matters (the first call of a kernel loads it)."""
    if hasattr(site.device, "warm_up"):
        site.device.warm_up()
    site.warm_up()


def status_line(site: Site) -> str:
    """The live one-line status: the mode and the last second's timing."""
    s = site.timing.summary(last=int(site.rate_hz))
    return (f"{site.name}: t = {site.tick * site.period:6.2f} s  {site.mode:8s} " + timing_text(s)
            + f"  dropped {site.receiver.dropped_total}")


def timing_text(s: dict) -> str:
    def p(key):
        v = s.get(key)
        return "-" if not v else f"{v['p50_us']:.0f}/{v['p99_us']:.0f}/{v['max_us']:.0f} µs"
    return (f"jitter {p('jitter')}  compute {p('compute')}  round trip {p('round_trip')}  one way {p('one_way')} "
            f"(p50/p99/max)  missed {s['missed']} of {s.get('deadlines', s['ticks'])} deadlines")
