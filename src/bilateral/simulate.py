"""One simulator, two modes.

``continuous``
    Controller and observers are evaluated inside the integration, as in the
    paper's analysis. ``integrator = "rk4"`` (default): fixed-step classical
    Runge-Kutta with the step bounded by ``max_step_s``; the integration is split
    at every output row and at every switching time of the signals, so it lands
    on them exactly (NOTES item 8). ``integrator = "dopri5"``: adaptive
    Dormand-Prince 5(4) under ``rtol``/``atol``, steps that may span several
    rows (read from its continuous extension) but end on every switching time.
    Rows are written at ``output_rate_hz``.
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

The loop (:func:`run_rows`) is written once. It runs as plain Python for any
robot (the reference path, ``engine="python"``). With numba installed and
closed-form robots (:class:`~bilateral.robots.Planar2Link`) it runs on kernels
generated from the same functions (``engine="generated"``, the default where
possible, :mod:`bilateral.codegen`), or on the same functions compiled as written
(``engine="compiled"``, :mod:`bilateral.fast`). For URDF robots the law alone is
generated (``"generated-law"``). See :mod:`bilateral._jit`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from . import __version__
from ._jit import HAVE_NUMBA, jitable
from .controllers import LAWS
from .controllers.base import Measurement
from .dispatch import EvaluateAdapter, call_law, call_terms
from .interaction import contact_force
from .linalg import all_finite, det_sign, max_abs, mv
from .result import Result
from .robots.base import smallest_singular_value
from .robots.planar2link import Planar2Link
from .robots.urdf import URDFRobot
from .signals import piecewise_rate, piecewise_value
from .system import TeleoperationSystem, joint_acceleration

MODES = ("continuous", "sampled")


class EngineError(ValueError):
    """An engine asked for by name cannot run this system; the message says why."""

INTEGRATORS = ("rk4", "dopri5")
FORCE_RATE_SOURCES = ("analytic", "zero")
ENGINES = ("auto", "generated", "compiled", "python")


@dataclass(frozen=True)
class SimulationOptions:
    """Settings of one run (the paper gives none of them, NOTES item 9).

    Parameters
    ----------
    duration_s : simulated time.
    mode : ``"continuous"`` or ``"sampled"``.
    rate_hz : controller rate in sampled mode.
    max_step_s : largest step: the RK4 step (continuous mode; the plant between
        ticks in sampled mode), or the largest adaptive step of ``dopri5``.
    output_rate_hz : rows per second in continuous mode.
    integrator : continuous mode only. ``"rk4"``: classical Runge-Kutta, fixed
        step, split at every row and switching time (the default). ``"dopri5"``:
        Dormand-Prince 5(4) with adaptive steps (``rtol``, ``atol``) that may span
        several rows, rows read from its 4th-order continuous extension; steps
        still end on every switching time.
    rtol, atol : error tolerances of ``dopri5`` (per state component:
        ``atol + rtol·|y|``).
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
    integrator: str = "rk4"
    rtol: float = 1e-6
    atol: float = 1e-8

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES} (got {self.mode!r})")
        if self.integrator not in INTEGRATORS:
            raise ValueError(f"integrator must be one of {INTEGRATORS} (got {self.integrator!r})")
        if self.exogenous_force_rate not in FORCE_RATE_SOURCES:
            raise ValueError(f"exogenous_force_rate must be one of {FORCE_RATE_SOURCES} "
                             f"(got {self.exogenous_force_rate!r})")
        for key in ("duration_s", "rate_hz", "max_step_s", "output_rate_hz", "min_singular_value",
                    "max_joint_speed_rad_s", "rtol", "atol"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{key} must be > 0 (got {v})")
        n = self.duration_s * self.row_rate
        if abs(n - round(n)) > 1e-9 * max(1.0, n):
            key = "rate_hz" if self.mode == "sampled" else "output_rate_hz"
            raise ValueError(f"duration_s × {key} must be a whole number of ticks (got {n:g})")

    @property
    def row_rate(self) -> float:
        """Rows per second: the control rate in sampled mode, the output rate in continuous mode."""
        return self.rate_hz if self.mode == "sampled" else self.output_rate_hz

    @property
    def row_count(self) -> int:
        return int(round(self.duration_s * self.row_rate)) + 1


# -- what the loop sees ----------------------------------------------------------------

class Plant(NamedTuple):
    """The plant of eqs. (1)-(3) as numbers, arrays and the two robot models.

    ``model_m``/``model_s`` are what ``terms(model, q, qd)`` takes: the robot object
    on the reference path, the parameter tuple of the compiled model otherwise.
    """

    model_m: object
    model_s: object
    n_m: int
    n_s: int
    r: int
    b_h: float
    k_h: float
    anchor_h: np.ndarray
    b_e: float
    k_e: float
    anchor_e: np.ndarray
    sigma: float
    alpha: float
    beta: float
    fr_h: tuple          #: piecewise arrays (starts, offset, amplitude, ω, φ) of f_h^r
    fr_e: tuple
    d_m: tuple           #: piecewise arrays of d_m
    d_s: tuple
    breaks: np.ndarray   #: switching times strictly inside (0, duration)
    force_rate: bool     #: feed the analytic ḟ^r (else zero)


class LoopOptions(NamedTuple):
    sampled: bool
    rate: float
    rows: int
    max_step: float
    min_sv: float
    max_speed: float
    adaptive: bool      #: dopri5 (continuous mode)
    rtol: float
    atol: float
    end: float          #: duration_s


def stop_message(code, robot, value, options: SimulationOptions) -> str:
    """Text of a stop report (without the time), shared by both engines.

    Codes written by :func:`run_rows` into ``info[0]``: 1 near-singular Jacobian,
    2 det J changed sign, 3 runaway joint speed, 4 non-finite state (0: no stop).
    """
    side = ("master", "slave")[int(robot)] if robot >= 0 else "state"
    if code == 1:
        return (f"{side} Jacobian near-singular (smallest singular value {value:.3g} "
                f"< min_singular_value {options.min_singular_value:g})")
    if code == 2:
        return f"{side} Jacobian passed through a singular pose (det J changed sign)"
    if code == 3:
        return (f"{side} joint speed {value:.3g} rad/s exceeds max_joint_speed_rad_s "
                f"{options.max_joint_speed_rad_s:g} (runaway)")
    return "the state or the torques became non-finite"


# -- the loop: one source for both engines --------------------------------------------------

@jitable
def measure(pl, t, tp, y):
    """Plant model terms, contact forces (3) and the controller's measurement at time t."""
    n_m, n_s = pl.n_m, pl.n_s
    q_m, qd_m = y[0:n_m], y[n_m:2 * n_m]
    q_s, qd_s = y[2 * n_m:2 * n_m + n_s], y[2 * n_m + n_s:2 * n_m + 2 * n_s]
    tm = call_terms(pl.model_m, q_m, qd_m)
    ts = call_terms(pl.model_s, q_s, qd_s)
    f_h = contact_force(piecewise_value(pl.fr_h[0], pl.fr_h[1], pl.fr_h[2], pl.fr_h[3], pl.fr_h[4], t, tp),
                        tm.x, mv(tm.J, qd_m), pl.b_h, pl.k_h, pl.anchor_h)
    f_e = contact_force(piecewise_value(pl.fr_e[0], pl.fr_e[1], pl.fr_e[2], pl.fr_e[3], pl.fr_e[4], t, tp),
                        ts.x, mv(ts.J, qd_s), pl.b_e, pl.k_e, pl.anchor_e)
    if pl.force_rate:
        dfr_h = piecewise_rate(pl.fr_h[0], pl.fr_h[1], pl.fr_h[2], pl.fr_h[3], pl.fr_h[4], t, tp)
        dfr_e = piecewise_rate(pl.fr_e[0], pl.fr_e[1], pl.fr_e[2], pl.fr_e[3], pl.fr_e[4], t, tp)
    else:
        dfr_h = np.zeros(pl.r)
        dfr_e = np.zeros(pl.r)
    return tm, ts, Measurement(t, q_m, qd_m, q_s, qd_s, f_h, f_e, dfr_h, dfr_e)


@jitable
def disturbances(pl, t, tp):
    d_m = piecewise_value(pl.d_m[0], pl.d_m[1], pl.d_m[2], pl.d_m[3], pl.d_m[4], t, tp)
    d_s = piecewise_value(pl.d_s[0], pl.d_s[1], pl.d_s[2], pl.d_s[3], pl.d_s[4], t, tp)
    return d_m, d_s


@jitable
def plant_derivative(pl, t, tp, meas, tm, ts, tau_m, tau_s):
    """[q̇_m, q̈_m, q̇_s, q̈_s] from eq. (1)."""
    d_m, d_s = disturbances(pl, t, tp)
    qdd_m = joint_acceleration(tm, tau_m, d_m, meas.f_h, pl.sigma)
    qdd_s = joint_acceleration(ts, tau_s, d_s, meas.f_e, pl.sigma)
    return np.concatenate((meas.qd_m, qdd_m, meas.qd_s, qdd_s))


@jitable
def derivative(lp, pl, t, tp, y, n_plant, closed, tau_m, tau_s):
    """ẏ of plant and controller together (``closed``), or of the plant under held torques."""
    tm, ts, meas = measure(pl, t, tp, y)
    if closed:
        tau_m, tau_s, cdot, _ = call_law(lp, y[n_plant:], meas, tm, ts)
        return np.concatenate((plant_derivative(pl, t, tp, meas, tm, ts, tau_m, tau_s), cdot))
    return plant_derivative(pl, t, tp, meas, tm, ts, tau_m, tau_s)


@jitable
def rk4_step(lp, pl, t, tp, h, y, n_plant, closed, tau_m, tau_s):
    """One classical Runge-Kutta step of length h from (t, y), signals of the piece holding at tp."""
    k1 = derivative(lp, pl, t, tp, y, n_plant, closed, tau_m, tau_s)
    k2 = derivative(lp, pl, t + 0.5 * h, tp, y + 0.5 * h * k1, n_plant, closed, tau_m, tau_s)
    k3 = derivative(lp, pl, t + 0.5 * h, tp, y + 0.5 * h * k2, n_plant, closed, tau_m, tau_s)
    k4 = derivative(lp, pl, t + h, tp, y + h * k3, n_plant, closed, tau_m, tau_s)
    return y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


@jitable
def integrate(lp, pl, y, ta, tb, max_step, n_plant, closed, tau_m, tau_s):
    """Fixed-step RK4 from ta to tb, split at every switching time in between (NOTES item 8)."""
    s0 = ta
    nb = pl.breaks.shape[0]
    for ib in range(nb + 1):
        s1 = pl.breaks[ib] if ib < nb else tb
        if ib < nb and not (ta < s1 < tb):
            continue
        tp = 0.5 * (s0 + s1)
        n = max(1, int(math.ceil((s1 - s0) / max_step - 1e-9)))
        h = (s1 - s0) / n
        for i in range(n):
            y = rk4_step(lp, pl, s0 + i * h, tp, h, y, n_plant, closed, tau_m, tau_s)
        s0 = s1
    return y


# Dormand-Prince 5(4) (Dormand & Prince 1980): the tableau is written out in dopri5_step; DP_P holds
# the coefficients of its 4th-order continuous extension (Shampine 1986), y(t + θh) = y + h Σ_i k_i p_i(θ)
DP_P = ((1.0, -8048581381.0 / 2820520608.0, 8663915743.0 / 2820520608.0, -12715105075.0 / 11282082432.0),
        (0.0, 0.0, 0.0, 0.0),
        (0.0, 131558114200.0 / 32700410799.0, -68118460800.0 / 10900136933.0, 87487479700.0 / 32700410799.0),
        (0.0, -1754552775.0 / 470086768.0, 14199869525.0 / 1410260304.0, -10690763975.0 / 1880347072.0),
        (0.0, 127303824393.0 / 49829197408.0, -318862633887.0 / 49829197408.0, 701980252875.0 / 199316789632.0),
        (0.0, -282668133.0 / 205662961.0, 2019193451.0 / 616988883.0, -1453857185.0 / 822651844.0),
        (0.0, 40617522.0 / 29380423.0, -110615467.0 / 29380423.0, 69997945.0 / 29380423.0))


@jitable
def dopri5_step(lp, pl, t, tp, h, y, k1, n_plant):
    """One Dormand-Prince 5(4) step of the closed loop from (t, y), with ``k1 = ẏ(t)`` given.

    Returns the 5th-order ``y(t + h)``, the error estimate (5th − 4th order) and
    the stages ``k2 … k7`` (``k7 = ẏ(t + h)``, the next step's k1) as one array.
    """
    z = np.zeros(pl.n_m)
    k2 = derivative(lp, pl, t + 0.2 * h, tp, y + (0.2 * h) * k1, n_plant, True, z, z)
    k3 = derivative(lp, pl, t + 0.3 * h, tp, y + h * ((3.0 / 40.0) * k1 + (9.0 / 40.0) * k2), n_plant, True, z, z)
    k4 = derivative(lp, pl, t + 0.8 * h, tp,
                    y + h * ((44.0 / 45.0) * k1 - (56.0 / 15.0) * k2 + (32.0 / 9.0) * k3), n_plant, True, z, z)
    k5 = derivative(lp, pl, t + (8.0 / 9.0) * h, tp,
                    y + h * ((19372.0 / 6561.0) * k1 - (25360.0 / 2187.0) * k2 + (64448.0 / 6561.0) * k3
                             - (212.0 / 729.0) * k4), n_plant, True, z, z)
    k6 = derivative(lp, pl, t + h, tp,
                    y + h * ((9017.0 / 3168.0) * k1 - (355.0 / 33.0) * k2 + (46732.0 / 5247.0) * k3
                             + (49.0 / 176.0) * k4 - (5103.0 / 18656.0) * k5), n_plant, True, z, z)
    y1 = y + h * ((35.0 / 384.0) * k1 + (500.0 / 1113.0) * k3 + (125.0 / 192.0) * k4
                  - (2187.0 / 6784.0) * k5 + (11.0 / 84.0) * k6)
    k7 = derivative(lp, pl, t + h, tp, y1, n_plant, True, z, z)
    err = h * ((71.0 / 57600.0) * k1 - (71.0 / 16695.0) * k3 + (71.0 / 1920.0) * k4
               - (17253.0 / 339200.0) * k5 + (22.0 / 525.0) * k6 - (1.0 / 40.0) * k7)
    return np.concatenate((y1, err, k2, k3, k4, k5, k6, k7))


@jitable
def dopri5_covers(t_a, h, t):
    """True when the last accepted Dormand-Prince step, ``[t_a, t_a + h]`` (:func:`dopri5_advance`), reaches time t."""
    return t_a + h >= t - 1e-12 * max(1.0, t)


@jitable
def dopri5_advance(lp, pl, opt, t_target, work, n_plant, N):
    """Adaptive Dormand-Prince steps of the closed loop until the last accepted one covers ``t_target``.

    ``work`` (:func:`loop_work`) holds the last accepted step across calls:
    ``[t_a, h, h_next, y_a, y_b, k1 … k7, …]``, with ``N`` entries per vector
    (``h = 0``: none yet; then ``y_b`` is the state at ``t_a``). Steps are taken
    from ``t_a + h``; a step never crosses a switching time (it ends on it) nor
    the end of the run. The state at a time the step covers is then read from
    its continuous extension (:func:`dopri5_dense`). Returns False if the step
    size collapsed.
    """
    ya, yb, K = work[3:3 + N], work[3 + N:3 + 2 * N], work[3 + 2 * N:3 + 9 * N].reshape((7, N))
    while not dopri5_covers(work[0], work[1], t_target):
        t0 = work[0] + work[1]
        y0 = yb.copy()
        switched = False                     # a step that starts on a switching time needs ẏ of the new piece
        for b in pl.breaks:
            if abs(t0 - b) <= 1e-12 * max(1.0, b):
                switched = True
        if work[1] > 0 and not switched:
            k1 = K[6].copy()                 # first same as last
        else:
            k1 = derivative(lp, pl, t0, t0 + 1e-9, y0, n_plant, True, np.zeros(pl.n_m), np.zeros(pl.n_m))
        t_stop = opt.end
        for b in pl.breaks:
            if t0 + 1e-12 < b < t_stop:
                t_stop = b
        h = min(work[2], opt.max_step, t_stop - t0)
        if t_stop - t0 - h < 1e-9 * h:      # land on the switching time instead of stopping just before it
            h = t_stop - t0
        while True:
            out = dopri5_step(lp, pl, t0, t0 + 0.5 * h, h, y0, k1, n_plant)
            e = dopri5_error(out, y0, N, opt.rtol, opt.atol)
            if e <= 1.0:
                break
            h = h * max(0.2, 0.9 * e ** -0.2) if math.isfinite(e) else 0.2 * h
            if h < 1e-12 * max(1.0, t0):
                return False
        work[0], work[1] = t0, h
        work[2] = h * (5.0 if e == 0.0 else min(5.0, 0.9 * e ** -0.2))
        ya[:] = y0
        yb[:] = out[:N]
        K[0] = k1
        K[1:] = out[2 * N:].reshape((6, N))
    return True


@jitable
def dopri5_error(out, y0, N, rtol, atol):
    """RMS of the error estimate ``out[N:2N]`` scaled by ``atol + rtol·max(|y0|, |y1|)`` (inf if non-finite)."""
    s = 0.0
    for j in range(N):
        y1 = out[j]
        sc = atol + rtol * max(abs(y0[j]), abs(y1))
        s += (out[N + j] / sc) ** 2
    e = math.sqrt(s / N)
    return e if math.isfinite(e) else math.inf


@jitable
def dopri5_dense(ya, K, h, th, out):
    """The continuous extension at ``t_a + θh`` into ``out``: ``y_a + h Σ_i k_i p_i(θ)`` (coefficients DP_P; p_2 = 0)."""
    w0 = th * (DP_P[0][0] + th * (DP_P[0][1] + th * (DP_P[0][2] + th * DP_P[0][3])))
    w2 = th * (DP_P[2][0] + th * (DP_P[2][1] + th * (DP_P[2][2] + th * DP_P[2][3])))
    w3 = th * (DP_P[3][0] + th * (DP_P[3][1] + th * (DP_P[3][2] + th * DP_P[3][3])))
    w4 = th * (DP_P[4][0] + th * (DP_P[4][1] + th * (DP_P[4][2] + th * DP_P[4][3])))
    w5 = th * (DP_P[5][0] + th * (DP_P[5][1] + th * (DP_P[5][2] + th * DP_P[5][3])))
    w6 = th * (DP_P[6][0] + th * (DP_P[6][1] + th * (DP_P[6][2] + th * DP_P[6][3])))
    for j in range(ya.shape[0]):
        out[j] = ya[j] + h * (w0 * K[0, j] + w2 * K[2, j] + w3 * K[3, j] + w4 * K[4, j] + w5 * K[5, j]
                              + w6 * K[6, j])


@jitable
def row_values(lp, pl, t, tp, y):
    """What the loop records at a row time t (signals of the piece holding at tp = t), and what its checks need.

    Returns ``row`` (every signal of :func:`signal_layout` but the two smallest
    singular values, which the loop appends), the controller state derivative
    ``ċ``, the torques ``τ_m, τ_s`` to hold in sampled mode and the Jacobians
    ``J_m, J_s``.
    """
    n_plant = 2 * pl.n_m + 2 * pl.n_s
    tm, ts, meas = measure(pl, t, tp, y)
    tau_m, tau_s, cdot, sig = call_law(lp, y[n_plant:], meas, tm, ts)
    d_m, d_s = disturbances(pl, t, tp)
    row = np.concatenate((y[:n_plant], tm.x, ts.x, meas.f_h, meas.f_e, tau_m, tau_s,
                          tm.x - pl.alpha * ts.x, meas.f_h + pl.beta * meas.f_e, d_m, d_s, sig))
    return row, cdot, tau_m, tau_s, tm.J, ts.J


@jitable
def record_row(lp, pl, t, y, out):
    """:func:`row_values` at row time t written into ``out``, flat: row, ċ, τ_m, τ_s, J_m, J_s (row-major).

    The loop reads everything from this one buffer, so a compiled loop allocates
    nothing per row (the generated engine writes it with one kernel).
    """
    row, cdot, tau_m, tau_s, J_m, J_s = row_values(lp, pl, t, t, y)
    a = row.shape[0]
    b = a + cdot.shape[0]
    c = b + pl.n_m
    d = c + pl.n_s
    e = d + pl.r * pl.n_m
    out[:a] = row
    out[a:b] = cdot
    out[b:c] = tau_m
    out[c:d] = tau_s
    out[d:e] = J_m.ravel()
    out[e:] = J_s.ravel()


def loop_work(pl, n_state: int, width: int) -> np.ndarray:
    """The scratch array of :func:`run_rows` for a state of ``n_state`` and rows of ``width`` columns.

    Layout: ``[t_a, h, h_next | y_a | y_b | k1 … k7 | y_row]`` (the integrator,
    :func:`dopri5_advance`, ``n_state`` each) then the buffer of
    :func:`record_row`. All zero: no step taken yet.
    """
    n_plant = 2 * (pl.n_m + pl.n_s)
    row_buffer = width - 2 + (n_state - n_plant) + pl.n_m + pl.n_s + pl.r * (pl.n_m + pl.n_s)
    return np.zeros(3 + 10 * n_state + row_buffer)


@jitable
def run_rows(lp, pl, opt, y, k0, k1, T, D, info, work):
    """Advance the run from row k0 to row k1 (exclusive), writing rows into ``T``, ``D``.

    ``y`` is the state at row k0 (plant then controller state). ``info`` carries
    what outlives a call: ``[status, robot, value, stop time, det sign master,
    det sign slave, rows written]``; ``work`` (:func:`loop_work`), the integrator's
    state and the row buffer. Returns the state at the last row reached.

    Every view of ``work`` is taken once, before the rows, and nothing is
    allocated per row (the generated engine runs this on borrowed views,
    :mod:`bilateral._borrow`, so that passing arrays costs no reference counting).
    """
    N = y.shape[0]
    n_plant = 2 * pl.n_m + 2 * pl.n_s
    last = opt.rows - 1
    a = D.shape[1] - 2                       # the row's layout in the buffer (record_row)
    b = a + N - n_plant
    c = b + pl.n_m
    d = c + pl.n_s
    e = d + pl.r * pl.n_m
    ya, K, y_row = work[3:3 + N], work[3 + 2 * N:3 + 9 * N].reshape((7, N)), work[3 + 9 * N:3 + 10 * N]
    yb = work[3 + N:3 + 2 * N]
    buf = work[3 + 10 * N:]
    row, cdot, tau_m, tau_s = buf[:a], buf[a:b], buf[b:c], buf[c:d]
    J_m, J_s = buf[d:e].reshape((pl.r, pl.n_m)), buf[e:].reshape((pl.r, pl.n_s))
    qd_m, qd_s = row[pl.n_m:2 * pl.n_m], row[2 * pl.n_m + pl.n_s:n_plant]     # a row starts with the plant state
    for k in range(k0, k1):
        t = k / opt.rate
        record_row(lp, pl, t, y, buf)
        sv_m = smallest_singular_value(J_m)
        sv_s = smallest_singular_value(J_s)
        if not (all_finite(row) and np.isfinite(sv_m) and np.isfinite(sv_s)):
            info[0], info[1], info[3] = 4.0, -1.0, t
            return y
        T[k] = t
        D[k, :a] = row
        D[k, a] = sv_m
        D[k, a + 1] = sv_s
        info[6] = k + 1
        # checks after recording: the offending row is kept, so the report can be seen
        for i in range(2):
            sv = sv_m if i == 0 else sv_s
            if sv < opt.min_sv:
                info[0], info[1], info[2], info[3] = 1.0, i, sv, t
                return y
            if pl.r == (pl.n_m if i == 0 else pl.n_s):
                sign = det_sign(J_m) if i == 0 else det_sign(J_s)
                if info[4 + i] != 0.0 and sign != info[4 + i]:
                    info[0], info[1], info[2], info[3] = 2.0, i, 0.0, t
                    return y
                info[4 + i] = sign
            speed = max_abs(qd_m) if i == 0 else max_abs(qd_s)
            if speed > opt.max_speed:
                info[0], info[1], info[2], info[3] = 3.0, i, speed, t
                return y
        if k == last:
            return y
        t_next = (k + 1) / opt.rate
        if opt.sampled:
            c_next = y[n_plant:] + cdot / opt.rate          # forward Euler, once per tick
            yp = integrate(lp, pl, y[:n_plant], t, t_next, opt.max_step, n_plant, False, tau_m, tau_s)
            y = np.concatenate((yp, c_next))
        elif opt.adaptive:
            if not (dopri5_covers(work[0], work[1], t_next) or dopri5_advance(lp, pl, opt, t_next, work, n_plant, N)):
                y_row[:] = np.nan
            elif work[1] == 0.0:
                y_row[:] = yb
            else:
                dopri5_dense(ya, K, work[1], (t_next - work[0]) / work[1], y_row)
            y = y_row
        else:
            y = integrate(lp, pl, y, t, t_next, opt.max_step, n_plant, True, tau_m, tau_s)
        if not all_finite(y):
            info[0], info[1], info[3] = 4.0, -1.0, t_next
            return y
    return y


@jitable
def controller_step(lp, model_m, model_s, state, meas, period):
    """One tick of a sampled-data controller, as in a real loop: measurements in, torques out.

    Evaluates the controller's robot models at the measured joint states, the law
    of ``lp``, and advances the observer state by one forward-Euler step of length
    ``period``. Returns ``τ_m, τ_s`` (to hold until the next tick) and the next state.
    """
    tm = call_terms(model_m, meas.q_m, meas.qd_m)
    ts = call_terms(model_s, meas.q_s, meas.qd_s)
    tau_m, tau_s, state_dot, _ = call_law(lp, state, meas, tm, ts)
    return tau_m, tau_s, state + period * state_dot


# -- building the loop's inputs and reading its outputs -----------------------------------

def signal_layout(system, controller) -> dict:
    """Row layout of ``run_rows``: signal name → number of columns, in order."""
    m, s = system.master, system.slave
    sizes = {"q_m": m.n, "qd_m": m.n, "q_s": s.n, "qd_s": s.n, "x_m": m.r, "x_s": s.r, "f_h": m.r,
             "f_e": s.r, "tau_m": m.n, "tau_s": s.n, "e_P": m.r, "e_F": m.r, "d_m": m.n, "d_s": s.n}
    sizes.update(zip(controller.signal_names, controller.signal_sizes))
    sizes.update(sv_min_m=1, sv_min_s=1)      # appended by run_rows after row_values
    return sizes


def compiled_models(system, urdf_chains: bool = False):
    """Parameter tuples of the compiled robot models, or None if a robot has none.

    With ``urdf_chains``, a URDF robot is read as a :class:`~bilateral.robots.chain.ChainParams`
    (the same model as Pinocchio's, in numpy, so that it can be traced).
    """
    out = []
    for r in (system.master, system.slave):
        if type(r) is Planar2Link:
            out.append(r.params)
        elif urdf_chains and isinstance(r, URDFRobot):
            from .robots.chain import chain_from_urdf
            out.append(chain_from_urdf(r.urdf, r.end_effector_frame, r.task_axes, r.gravity_m_s2))
        else:
            return None
    return tuple(out)


def build_plant(system: TeleoperationSystem, options: SimulationOptions, models=None) -> Plant:
    m, s = system.master, system.slave
    op, env = system.operator, system.environment
    breaks = np.array([b for b in system.breakpoints if 0 < b < options.duration_s], dtype=float)
    mm, ms = models if models is not None else (m, s)
    return Plant(mm, ms, m.n, s.n, m.r, op.damping_Ns_m, op.stiffness_N_m, system.anchor_h,
                 env.damping_Ns_m, env.stiffness_N_m, system.anchor_e, system.sigma, system.alpha, system.beta,
                 op.exogenous_force.arrays, env.exogenous_force.arrays,
                 system.disturbance_master.arrays, system.disturbance_slave.arrays, breaks,
                 options.exogenous_force_rate == "analytic")


def loop_options(options: SimulationOptions) -> LoopOptions:
    return LoopOptions(options.mode == "sampled", float(options.row_rate), options.row_count,
                       float(options.max_step_s), float(options.min_singular_value),
                       float(options.max_joint_speed_rad_s),
                       options.mode != "sampled" and options.integrator == "dopri5",
                       float(options.rtol), float(options.atol), float(options.duration_s))


def _engine_for(system, controller, engine):
    """The engine to try (``generated``, ``compiled`` or ``python``) and the compiled robot models, if any."""
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {ENGINES} (got {engine!r})")
    # engine="generated" asked for by name also generates URDF robots, through their chain model: whole-run
    # kernels that are ~20x faster than "generated-law" but compile for minutes (auto picks the law only)
    models = compiled_models(system, urdf_chains=engine == "generated" and HAVE_NUMBA)
    shared = controller.master is system.master and controller.slave is system.slave
    has_law = HAVE_NUMBA and shared and type(getattr(controller, "params", None)) in LAWS
    if engine in ("compiled", "generated"):
        why = ("numba is not installed (pip install \"bilateral[fast]\")" if not HAVE_NUMBA else
               "the controller's model differs from the plant's" if not shared else
               "the controller has no compiled law" if not has_law else
               "a robot has no compiled model" if engine == "compiled" and models is None else None)
        if why:
            raise EngineError(f"the {engine} engine cannot run this system: {why}")
    if not has_law or engine == "python":
        return "python", models
    return ("generated" if engine == "auto" else engine), models


def _compiled_loop(used, system, controller, models, pl):
    """The loop, its law argument and its plant for the ``generated`` or ``compiled`` engine.

    With compiled robot models, ``generated`` runs the whole loop on generated
    kernels; otherwise (URDF robots) only the law is generated and the loop runs
    on the reference path (``generated-law``). Where the law cannot be traced,
    ``generated`` falls back to ``compiled`` or to ``python`` (same results).
    The engine actually used is returned first.
    """
    from . import codegen
    if used == "generated" and models is None:
        try:
            law = codegen.GeneratedLaw(controller.params, system.master.n, system.slave.n, system.master.r,
                                       controller.state_size)
            return "generated-law", run_rows, EvaluateAdapter(law), pl
        except codegen.TracingError:
            return "python", run_rows, _reference_params(system, controller), pl
    pl_c, lp = pl._replace(model_m=models[0], model_s=models[1]), controller.params    # = build_plant(.., models)
    if used == "generated":
        try:
            th, key = codegen.parameters_and_structure(lp, pl_c)
            mod = codegen.load_module(lp, pl_c, controller.state_size, key)
            return "generated", mod.run_rows_compiled, th, codegen.loop_plant(pl_c)
        except codegen.TracingError:
            pass
    from .fast import run_rows_compiled
    return "compiled", run_rows_compiled, lp, pl_c


def _reference_params(system, controller):
    """What ``call_law`` takes for ``controller`` on the reference path.

    A controller with a law of its own and the plant's robot models is used as
    it is; any other object with ``evaluate`` (or one whose robot models differ
    from the plant's, so that it must evaluate its own model) is wrapped.
    """
    shared = controller.master is system.master and controller.slave is system.slave
    if hasattr(controller, "params") and type(controller.params) in LAWS and shared:
        return controller.params

    def evaluate(state, meas, tm, ts):
        if not shared:
            tm = controller.master.terms(meas.q_m, meas.qd_m)
            ts = controller.slave.terms(meas.q_s, meas.qd_s)
        return controller.evaluate(state, meas, tm, ts)
    return EvaluateAdapter(evaluate)


def simulate(system: TeleoperationSystem, controller, options: SimulationOptions = SimulationOptions(), *,
             scenario: dict | None = None, progress=None, engine: str = "auto") -> Result:
    """Simulate ``controller`` on ``system``; see the module docstring for the two modes.

    ``engine``: ``"auto"`` (the fastest available without long compilation),
    ``"generated"`` (kernels generated from the equation functions,
    :mod:`bilateral.codegen`; asked for by name, it also generates URDF robots
    through :mod:`bilateral.robots.chain`, which runs about 20× faster than the
    default for them but compiles for minutes per controller, once; ``"auto"``
    generates only their law: ``"generated-law"``),
    ``"compiled"`` (the equation functions compiled as written,
    :mod:`bilateral.fast`) or ``"python"`` (the reference path). The engine used
    is ``metadata["engine"]``. ``progress``, if given, is called with the completed
    fraction (0..1) now and then. A run that stops early returns a :class:`Result`
    whose ``metadata["status"]`` is ``"stopped"`` and whose
    ``metadata["stop_reason"]`` says when and why.
    """
    used, models = _engine_for(system, controller, engine)
    wall0 = time.perf_counter()
    layout = signal_layout(system, controller)
    width = sum(layout.values())
    rows = options.row_count
    T = np.empty(rows)              # only the rows written (info[6]) are returned
    D = np.empty((rows, width))
    info = np.zeros(7)
    y = np.concatenate([system.q_m0, system.qd_m0, system.q_s0, system.qd_s0])
    opt = loop_options(options)
    status, reason, t_stop = "completed", None, None
    with np.errstate(all="ignore"):
        try:
            pl = build_plant(system, options)
            tm, ts, meas = measure(pl, 0.0, 0.0, y)
            if used != "python":
                used, run, lp, pl = _compiled_loop(used, system, controller, models, pl)
            else:
                run, lp = run_rows, _reference_params(system, controller)
            y = np.concatenate([y, np.asarray(controller.init(meas, tm, ts), dtype=float)])
            work = loop_work(pl, y.size, width)            # dopri5: no step yet, the state at t = 0
            work[2] = min(options.max_step_s, 1.0 / options.row_rate)
            work[3 + y.size:3 + 2 * y.size] = y
            chunk = max(1, rows // 20) if progress is not None else rows
            k = 0
            while k < rows and info[0] == 0:
                k1 = min(rows, k + chunk)
                y = run(lp, pl, opt, y, k, k1, T, D, info, work)
                k = k1
                if progress is not None:
                    progress(k / rows)
        except np.linalg.LinAlgError as err:
            k_done = int(info[6])
            t_now = T[k_done - 1] if k_done else 0.0
            info[0] = -1
            status, reason, t_stop = "stopped", f"t ≈ {t_now:.4f} s: singular matrix ({err})", t_now
    code = int(info[0])
    if code > 0:
        t_stop = float(info[3])
        msg = stop_message(code, int(info[1]), float(info[2]), options)
        if options.mode != "sampled" and code in (3, 4):
            msg += f" (if the loop should be stable, a smaller max_step_s than {options.max_step_s:g} s may help)"
        status, reason = "stopped", f"t = {t_stop:.4f} s: {msg}"
    k_done = int(info[6])
    signals, col = {}, 0
    for name, size in layout.items():
        signals[name] = D[:k_done, col:col + size]     # views of one fresh array: no copies
        col += size
    meta = {"controller": controller.name, "mode": options.mode, "status": status, "stop_reason": reason,
            "stop_time_s": t_stop, "max_step_s": options.max_step_s,
            "rate_hz": options.rate_hz if options.mode == "sampled" else None,
            "output_rate_hz": None if options.mode == "sampled" else options.output_rate_hz,
            "options": vars(options).copy(),      # scalar fields: what asdict gives, 10x faster
            "engine": used, "version": __version__,
            "wall_time_s": time.perf_counter() - wall0}
    return Result(T[:k_done], signals, scenario, meta)
