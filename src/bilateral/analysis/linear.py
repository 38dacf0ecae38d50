"""The sampled closed loop linearised: one tick of the simulator as a map, its exact Jacobian, delays appended.

One tick of sampled mode (:func:`bilateral.sim.loop.run_rows`) maps the state of
the whole loop at tick k — both robots' joints and speeds, then the
controller's state (its observers, the sensor filters, the actuators' lag, the
packets in flight) — to the state at tick k + 1:

    Y(k+1) = F(Y(k))

The controller computes its torques at the tick from its readings, they are held
over the tick (zero-order hold) while the plant moves by the fixed steps of the
run's integrator, and the controller's state takes its next value (a discrete
controller's own, or one forward-Euler step). :func:`tick_map` traces exactly
these functions of the loop (``row_values`` and ``fixed_step``) into a CasADi
graph, with the exogenous signals (f_h^r, f_e^r, d_m, d_s) frozen at their
values at one time, and CasADi gives the exact Jacobian ``A = ∂F/∂Y``.

Delays in whole ticks
    A packet that crosses the network is held in the controller's state: the
    measurements the master's site receives from the slave's (the slave's
    packets, or a site-local law's slave payload) and the commands the slave
    receives. The loop is traced once with each channel at one tick
    (a *register*: written at tick k, read at tick k + 1); :meth:`LinearLoop.with_delays`
    then builds the Jacobian for any delays (d_meas, d_cmd) ≥ 0 in ticks by
    appending the states of a shift register of d stages per channel (d = 0:
    the read is this tick's write, substituted): the discrete-time loop with its
    delay states, exactly, without a Padé approximation.

States that do not feed back
    Some states only accumulate or copy what the loop does — the passivity
    observers' energies, the last packet held for a lost one — and nothing in
    the loop reads them at the operating point (a held packet is read only when
    one is lost; the energies only when the passivity controller acts). The
    Jacobian is block-triangular in them: their eigenvalues (1 for an
    accumulator, 0 for a copy) are not the loop's, and :attr:`LinearLoop.loop`
    leaves them out (:func:`feeding_states`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from bilateral.models.ops import mv

#: the loop is unstable when an eigenvalue's modulus exceeds 1 by more than this (a mode growing more slowly —
#: at 1 kHz, by e in more than 1,000 s — counts as marginal; a direction of equilibria has modulus 1 exactly)
MARGINAL_TOLERANCE = 1e-6

#: a Jacobian entry smaller than this (relative to the largest of its row and column) counts as no edge in the
#: graph of which state feeds which (:func:`feeding_states`)
EDGE_TOLERANCE = 1e-13

#: Newton's method for an equilibrium: iterations, and the residual ‖F(Y) − Y‖∞ (relative to 1 + ‖Y‖∞) it stops at
NEWTON_ITERATIONS = 40
NEWTON_TOLERANCE = 1e-11
#: halvings of a Newton step that leaves the region where the tick is defined (a non-finite tick: a singular
#: pose) or multiplies the residual by more than NEWTON_GROWTH, before the search gives up (a smaller growth is
#: taken: the TDPA's switch, a workspace wall — a non-smooth law's residual may grow on the way)
NEWTON_HALVINGS = 30
NEWTON_GROWTH = 100.0

#: the energy (J) the analysis puts into a TDPA channel before it looks for the equilibrium: at rest the observed
#: energy W is zero and the passivity controller sits on its switching threshold (a rounding error decides whether
#: its damping, at its cap, is in the Jacobian); with this reserve it is idle, as in a channel that has been used
TDPA_RESERVE_J = 1e-3


class LinearisationError(ValueError):
    """The loop cannot be linearised (a model that cannot be traced, a non-finite Jacobian, ...): one line says why."""


class Register(NamedTuple):
    """One network channel's packets in the traced loop: ``width`` values at ``offset`` of the state."""

    channel: str          #: "measurements" (to the master's site) or "commands" (to the slave's)
    offset: int
    width: int


