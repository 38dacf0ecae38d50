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
becomes non-finite, or when a joint speed exceeds ``max_joint_speed_rad_s``;
an adaptive run also stops when its step size collapses or it has tried more
than ``max_steps`` steps (:class:`~bilateral.sim.options.StopCode`).

The loop (:func:`run_rows`) is written once. It runs as plain Python, calling
the equation functions of this module (the reference path, ``engine="python"``)
or kernels traced from them (:mod:`bilateral.sim.kernels`), and it is compiled
as written by numba for the generated engine (:mod:`bilateral.sim.native`).
How a run picks its engine is :mod:`bilateral.sim.engine`.
"""

from __future__ import annotations

import math
from enum import IntEnum
from typing import NamedTuple

import numpy as np

from bilateral.control.base import Measurement, evaluate_law
from bilateral.models.interaction import contact_force
from bilateral.models.numeric import all_finite, det_sign, max_abs
from bilateral.models.ops import mv
from bilateral.models.robots.base import model_terms, smallest_singular_value
from bilateral.models.signals import piece_index, piecewise_rate, piecewise_value
from bilateral.models.system import robot_acceleration
from bilateral.sim.integrators import rk_step
from bilateral.sim.options import StopCode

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
    ctl_m: object = None  #: the controller's own master model where it differs from the plant's (model mismatch)
    ctl_s: object = None  #: likewise for the slave
    friction_m: object = None  #: the master's joint friction (:class:`~bilateral.models.actuators.JointFriction`), or None
    friction_s: object = None  #: likewise for the slave
    exact_readings: bool = True  #: the controller reads the true state: a row's reading columns repeat it


class LoopOptions(NamedTuple):
    sampled: bool
    rate: float
    rows: int
    max_step: float
    min_sv: float
    max_speed: float
    adaptive: bool      #: an embedded pair with error control (continuous mode)
    rtol: float
    atol: float
    end: float          #: duration_s
    stages: int         #: stages of the embedded pair
    dense: np.ndarray   #: (stages, 4) coefficients of its continuous extension
    fsal: bool          #: its last stage is the next step's first
    err_exponent: float  #: −1 / (order + 1), the step-size controller's exponent
    max_steps: float    #: bound on the adaptive steps tried (accepted or not) in a run
    discrete: bool = False  #: sampled mode: the controller returns its next state (copied), not its derivative


class Info(IntEnum):
    """What outlives one call of :func:`run_rows`: the entries of its ``info`` array."""

    CODE = 0        #: the stop code (:class:`~bilateral.sim.options.StopCode`; 0: going on)
    ROBOT = 1       #: the robot it concerns (0 master, 1 slave, −1 the state)
    VALUE = 2       #: the value that stopped it (a singular value, a speed)
    TIME = 3        #: when
    DET_M = 4       #: the sign of det J of the master's last row (0: none yet); DET_M + 1 the slave's
    DET_S = 5
    ROWS = 6        #: rows written
    STEPS = 7       #: adaptive steps tried in the run


# the codes as the loop writes them into its float buffer (module constants: compiled as literals)
STOP_NEAR_SINGULAR = float(StopCode.NEAR_SINGULAR)
STOP_DET_SIGN = float(StopCode.DET_SIGN)
STOP_RUNAWAY = float(StopCode.RUNAWAY)
STOP_NON_FINITE = float(StopCode.NON_FINITE)
STOP_STEP_SIZE = float(StopCode.STEP_SIZE)
STOP_WORK = float(StopCode.WORK)


def call_law(params, state, meas, tm, ts):
    """The controller law of ``params`` at one instant (``params`` may also be an :class:`EvaluateAdapter`)."""
    if type(params) is EvaluateAdapter:
        return params.evaluate(state, meas, tm, ts)
    return evaluate_law(params, state, meas, tm, ts)


class EvaluateAdapter:
    """Runs any object with ``evaluate(state, meas, tm, ts)`` on the reference path."""

    def __init__(self, evaluate):
        self.evaluate = evaluate


# -- the loop: one source for both engines --------------------------------------------------

def measure(pl, t, tp, y, e):
    """Plant model terms, contact forces (3) and the controller's measurement at time t.

    ``e`` is the row's external input vector, passed on as ``Measurement.ext``.
    """
    n_m, n_s = pl.n_m, pl.n_s
    q_m, qd_m = y[0:n_m], y[n_m:2 * n_m]
    q_s, qd_s = y[2 * n_m:2 * n_m + n_s], y[2 * n_m + n_s:2 * n_m + 2 * n_s]
    tm = model_terms(pl.model_m, q_m, qd_m)
    ts = model_terms(pl.model_s, q_s, qd_s)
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
    return tm, ts, Measurement(t, q_m, qd_m, q_s, qd_s, f_h, f_e, dfr_h, dfr_e, e)


def disturbances(pl, t, tp):
    d_m = piecewise_value(pl.d_m[0], pl.d_m[1], pl.d_m[2], pl.d_m[3], pl.d_m[4], t, tp)
    d_s = piecewise_value(pl.d_s[0], pl.d_s[1], pl.d_s[2], pl.d_s[3], pl.d_s[4], t, tp)
    return d_m, d_s


def plant_derivative(pl, t, tp, meas, tm, ts, tau_m, tau_s):
    """[q̇_m, q̈_m, q̇_s, q̈_s] from eq. (1), with the joints' friction where the plant has it."""
    d_m, d_s = disturbances(pl, t, tp)
    qdd_m = robot_acceleration(tm, tau_m, d_m, meas.f_h, pl.sigma, pl.friction_m, meas.qd_m)
    qdd_s = robot_acceleration(ts, tau_s, d_s, meas.f_e, pl.sigma, pl.friction_s, meas.qd_s)
    return np.concatenate((meas.qd_m, qdd_m, meas.qd_s, qdd_s))


