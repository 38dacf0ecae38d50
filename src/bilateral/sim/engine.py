"""``simulate``: one run of a controller on a system, on the engine that suits it.

Engines (``simulate(..., engine=...)``; ``result.metadata["engine"]`` says which
ran and ``metadata["engine_reason"]`` why):

``generated``
    kernels traced from the equation functions (:mod:`bilateral.sim.trace`),
    written as C by CasADi and compiled by the system's C compiler, run by the
    simulation loop compiled with numba (:mod:`bilateral.sim.native`). Needs the
    ``fast`` extra (casadi, numba) and a C compiler. The fastest; the first run
    of a structure compiles its kernels (about 1 s for the paper's arms, 10-20 s
    for a 3-DOF URDF pair), the loop compiles once per version of the package (about 13 s).
``casadi``
    the same kernels on CasADi's virtual machine, run by the loop as plain
    Python: no compiler needed, nothing to wait for.
``python``
    the reference path: the loop and the equation functions as written, numpy.
``auto``
    ``generated`` where it can run, else ``casadi``, else ``python``; every
    step down prints one warning line with the reason. An engine named
    explicitly never falls back: it raises :class:`EngineError` instead.
"""

from __future__ import annotations

import importlib.util
import time
import warnings
from typing import NamedTuple

import numpy as np

from bilateral._version import __version__
from bilateral.control.base import has_law
from bilateral.control.realistic import READING_SIGNALS
from bilateral.models.system import TeleoperationSystem
from bilateral.sim import loop
from bilateral.sim.loop import EvaluateAdapter, Info, LoopOptions, LoopPlant, Plant, loop_work, measure, work_views
from bilateral.sim.options import SimulationError, SimulationOptions, StopCode, stop_message
from bilateral.sim.result import Result, RunStatus

ENGINES = ("auto", "generated", "casadi", "python")


class EngineError(ValueError):
    """An engine asked for by name cannot run this system; the message says why."""


class EngineWarning(UserWarning):
    """``engine="auto"`` could not use the fastest engine; the message says why and which ran instead."""


# -- building the loop's inputs --------------------------------------------------------

def signal_layout(system, controller) -> dict:
    """Row layout of ``run_rows``: signal name → number of columns, in order."""
    m, s = system.master, system.slave
    sizes = {"q_m": m.n, "qd_m": m.n, "q_s": s.n, "qd_s": s.n, "x_m": m.r, "x_s": s.r, "f_h": m.r,
             "f_e": s.r, "tau_m": m.n, "tau_s": s.n, "e_P": m.r, "e_F": m.r, "d_m": m.n, "d_s": s.n}
    sizes.update(zip(controller.signal_names, controller.signal_sizes))
    if exact_readings(controller):            # the readings are the true state (row_values repeats it)
        sizes.update(zip(READING_SIGNALS, (m.n, m.n, m.r, s.n, s.n, s.r)))
    sizes.update(sv_min_m=1, sv_min_s=1)      # appended by run_rows after row_values
    return sizes


def exact_readings(controller) -> bool:
    """True when the controller reads the true state (it logs no readings of its own)."""
    return READING_SIGNALS[0] not in controller.signal_names


def _own_models(system, controller):
    """The controller's robot models where they are not the plant's (model mismatch), else None."""
    cm = getattr(controller, "master", system.master)
    cs = getattr(controller, "slave", system.slave)
    return (None if cm is system.master else cm), (None if cs is system.slave else cs)


def build_plant(system: TeleoperationSystem, options: SimulationOptions, controller=None, *,
                traceable: bool = False) -> Plant:
    """The plant tuple of the loop: robot objects (reference path) or their traceable models (kernels)."""
    m, s = system.master, system.slave
    op, env = system.operator, system.environment
    breaks = np.array([b for b in system.breakpoints if 0 < b < options.duration_s], dtype=float)
    ctl_m, ctl_s = _own_models(system, controller) if controller is not None else (None, None)
    if traceable:
        m, s = _traceable(m, "master"), _traceable(s, "slave")
        ctl_m = None if ctl_m is None else _traceable(ctl_m, "the controller's master")
        ctl_s = None if ctl_s is None else _traceable(ctl_s, "the controller's slave")
    return Plant(m, s, system.master.n, system.slave.n, system.master.r, op.damping_Ns_m, op.stiffness_N_m,
                 system.anchor_h, env.damping_Ns_m, env.stiffness_N_m, system.anchor_e, system.sigma, system.alpha,
                 system.beta, op.exogenous_force.arrays, env.exogenous_force.arrays,
                 system.disturbance_master.arrays, system.disturbance_slave.arrays, breaks,
                 options.exogenous_force_rate == "analytic", ctl_m, ctl_s, system.friction_master,
                 system.friction_slave, controller is None or exact_readings(controller))