@dataclass(frozen=True)
class LinearLoop:
    """The Jacobian of one tick of the sampled loop at an operating point (module docstring).

    ``A`` is the Jacobian with each of ``registers`` one tick long (or the loop without a network when
    ``registers`` is empty); ``labels`` names every state; ``point`` is the state linearised about and
    ``residual`` its ‖F(Y) − Y‖∞ (0 at an equilibrium).
    """

    A: np.ndarray
    labels: tuple
    registers: tuple
    point: np.ndarray
    residual: float
    rate_hz: float
    time_s: float
    at: str                         #: "equilibrium" or "initial": what ``point`` is
    min_delay: int = 0              #: the least delay (ticks) of a channel: 1 for site-local laws
    notes: tuple = ()
    tick: TickMap | None = field(default=None, repr=False, compare=False)   #: the traced tick (with its ports)

    @property
    def size(self) -> int:
        return self.A.shape[0]

    def with_delays(self, d_meas: int, d_cmd: int) -> np.ndarray:
        """The Jacobian of the loop with the measurements ``d_meas`` and the commands ``d_cmd`` ticks late
        (shift registers appended; module docstring). Its states: those of ``A`` but the registers, then
        ``d_meas`` stages of the measurements' register, then ``d_cmd`` of the commands'."""
        delays = {"measurements": d_meas, "commands": d_cmd}
        for name, d in delays.items():
            if int(d) != d or d < self.min_delay:
                raise ValueError(f"the {name}' delay must be a whole number of ticks ≥ {self.min_delay} (got {d})")
        return expand(self.A, self.registers, [int(delays[r.channel]) for r in self.registers])


def expand(A: np.ndarray, registers, delays) -> np.ndarray:
    """``A`` (each register one tick long) with register i made ``delays[i]`` ticks long (module docstring):
    :func:`expand_io` without inputs or outputs."""
    N = A.shape[0]
    return expand_io(A, np.zeros((N, 0)), np.zeros((0, N)), np.zeros((0, 0)), registers, delays)[0]


def expand_io(A, B, C, D, registers, delays):
    """The loop ``Y' = A Y + B u``, ``p = C Y + D u`` with each register one tick long, with register i made
    ``delays[i]`` ticks long: ``(A_d, B_d, C_d, D_d)`` on the state ``s`` = the other states, then ``delays[i]``
    stages of each register (module docstring).

    The reads ``r`` of the registers are the last stages of the longer ones and, for a register of no delay,
    this tick's write; the writes are the register rows of ``A`` (and ``B``: an input that writes into a register
    reaches the loop through its stages). With ``r = G s + F r + E u`` (F: a write that reads another zero-delay
    register this tick) the state advances as ``s' = P s + Q r + B_s u``, and an output that reads a register
    reads ``r``.
    """
    N, m = A.shape[0], B.shape[1]
    R = [np.arange(g.offset, g.offset + g.width) for g in registers]
    reg = np.concatenate(R) if R else np.zeros(0, dtype=int)
    X = np.setdiff1d(np.arange(N), reg)
    nX, nr = X.size, reg.size
    start, S = [], nX
    for g, d in zip(registers, delays):
        start.append(S)
        S += d * g.width
    dtype = np.result_type(A, B)
    G, F, E = np.zeros((nr, S)), np.zeros((nr, nr)), np.zeros((nr, m), dtype=dtype)
    P, Q, B_s = np.zeros((S, S)), np.zeros((S, nr)), np.zeros((S, m), dtype=dtype)
    P[:nX, :nX] = A[np.ix_(X, X)]
    Q[:nX] = A[np.ix_(X, reg)]
    B_s[:nX] = B[X]
    o = 0
    for g, d, idx, st in zip(registers, delays, R, start):
        rows = slice(o, o + g.width)
        o += g.width
        if d == 0:                                   # read = this tick's write
            G[rows, :nX] = A[np.ix_(idx, X)]
            F[rows] = A[np.ix_(idx, reg)]
            E[rows] = B[idx]
            continue
        G[rows, st + (d - 1) * g.width:st + d * g.width] = np.eye(g.width)
        P[st:st + g.width, :nX] = A[np.ix_(idx, X)]   # stage 1 ← the write
        Q[st:st + g.width] = A[np.ix_(idx, reg)]
        B_s[st:st + g.width] = B[idx]
        for i in range(1, d):                         # stage i + 1 ← stage i
            P[st + i * g.width:st + (i + 1) * g.width, st + (i - 1) * g.width:st + i * g.width] = np.eye(g.width)
    C_s = np.zeros((C.shape[0], S), dtype=np.result_type(C, dtype))
    C_s[:, :nX] = C[:, X]
    if nr == 0:
        return P, B_s, C_s, D
    try:
        reads = np.linalg.solve(np.eye(nr) - F, np.concatenate([G, E], axis=1))
    except np.linalg.LinAlgError:
        raise LinearisationError("the channels of no delay form an algebraic loop that has no solution") from None
    reads_s, reads_u = reads[:, :S], reads[:, S:]
    return (P + Q @ reads_s, B_s + Q @ reads_u, C_s + C[:, reg] @ reads_s, D + C[:, reg] @ reads_u)