def controller_terms(pl, meas, tm, ts):
    """The robot terms the controller sees: the plant's, or its own models' at the measured state (model mismatch)."""
    cm = tm if pl.ctl_m is None else model_terms(pl.ctl_m, meas.q_m, meas.qd_m)
    cs = ts if pl.ctl_s is None else model_terms(pl.ctl_s, meas.q_s, meas.qd_s)
    return cm, cs


def derivative(lp, pl, t, tp, y, e, n_plant, closed, tau_m, tau_s):
    """ẏ of plant and controller together (``closed``), or of the plant under held torques."""
    tm, ts, meas = measure(pl, t, tp, y, e)
    if closed:
        cm, cs = controller_terms(pl, meas, tm, ts)
        tau_m, tau_s, cdot, _ = call_law(lp, y[n_plant:], meas, cm, cs)
        return np.concatenate((plant_derivative(pl, t, tp, meas, tm, ts, tau_m, tau_s), cdot))
    return plant_derivative(pl, t, tp, meas, tm, ts, tau_m, tau_s)


def fixed_step(tab, lp, pl, t, tp, h, y, e, n_plant, closed, tau_m, tau_s):
    """One step of length h of the fixed-step method ``tab`` (:mod:`bilateral.sim.integrators`) from (t, y).

    Signals of the piece holding at tp; the closed loop (``closed``) or the
    plant under held torques.
    """
    def f(s, x):
        return derivative(lp, pl, s, tp, x, e, n_plant, closed, tau_m, tau_s)
    return rk_step(tab, f, t, h, y)[0]


def copy_into(dst, src):
    """``dst[:] = src`` for 1-D arrays, element by element: an array assignment in compiled code needs
    numba's runtime (for overlapping arrays), which the compiled loop runs without."""
    for i in range(dst.shape[0]):
        dst[i] = src[i]


def integrate(ev, lp, pl, y, e, ta, tb, max_step, n_plant, closed, tau_m, tau_s, tmp):
    """Fixed steps (at most ``max_step``) of ``y`` in place from ta to tb, split at every switching time in
    between (NOTES item 8); ``tmp`` (as long as y) is scratch."""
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
            eval_step(ev, lp, pl, s0 + i * h, tp, h, y, e, n_plant, closed, tau_m, tau_s, tmp)
            copy_into(y, tmp)
        s0 = s1


