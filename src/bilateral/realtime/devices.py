"""The device layer of a site: what a loop reads from and writes to, whatever is behind it.

A **device** (:class:`Device`) is one robot as its site's loop sees it::

    read()     -> Reading(time_s, q, qd, force, force_rate)   the sensors, now
    write(tau) -> the torque actually applied (limits enforced here, whatever was asked)
    enable() / disable()                                       motors on / off (off: zero torque)
    limits                                                     DeviceLimits: torque per joint, N·m

Implementations:

:class:`SimulatedRobot`
    the project's plant of one robot (eq. (1) with its contact (3), disturbance
    and friction) integrated up to the time of each ``read`` under the torque
    last written (zero-order hold), with the scenario's sensor and actuator
    models (:mod:`bilateral.models.sensors`, :mod:`bilateral.models.actuators`).
    On the master the contact is the simulated operator, eq. (3) with its
    ``f_h^r`` profile; on the slave, the environment.
:class:`~bilateral.realtime.mujoco_device.MujocoRobot`
    MuJoCo physics (extra ``bilateral[mujoco]``).
:class:`HapticDeviceSkeleton`
    the methods a real device must fill in (for example through a vendor's SDK).

The integration of :class:`SimulatedRobot` is the simulator's, step for step
(the same RK4 steps of at most ``max_step_s``, split at every switching time),
so that a lock-step run of two sites reproduces a sampled simulation.
"""

from __future__ import annotations

import math
from collections import deque
from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np

from bilateral.models.actuators import Actuator, JointFriction, friction_torque
from bilateral.models.interaction import contact_force
from bilateral.models.noise import standard_normal
from bilateral.models.ops import mv
from bilateral.models.robots.base import model_terms
from bilateral.models.sensors import Sensors, filter_factor, lowpass_step, quantise, velocity_step
from bilateral.models.signals import Piecewise, piece_index
from bilateral.models.system import TeleoperationSystem, joint_acceleration
from bilateral.sim.integrators import INTEGRATORS, rk_step
from bilateral.sim.kernels import TracedKernel

#: noise stream of the simulated force sensors (:mod:`bilateral.models.noise`), per site
FORCE_STREAMS = {"master": 11, "slave": 12}


class DeviceError(ValueError):
    """A device cannot be built or used as asked (the message says why)."""


class Reading(NamedTuple):
    """One read of a device's sensors."""

    time_s: float             #: when it was taken (the site's clock, s)
    q: np.ndarray             #: joint angles, rad
    qd: np.ndarray            #: joint speeds (or their estimate), rad/s
    force: np.ndarray         #: measured contact force at the end effector, N (r): f_h on the master, f_e on the slave
    force_rate: np.ndarray | None = None   #: d/dt f^r where the device knows it (a simulation); None: unknown


class DeviceLimits(NamedTuple):
    """What a device guarantees never to exceed."""

    torque_Nm: np.ndarray     #: per joint (inf: unlimited)


@runtime_checkable
class Device(Protocol):
    """One robot as a site's loop sees it (module docstring)."""

    n: int
    r: int
    limits: DeviceLimits

    def read(self) -> Reading: ...

    def write(self, tau: np.ndarray) -> np.ndarray: ...

    def enable(self) -> None: ...

    def disable(self) -> None: ...


def clip_torque(tau: np.ndarray, limits: DeviceLimits) -> np.ndarray:
    """``τ`` within ``±limits.torque_Nm``; a non-finite request becomes zero torque on that joint."""
    lim = limits.torque_Nm
    out = [0.0 if not math.isfinite(x) else (lim[i] if x > lim[i] else (-lim[i] if x < -lim[i] else x))
           for i, x in enumerate(tau.tolist())]
    return np.array(out)