def feeding_states(A: np.ndarray) -> np.ndarray:
    """Indices of the states that feed back into the loop: every state but those whose changes reach only
    states of the same kind (module docstring). ``A`` is block-triangular in the others, so the eigenvalues
    of ``A[keep][:, keep]`` are the loop's."""
    N = A.shape[0]
    scale = np.abs(A)
    big = np.maximum(scale.max(axis=0, initial=0.0)[None, :], scale.max(axis=1, initial=0.0)[:, None])
    edge = scale > EDGE_TOLERANCE * np.maximum(big, 1e-300)      # edge[i, j]: state j changes state i
    np.fill_diagonal(edge, False)
    terminal = np.zeros(N, dtype=bool)
    changed = True
    while changed:                      # a state is terminal when everything it changes is terminal
        reach = edge & ~terminal[:, None]
        now = ~reach.any(axis=0)
        changed = bool((now & ~terminal).any())
        terminal |= now
    return np.flatnonzero(~terminal)


def spectral_radius(A: np.ndarray) -> float:
    """The largest abs(λ) of ``A`` (0 for an empty matrix)."""
    if A.size == 0:
        return 0.0
    return float(np.abs(np.linalg.eigvals(A)).max())


def loop_radius(A: np.ndarray) -> float:
    """The spectral radius of the states of ``A`` that feed back (:func:`feeding_states`)."""
    keep = feeding_states(A)
    return spectral_radius(A[np.ix_(keep, keep)])


# -- tracing one tick -----------------------------------------------------------------------------

class TickMap(NamedTuple):
    """One tick of the loop as a ``casadi.Function`` ``(th, e, y) → (∂F/∂y, F(y))`` with its numbers."""

    function: object
    th: np.ndarray           #: the parameters, then the signals frozen at ``time_s`` (constant pieces)
    e: np.ndarray            #: the external inputs of one tick (constant: ages of the packets, no noise)
    y0: np.ndarray           #: the loop's state at tick 0 (plant then controller)
    labels: tuple
    ports: object = None     #: ``(th, e, y) → (P, ∂P/∂y, ∂F/∂a, ∂P/∂a)`` (``tick_map(ports=True)``; else None)
    amplitude_slots: np.ndarray = None   #: where in ``th`` the amplitudes of f_h^r then f_e^r are (2 r entries)
    frequency_slots: np.ndarray = None   #: their ω
    phase_slots: np.ndarray = None       #: their φ


def _frozen_signals(pl, time_s: float) -> list:
    """Per signal (f_h^r, f_e^r, d_m, d_s), its slot values for a constant piece holding its value at ``time_s``."""
    from bilateral.models.signals import piecewise_value
    from bilateral.sim.kernels import SIGNALS
    out = []
    for s in SIGNALS:
        starts, off, amp, om, ph = getattr(pl, s)
        v = np.asarray(piecewise_value(starts, off, amp, om, ph, time_s, time_s), dtype=float)
        out.append(np.concatenate([v, np.zeros(3 * v.size)]))
    return out


def state_labels(system, controller) -> tuple:
    """A name for every state of the loop: the robots' joints and speeds, then the controller's parts."""
    names = []
    for tag, n in (("m", system.master.n), ("s", system.slave.n)):
        names += [f"q_{tag}[{i}]" for i in range(n)] + [f"qd_{tag}[{i}]" for i in range(n)]
    layout = controller_layout(controller)
    if layout is None:
        names += [f"controller[{i}]" for i in range(int(controller.state_size))]
    else:
        for part, size in layout:
            names += [f"{part}[{i}]" if size > 1 else part for i in range(size)]
    return tuple(names)