def adaptive_step(tab, lp, pl, t, tp, h, y, e, k1, n_plant):
    """One step of the embedded pair ``tab`` of the closed loop from (t, y), with ``k1 = ẏ(t)`` given.

    Returns the new state ``y(t + h)``, the error estimate and the stages
    ``k_2 … k_s`` as one array (for a first-same-as-last pair ``k_s = ẏ(t + h)``,
    the next step's k1).
    """
    z = np.zeros(0)                   # no held torques: the closed loop

    def f(s, x):
        return derivative(lp, pl, s, tp, x, e, n_plant, True, z, z)
    y1, err, ks = rk_step(tab, f, t, h, y, k1)
    return np.concatenate([y1, err] + ks[1:])


def step_covers(t_a, h, t):
    """True when the last accepted adaptive step, ``[t_a, t_a + h]`` (:func:`adaptive_advance`), reaches time t."""
    return t_a + h >= t - 1e-12 * max(1.0, t)


def adaptive_advance(ev, lp, pl, opt, t_target, e, work, info, n_plant, N):
    """Adaptive steps of the closed loop (the embedded pair of ``opt``) until the last accepted one covers ``t_target``.

    ``work`` (:func:`loop_work`) holds the last accepted step across calls:
    ``t_a, h, h_next``, ``y_a``, ``y_b`` and the stages ``k_1 … k_s``
    (``h = 0``: none yet; then ``y_b`` is the state at ``t_a``), and the
    scratch of a step. Steps are taken from ``t_a + h``; a step never crosses a
    switching time (it ends on it) nor the end of the run. The state at a time
    the step covers is then read from its continuous extension
    (:func:`dense_output`). Returns 0.0, or the stop code: the step size
    collapsed (``STOP_STEP_SIZE``), or more than ``opt.max_steps`` steps were
    tried in the run (``STOP_WORK``; ``info[Info.STEPS]`` counts them).
    """
    S = opt.stages
    ya, yb, K, _, _, y0, k1, out, _, _, _ = work_views(work, N, S, pl.r)
    while not step_covers(work[0], work[1], t_target):
        t0 = work[0] + work[1]
        copy_into(y0, yb)
        switched = False                     # a step that starts on a switching time needs ẏ of the new piece
        for b in pl.breaks:
            if abs(t0 - b) <= 1e-12 * max(1.0, b):
                switched = True
        if opt.fsal and work[1] > 0 and not switched:
            copy_into(k1, K[S - 1])          # first same as last
        else:
            eval_derivative(ev, lp, pl, t0, t0 + 1e-9, y0, e, n_plant, k1)
        t_stop = opt.end
        for b in pl.breaks:
            if t0 + 1e-12 < b < t_stop:
                t_stop = b
        h = min(work[2], opt.max_step, t_stop - t0)
        if t_stop - t0 - h < 1e-9 * h:      # land on the switching time instead of stopping just before it
            h = t_stop - t0
        while True:
            info[Info.STEPS] += 1
            if info[Info.STEPS] > opt.max_steps:
                return STOP_WORK
            eval_adaptive(ev, lp, pl, t0, t0 + 0.5 * h, h, y0, e, k1, n_plant, out)
            err = step_error(out, y0, N, opt.rtol, opt.atol)
            if err <= 1.0:
                break
            h = h * max(0.2, 0.9 * err ** opt.err_exponent) if math.isfinite(err) else 0.2 * h
            if h < 1e-12 * max(1.0, t0):
                return STOP_STEP_SIZE
        work[0], work[1] = t0, h
        work[2] = h * (5.0 if err == 0.0 else min(5.0, 0.9 * err ** opt.err_exponent))
        copy_into(ya, y0)
        copy_into(yb, out[:N])
        copy_into(K[0], k1)
        for i in range(1, S):
            copy_into(K[i], out[(i + 1) * N:(i + 2) * N])
    return 0.0


def step_error(out, y0, N, rtol, atol):
    """RMS of the error estimate ``out[N:2N]`` scaled by ``atol + rtol·max(|y0|, |y1|)`` (inf if non-finite)."""
    s = 0.0
    for j in range(N):
        y1 = out[j]
        sc = atol + rtol * max(abs(y0[j]), abs(y1))
        s += (out[N + j] / sc) ** 2
    e = math.sqrt(s / N)
    return e if math.isfinite(e) else math.inf