class PieceCursor:
    """The piece of a profile holding at a time, remembered with the interval on which it holds (fast repeat reads)."""

    def __init__(self, p: Piecewise):
        self.p = p
        self.lo, self.hi = 1.0, 0.0
        self.c: tuple = ()

    def at(self, t_piece: float) -> tuple:
        if not (self.lo < t_piece <= self.hi):
            p = self.p
            i = piece_index(p.starts_s, t_piece)
            self.c = (p.offset[i], p.amplitude[i], p.omega_rad_s[i], p.phase_rad[i])
            self.lo = p.starts_s[i] if i > 0 else -math.inf
            self.hi = p.starts_s[i + 1] if i + 1 < p.starts_s.shape[0] else math.inf
        return self.c


class TickClock:
    """A clock that reads ``tick / rate_hz + within``: the lock-step runs' time (and the simulator's); ``within``
    (s, 0 by default) is how far into its tick a lock-step run is (its compute time, when it models one)."""

    def __init__(self, rate_hz: float):
        self.rate_hz = float(rate_hz)
        self.tick = 0
        self.within = 0.0

    def __call__(self) -> float:
        return self.tick / self.rate_hz + self.within


class RobotPlant(NamedTuple):
    """The plant of one robot as numbers (traceable): its model, contact (3) impedance and anchor, σ, friction."""

    n: int
    r: int
    model: object            #: what ``model_terms`` takes: the robot object, or its traceable parameters
    b: float
    k: float
    anchor: np.ndarray
    sigma: float
    friction: JointFriction | None


def piece_value(c, t):
    """``offset + amplitude · sin(ω t + φ)`` of piece coefficients ``c`` (as :func:`~bilateral.models.signals.piecewise_value`)."""
    return c[0] + c[1] * np.sin(c[2] * t + c[3])


def robot_derivative(pl: RobotPlant, t, y, tau, fr, d):
    """[q̇, q̈] of one robot under torque ``τ``: eq. (1) with contact (3) and friction; ``fr``, ``d`` the
    coefficients of the pieces of f^r and d that hold (:class:`PieceCursor`)."""
    n = pl.n
    q, qd = y[:n], y[n:]
    tt = model_terms(pl.model, q, qd)
    f = contact_force(piece_value(fr, t), tt.x, mv(tt.J, qd), pl.b, pl.k, pl.anchor)
    if pl.friction is not None:
        tau = tau - friction_torque(pl.friction, qd)
    return np.concatenate((qd, joint_acceleration(tt, tau, piece_value(d, t), f, pl.sigma)))


def robot_force(pl: RobotPlant, t, y, fr):
    """The contact force (3) of one robot at (t, y); ``fr`` the coefficients of the f^r piece that holds."""
    n = pl.n
    tt = model_terms(pl.model, y[:n], y[n:])
    return contact_force(piece_value(fr, t), tt.x, mv(tt.J, y[n:]), pl.b, pl.k, pl.anchor)


def robot_steps(pl: RobotPlant, y, t, tau, fr, d, h, steps: int):
    """``steps`` RK4 steps of length h of one robot from (t, y) under the held torque τ (the simulator's steps)."""
    tab = INTEGRATORS["rk4"]
    for i in range(steps):
        y = rk_step(tab, lambda s, x: robot_derivative(pl, s, x, tau, fr, d), t + i * h, h, y)[0]
    return y


def step_input(t, tau, fr, d) -> np.ndarray:
    """The ``u`` of :class:`RobotStepKernel`: ``[t, τ, f^r piece (offset, amplitude, ω, φ), d piece]``."""
    return np.concatenate(([t], tau, *fr, *d))


def split_step_input(u, n: int, r: int) -> tuple:
    """``(t, τ, fr, d)`` from a :func:`step_input` vector (numbers or symbols)."""
    o = 1 + n
    fr = tuple(u[o + i * r:o + (i + 1) * r] for i in range(4))
    o += 4 * r
    d = tuple(u[o + i * n:o + (i + 1) * n] for i in range(4))
    return u[0], u[1:1 + n], fr, d