def controller_layout(controller):
    """``(name, size)`` of the parts of a wrapped controller's state (None: a bare law's state)."""
    from bilateral.control.realistic import RealisticController
    from bilateral.control.realistic import state_layout as realistic_layout
    from bilateral.control.sitelocal import SiteLocalController
    from bilateral.control.sitelocal import state_layout as sitelocal_layout
    if isinstance(controller, RealisticController):
        return realistic_layout(controller.params)
    if isinstance(controller, SiteLocalController):
        return sitelocal_layout(controller.params)
    return None


#: the parts of a wrapper's state that hold a channel's packets in flight, per wrapper kind
_REGISTER_PARTS = {"realistic": {"measurements": "hist", "commands": "cmd"},
                   "sitelocal": {"measurements": "sent_s", "commands": "sent_m"}}


def registers_of(system, controller) -> tuple:
    """The :class:`Register` of each channel whose packets the controller's state holds (none without a network)."""
    from bilateral.control.realistic import RealisticController
    from bilateral.control.sitelocal import SiteLocalController
    kind = "realistic" if isinstance(controller, RealisticController) else \
        "sitelocal" if isinstance(controller, SiteLocalController) else None
    if kind is None:
        return ()
    o = 2 * (system.master.n + system.slave.n)
    offsets = {}
    for part, size in controller_layout(controller):
        offsets[part] = (o, size)
        o += size
    out = []
    for channel, part in _REGISTER_PARTS[kind].items():
        off, size = offsets[part]
        if size:
            out.append(Register(channel, off, size))
    return tuple(out)


#: traced ticks of this process by their structure (a sweep of a gain or a stiffness traces once); the oldest
#: is dropped past MAX_TRACES
_TRACES: dict = {}
MAX_TRACES = 64