def dense_output(ya, K, h, th, P, wts, out):
    """The continuous extension at ``t_a + θh`` into ``out``: ``y_a + h Σ_i k_i p_i(θ)``.

    ``P[i]`` holds the coefficients of θ … θ⁴ of ``p_i`` (the tableau's ``dense``);
    ``wts`` is scratch for the s weights.
    """
    S = P.shape[0]
    for i in range(S):
        wts[i] = th * (P[i, 0] + th * (P[i, 1] + th * (P[i, 2] + th * P[i, 3])))
    for j in range(ya.shape[0]):
        acc = wts[0] * K[0, j]
        for i in range(1, S):            # a stage without a term (weight 0) adds an exact zero
            acc += wts[i] * K[i, j]
        out[j] = ya[j] + h * acc


def row_values(lp, pl, t, tp, y, e):
    """What the loop records at a row time t (signals of the piece holding at tp = t), and what its checks need.

    Returns ``row`` (every signal of :func:`bilateral.sim.engine.signal_layout` but the two smallest
    singular values, which the loop appends), the controller state derivative
    ``ċ``, the torques ``τ_m, τ_s`` to hold in sampled mode and the Jacobians
    ``J_m, J_s``.
    """
    tm, ts, meas = measure(pl, t, tp, y, e)
    d_m, d_s = disturbances(pl, t, tp)
    return law_row(lp, pl, y, tm, ts, meas, d_m, d_s)


def law_row(lp, pl, y, tm, ts, meas, d_m, d_s):
    """The law at a measurement ``meas`` of the plant's state ``y`` (terms ``tm``, ``ts``; disturbances ``d_m``,
    ``d_s``), and the row it makes: what :func:`row_values` returns, whatever plant gave the measurement."""
    n_plant = 2 * pl.n_m + 2 * pl.n_s
    cm, cs = controller_terms(pl, meas, tm, ts)
    tau_m, tau_s, cdot, sig = call_law(lp, y[n_plant:], meas, cm, cs)
    readings = (meas.q_m, meas.qd_m, meas.f_h, meas.q_s, meas.qd_s, meas.f_e) if pl.exact_readings else ()
    row = np.concatenate((y[:n_plant], tm.x, ts.x, meas.f_h, meas.f_e, tau_m, tau_s,
                          tm.x - pl.alpha * ts.x, meas.f_h + pl.beta * meas.f_e, d_m, d_s, sig) + readings)
    return row, cdot, tau_m, tau_s, tm.J, ts.J


def record_row(lp, pl, t, y, e, out):
    """:func:`row_values` at row time t written into ``out``, flat: row, ċ, τ_m, τ_s, J_m, J_s (row-major).

    The loop reads everything from this one buffer, so a compiled loop allocates
    nothing per row (the generated engine writes it with one kernel).
    """
    row, cdot, tau_m, tau_s, J_m, J_s = row_values(lp, pl, t, t, y, e)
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
    out[e:e + J_s.size] = J_s.ravel()


def sampled_tick(tab, lp, pl, t, tp, h, y, e):
    """One tick of sampled mode in one function: :func:`row_values` at t, then the plant state after one
    fixed step of length h under the torques just computed (signals of the pieces holding at tp, which
    are those holding at t too: see :func:`one_step_tick`).

    Returns the values of :func:`row_values` followed by ``y_plant(t + h)``. The loop uses it where a
    tick is one plant step and no switching time falls in ``[t, t + h)`` (:func:`one_step_tick`); traced
    as one kernel, the plant terms at y are computed once for the row and the step's first stage.
    """
    n_plant = 2 * pl.n_m + 2 * pl.n_s
    row, cdot, tau_m, tau_s, J_m, J_s = row_values(lp, pl, t, tp, y, e)
    y_p = fixed_step(tab, lp, pl, t, tp, h, y[:n_plant], e, n_plant, False, tau_m, tau_s)
    return row, cdot, tau_m, tau_s, J_m, J_s, y_p


def one_step_tick(pl, t, t_next, max_step):
    """True when the plant moves from tick t to t_next in one fixed step and the same signal pieces hold
    over ``[t, t_next)``: then :func:`sampled_tick` gives the row and the step at once."""
    if (t_next - t) / max_step - 1e-9 > 1.0:
        return False
    for b in pl.breaks:
        if t <= b < t_next:
            return False
    return True