class _NotTraceable(Exception):
    pass


class _Done(Exception):
    """The stepped plant's loop has written its rows."""


def _traceable(robot, side):
    fn = getattr(robot, "traceable_model", None)
    if fn is None:
        raise _NotTraceable(f"{side} robot ({type(robot).__name__}) has no traceable model")
    return fn()


def tableaus_of(options: SimulationOptions):
    """The run's fixed-step tableau and embedded pair (:mod:`bilateral.sim.integrators`).

    ``integrator`` names either kind: a fixed-step method is used for every
    step (continuous mode, and the plant between ticks in sampled mode) with
    Dormand-Prince 5(4) as the (unused) pair; an embedded pair runs continuous
    mode with error control, RK4 stepping the plant between ticks in sampled mode.
    """
    from bilateral.sim.integrators import INTEGRATORS
    tab = INTEGRATORS[options.integrator]
    return (INTEGRATORS["rk4"], tab) if tab.adaptive else (tab, INTEGRATORS["dopri5"])


def loop_options(options: SimulationOptions, discrete: bool = False) -> LoopOptions:
    adaptive = tableaus_of(options)[1]
    return LoopOptions(options.mode == "sampled", float(options.row_rate), options.row_count,
                       float(options.max_step_s), float(options.min_singular_value),
                       float(options.max_joint_speed_rad_s),
                       options.mode != "sampled" and adaptive.name == options.integrator,
                       float(options.rtol), float(options.atol), float(options.duration_s),
                       adaptive.stages, np.array(adaptive.dense, dtype=float), bool(adaptive.fsal),
                       -1.0 / (adaptive.order + 1), float(options.max_steps), bool(discrete))


def loop_is_adaptive(options: SimulationOptions) -> bool:
    from bilateral.sim.integrators import INTEGRATORS
    return INTEGRATORS[options.integrator].adaptive


def reference_params(system, controller):
    """What ``call_law`` takes for ``controller`` on the reference path: its parameters, or an adapter."""
    if has_law(getattr(controller, "params", None)):
        return controller.params
    return EvaluateAdapter(controller.evaluate)


def loop_plant(pl: Plant, n_par: int) -> LoopPlant:
    """The plant as the kernels' loop takes it (sizes, switching times, signal pieces; writable copies)."""
    from bilateral.sim.kernels import SIGNALS, signal_tables
    starts = tuple(np.array(getattr(pl, s)[0], dtype=float) for s in SIGNALS)
    return LoopPlant(pl.n_m, pl.n_s, pl.r, np.array(pl.breaks, dtype=float), starts, signal_tables(pl), n_par)


# -- choosing the engine ---------------------------------------------------------------------

class EngineChoice(NamedTuple):
    name: str
    reason: str


def _missing_for(engine: str) -> str | None:
    """Why ``engine`` cannot run on this installation (None: it can)."""
    if engine == "python":
        return None
    if not _have("casadi"):
        return 'CasADi is not installed (pip install "bilateral[fast]")'
    if engine == "generated":
        from bilateral.sim.kernels import c_compiler
        if not _have("numba"):
            return 'numba is not installed (pip install "bilateral[fast]")'
        if c_compiler() is None:
            return "no C compiler found (set CC, or install gcc or clang)"
    return None


_FOUND: dict = {}


def _have(module: str) -> bool:
    if module not in _FOUND:
        _FOUND[module] = importlib.util.find_spec(module) is not None
    return _FOUND[module]


def _structural_obstacle(system, controller) -> str | None:
    """Why the kernels cannot be traced for this system and controller (None: they can be tried)."""
    if not has_law(getattr(controller, "params", None)):
        return f"the controller {getattr(controller, 'name', type(controller).__name__)!r} has no registered law"
    ctl_m, ctl_s = _own_models(system, controller)
    for robot, side in ((system.master, "master"), (system.slave, "slave"), (ctl_m, "controller's master"),
                        (ctl_s, "controller's slave")):
        if robot is not None and not hasattr(robot, "traceable_model"):
            return f"the {side} robot ({type(robot).__name__}) has no traceable model"
    return None