class RobotStepKernel(TracedKernel):
    """``steps`` plant steps of one robot (:func:`robot_steps`) as one compiled kernel.

    Built from a :class:`RobotPlant` whose model is the robot's traceable model;
    called with ``(y, u, h)``, ``u`` = :func:`step_input`, it returns ``y`` after
    the steps and the contact force there (with the same f^r piece), flat.
    Needs the ``fast`` extra and a C compiler (the kernels' cache
    keeps it across runs).
    """

    def __init__(self, pl: RobotPlant, steps: int, notify=None):
        n, r = pl.n, pl.r

        def build(pl_s, y_s, u_s, h_s):
            t, tau, fr, d = split_step_input(u_s, n, r)
            y1 = robot_steps(pl_s, y_s, t, tau, fr, d, h_s, steps)
            return y1, robot_force(pl_s, t + steps * h_s, y1, fr)
        super().__init__(pl, build, 2 * n, 1 + n + 4 * r + 4 * n,
                         f"the plant of one {n}-DOF robot ({steps} RK4 step{'s' if steps > 1 else ''} per call)",
                         f"robot steps {steps}", notify)

    def __call__(self, y, u, h):
        return self._out(y, u, h)


class HeldTorque:
    """``write`` / ``enable`` / ``disable`` of a simulated device whose torque is held between writes.

    The device has ``n``, ``limits``, ``clock``, ``_advance(t)`` (its physics up to time t under the held
    torque), ``_a_lag`` (the actuator lag's pole, 0: none), ``applied`` and ``enabled``.
    """

    def write(self, tau: np.ndarray) -> np.ndarray:
        """Apply ``τ`` (clipped to the limits, then the actuator lag) from the current time on; returns it."""
        self._advance(float(self.clock()))
        if not self.enabled:
            self.applied = np.zeros(self.n)
            return self.applied
        want = clip_torque(np.asarray(tau, dtype=float).reshape(self.n), self.limits)
        self.applied = want if self._a_lag == 0.0 else lowpass_step(self.applied, want, self._a_lag)
        return self.applied

    def enable(self) -> None:
        self.enabled = True

    def disable(self) -> None:
        self._advance(float(self.clock()))
        self.enabled = False
        self.applied = np.zeros(self.n)