def loop_work(pl, n_state: int, width: int, stages: int) -> np.ndarray:
    """The scratch array of :func:`run_rows` for a state of ``n_state``, rows of ``width`` columns and an
    adaptive pair of ``stages`` stages; its parts are the views of :func:`work_views`. All zero: no step
    taken yet.
    """
    n_plant = 2 * (pl.n_m + pl.n_s)
    row_buffer = width - 2 + (n_state - n_plant) + pl.n_m + pl.n_s + pl.r * (pl.n_m + pl.n_s) + n_plant
    return np.zeros(3 + (7 + 2 * stages) * n_state + stages + row_buffer + pl.r * pl.r)


def work_views(work, N, S, r):
    """The parts of the loop's scratch array (:func:`loop_work`), ``N`` entries per state vector:

    ``[t_a, h, h_next]`` then ``y_a``, ``y_b``, ``K`` (S × N: the last accepted
    adaptive step, :func:`adaptive_advance`), ``y`` (the state at the current
    row), ``tmp`` (a fixed step's result), ``y0``, ``k1`` and ``out`` ((S + 1) ×
    N: an adaptive step's input and output), ``wts`` (S weights of the dense
    output), the row buffer of :func:`record_row` (then the plant state after
    a tick, :func:`sampled_tick`) and ``sq``, r × r scratch for the Jacobian checks.
    """
    o = 3
    ya, yb = work[o:o + N], work[o + N:o + 2 * N]
    o += 2 * N
    K = work[o:o + S * N].reshape((S, N))
    o += S * N
    y, tmp, y0, k1 = work[o:o + N], work[o + N:o + 2 * N], work[o + 2 * N:o + 3 * N], work[o + 3 * N:o + 4 * N]
    o += 4 * N
    out = work[o:o + (S + 1) * N]
    o += (S + 1) * N
    wts = work[o:o + S]
    o += S
    end = work.shape[0] - r * r
    return ya, yb, K, y, tmp, y0, k1, out, wts, work[o:end], work[end:].reshape((r, r))


