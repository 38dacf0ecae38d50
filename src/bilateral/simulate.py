"""One simulator, two modes.

``continuous``
    Controller and observers are evaluated inside the integration, as in the
    paper's analysis. Fixed-step classical Runge-Kutta (RK4) with the step
    bounded by ``max_step_s``; the integration is split at every output row and
    at every switching time of the signals, so it lands on them exactly (NOTES
    item 8). Rows are written at ``output_rate_hz``.
``sampled``
    The controller runs at ``rate_hz``: at each tick it measures the state,
    computes torques that are held until the next tick (zero-order hold) and
    advances its observer states by one forward-Euler step of their continuous
    dynamics with that tick's measurements. The plant is integrated between
    ticks with the same RK4 scheme. Rows are written at every tick.

Both modes stop a run early, keeping everything computed so far, when a
Jacobian is near-singular (its smallest singular value falls below
``min_singular_value``, or det J changes sign between two rows), when the state
becomes non-finite, or when a joint speed exceeds ``max_joint_speed_rad_s``.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import numpy as np

from . import __version__
from .controllers.base import Measurement
from .interaction import contact_force
from .result import Result
from .system import TeleoperationSystem, joint_acceleration

MODES = ("continuous", "sampled")
FORCE_RATE_SOURCES = ("analytic", "zero")


@dataclass(frozen=True)
class SimulationOptions:
    """Settings of one run (the paper gives none of them, NOTES item 9).

    Parameters
    ----------
    duration_s : simulated time.
    mode : ``"continuous"`` or ``"sampled"``.
    rate_hz : controller rate in sampled mode.
    max_step_s : largest RK4 step (continuous mode; plant between ticks in sampled mode).
    output_rate_hz : rows per second in continuous mode.
    min_singular_value : a Jacobian whose smallest singular value falls below this
        stops the run (m/rad for the planar arms).
    max_joint_speed_rad_s : a faster joint stops the run as a runaway.
    exogenous_force_rate : ``"analytic"`` feeds the exact ḟ^r into F_F of (26) (the
        paper's implicit assumption); ``"zero"`` feeds zero, as a real loop that
        cannot measure it would (NOTES item 4).
    """

    duration_s: float = 6.0
    mode: str = "continuous"
    rate_hz: float = 1000.0
    max_step_s: float = 1e-3
    output_rate_hz: float = 1000.0
    min_singular_value: float = 1e-2
    max_joint_speed_rad_s: float = 100.0
    exogenous_force_rate: str = "analytic"

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES} (got {self.mode!r})")
        if self.exogenous_force_rate not in FORCE_RATE_SOURCES:
            raise ValueError(f"exogenous_force_rate must be one of {FORCE_RATE_SOURCES} "
                             f"(got {self.exogenous_force_rate!r})")
        for key in ("duration_s", "rate_hz", "max_step_s", "output_rate_hz", "min_singular_value",
                    "max_joint_speed_rad_s"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{key} must be > 0 (got {v})")
        rate = self.rate_hz if self.mode == "sampled" else self.output_rate_hz
        n = self.duration_s * rate
        if abs(n - round(n)) > 1e-9 * max(1.0, n):
            key = "rate_hz" if self.mode == "sampled" else "output_rate_hz"
            raise ValueError(f"duration_s × {key} must be a whole number of ticks (got {n:g})")

    @property
    def row_count(self) -> int:
        rate = self.rate_hz if self.mode == "sampled" else self.output_rate_hz
        return int(round(self.duration_s * rate)) + 1


class _Stop(Exception):
    """Raised inside the loop to end a run early; carries the time and the cause."""

    def __init__(self, t, reason):
        super().__init__(reason)
        self.t, self.reason = t, reason


def rk4_step(f, t, y, h):
    """One classical Runge-Kutta step of ``ẏ = f(t, y)``."""
    k1 = f(t, y)
    k2 = f(t + 0.5 * h, y + 0.5 * h * k1)
    k3 = f(t + 0.5 * h, y + 0.5 * h * k2)
    k4 = f(t + h, y + h * k3)
    return y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


class _Loop:
    """The closed loop of one system and one controller: state layout and evaluations."""

    def __init__(self, system: TeleoperationSystem, controller, options: SimulationOptions):
        self.sys, self.ctl, self.opt = system, controller, options
        m, s = system.master, system.slave
        self.n_m, self.n_s, self.r = m.n, s.n, m.r
        i = np.cumsum([0, m.n, m.n, s.n, s.n])
        self.sl = [slice(i[k], i[k + 1]) for k in range(4)]
        self.n_plant = int(i[-1])
        # The controller's model is the plant's unless told otherwise: reuse its terms.
        self.shared_model = controller.master is m and controller.slave is s
        self.force_rate = options.exogenous_force_rate == "analytic"
        self.zero_r = np.zeros(self.r)

    def split(self, y):
        return (y[self.sl[0]], y[self.sl[1]], y[self.sl[2]], y[self.sl[3]], y[self.n_plant:])

    def measure(self, t, tp, y):
        """Plant terms, contact forces and the controller's measurement at time t."""
        sys = self.sys
        q_m, qd_m, q_s, qd_s, _ = self.split(y)
        tm, ts = sys.master.terms(q_m, qd_m), sys.slave.terms(q_s, qd_s)
        op, env = sys.operator, sys.environment
        f_h = contact_force(op.exogenous_force.value(t, tp), tm.x, tm.J @ qd_m, op.damping_Ns_m,
                            op.stiffness_N_m, sys.anchor_h)
        f_e = contact_force(env.exogenous_force.value(t, tp), ts.x, ts.J @ qd_s, env.damping_Ns_m,
                            env.stiffness_N_m, sys.anchor_e)
        if self.force_rate:
            dfr_h, dfr_e = op.exogenous_force.rate(t, tp), env.exogenous_force.rate(t, tp)
        else:
            dfr_h = dfr_e = self.zero_r
        meas = Measurement(t, q_m, qd_m, q_s, qd_s, f_h, f_e, dfr_h, dfr_e)
        if self.shared_model:
            ctm, cts = tm, ts
        else:
            ctm, cts = self.ctl.master.terms(q_m, qd_m), self.ctl.slave.terms(q_s, qd_s)
        return tm, ts, meas, ctm, cts

    def plant_derivative(self, t, tp, y_plant, tm, ts, f_h, f_e, tau_m, tau_s):
        """[q̇_m, q̈_m, q̇_s, q̈_s] from eq. (1)."""
        sys = self.sys
        _, qd_m, _, qd_s, _ = self.split(y_plant)
        qdd_m = joint_acceleration(tm, tau_m, sys.disturbance_master.value(t, tp), f_h, sys.sigma)
        qdd_s = joint_acceleration(ts, tau_s, sys.disturbance_slave.value(t, tp), f_e, sys.sigma)
        return np.concatenate([qd_m, qdd_m, qd_s, qdd_s])

    def closed_loop(self, tp):
        """ẏ = f(t, y) of plant and controller together (continuous mode), for the piece at tp."""
        def f(t, y):
            tm, ts, meas, ctm, cts = self.measure(t, tp, y)
            tau_m, tau_s, cdot, _ = self.ctl.evaluate(y[self.n_plant:], meas, ctm, cts)
            return np.concatenate([self.plant_derivative(t, tp, y, tm, ts, meas.f_h, meas.f_e, tau_m, tau_s),
                                   cdot])
        return f

    def open_loop(self, tp, tau_m, tau_s):
        """ẏ = f(t, y) of the plant alone under held torques (sampled mode)."""
        def f(t, y):
            tm, ts, meas, _, _ = self.measure(t, tp, y)
            return self.plant_derivative(t, tp, y, tm, ts, meas.f_h, meas.f_e, tau_m, tau_s)
        return f


def _segments(ta, tb, breaks):
    """Split [ta, tb] at the switching times strictly inside it."""
    cuts = [ta] + [b for b in breaks if ta < b < tb] + [tb]
    return list(zip(cuts[:-1], cuts[1:]))


def _integrate(f_for_piece, y, ta, tb, breaks, max_step):
    """Fixed-step RK4 from ta to tb, landing on every switching time in between."""
    for s0, s1 in _segments(ta, tb, breaks):
        f = f_for_piece(0.5 * (s0 + s1))
        n = max(1, math.ceil((s1 - s0) / max_step - 1e-9))
        h = (s1 - s0) / n
        for i in range(n):
            y = rk4_step(f, s0 + i * h, y, h)
    return y


class _Recorder:
    """Collects rows and runs the safety checks on each."""

    def __init__(self, loop: _Loop, rows: int):
        self.loop = loop
        sys = loop.sys
        sizes = {"q_m": loop.n_m, "qd_m": loop.n_m, "q_s": loop.n_s, "qd_s": loop.n_s,
                 "x_m": loop.r, "x_s": loop.r, "f_h": loop.r, "f_e": loop.r,
                 "tau_m": loop.n_m, "tau_s": loop.n_s, "e_P": loop.r, "e_F": loop.r,
                 "d_m": loop.n_m, "d_s": loop.n_s, "sv_min_m": 1, "sv_min_s": 1}
        self.sizes = dict(sizes)
        self.signal_names = tuple(loop.ctl.signal_names)
        self.t = np.empty(rows)
        self.data = {k: np.empty((rows, v)) for k, v in sizes.items()}
        self.k = 0
        self.det_sign = [None, None]
        self.alpha, self.beta = sys.alpha, sys.beta

    def record(self, t, tp, y, tau_m, tau_s, meas, tm, ts, signals):
        loop, sys, k = self.loop, self.loop.sys, self.k
        if k == 0 and signals:
            for name, v in zip(self.signal_names, signals):
                self.data[name] = np.empty((self.t.size, np.size(v)))
        q_m, qd_m, q_s, qd_s, _ = loop.split(y)
        row = {"q_m": q_m, "qd_m": qd_m, "q_s": q_s, "qd_s": qd_s, "x_m": tm.x, "x_s": ts.x,
               "f_h": meas.f_h, "f_e": meas.f_e, "tau_m": tau_m, "tau_s": tau_s,
               "e_P": tm.x - self.alpha * ts.x, "e_F": meas.f_h + self.beta * meas.f_e,
               "d_m": sys.disturbance_master.value(t, tp), "d_s": sys.disturbance_slave.value(t, tp)}
        row.update(zip(self.signal_names, signals))
        if not all(np.all(np.isfinite(v)) for v in row.values()):
            raise _Stop(t, "the state or the torques became non-finite")
        svs = []
        for i, (robot, terms) in enumerate((("master", tm), ("slave", ts))):
            sv = float(np.linalg.svd(terms.J, compute_uv=False)[-1])
            svs.append(sv)
            row["sv_min_" + "ms"[i]] = sv
        self.t[k] = t
        for name, v in row.items():
            self.data[name][k] = v
        self.k += 1
        # Checks after recording: the offending row is kept, so the report can be seen.
        for i, (robot, terms, qd) in enumerate((("master", tm, qd_m), ("slave", ts, qd_s))):
            if svs[i] < loop.opt.min_singular_value:
                raise _Stop(t, f"{robot} Jacobian near-singular (smallest singular value {svs[i]:.3g} "
                               f"< min_singular_value {loop.opt.min_singular_value:g})")
            if terms.J.shape[0] == terms.J.shape[1]:
                sign = np.sign(np.linalg.det(terms.J))
                if self.det_sign[i] is not None and sign != self.det_sign[i]:
                    raise _Stop(t, f"{robot} Jacobian passed through a singular pose (det J changed sign)")
                self.det_sign[i] = sign
            speed = float(np.max(np.abs(qd)))
            if speed > loop.opt.max_joint_speed_rad_s:
                raise _Stop(t, f"{robot} joint speed {speed:.3g} rad/s exceeds max_joint_speed_rad_s "
                               f"{loop.opt.max_joint_speed_rad_s:g} (runaway)")

    def signals(self):
        return {k: v[:self.k] for k, v in self.data.items()}


def simulate(system: TeleoperationSystem, controller, options: SimulationOptions = SimulationOptions(), *,
             scenario: dict | None = None, progress=None) -> Result:
    """Simulate ``controller`` on ``system``; see the module docstring for the two modes.

    ``progress``, if given, is called with the completed fraction (0..1) now and then.
    A run that stops early returns a :class:`Result` whose ``metadata["status"]`` is
    ``"stopped"`` and whose ``metadata["stop_reason"]`` says when and why.
    """
    loop = _Loop(system, controller, options)
    rows = options.row_count
    rec = _Recorder(loop, rows)
    breaks = [float(b) for b in system.breakpoints if 0 < b < options.duration_s]
    y = np.concatenate([system.q_m0, system.qd_m0, system.q_s0, system.qd_s0])
    status, reason, t_stop = "completed", None, None
    wall0 = time.perf_counter()
    sampled = options.mode == "sampled"
    rate = options.rate_hz if sampled else options.output_rate_hz
    period = 1.0 / rate
    last = rows - 1
    with np.errstate(all="ignore"):
        try:
            tm, ts, meas, ctm, cts = loop.measure(0.0, 0.0, y)
            c = np.asarray(controller.init(meas, ctm, cts), dtype=float)
            y = np.concatenate([y, c])
            for k in range(rows):
                t, t_next = k / rate, (k + 1) / rate    # exact on whole multiples of the period
                if k > 0:
                    tm, ts, meas, ctm, cts = loop.measure(t, t, y)
                tau_m, tau_s, cdot, sig = controller.evaluate(y[loop.n_plant:], meas, ctm, cts)
                rec.record(t, t, y, tau_m, tau_s, meas, tm, ts, sig)
                if k == last:
                    break
                if progress is not None and k % 200 == 0:
                    progress(k / last)
                if sampled:
                    c_next = y[loop.n_plant:] + period * cdot            # forward Euler, once per tick
                    yp = _integrate(lambda tq: loop.open_loop(tq, tau_m, tau_s), y[:loop.n_plant],
                                    t, t_next, breaks, options.max_step_s)
                    y = np.concatenate([yp, c_next])
                else:
                    y = _integrate(loop.closed_loop, y, t, t_next, breaks, options.max_step_s)
                if not np.all(np.isfinite(y)):
                    raise _Stop(t_next, "the state became non-finite")
        except _Stop as stop:
            status, reason, t_stop = "stopped", f"t = {stop.t:.4f} s: {stop.reason}", stop.t
            if not sampled and ("runaway" in stop.reason or "non-finite" in stop.reason):
                reason += f" (if the loop should be stable, a smaller max_step_s than {options.max_step_s:g} s may help)"
        except np.linalg.LinAlgError as err:
            t_now = rec.t[rec.k - 1] if rec.k else 0.0
            status, reason, t_stop = "stopped", f"t ≈ {t_now:.4f} s: singular matrix ({err})", t_now
    if progress is not None:
        progress(1.0)
    meta = {"controller": controller.name, "mode": options.mode, "status": status, "stop_reason": reason,
            "stop_time_s": t_stop, "max_step_s": options.max_step_s,
            "rate_hz": options.rate_hz if sampled else None,
            "output_rate_hz": None if sampled else options.output_rate_hz,
            "options": asdict(options), "version": __version__,
            "wall_time_s": time.perf_counter() - wall0}
    return Result(rec.t[:rec.k].copy(), rec.signals(), scenario, meta)
