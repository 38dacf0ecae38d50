"""The two site logs of a run as one :class:`~bilateral.sim.result.Result`, in the simulator's trajectory format.

The merged trajectory has the columns the simulator gives the same scenario and
controller (:func:`bilateral.sim.engine.signal_layout`), so that metrics,
figures and claims work on a teleoperation run unchanged:

- ``q_m, qd_m, q_s, qd_s``, ``f_h, f_e``, ``d_m, d_s``: the true state, contact
  forces and disturbances where the device knows them (a simulated plant); a
  real device's readings otherwise (``metadata["true_state"]`` says which);
- ``tau_m, tau_s``: the torques each device applied;
- the controller's readings (``q_m_meas`` … ``f_e_meas``: what it used, the
  remote robot's through the network), its commands and the actuators'
  saturation flags (``tau_cmd_*``, ``saturated_*``, where the scenario has
  sensors, actuators or a network) and its logged signals (``d_hat_*``, …), from
  the controller site's log;
- ``mode_m, mode_s``: each site's safety mode (:class:`~bilateral.realtime.tick.Mode`).

Ticks present in both logs are kept.
"""

from __future__ import annotations

import numpy as np

from bilateral._version import __version__
from bilateral.control.realistic import READING_SIGNALS
from bilateral.models.robots.base import smallest_singular_value
from bilateral.realtime.recording import read_events, read_log, read_session
from bilateral.realtime.tick import Mode
from bilateral.sim.engine import signal_layout
from bilateral.sim.result import Result, RunStatus


class MergeError(ValueError):
    """The two site logs cannot be merged (they share no tick)."""


def merge_logs(master_log, slave_log, scenario, controller) -> Result:
    """The two site logs of a run (module docstring); ``controller``: the scenario's built controller (its
    signal layout names the columns). :class:`MergeError` when the logs share no tick."""
    hm, m = read_log(master_log)
    hs, s = read_log(slave_log)
    one_run(master_log, slave_log, hm, hs)
    placement = hm["placement"]
    cl = m if placement == "master" else s
    ticks = np.intersect1d(m["tick"][:, 0], s["tick"][:, 0])
    if not len(ticks):
        raise MergeError(f"the site logs share no tick (the master logged {len(m['tick'])}, the slave "
                         f"{len(s['tick'])}): nothing to merge")
    idx = {"m": np.searchsorted(m["tick"][:, 0], ticks), "s": np.searchsorted(s["tick"][:, 0], ticks)}
    ic = idx["m"] if placement == "master" else idx["s"]
    logs = {"m": m, "s": s}

    def col(tag, key):
        return np.ascontiguousarray(logs[tag][key][idx[tag]])
    sysm = scenario.system
    signals, truth = {}, {}
    for tag in ("m", "s"):
        q, qd = col(tag, "true_q"), col(tag, "true_qd")
        known = bool((hm if tag == "m" else hs).get("truth", True))
        truth["master" if tag == "m" else "slave"] = known
        signals[f"q_{tag}"] = q if known else col(tag, "q")
        signals[f"qd_{tag}"] = qd if known else col(tag, "qd")
        force = col(tag, "true_force") if known else col(tag, "force")
        signals["f_h" if tag == "m" else "f_e"] = force
        signals[f"tau_{tag}"] = col(tag, "tau")
        signals[f"d_{tag}"] = col(tag, "d")
    x_m = np.array([sysm.master.h(q) for q in signals["q_m"]]).reshape(len(ticks), -1)
    x_s = np.array([sysm.slave.h(q) for q in signals["q_s"]]).reshape(len(ticks), -1)
    layout = signal_layout(sysm, controller)
    out = {}
    derived = {"x_m": x_m, "x_s": x_s, "e_P": x_m - sysm.alpha * x_s, "e_F": signals["f_h"] + sysm.beta * signals["f_e"]}
    nm, ns, r = sysm.master.n, sysm.slave.n, sysm.master.r
    if "port" in m:                              # a site-local law: each site logged its own half
        reading, own, extra = _halves(controller, col, nm, ns, r)
    else:
        reads = cl["reads"][ic]
        o = np.cumsum([0, nm, nm, r, ns, ns, r])
        reading = {name: reads[:, o[j]:o[j + 1]] for j, name in enumerate(READING_SIGNALS)}
        cmd = cl["tau_cmd"][ic]
        sig = cl["signals"][ic]
        own = dict(zip(controller.signal_names, controller.signal_sizes))
        inner = getattr(controller, "inner", controller)
        so = 0
        for name, size in zip(inner.signal_names, inner.signal_sizes):
            own[name] = sig[:, so:so + size]
            so += size
        extra = {"tau_cmd_m": cmd[:, :nm], "tau_cmd_s": cmd[:, nm:nm + ns],
                 "saturated_m": col("m", "saturated"), "saturated_s": col("s", "saturated")}
    for name in layout:
        if name in signals:
            out[name] = signals[name]
        elif name in derived:
            out[name] = derived[name]
        elif name in reading:
            out[name] = np.ascontiguousarray(reading[name])
        elif name in extra:
            out[name] = np.ascontiguousarray(extra[name])
        elif name == "sv_min_m":
            out[name] = np.array([[smallest_singular_value(sysm.master.J(q))] for q in out["q_m"]]).reshape(-1, 1)
        elif name == "sv_min_s":
            out[name] = np.array([[smallest_singular_value(sysm.slave.J(q))] for q in out["q_s"]]).reshape(-1, 1)
        else:
            out[name] = np.ascontiguousarray(own[name])
    out["mode_m"], out["mode_s"] = col("m", "mode"), col("s", "mode")
    for tag in ("m", "s"):                       # each site's loop timing, µs (the recordings' timing panel)
        out[f"jitter_us_{tag}"] = 1e6 * col(tag, "jitter")
        out[f"compute_us_{tag}"] = 1e6 * col(tag, "compute")
    rtt = [col(tag, "rtt") for tag in ("m", "s")]  # measured at the site that waits for the other's answer
    out["round_trip_us"] = 1e6 * max(rtt, key=lambda v: int(np.isfinite(v).sum()))
    events = read_events(master_log) + read_events(slave_log)
    planned = int(hm.get("ticks", 0))
    engaged = bool(np.all(out["mode_m"] == Mode.ENGAGED) and np.all(out["mode_s"] == Mode.ENGAGED))
    # complete: every tick of the plan (0 … planned − 1) in both logs, both sites engaged at each
    whole = planned > 0 and len(ticks) == planned and bool(np.array_equal(ticks, np.arange(planned)))
    complete = whole and engaged
    if complete:
        reason = None
    elif not engaged:
        reason = _first_cause(events)
    else:
        reason = _missing(ticks, planned, len(m["tick"]), len(s["tick"]))
    meta = {"controller": controller.name, "mode": "sampled", "rate_hz": hm["rate_hz"],
            "status": RunStatus.COMPLETED if complete else RunStatus.STOPPED,
            "stop_reason": reason,
            "engine": "teleop", "version": __version__, "placement": placement, "events": events,
            "true_state": truth, "teleop": {"master": hm.get("settings"), "ticks": int(len(ticks)),
                                            "planned_ticks": planned}}
    return Result(ticks / hm["rate_hz"], out, scenario.data, meta)