def run_rows(ev, lp, pl, opt, N, k0, k1, T, D, E, info, work):
    """Advance the run from row k0 to row k1 (exclusive), writing rows into ``T``, ``D``.

    ``ev`` says how the loop's functions are evaluated: None for the reference
    path (the equation functions themselves, with ``lp`` and ``pl`` their
    parameters), or the kernels of :mod:`bilateral.sim.kernels` (``lp`` is then their
    parameter vector ``th`` and ``pl`` a :class:`LoopPlant`). The state (plant
    then controller state, ``N`` values) is the ``y`` of ``work``
    (:func:`work_views`): at row k0 when called, at the last row reached on
    return. ``E[k]`` is the external input vector of row k, held until the next
    row. ``info`` carries what outlives a call (:class:`Info`; stop codes:
    :class:`StopCode`); ``work`` (:func:`loop_work`), the integrator's state and
    the loop's buffers.

    Nothing is allocated: the kernels write into views of ``work``, taken once
    before the rows, and arrays are copied element by element
    (:func:`copy_into`). The compiled loop therefore runs without numba's
    runtime, with no reference counting (:mod:`bilateral.sim.native`).
    """
    n_plant = 2 * pl.n_m + 2 * pl.n_s
    last = opt.rows - 1
    a = D.shape[1] - 2                       # the row's layout in the buffer (record_row)
    b = a + N - n_plant
    c = b + pl.n_m
    d = c + pl.n_s
    j = d + pl.r * pl.n_m
    S = opt.stages
    ya, yb, K, y, tmp, _, _, _, wts, buf, sq = work_views(work, N, S, pl.r)
    y_p, tmp_p = y[:n_plant], tmp[:n_plant]
    row, cdot, tau_m, tau_s = buf[:a], buf[a:b], buf[b:c], buf[c:d]
    jj = j + pl.r * pl.n_s
    J_m, J_s = buf[d:j].reshape((pl.r, pl.n_m)), buf[j:jj].reshape((pl.r, pl.n_s))
    y_next = buf[jj:jj + n_plant]                   # the plant after a fused tick (sampled_tick)
    qd_m, qd_s = row[pl.n_m:2 * pl.n_m], row[2 * pl.n_m + pl.n_s:n_plant]     # a row starts with the plant state
    for k in range(k0, k1):
        t = k / opt.rate
        t_next = (k + 1) / opt.rate
        e = E[k]
        fused = opt.sampled and k != last and one_step_tick(pl, t, t_next, opt.max_step)
        if fused:
            eval_tick(ev, lp, pl, t, 0.5 * (t + t_next), t_next - t, y, e, buf)
        else:
            eval_row(ev, lp, pl, t, y, e, buf)
        sv_m = smallest_singular_value(J_m, sq)
        sv_s = smallest_singular_value(J_s, sq)
        if not (all_finite(row) and np.isfinite(sv_m) and np.isfinite(sv_s)):
            info[Info.CODE], info[Info.ROBOT], info[Info.TIME] = STOP_NON_FINITE, -1.0, t
            return
        T[k] = t
        copy_into(D[k, :a], row)
        D[k, a] = sv_m
        D[k, a + 1] = sv_s
        info[Info.ROWS] = k + 1
        if row_stops(opt, pl, info, t, sv_m, sv_s, J_m, J_s, qd_m, qd_s, sq):    # (the offending row is kept)
            return
        if k == last:
            return
        if opt.sampled:
            if opt.discrete:                                # the controller's next state
                for i in range(N - n_plant):
                    y[n_plant + i] = cdot[i]
            else:
                for i in range(N - n_plant):                # forward Euler, once per tick
                    y[n_plant + i] += cdot[i] / opt.rate
            if fused:
                copy_into(y_p, y_next)
            else:
                integrate(ev, lp, pl, y_p, e, t, t_next, opt.max_step, n_plant, False, tau_m, tau_s, tmp_p)
        elif opt.adaptive:
            code = 0.0 if step_covers(work[0], work[1], t_next) else \
                adaptive_advance(ev, lp, pl, opt, t_next, e, work, info, n_plant, N)
            if code != 0.0:
                info[Info.CODE], info[Info.ROBOT], info[Info.TIME] = code, -1.0, work[0] + work[1]
                return
            if work[1] == 0.0:
                copy_into(y, yb)
            else:
                dense_output(ya, K, work[1], (t_next - work[0]) / work[1], opt.dense, wts, y)
        else:
            integrate(ev, lp, pl, y, e, t, t_next, opt.max_step, n_plant, True, tau_m, tau_s, tmp)
        if not all_finite(y):
            info[Info.CODE], info[Info.ROBOT], info[Info.TIME] = STOP_NON_FINITE, -1.0, t_next
            return


def row_stops(opt, pl, info, t, sv_m, sv_s, J_m, J_s, qd_m, qd_s, sq) -> bool:
    """The checks after a row is recorded: a near-singular Jacobian, det J changing sign, a runaway joint. True
    (and the stop's code, robot, value and time in ``info``) when the run stops there."""
    for i in range(2):
        sv = sv_m if i == 0 else sv_s
        if sv < opt.min_sv:
            info[Info.CODE], info[Info.ROBOT], info[Info.VALUE], info[Info.TIME] = STOP_NEAR_SINGULAR, i, sv, t
            return True
        if pl.r == (pl.n_m if i == 0 else pl.n_s):
            sign = det_sign(J_m, sq) if i == 0 else det_sign(J_s, sq)
            if info[Info.DET_M + i] != 0.0 and sign != info[Info.DET_M + i]:
                info[Info.CODE], info[Info.ROBOT], info[Info.VALUE], info[Info.TIME] = STOP_DET_SIGN, i, 0.0, t
                return True
            info[Info.DET_M + i] = sign
        speed = max_abs(qd_m) if i == 0 else max_abs(qd_s)
        if speed > opt.max_speed:
            info[Info.CODE], info[Info.ROBOT], info[Info.VALUE], info[Info.TIME] = STOP_RUNAWAY, i, speed, t
            return True
    return False


# -- how the loop evaluates its functions: the reference path, or kernels ------------------
# The compiled loop gets its own implementations of these five (bilateral.sim.native): kernel calls.