def choose_engine(system, controller, engine: str) -> EngineChoice:
    """The engine to run and why (see the module docstring); raises :class:`EngineError` for a named one that cannot."""
    if engine not in ENGINES:
        raise EngineError(f"engine must be one of {', '.join(ENGINES)} (got {engine!r})")
    if engine == "python":
        return EngineChoice("python", "asked for")
    obstacle = _structural_obstacle(system, controller)
    if engine != "auto":
        why = obstacle or _missing_for(engine)
        if why:
            raise EngineError(f"the {engine} engine cannot run this system: {why}")
        return EngineChoice(engine, "asked for")
    if obstacle:
        return _fall_back("python", obstacle)
    slow = getattr(controller, "prefers_python", None)
    if slow:                                       # a choice for speed, not a fault: no warning
        return EngineChoice("python", slow)
    why = _missing_for("generated")
    if why is None:
        return EngineChoice("generated", "fastest available")
    if _missing_for("casadi") is None:
        return _fall_back("casadi", why)
    return _fall_back("python", why)


def _fall_back(name: str, why: str) -> EngineChoice:
    warnings.warn(f"{why}: running on the {name} engine", EngineWarning, stacklevel=3)
    return EngineChoice(name, why)


# -- the kernel evaluators ----------------------------------------------------------------

class VirtualMachineKernels:
    """The kernels on CasADi's virtual machine, for the loop run as Python (the ``casadi`` engine)."""

    def __init__(self, functions):
        self.f = functions
        self.cur = loop.piece_cursor()

    def _call(self, name, *args):
        return np.asarray(self.f[name](*args)).reshape(-1)

    def row(self, lp, pl, t, y, e, out):
        loop.select_pieces(self.cur, lp, pl, t)
        v = self._call("row", lp, e, t, y)
        out[:v.size] = v

    def step(self, lp, pl, t, tp, h, y, e, closed, tau_m, tau_s, out):
        loop.select_pieces(self.cur, lp, pl, tp)
        if closed:
            out[:] = self._call("step_closed", lp, e, t, h, y)
        else:
            out[:] = self._call("step_open", lp, e, t, h, y, tau_m, tau_s)

    def derivative(self, lp, pl, t, tp, y, e, out):
        loop.select_pieces(self.cur, lp, pl, tp)
        out[:] = self._call("closed", lp, e, t, y)

    def adaptive(self, lp, pl, t, tp, h, y, e, k1, out):
        loop.select_pieces(self.cur, lp, pl, tp)
        out[:] = self._call("adaptive", lp, e, t, h, y, k1)

    def tick(self, lp, pl, t, tp, h, y, e, out):
        loop.select_pieces(self.cur, lp, pl, t)
        v = self._call("tick", lp, e, t, h, y)
        out[:v.size] = v


def _prepare_kernels(name, system, controller, options, state_size, n_ext, notify):
    """``(run, ev, lp, pl)`` for the ``generated`` or ``casadi`` engine."""
    from bilateral.sim import kernels
    pl_t = build_plant(system, options, controller, traceable=True)
    lp = controller.params
    label = f"the {controller.name} kernels ({system.master.n}/{system.slave.n} DOF)"
    tableaus = tableaus_of(options)
    names = kernels.loop_kernels(options.mode == "sampled", loop_is_adaptive(options))
    ks = kernels.kernel_set(lp, pl_t, state_size, n_ext, names=names, compiled=name == "generated", label=label,
                            notify=notify, fixed=tableaus[0], adaptive=tableaus[1])
    th = np.concatenate([ks.th_par, np.zeros(ks.n_th - ks.n_par)])
    lpl = loop_plant(pl_t, ks.n_par)
    if name == "casadi":
        return loop.run_rows, VirtualMachineKernels(ks.functions), th, lpl
    from bilateral.sim import native
    a = ks.addresses(names)          # the loop never calls the others (loop_kernels): their address is 0
    ev = native.NativeKernels(*(a.get(n, 0) for n in native.NativeKernels._fields[:6]),
                              np.zeros(max(ks.work(names), 1)), loop.piece_cursor(), np.zeros(1), np.zeros(1))
    if not native.loop_compiled() and notify:
        notify("compiling the simulation loop (once per version of the package, about 13 s on a 2-core machine) ...")
    return native.run_rows_marked, ev, th, lpl


# -- the run ---------------------------------------------------------------------------------

