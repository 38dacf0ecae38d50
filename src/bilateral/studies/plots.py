"""Figures like the paper's Figs. 5-8, plus error norms on a log scale.

Functions of Results only; each returns the saved path. The four controllers are
overlaid in the paper's line styles: proposed solid, MDOB dashed, WDOB dotted,
baseline dash-dot.
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from bilateral._files import atomic_path  # noqa: E402
from bilateral.control import CONTROLLERS  # noqa: E402

AXES = "xyz"

#: how figures are written: 110 dpi PNG, fast zlib level (a third of the encoding time, files ~10 % larger)
SAVE = dict(dpi=110, pil_kwargs={"compress_level": 1})


def _style(name):
    """A controller's line style: what its class declares (``style``), or a solid line labelled by its name."""
    style = getattr(CONTROLLERS.get(name), "style", None)
    return dict(style) if style else dict(ls="-", label=name)


def _save(fig, path):
    """Write ``fig`` to ``path`` atomically (a temporary file, then a rename: never a half-written PNG)."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, **SAVE)


def _margins(fig, rows, cols, *, left=0.85, right=0.2, bottom=0.55, top=0.6, wspace=0.9, hspace=0.3):
    """Fixed margins and gaps between subplots, in inches (what ``tight_layout`` would find, for these
    figures, at a third of a figure's drawing time: it lays every text out once more)."""
    w, h = fig.get_size_inches()
    aw = (w - left - right - (cols - 1) * wspace) / cols
    ah = (h - top - bottom - (rows - 1) * hspace) / rows
    fig.subplots_adjust(left=left / w, right=1 - right / w, bottom=bottom / h, top=1 - top / h,
                        wspace=wspace / aw, hspace=hspace / ah)


def _phase_lines(ax, phases):
    for p in phases[1:]:
        ax.axvline(p.start_s, color="0.8", lw=0.8, zorder=0)


def _grid(results, rows, phases, path, title):
    """rows: list of (signal, component label format, y label); one column per component."""
    ncol = max(next(iter(results.values()))[sig].shape[1] for sig, _, _ in rows)
    fig, axs = plt.subplots(len(rows), ncol, figsize=(5.2 * ncol, 2.4 * len(rows)), sharex=True, squeeze=False)
    for i, (sig, label, unit) in enumerate(rows):
        for j in range(ncol):
            ax = axs[i, j]
            for name, res in results.items():
                if j < res[sig].shape[1]:
                    ax.plot(res.t, res[sig][:, j], lw=1.2, **_style(name))
            ax.set_ylabel(f"{label.format(j=j + 1, a=AXES[j] if j < 3 else j + 1)} [{unit}]")
            _phase_lines(ax, phases)
            ax.grid(alpha=0.3)
    for ax in axs[-1]:
        ax.set_xlabel("t [s]")
    axs[0, 0].legend(loc="best", fontsize=8)
    fig.suptitle(title)
    _margins(fig, len(rows), ncol)
    _save(fig, path)
    plt.close(fig)
    return path


def plot_positions(results, phases, path):
    """Fig. 5: end-effector positions of master and slave and the position error."""
    return _grid(results, [("x_m", "master {a}", "m"), ("x_s", "slave {a}", "m"), ("e_P", "e_P {a}", "m")],
                 phases, path, "End-effector positions and position tracking error (cf. Fig. 5)")


def plot_forces(results, phases, path):
    """Fig. 7: operator and environment forces and the force error."""
    return _grid(results, [("f_h", "f_h {a}", "N"), ("f_e", "f_e {a}", "N"), ("e_F", "e_F {a}", "N")],
                 phases, path, "Contact forces and force tracking error (cf. Fig. 7)")


def plot_torques(results, phases, path):
    """Fig. 8: joint torques of master and slave."""
    return _grid(results, [("tau_m", "τ_m{j}", "N·m"), ("tau_s", "τ_s{j}", "N·m")],
                 phases, path, "Control torques (cf. Fig. 8)")


def plot_trajectories(results, phases, path):
    """Fig. 6: master (solid) and slave (dotted) paths per phase and controller.

    A plane plot for r = 2, a 3-D view for r = 3. With motion scaling the slave's
    path is drawn as ``α x_s``, so that it lies on the master's when e_P = 0.
    """
    from bilateral.studies.metrics import phase_window
    names = list(results)
    first = next(iter(results.values()))
    r = first["x_m"].shape[1]
    alpha = float(((first.scenario or {}).get("system") or {}).get("alpha", 1.0))
    three_d = r >= 3
    fig = plt.figure(figsize=(3.4 * len(names), 3.2 * len(phases)))
    kw = {"projection": "3d"} if three_d else {}
    slave_label = "slave" if alpha == 1.0 else f"slave × α ({alpha:g})"
    for i, p in enumerate(phases):
        for j, name in enumerate(names):
            res = results[name]
            ax = fig.add_subplot(len(phases), len(names), i * len(names) + j + 1, **kw)
            sel = phase_window(res.t, p.start_s, p.end_s)
            if sel.any():
                xm, xs = res["x_m"][sel], alpha * res["x_s"][sel]
                cols = range(3) if three_d else range(min(r, 2))
                ax.plot(*(xm[:, k] for k in cols), "-", color="C3", lw=1.2, label="master")
                ax.plot(*(xs[:, k] for k in cols), ":", color="k", lw=1.4, label=slave_label)
            else:
                ax.text2D(0.5, 0.5, "not reached", transform=ax.transAxes) if three_d else \
                    ax.text(0.5, 0.5, "not reached", ha="center", va="center", transform=ax.transAxes)
            ax.set_title(f"{_style(name)['label']}: {p.name}", fontsize=9)
            if three_d:
                ax.set_xlabel("x [m]", fontsize=8)
                ax.set_ylabel("y [m]", fontsize=8)
                ax.set_zlabel("z [m]", fontsize=8)
                ax.tick_params(labelsize=6)
            else:
                ax.set_aspect("equal", adjustable="datalim")
                ax.grid(alpha=0.3)
                if i == len(phases) - 1:
                    ax.set_xlabel("x [m]")
                if j == 0:
                    ax.set_ylabel("y [m]")
            if i == 0 and j == 0:
                ax.legend(fontsize=8)
    fig.suptitle("Master and slave end-effector paths (cf. Fig. 6)")
    _margins(fig, len(phases), len(names), left=0.8, bottom=0.6, top=0.75, wspace=0.75 if three_d else 0.6,
             hspace=0.75 if three_d else 0.55)
    _save(fig, path)
    plt.close(fig)
    return path


def plot_error_norms(results, phases, path):
    """‖e_P‖, ‖e_F‖ and the NDOB error ‖d̂ − d‖ on a log scale: convergence versus bounded regions."""
    fig, axs = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    floor = 1e-14
    for name, res in results.items():
        st = _style(name)
        axs[0].semilogy(res.t, np.maximum(np.linalg.norm(res["e_P"], axis=1), floor), lw=1.2, **st)
        axs[1].semilogy(res.t, np.maximum(np.linalg.norm(res["e_F"], axis=1), floor), lw=1.2, **st)
        for side, ls in (("m", "-"), ("s", "--")):
            if f"d_hat_{side}" in res.signals:
                err = np.linalg.norm(res[f"d_hat_{side}"] - res[f"d_{side}"], axis=1)
                axs[2].semilogy(res.t, np.maximum(err, floor), ls, lw=1.2,
                                label=f"{st['label']} {'master' if side == 'm' else 'slave'}")
    for ax, lab in zip(axs, ("‖e_P‖ [m]", "‖e_F‖ [N]", "‖d̂ − d‖ [N·m]")):
        ax.set_ylabel(lab)
        _phase_lines(ax, phases)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8, loc="upper right")
    axs[-1].set_xlabel("t [s]")
    fig.suptitle("Tracking and estimation errors (log scale)")
    _margins(fig, 3, 1, hspace=0.2)
    _save(fig, path)
    plt.close(fig)
    return path


