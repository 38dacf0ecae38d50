"""A recorded run's inputs through the simulator's plant: the residuals of model against reality
(``bilateral replay SITE_LOG``).

A site's log (:mod:`bilateral.realtime.recording`) holds, per tick, what the device read (q̃, q̇̃, f̃) and the
torque it reported applied. From the reading of each tick k the site's robot is stepped by the simulator's own
plant (the scenario's model of that site: eq. (1) with its contact (3), its declared disturbance and friction,
the integrator and step a real run's simulated device takes, :func:`bilateral.realtime.build.make_device`) for
one tick under the torque applied at k, and compared with the reading of tick k + 1: the **one-step-ahead
residuals** ``q̃_{k+1} − q̂_{k+1}`` and ``q̇̃_{k+1} − q̂̇_{k+1}``, and the torque that would explain the speed
residual, ``M(q̃_k) (q̇̃_{k+1} − q̂̇_{k+1}) · rate`` (what the model lacks, in N·m). A lock-step run (``--transport
inprocess``: every read and write at its tick) on a simulated device replays to rounding; a real-time run on the
same device leaves what its timing did (reads late by the jitter, writes after the tick's work: ``instants =
"log"`` steps between the logged instants, the write's approximated by the tick's wait and compute); a real
robot's, or a MuJoCo device's, shows where the model differs from it. Steps across a gap in the log (ticks
skipped) are not compared.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bilateral._files import atomic_path


class ReplayError(ValueError):
    """A log that cannot be replayed; the message says why."""


@dataclass
class Replay:
    """The residuals of one site's log (module docstring)."""

    site: str
    scenario: str
    rate_hz: float
    ticks: np.ndarray          #: the ticks k whose step k → k + 1 was compared
    t: np.ndarray              #: their times, s
    q: np.ndarray              #: residual of q at k + 1, rad (len(ticks), n)
    qd: np.ndarray             #: residual of q̇ at k + 1, rad/s
    torque: np.ndarray         #: the torque that explains the q̇ residual, N·m
    readings: str              #: "readings" (what the device read) or "truth" (a simulated device's true state)

    def summary(self) -> dict:
        def stats(a):
            return {"rms": [float(x) for x in np.sqrt(np.mean(a ** 2, axis=0))],
                    "max": [float(x) for x in np.max(np.abs(a), axis=0)]} if a.size else {"rms": [], "max": []}
        return {"site": self.site, "scenario": self.scenario, "rate_hz": self.rate_hz, "compared": int(len(self.ticks)),
                "readings": self.readings, "q_rad": stats(self.q), "qd_rad_s": stats(self.qd),
                "torque_Nm": stats(self.torque)}


#: the instants a replay steps between: as the log says the loop read and wrote, or at the ticks
INSTANTS = ("log", "ticks")


def replay(log, *, truth: bool = False, instants: str = "log") -> Replay:
    """The one-step-ahead residuals of the site log ``log`` (module docstring), the model being the project's plant
    of the log's scenario; ``truth``: compare a simulated device's true state instead of its readings;
    ``instants``: ``"log"``, the plant stepped from the tick's reading (at its deadline plus the jitter the log
    holds) to the write (after the tick's wait and compute, under the torque applied before) and on to the next
    reading (under the new torque), as the real loop ran; ``"ticks"``: read and written at the ticks, the ideal
    sampled loop of the simulator."""
    if instants not in INSTANTS:
        raise ReplayError(f"instants must be one of {', '.join(INSTANTS)} (got {instants!r})")
    from bilateral.models.robots.base import model_terms
    from bilateral.realtime.build import make_device
    from bilateral.realtime.devices import DF, DI, advance_project
    from bilateral.realtime.recording import read_log
    from bilateral.sim.plants.project import robot_plant
    from bilateral.studies.scenario import ScenarioError, scenario_of_log
    path = Path(log)
    try:
        head, cols = read_log(path)
    except (OSError, ValueError, KeyError) as err:
        raise ReplayError(f"{path}: not a site log ({err})") from None
    site = head.get("site")
    if site not in ("master", "slave") or "scenario_data" not in head:
        raise ReplayError(f"{path}: not a site log of bilateral teleop (no site or scenario in its header)")
    try:
        sc = scenario_of_log(head, str(path))
    except (ValueError, ScenarioError) as err:
        raise ReplayError(f"{path}: its scenario cannot be read ({err})") from None
    if truth and not head.get("truth", False):
        raise ReplayError(f"{path}: the {site}'s device recorded no true state (a real robot): replay its readings")
    rate = float(head["rate_hz"])
    dev = make_device(sc, site, lambda: 0.0, compiled=False, plant="project", realtime=True)
    ds, ev = dev.ds, dev.ev
    rb = sc.system.master if site == "master" else sc.system.slave
    n = rb.n
    ticks = np.asarray(cols["tick"][:, 0], dtype=np.int64)
    q = np.asarray(cols["true_q" if truth else "q"], float)
    qd = np.asarray(cols["true_qd" if truth else "qd"], float)
    tau = np.asarray(cols["tau"], float)
    if len(ticks) < 2:
        raise ReplayError(f"{path}: fewer than two ticks logged: nothing to compare")
    a = int(ds.i[DI.APPLIED_AT])
    pl = robot_plant(sc.system, site)
    jit = np.asarray(cols["jitter"][:, 0], float)
    busy = np.asarray(cols["wait"][:, 0], float) + np.asarray(cols["compute"][:, 0], float)
    out_k, rq, rqd, rtau = [], [], [], []

    def step(t_from, t_to, y, torque):
        ds.y[:] = y
        ds.f[DF.T] = t_from
        ds.i[DI.NEXT_BREAK] = 0
        ds.i[DI.BRAKED] = 0
        ds.chain[a:a + n] = torque
        advance_project(ev, ds, t_to)
        return ds.y.copy()
    for j in range(1, len(ticks) - 1):
        k = int(ticks[j])
        if ticks[j + 1] != k + 1 or ticks[j - 1] != k - 1 or not (np.all(np.isfinite(q[j])) and
                                                                  np.all(np.isfinite(qd[j]))):
            continue
        y = np.concatenate((q[j], qd[j]))
        if instants == "log":      # read at the tick's start (its deadline + jitter), written after its work
            t_read, t_next = k / rate + jit[j], (k + 1) / rate + jit[j + 1]
            t_write = min(t_read + busy[j], t_next)
            y = step(t_read, t_write, y, tau[j - 1])
            y = step(t_write, t_next, y, tau[j])
        else:                      # the ideal sampled loop: read and written at the tick
            y = step(k / rate, (k + 1) / rate, y, tau[j])
        e_q, e_qd = q[j + 1] - y[:n], qd[j + 1] - y[n:]
        out_k.append(k)
        rq.append(e_q)
        rqd.append(e_qd)
        rtau.append(np.asarray(model_terms(pl.model, q[j], qd[j]).M) @ e_qd * rate)
    if not out_k:
        raise ReplayError(f"{path}: no two consecutive ticks with finite readings")
    k = np.asarray(out_k)
    return Replay(site, sc.name, rate, k, k / rate, np.asarray(rq), np.asarray(rqd), np.asarray(rtau),
                  "truth" if truth else "readings")