def _halves(controller, col, nm, ns, r):
    """A site-local law's readings, signals, commands and ports from both sites' logs (each its own half's)."""
    from bilateral.control.sitelocal import half_signals
    reading, own = {}, {}
    ip = controller.inner.params
    for tag, site, n in (("m", "master", nm), ("s", "slave", ns)):
        reads = col(tag, "reads")
        names = READING_SIGNALS[:3] if tag == "m" else READING_SIGNALS[3:]
        for name, (a, b) in zip(names, ((0, n), (n, 2 * n), (2 * n, 2 * n + r))):
            reading[name] = reads[:, a:b]
        sig, so = col(tag, "signals"), 0
        for name, size in half_signals(ip, site, r):
            own[name] = sig[:, so:so + int(size)]
            so += int(size)
    extra = {"tau_cmd_m": col("m", "tau_cmd"), "tau_cmd_s": col("s", "tau_cmd"), "saturated_m": col("m", "saturated"),
             "saturated_s": col("s", "saturated"), "passivity_m": col("m", "port"), "passivity_s": col("s", "port")}
    return reading, own, extra


#: what two site logs of one run agree on (their headers)
SAME_RUN = ("scenario", "controller", "rate_hz", "ticks", "placement")


def one_run(master_log, slave_log, hm: dict, hs: dict) -> None:
    """Refuse (:class:`MergeError`) two site logs that are not the master's and the slave's of one run: their sites,
    their headers' run (:data:`SAME_RUN`) and the run's identity both sites logged once their packets were sealed
    (:func:`~bilateral.realtime.recording.read_session`)."""
    if hm.get("site") != "master" or hs.get("site") != "slave":
        raise MergeError(f"{master_log} is the {hm.get('site')}'s log and {slave_log} the {hs.get('site')}'s: the "
                         "merge takes the master's, then the slave's")
    for k in SAME_RUN:
        if hm.get(k) != hs.get(k):
            raise MergeError(f"the site logs are of different runs: {k} {hm.get(k)!r} at the master, {hs.get(k)!r} "
                             "at the slave")
    a, b = read_session(master_log), read_session(slave_log)
    if a != b:
        raise MergeError(f"the site logs are of different runs: the master's session {a or '(none)'}, the slave's "
                         f"{b or '(none)'} (is one of them left from an earlier run in the same folder?)")


def _missing(ticks, planned: int, n_master: int, n_slave: int) -> str:
    """Why a run whose sites stayed engaged is not complete: ticks of the plan missing from the merged run."""
    if planned <= 0:
        return "the site logs do not say how many ticks the run was to have"
    gaps = np.setdiff1d(np.arange(planned), ticks)
    first = f"; the first: tick {int(gaps[0])}" if len(gaps) else ""
    return (f"ticks not run by both sites: {len(gaps)} of the {planned} planned (the master logged {n_master}, the "
            f"slave {n_slave}{first})")


def _first_cause(events) -> str:
    for ev in events:
        if ev.get("to") in ("safe", "damping", "brake", "stopped") and ev.get("cause") != "completed":
            when = ev.get("time_s")
            return f"{ev['site']} site: {ev['to']} at t = {when if when is None else round(when, 4)} s ({ev['cause']})"
    return "a site was not engaged throughout"