def simulate(system: TeleoperationSystem, controller, options: SimulationOptions = SimulationOptions(), *,
             scenario: dict | None = None, progress=None, engine: str = "auto", external_inputs=None,
             notify=None, plant_settings=None) -> Result:
    """Simulate ``controller`` on ``system``; see :mod:`bilateral.sim.loop` for the two modes.

    The plant is ``options.plant`` (:mod:`bilateral.sim.plants`): the project's
    equations, integrated inside the loop, or MuJoCo, stepped between the ticks
    of sampled mode (:mod:`bilateral.sim.plants.stepped`; ``plant_settings``: its
    :class:`~bilateral.sim.plants.mujoco.MujocoSettings`, default the table's
    defaults); ``result.metadata["plant"]`` says which ran. A plant that cannot
    run here raises :class:`~bilateral.sim.plants.PlantError` (one line).

    ``engine``: ``"auto"``, ``"generated"``, ``"casadi"`` or ``"python"`` (module
    docstring). ``external_inputs``: an array (rows, k) whose row k the
    controller sees as ``Measurement.ext`` at row k and until the next row
    (noise samples, remote measurements, a device's readings); not with
    an adaptive integrator, whose steps span rows. ``progress``, if given, is
    called with the completed fraction (0..1) now and then; ``notify`` with a
    line of text when kernels or the loop are compiled (default: standard
    error). A run that stops early returns a :class:`Result` whose
    ``metadata["status"]`` is ``"stopped"`` and whose ``metadata["stop_reason"]``
    says when and why.
    """
    from bilateral.sim.plants import require_plant
    from bilateral.sim.trace import TracingError
    require_plant(options.plant)
    stepped = options.plant != "project"
    if stepped and engine not in ("auto", "python"):
        raise EngineError(f"the {engine} engine cannot run this system: on the {options.plant} plant the law runs on "
                          "the python engine (the plant steps itself between the ticks)")
    choice = EngineChoice("python", f"the {options.plant} plant steps itself") if stepped else \
        choose_engine(system, controller, engine)
    wall0 = time.perf_counter()
    layout = signal_layout(system, controller)
    width = sum(layout.values())
    rows = options.row_count
    discrete = bool(getattr(controller, "discrete", False))
    if discrete:
        if options.mode != "sampled":
            why = getattr(controller, "sampled_only", "with sensors, actuators or a network")
            raise SimulationError(f"the {controller.name} controller {why} runs in sampled mode only "
                                  '(simulation.mode = "sampled")')
        if controller.rate_hz != options.rate_hz:
            raise SimulationError(f"the controller runs at {controller.rate_hz:g} Hz but simulation.rate_hz is "
                                  f"{options.rate_hz:g} Hz")
        if external_inputs is None:
            external_inputs = controller.external_inputs(rows)
    E = _external_inputs(external_inputs, rows, options)
    if notify is None:
        from bilateral.sim.kernels import notify_stderr as notify
    try:
        T = np.empty(rows)              # only the rows written (info[Info.ROWS]) are returned
        D = np.empty((rows, width))
    except MemoryError:
        raise SimulationError(f"a run of {rows:,} rows × {width + 1} columns needs {rows * (width + 1) * 8 / 1e9:.3g} GB, "
                              "more memory than this machine gives; lower the duration or the rate of the rows "
                              "(simulation.output_rate_hz, or rate_hz in sampled mode)") from None
    info = np.zeros(8)
    y = np.concatenate([system.q_m0, system.qd_m0, system.q_s0, system.qd_s0])
    opt = loop_options(options, discrete)
    status, reason, t_stop = RunStatus.COMPLETED, None, None
    used = choice
    with np.errstate(all="ignore"):
        try:
            pl = build_plant(system, options, controller)
            if stepped:
                from bilateral.models.robots.base import model_terms
                from bilateral.sim.plants.stepped import run_stepped, stepped_measurement, stepped_plants
                plants = stepped_plants(system, options, plant_settings)
                y, meas = stepped_measurement(plants, 0.0, pl.force_rate, E[0])
                tm, ts = model_terms(pl.model_m, meas.q_m, meas.qd_m), model_terms(pl.model_s, meas.q_s, meas.qd_s)
            else:
                tm, ts, meas = measure(pl, 0.0, 0.0, y, E[0])
            cm, cs = loop.controller_terms(pl, meas, tm, ts)
            y = np.concatenate([y, np.asarray(controller.init(meas, cm, cs), dtype=float)])
            run, lp = loop.run_rows, reference_params(system, controller)
            if stepped:
                run_stepped(lp, pl, opt, plants, y[2 * (system.master.n + system.slave.n):], T, D, E, info,
                            pl.force_rate, progress)
                raise _Done
            ev = loop.ReferenceSteps(*tableaus_of(options))
            state_size = y.size - 2 * (system.master.n + system.slave.n)
            if choice.name != "python":
                try:
                    run, ev, lp, pl = _prepare_kernels(choice.name, system, controller, options, state_size,
                                                       E.shape[1], notify)
                except (TracingError, _NotTraceable) as err:
                    if engine != "auto":
                        raise EngineError(f"the {choice.name} engine cannot run this system: {err}") from None
                    used = _fall_back("python", f"the kernels cannot be traced ({err})")
                except (RuntimeError, ImportError) as err:  # no compiler, a compiler error, a broken extra
                    from bilateral.sim.kernels import KernelError
                    if not isinstance(err, (KernelError, ImportError)):
                        raise
                    if engine != "auto":
                        raise EngineError(f"the {choice.name} engine cannot run this system: {err}") from None
                    step_down = "casadi" if choice.name == "generated" and isinstance(err, KernelError) else "python"
                    used = _fall_back(step_down, str(err))
                    if used.name == "casadi":
                        run, ev, lp, pl = _prepare_kernels("casadi", system, controller, options, state_size,
                                                           E.shape[1], notify)
            work = loop_work(pl, y.size, width, opt.stages)   # adaptive: no step yet, the state at t = 0
            work[2] = min(options.max_step_s, 1.0 / options.row_rate)
            _, y_b, _, y_loop, *_ = work_views(work, y.size, opt.stages, pl.r)
            y_b[:] = y                                        # the adaptive pair's state at t = 0
            y_loop[:] = y                                     # the loop's state
            chunk = max(1, rows // 20) if progress is not None else rows
            k = 0
            while k < rows and info[Info.CODE] == 0:
                k1 = min(rows, k + chunk)
                run(ev, lp, pl, opt, y.size, k, k1, T, D, E, info, work)
                k = k1
                if progress is not None:
                    progress(k / rows)
        except _Done:
            pass
        except np.linalg.LinAlgError as err:
            k_done = int(info[Info.ROWS])
            t_now = T[k_done - 1] if k_done else 0.0
            info[Info.CODE] = float(StopCode.LINALG)
            status, reason, t_stop = RunStatus.STOPPED, f"t ≈ {t_now:.4f} s: singular matrix ({err})", t_now
    code = int(info[Info.CODE])
    if code > 0:
        t_stop = float(info[Info.TIME])
        msg = stop_message(code, int(info[Info.ROBOT]), float(info[Info.VALUE]), options)
        if options.mode != "sampled" and code in (StopCode.RUNAWAY, StopCode.NON_FINITE):
            msg += f" (if the loop should be stable, a smaller max_step_s than {options.max_step_s:g} s may help)"
        status, reason = RunStatus.STOPPED, f"t = {t_stop:.4f} s: {msg}"
    k_done = int(info[Info.ROWS])
    signals, col = {}, 0
    for name, size in layout.items():
        signals[name] = D[:k_done, col:col + size]     # views of one fresh array: no copies
        col += size
    meta = {"controller": controller.name, "mode": options.mode, "status": status, "stop_reason": reason,
            "stop_code": StopCode(code).name if code in StopCode._value2member_map_ else str(code),
            "stop_time_s": t_stop, "max_step_s": options.max_step_s,
            "rate_hz": options.rate_hz if options.mode == "sampled" else None,
            "output_rate_hz": None if options.mode == "sampled" else options.output_rate_hz,
            "options": vars(options).copy(),      # scalar fields: what asdict gives, 10x faster
            "engine": used.name, "engine_reason": used.reason, "plant": options.plant, "version": __version__,
            "wall_time_s": time.perf_counter() - wall0}
    return Result(T[:k_done], signals, scenario, meta)


def _external_inputs(external_inputs, rows: int, options: SimulationOptions) -> np.ndarray:
    if external_inputs is None:
        return np.zeros((rows, 0))
    E = np.ascontiguousarray(np.asarray(external_inputs, dtype=float))
    if E.ndim != 2 or E.shape[0] != rows:
        raise ValueError(f"external_inputs must have one row per output row: shape ({rows}, k) "
                         f"(got {np.shape(external_inputs)})")
    if E.shape[1] and options.mode != "sampled" and loop_is_adaptive(options):
        raise ValueError("external_inputs need a fixed-step integrator or sampled mode (adaptive steps span rows)")
    if not np.all(np.isfinite(E)):
        raise ValueError("external_inputs must be finite")
    return E