FIGURES = {"fig5_positions.png": plot_positions, "fig6_trajectories.png": plot_trajectories,
           "fig7_forces.png": plot_forces, "fig8_torques.png": plot_torques,
           "error_norms.png": plot_error_norms}


#: figures drawn by a second process in :func:`plot_all` (about half of the drawing time)
SECOND_PROCESS = ("fig6_trajectories.png", "fig8_torques.png")


def plot_all(results: dict, phases, directory, *, processes: int | None = None) -> list[Path]:
    """Write every figure of :data:`FIGURES` into ``directory``.

    With ``processes`` = 2 (the default where the system can fork and has two
    cores or more) a forked child draws the figures of :data:`SECOND_PROCESS`
    while this process draws the others; whatever the child did not write
    (it failed, or was killed) is drawn here afterwards.
    """
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    phases = list(phases)
    if processes is None:
        processes = 2 if hasattr(os, "fork") and sys.platform == "linux" and (os.cpu_count() or 1) > 1 else 1
    theirs = [f for f in FIGURES if f in SECOND_PROCESS] if processes > 1 else []
    pid = _fork_drawing(results, phases, d, theirs) if theirs else None
    status = None
    try:
        paths = {f: fn(results, phases, d / f) for f, fn in FIGURES.items() if pid is None or f not in theirs}
    finally:                              # the child is always waited for, even when drawing here failed
        if pid is not None:
            status = os.waitpid(pid, 0)[1]
    if pid is not None:
        for f in theirs:                  # the child's figures, redrawn here if it did not finish them
            paths[f] = d / f if status == 0 and (d / f).exists() else FIGURES[f](results, phases, d / f)
    return [paths[f] for f in FIGURES]