class SimulatedRobot(HeldTorque):
    """One robot of a scenario as a device: the project's plant in (simulated) real time (module docstring).

    Parameters
    ----------
    system : the scenario's :class:`~bilateral.models.system.TeleoperationSystem` (the plant's truth).
    site : ``"master"`` (with the simulated operator) or ``"slave"`` (with the environment).
    clock : a callable giving the site's time in s; ``read`` integrates the plant up to it.
    sensors, actuator : the scenario's models for this robot (default: ideal).
    rate_hz : the loop's nominal rate (the sensors' filters and velocity estimate are discretised at it).
    max_step_s : the plant's largest RK4 step (the simulator's ``max_step_s``).
    duration_s : the run's length (switching times beyond it are ignored, as in the simulator).
    force_rate : report the analytic ``ḟ^r`` of the profile (the simulator's ``"analytic"``) or not.
    seed : the force sensor's noise seed.
    compiled : step the plant with a compiled kernel (:class:`RobotStepKernel`; about 100× faster than the
        Python steps, which are too slow for a 1 kHz loop); falls back to Python, saying why, when it cannot.
    """

    def __init__(self, system: TeleoperationSystem, site: str, clock, *, sensors: Sensors | None = None,
                 actuator: Actuator | None = None, rate_hz: float = 1000.0, max_step_s: float = 1e-3,
                 duration_s: float = math.inf, force_rate: bool = True, seed: int = 0, compiled: bool = False,
                 notify=None):
        if site not in ("master", "slave"):
            raise ValueError(f"site must be 'master' or 'slave' (got {site!r})")
        robot = system.master if site == "master" else system.slave
        contact = system.operator if site == "master" else system.environment
        self.site, self.robot, self.clock = site, robot, clock
        self.n, self.r = robot.n, robot.r
        self.plant = RobotPlant(robot.n, robot.r, robot, contact.damping_Ns_m, contact.stiffness_N_m,
                                system.anchor_h if site == "master" else system.anchor_e, system.sigma,
                                system.friction_master if site == "master" else system.friction_slave)
        self.fr = contact.exogenous_force
        self.disturbance = system.disturbance_master if site == "master" else system.disturbance_slave
        self._fr_at, self._d_at = PieceCursor(self.fr), PieceCursor(self.disturbance)
        self.breaks = np.array([b for b in system.breakpoints if 0 < b < duration_s], dtype=float)
        self._breaks = self.breaks.tolist()
        self._next_break = 0
        self.max_step_s, self.rate_hz = float(max_step_s), float(rate_hz)
        self.kernel = None
        self._u = np.zeros(1 + robot.n + 4 * robot.r + 4 * robot.n)
        self._u_fr: tuple | None = None
        self._u_d: tuple | None = None
        if compiled:
            self.kernel = self._compile(notify)
        q0 = system.q_m0 if site == "master" else system.q_s0
        qd0 = system.qd_m0 if site == "master" else system.qd_s0
        self.y = np.concatenate((q0, qd0)).astype(float)
        self.t = 0.0
        self._force: np.ndarray | None = None
        self.sensors = sensors or Sensors.ideal(self.n)
        self.actuator = actuator or Actuator.ideal(self.n)
        lim = np.broadcast_to(self.actuator.torque_limit_Nm, (self.n,))
        self.limits = DeviceLimits(np.where(lim > 0, lim, np.inf))
        self._a_lag = self.actuator.lag_factor(1.0 / self.rate_hz)
        self._force_rate, self._seed = bool(force_rate), int(seed)
        self.enabled = False
        self.applied = np.zeros(self.n)
        self._step, self._quantised = self.sensors.encoder(self.n)
        self._any_quantised = any(self._quantised)
        self._biased = bool(np.any(self.sensors.force_bias_N))
        self._noisy = self.sensors.noisy
        self._a_v = filter_factor(self.sensors.velocity_cutoff_rad_s, 1.0 / self.rate_hz) \
            if self.sensors.velocity == "filtered" else 0.0
        self._a_f = filter_factor(self.sensors.force_cutoff_rad_s, 1.0 / self.rate_hz)
        self._reads = 0
        self._q_prev: np.ndarray | None = None
        self._v_prev = qd0.astype(float)
        self._f_prev: np.ndarray | None = None
        self._delayed: deque = deque(maxlen=self.sensors.delay_ticks + 1)

    # -- the plant ----------------------------------------------------------------------
    def _compile(self, notify):
        """The compiled step of this robot's plant, or None when it cannot be built (the Python steps then run)."""
        try:
            model = self.robot.traceable_model()
            return RobotStepKernel(self.plant._replace(model=model), 1, notify)
        except Exception as err:          # no casadi, no compiler, a model that cannot be traced
            if notify is not None:
                notify(f"the {self.site} device steps its plant in Python ({err})")
            return None

    def _advance(self, t_end: float) -> None:
        """Integrate from self.t to t_end under the held torque, as the simulator's ``integrate``: RK4 steps of
        at most ``max_step_s``, split at every switching time, the signals of the piece in the middle."""
        t0 = self.t
        if not t_end > t0:
            return
        s0 = t0
        tau = self.applied
        breaks = self._breaks
        nb = self._next_break
        while nb < len(breaks) and breaks[nb] <= t0:
            nb += 1
        self._next_break = nb
        edges = [t_end]
        if nb < len(breaks) and breaks[nb] < t_end:         # switching times inside: split there
            edges = [b for b in breaks[nb:] if b < t_end] + [t_end]
        for s1 in edges:
            tp = 0.5 * (s0 + s1)
            fr, d = self._fr_at.at(tp), self._d_at.at(tp)
            steps = max(1, int(math.ceil((s1 - s0) / self.max_step_s - 1e-9)))
            h = (s1 - s0) / steps
            if self.kernel is not None:
                u = self._u
                if not (self._u_fr is fr and self._u_d is d):   # new pieces (the cursors' tuples change only then)
                    u[:] = step_input(0.0, tau, fr, d)
                    self._u_fr, self._u_d = fr, d
                u[1:1 + self.n] = tau
            for i in range(steps):
                if self.kernel is not None:
                    u[0] = s0 + i * h
                    out = self.kernel(self.y, u, h)
                    self.y, self._force = out[:2 * self.n], out[2 * self.n:]
                else:
                    self.y = robot_steps(self.plant, self.y, s0 + i * h, tau, fr, d, h, 1)
            s0 = s1
        self.t = t_end
        if self.kernel is None:
            self._force = None

    def warm_up(self) -> None:
        """Call the compiled step once (its first call loads it), leaving the plant as it is."""
        if self.kernel is not None:
            self.kernel(self.y.copy(), step_input(0.0, np.zeros(self.n), self._fr_at.at(0.0), self._d_at.at(0.0)),
                        self.max_step_s)

    def true_state(self) -> tuple:
        """(q, q̇) of the plant at its current time (what no real sensor gives)."""
        n = self.n
        return self.y[:n].copy(), self.y[n:].copy()

    def true_force(self) -> np.ndarray:
        """The contact force (3) at the plant's current time and state."""
        if self._force is not None:            # the compiled step's, at its end
            return self._force.copy()
        return robot_force(self.plant, self.t, self.y, self._fr_at.at(self.t))

    def true_disturbance(self, t: float | None = None) -> np.ndarray:
        t = self.t if t is None else t
        return piece_value(self._d_at.at(t), t)

    # -- the device ---------------------------------------------------------------------
    def read(self) -> Reading:
        t = float(self.clock())
        self._advance(t)
        n, s = self.n, self.sensors
        q = quantise(self.y[:n], self._step, self._quantised) if self._any_quantised else self.y[:n].copy()
        if s.velocity == "exact":
            qd = self.y[n:].copy()
        else:
            q_prev = q if self._q_prev is None else self._q_prev
            qd = velocity_step(q_prev, self._v_prev, q, self.rate_hz, self._a_v)
        self._q_prev, self._v_prev = q, qd
        f = self.true_force()
        if self._biased:
            f = f + s.force_bias_N
        if self._noisy:
            f = f + s.force_noise_N * standard_normal(self._seed, FORCE_STREAMS[self.site], np.array([self._reads]),
                                                      self.r)[0]
        if s.force_cutoff_rad_s > 0:
            f = f if self._f_prev is None else lowpass_step(self._f_prev, f, self._a_f)
            self._f_prev = f
        self._reads += 1
        rate = None
        if self._force_rate:
            c = self._fr_at.at(t)
            rate = c[1] * c[2] * np.cos(c[2] * t + c[3])
        reading = Reading(t, q, qd, f, rate)
        if not self.sensors.delay_ticks:
            return reading
        self._delayed.append(reading)
        return self._delayed[0]