def tick_map(system, controller, options, *, time_s: float = 0.0, ports: bool = False) -> TickMap:
    """Trace one tick of ``controller`` on ``system`` in sampled mode (``options``: rate, integrator, largest
    step) into a CasADi function of the loop's state (module docstring).

    ``ports``: also the port variables at the tick, ``P = [f_h, f_e, ẋ_m, ẋ_s]`` (the contact forces (3) and the
    end-effector velocities ``J q̇``), and the derivatives of F and P by the amplitudes ``a`` of f_h^r and f_e^r
    (the sinusoid ``a sin(ω t + φ)`` the signal slots of ``th`` carry): the inputs of the two-port
    (:mod:`bilateral.analysis.transparency`)."""
    from bilateral.sim import kernels, loop
    from bilateral.sim.engine import _NotTraceable, build_plant, tableaus_of
    from bilateral.sim.integrators import rk_step
    from bilateral.sim.trace import TracingError, expression, flat, require_casadi, symbols
    try:
        ca = require_casadi()
    except TracingError:
        raise LinearisationError('the analysis needs CasADi (pip install "bilateral[analysis]")') from None
    if options.mode != "sampled":
        raise LinearisationError('the analysis linearises the sampled loop (simulation.mode = "sampled")')
    try:
        pl_t = build_plant(system, options, controller, traceable=True)
    except _NotTraceable as err:
        raise LinearisationError(f"cannot linearise: the {err}") from None
    pl = build_plant(system, options, controller)
    lp = controller.params
    th_par, structure = kernels.parameters_and_structure(lp, pl_t)
    T = 1.0 / options.rate_hz
    p = getattr(controller, "params", None)
    kept = max([int(getattr(p, k, 0) or 0) for k in ("history", "command_history", "hist_m", "hist_s")] + [0])
    rows = kept + 3                             # past the longest delay: each channel delivers a packet per tick
    E = controller.external_inputs(rows) if getattr(controller, "discrete", False) else np.zeros((rows, 0))
    e_now = np.array(E[-1], dtype=float)        # constant ages: every channel delivers at its delay
    if e_now.size:                              # no noise in a linearisation
        e_now = _without_noise(controller, e_now)
    y = np.concatenate([system.q_m0, system.qd_m0, system.q_s0, system.qd_s0])
    n_plant = y.size
    tm, ts, meas = loop.measure(pl, time_s, time_s, y, e_now)
    cm, cs = loop.controller_terms(pl, meas, tm, ts)
    y0 = np.concatenate([y, np.asarray(controller.init(meas, cm, cs), dtype=float)])
    th_num = np.concatenate([th_par] + _frozen_signals(pl, time_s))
    steps = max(1, int(math.ceil(T / options.max_step_s - 1e-9)))    # as loop.integrate splits a tick
    fixed = tableaus_of(options)[0]
    key = (structure, T, steps, fixed.name, float(time_s), e_now.size, y0.size, bool(ports))
    if key in _TRACES:                           # the same code: only the numbers of th differ (a gain, a mass, k_e)
        fn, slots = _TRACES[key]
        return TickMap(fn, th_num, e_now, y0, state_labels(system, controller), **slots)
    try:
        th, lp_s, pl_s = kernels._symbolic_plant(lp, pl_t, th_par.size)
        e_sym, e_s = symbols("e", e_now.size)
        y_sym, y_s = symbols("y", y0.size)
        row, cdot, tau_m, tau_s, J_m, J_s = loop.row_values(lp_s, pl_s, time_s, time_s, y_s, e_s)
        # the plant under the held torques: loop.fixed_step's steps, with the plant's derivative traced once as a
        # function and called per stage (a 3-DOF chain traced per stage costs seconds)
        tq_m, tq_m_s = symbols("tau_m", system.master.n)
        tq_s, tq_s_s = symbols("tau_s", system.slave.n)
        yp, yp_s = symbols("y_plant", n_plant)
        ts_sym, ts_s = symbols("t", 1)
        rate = ca.Function("plant_rate", [th, e_sym, ts_sym, yp, tq_m, tq_s], [expression(flat((loop.derivative(
            lp_s, pl_s, ts_s[0], time_s, yp_s, e_s, n_plant, False, tq_m_s, tq_s_s),)))])
        held = (expression(tau_m), expression(tau_s))

        def f(t, x):
            return rate(th, e_sym, t, x, *held)
        y_p = y_sym[:n_plant]
        for i in range(steps):
            y_p = rk_step(fixed, f, time_s + i * T / steps, T / steps, y_p)[0]
        c_next = cdot if getattr(controller, "discrete", False) else y_s[n_plant:] + T * cdot
        out = ca.vertcat(y_p, expression(flat((c_next,))))
    except TracingError as err:
        raise LinearisationError(f"cannot linearise the {controller.name} controller: {err}") from None
    fn = ca.Function("tick_linearised", [th, e_sym, y_sym], [ca.jacobian(out, y_sym), out], ["th", "e", "y"],
                     ["A", "F"])
    slots = {}
    if ports:
        r, n_m = system.master.r, system.master.n
        o = n_plant + 2 * r                                      # row: plant state, x_m, x_s, f_h, f_e, ...
        f_h, f_e = row[o:o + r], row[o + r:o + 2 * r]
        v_m = mv(J_m, y_s[n_m:2 * n_m])
        v_s = mv(J_s, y_s[2 * n_m + system.slave.n:n_plant])
        P = expression(flat((f_h, f_e, v_m, v_s)))
        k0 = th_par.size                                         # the slots of f_h^r, then of f_e^r: [offset|a|ω|φ]
        amp = np.concatenate([k0 + r + np.arange(r), k0 + 5 * r + np.arange(r)])
        a_sym = ca.vertcat(*[th[int(i)] for i in amp])
        slots = {"ports": ca.Function("tick_ports", [th, e_sym, y_sym],
                                      [P, ca.jacobian(P, y_sym), ca.jacobian(out, a_sym), ca.jacobian(P, a_sym)]),
                 "amplitude_slots": amp, "frequency_slots": amp + r, "phase_slots": amp + 2 * r}
    if len(_TRACES) >= MAX_TRACES:
        _TRACES.pop(next(iter(_TRACES)))
    _TRACES[key] = (fn, slots)
    return TickMap(fn, th_num, e_now, y0, state_labels(system, controller), **slots)


def _without_noise(controller, e: np.ndarray) -> np.ndarray:
    """The external inputs with the force-noise samples zeroed (the packets' ages kept)."""
    from bilateral.control import realistic, sitelocal
    from bilateral.models.chain import join, split
    mod = realistic if isinstance(controller, realistic.RealisticController) else sitelocal
    layout = mod.input_layout(controller.params)
    parts = split(np.array(e, dtype=float), layout)
    for k in ("noise_h", "noise_e"):
        parts[k] = np.zeros_like(parts[k])
    return np.asarray(join(parts, layout), dtype=float)