def _fork_drawing(results, phases, d: Path, names) -> int | None:
    """Fork a child that draws ``names`` and exits (status 0 when all are written); None if fork fails."""
    try:
        pid = os.fork()
    except (OSError, AttributeError):     # no fork on this platform, or no resources for it: draw here
        return None
    if pid == 0:                          # the child: draw, then leave without running the parent's exit code
        code = 1
        try:
            for f in names:
                FIGURES[f](results, phases, d / f)
            code = 0
        finally:
            os._exit(code)
    return pid


def _phases_of(rows, metric):
    return list(dict.fromkeys(k.rsplit(".", 1)[0] for r in rows for k in r if k.endswith("." + metric)))


def plot_sweep(rows, spec, directory) -> list[Path]:
    """Summary figures of a sweep: metric distributions per controller, metric against each swept key."""
    d = Path(directory)
    paths = []
    metrics = [("e_P_rms", "RMS ‖e_P‖ [m]"), ("e_F_rms", "RMS ‖e_F‖ [N]")]
    phases = _phases_of(rows, "e_P_rms")
    if not phases:
        return paths          # no run produced metrics (all invalid)
    names = list(spec.controllers)
    fig, axs = plt.subplots(len(metrics), len(phases), figsize=(4.2 * len(phases), 3.4 * len(metrics)),
                            squeeze=False)
    for i, (key, label) in enumerate(metrics):
        for j, ph in enumerate(phases):
            ax = axs[i, j]
            data = [[r[f"{ph}.{key}"] for r in rows if r["controller"] == c and r.get(f"{ph}.{key}") is not None]
                    for c in names]
            ax.boxplot([x if x else [np.nan] for x in data], showfliers=True)
            ax.set_xticks(range(1, len(names) + 1), [_style(c)["label"] for c in names], fontsize=8)
            ax.set_yscale("log")
            ax.set_title(ph, fontsize=9)
            if j == 0:
                ax.set_ylabel(label)
            ax.grid(alpha=0.3, which="both")
    fig.suptitle(f"Sweep: {len(rows)} runs — metric distributions per controller")
    fig.tight_layout()
    p = d / "sweep_distributions.png"
    _save(fig, p)
    plt.close(fig)
    paths.append(p)
    for key, values in spec.grid:
        col = key if any(key in r for r in rows) else None
        if col is None or not all(isinstance(v, (int, float)) for v in values):
            continue
        fig, axs = plt.subplots(len(metrics), len(phases), figsize=(4.2 * len(phases), 3.2 * len(metrics)),
                                squeeze=False)
        for i, (mk, label) in enumerate(metrics):
            for j, ph in enumerate(phases):
                ax = axs[i, j]
                for c in names:
                    xs = sorted({r[col] for r in rows if r["controller"] == c and r.get(col) is not None})
                    ys = [np.nanmean([r[f"{ph}.{mk}"] if r.get(f"{ph}.{mk}") is not None else np.nan
                                      for r in rows if r["controller"] == c and r[col] == x]) for x in xs]
                    ax.plot(xs, ys, marker="o", lw=1.2, **_style(c))
                ax.set_yscale("log")
                ax.set_xlabel(key)
                ax.set_title(ph, fontsize=9)
                if j == 0:
                    ax.set_ylabel(label)
                ax.grid(alpha=0.3, which="both")
        axs[0, 0].legend(fontsize=8)
        fig.suptitle(f"Sweep: metrics against {key}" + (" (mean over draws)" if spec.monte_carlo else ""))
        fig.tight_layout()
        p = d / ("sweep_vs_" + re.sub(r"[^A-Za-z0-9_]+", "_", key) + ".png")
        _save(fig, p)
        plt.close(fig)
        paths.append(p)
    return paths