def write_replay(rp: Replay, out_dir, figures: bool = True) -> list[Path]:
    """``replay.csv`` (per compared tick: t, the residuals), ``replay.json`` (the summary) and ``replay.png``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    n = rp.q.shape[1]
    cols = ["tick", "t"] + [f"{name}_{i + 1}" for name in ("q_res", "qd_res", "torque_res") for i in range(n)]
    with atomic_path(out / "replay.csv") as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for j in range(len(rp.ticks)):
            w.writerow([int(rp.ticks[j]), repr(float(rp.t[j])), *map(repr, map(float, rp.q[j])),
                        *map(repr, map(float, rp.qd[j])), *map(repr, map(float, rp.torque[j]))])
    with atomic_path(out / "replay.json") as tmp:
        tmp.write_text(json.dumps(rp.summary(), indent=2))
    files = [out / "replay.csv", out / "replay.json"]
    if figures:
        files.append(plot_replay(rp, out / "replay.png"))
    return files


def plot_replay(rp: Replay, path) -> Path:
    """The three residuals per joint against time."""
    import matplotlib.pyplot as plt

    from bilateral.studies.plots import _save
    fig, axs = plt.subplots(3, 1, sharex=True, figsize=(8, 6.5), layout="constrained")
    for ax, (a, label) in zip(axs, ((rp.q, "q̃ − q̂ [rad]"), (rp.qd, "q̇̃ − q̂̇ [rad/s]"),
                                    (rp.torque, "unexplained torque [N·m]"))):
        for i in range(a.shape[1]):
            ax.plot(rp.t, a[:, i], lw=0.8, label=f"joint {i + 1}")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axs[0].legend(fontsize=8, loc="upper right")
    axs[-1].set_xlabel("t [s]")
    fig.suptitle(f"replay of the {rp.site}'s log ({rp.scenario}, {rp.rate_hz:g} Hz): one-step-ahead residuals of the "
                 f"model against the {rp.readings}", fontsize=9)
    _save(fig, path)
    plt.close(fig)
    return Path(path)


def format_replay(rp: Replay) -> str:
    s = rp.summary()
    lines = [f"replay of the {rp.site}'s log: {s['compared']} one-tick steps compared ({rp.readings}, {rp.scenario} at "
             f"{rp.rate_hz:g} Hz)"]
    for key, unit in (("q_rad", "rad"), ("qd_rad_s", "rad/s"), ("torque_Nm", "N·m")):
        rms = ", ".join(f"{v:.3g}" for v in s[key]["rms"])
        mx = ", ".join(f"{v:.3g}" for v in s[key]["max"])
        lines.append(f"  {key.split('_')[0]:>6s} residual per joint: RMS {rms} {unit}; max {mx}")
    return "\n".join(lines)


__all__ = ["Replay", "ReplayError", "replay", "write_replay", "plot_replay", "format_replay"]