class ReferenceSteps(NamedTuple):
    """The reference path's evaluator: the equation functions, with the fixed-step and adaptive tableaus."""

    fixed: object
    adaptive: object


def eval_row(ev, lp, pl, t, y, e, out):
    """:func:`record_row` at row time t into ``out`` (reference path), or the ``row`` kernel."""
    if type(ev) is ReferenceSteps:
        record_row(lp, pl, t, y, e, out)
    else:
        ev.row(lp, pl, t, y, e, out)


def eval_tick(ev, lp, pl, t, tp, h, y, e, out):
    """:func:`sampled_tick` into ``out`` (the row buffer, then the plant state), or the ``tick`` kernel."""
    if type(ev) is ReferenceSteps:
        n = 0
        for v in sampled_tick(ev.fixed, lp, pl, t, tp, h, y, e):
            flat_v = np.asarray(v, dtype=float).ravel()
            out[n:n + flat_v.size] = flat_v
            n += flat_v.size
    else:
        ev.tick(lp, pl, t, tp, h, y, e, out)


def eval_step(ev, lp, pl, t, tp, h, y, e, n_plant, closed, tau_m, tau_s, out):
    """One fixed step (:func:`fixed_step`) into ``out``, or the ``step_closed`` / ``step_open`` kernel."""
    if type(ev) is ReferenceSteps:
        out[:] = fixed_step(ev.fixed, lp, pl, t, tp, h, y, e, n_plant, closed, tau_m, tau_s)
    else:
        ev.step(lp, pl, t, tp, h, y, e, closed, tau_m, tau_s, out)


def eval_derivative(ev, lp, pl, t, tp, y, e, n_plant, out):
    """ẏ of the closed loop (:func:`derivative`) into ``out``, or the ``closed`` kernel."""
    if type(ev) is ReferenceSteps:
        out[:] = derivative(lp, pl, t, tp, y, e, n_plant, True, np.zeros(0), np.zeros(0))
    else:
        ev.derivative(lp, pl, t, tp, y, e, out)


def eval_adaptive(ev, lp, pl, t, tp, h, y, e, k1, n_plant, out):
    """One step of the embedded pair (:func:`adaptive_step`) into ``out``, or the ``adaptive`` kernel."""
    if type(ev) is ReferenceSteps:
        out[:] = adaptive_step(ev.adaptive, lp, pl, t, tp, h, y, e, k1, n_plant)
    else:
        ev.adaptive(lp, pl, t, tp, h, y, e, k1, out)


class LoopPlant(NamedTuple):
    """What the loop needs of the plant when kernels evaluate it: sizes, switching times, signal pieces.

    ``tables[s]`` holds the pieces of signal s (f_h^r, f_e^r, d_m, d_s) as rows
    ``[offset | amplitude | ω | φ]``; :func:`select_pieces` copies the row of the
    piece that holds into the kernels' parameter vector, from ``slot`` on.
    """

    n_m: int
    n_s: int
    r: int
    breaks: np.ndarray
    starts: tuple
    tables: tuple
    slot: int


def select_pieces(cur, th, pl, tp):
    """Put the coefficients of the pieces holding at ``tp`` into ``th``, where they changed.

    ``cur`` = ``[i_0, i_1, i_2, i_3, lo, hi]``: the piece index of each signal
    now in ``th`` and the interval (lo, hi] on which this combination holds (a
    piece holds on (start, next start]), so that most calls return at once.
    """
    if cur[4] < tp <= cur[5]:
        return
    o = pl.slot
    lo, hi = -math.inf, math.inf
    for s in range(4):
        starts = pl.starts[s]
        i = piece_index(starts, tp)
        tab = pl.tables[s]
        w = tab.shape[1]
        if cur[s] != i:
            cur[s] = i
            copy_into(th[o:o + w], tab[i])
        if i > 0:
            lo = max(lo, starts[i])
        if i + 1 < starts.shape[0]:
            hi = min(hi, starts[i + 1])
        o += w
    cur[4], cur[5] = lo, hi


def piece_cursor():
    """A fresh ``cur`` of :func:`select_pieces`: nothing selected yet."""
    return np.array([-1.0, -1.0, -1.0, -1.0, 0.0, -1.0])