class HapticDeviceSkeleton:
    """What a real device needs: fill in the four methods with the vendor's SDK calls.

    Keep ``read`` and ``write`` short and non-blocking (the loop calls each once per
    tick, at 1-4 kHz). Torque limits are enforced here by :func:`clip_torque`,
    whatever the controller asks; ``disable`` must leave the device safe (brakes
    or zero torque) even when called from a signal handler. ``force`` is the
    device's force sensor expressed at the end effector in the task axes of the
    robot model the scenario gives for this site; without a sensor, return the
    estimate the site can afford (and say so in the scenario's description).
    """

    def __init__(self, n: int, r: int, torque_limit_Nm: np.ndarray, clock):
        self.n, self.r, self.clock = n, r, clock
        self.limits = DeviceLimits(np.asarray(torque_limit_Nm, dtype=float).reshape(n))

    def read(self) -> Reading:
        raise NotImplementedError("read the encoders (rad), the velocity estimate (rad/s) and the force sensor (N)")

    def write(self, tau: np.ndarray) -> np.ndarray:
        tau = clip_torque(np.asarray(tau, dtype=float), self.limits)
        raise NotImplementedError("send tau (N·m per joint) to the motor drivers and return it")

    def enable(self) -> None:
        raise NotImplementedError("power the motors (release the brakes)")

    def disable(self) -> None:
        raise NotImplementedError("zero the torques and engage the brakes")