def evaluate(tm: TickMap, y: np.ndarray):
    """``(A, F(y))`` of the traced tick at the loop state ``y``."""
    A, F = tm.function(tm.th, tm.e, y)
    return np.array(A, dtype=float), np.array(F, dtype=float).ravel()


def equilibrium(tm: TickMap, y0: np.ndarray, notify: Callable | None = None):
    """A fixed point of the tick (``F(Y) = Y``) near ``y0`` by Newton's method (least squares: the states that
    only accumulate make ``A − I`` singular); ``(Y, residual)``, or ``(None, residual)`` when it fails.

    Newton's steps are taken whole while they keep the tick finite and the residual within NEWTON_GROWTH of
    what it was (a non-smooth law's residual may grow on the way: the TDPA's switch); should that not converge,
    a second search halves every step until the residual falls (a law whose full steps run away: a workspace
    wall on the way)."""
    y, res = _newton(tm, y0, NEWTON_GROWTH)
    if y is None:
        y, res2 = _newton(tm, y0, 1.0)
        res = res2 if y is not None else min(res, res2)
    return y, res


def _newton(tm: TickMap, y0: np.ndarray, growth: float):
    y = np.array(y0, dtype=float)
    res = math.inf
    for _ in range(NEWTON_ITERATIONS):
        A, F = evaluate(tm, y)
        r = F - y
        res = float(np.abs(r).max()) if r.size else 0.0
        if not np.isfinite(res):
            return None, res
        if res <= NEWTON_TOLERANCE * (1.0 + float(np.abs(y).max())):
            return y, res
        if not np.all(np.isfinite(A)):
            return None, res
        try:
            step = np.linalg.lstsq(A - np.eye(y.size), -r, rcond=None)[0]
        except np.linalg.LinAlgError:
            return None, res
        lam = 1.0
        for _ in range(NEWTON_HALVINGS):
            y_try = y + lam * step
            r_try = np.array(tm.function(tm.th, tm.e, y_try)[1], dtype=float).ravel() - y_try
            bound = growth * max(res, 1.0) if growth > 1.0 else res
            if np.all(np.isfinite(r_try)) and np.abs(r_try).max() < bound:
                break
            lam *= 0.5
        else:
            return None, res
        y = y_try
    return None, res


def linearise(system, controller, options, *, at: str = "equilibrium", time_s: float = 0.0,
              notify: Callable | None = None, ports: bool = False) -> LinearLoop:
    """The :class:`LinearLoop` of ``controller`` on ``system`` at the state of tick 0 (``at="initial"``) or at
    the equilibrium next to it with the signals frozen at ``time_s`` (``at="equilibrium"``; when Newton's
    method does not find one the initial state is used and a note says so)."""
    if at not in ("equilibrium", "initial"):
        raise ValueError(f'at must be "equilibrium" or "initial" (got {at!r})')
    tm = tick_map(system, controller, options, time_s=time_s, ports=ports)
    notes = []
    start = tm.y0
    from bilateral.control.sitelocal import SiteLocalController, energy_reserve
    if isinstance(controller, SiteLocalController) and controller.params.inner.channel.tdpa:
        n_plant = 2 * (system.master.n + system.slave.n)     # the TDPA off its threshold (energy_reserve)
        start = np.concatenate([tm.y0[:n_plant], energy_reserve(controller.params, tm.y0[n_plant:], TDPA_RESERVE_J)])
    point, used = start, "initial"
    if at == "equilibrium":
        y_eq, res = equilibrium(tm, start, notify)
        if y_eq is None:
            notes.append(f"no equilibrium found from the initial state (Newton's residual {res:.3g}): "
                         "linearised at the initial state")
        else:
            point, used = y_eq, "equilibrium"
    A, F = evaluate(tm, point)
    if not np.all(np.isfinite(A)):
        raise LinearisationError(f"the Jacobian of the {controller.name} controller's tick is not finite at the "
                                 f"{used} state")
    regs = registers_of(system, controller)
    return LinearLoop(A, tm.labels, regs, point, float(np.abs(F - point).max()), float(options.rate_hz),
                      float(time_s), used, 1 if isinstance(controller, SiteLocalController) else 0, tuple(notes), tm)


__all__ = ["LinearLoop", "LinearisationError", "Register", "TickMap", "expand", "expand_io", "feeding_states", "linearise",
           "loop_radius", "registers_of", "spectral_radius", "state_labels", "tick_map", "evaluate", "equilibrium"]
