"""The device layer of a site: what a loop reads from and writes to, whatever is behind it.

A **device** (:class:`Device`) is one robot as its site's loop sees it::

    read()     -> Reading(time_s, q, qd, force, force_rate, paired)   the sensors, now
    write(tau) -> the torque actually applied (limits enforced here, whatever was asked)
    enable() / disable()                                              motors on / off (off: zero torque)
    limits                                                            DeviceLimits: torque per joint, N·m

Implementations:

:class:`SimulatedDevice`
    a robot of a scenario in (simulated) real time: its plant advanced to the
    time of each read and write under the torque last applied (zero-order
    hold), its sensors and actuators the scenario's
    (:mod:`bilateral.models.chain`, the functions the simulator traces). The
    plant is the project's (:func:`simulated_robot`: one robot of eq. (1) with
    its contact (3), disturbance and friction, stepped by the scenario's own
    integrator) or MuJoCo's (:mod:`bilateral.realtime.mujoco_device`). A
    lock-step run of two such devices reproduces the sampled simulation.
:class:`HapticDeviceSkeleton`
    the methods a real device must fill in (for example through a vendor's SDK).

A simulated device keeps its state in a :class:`DeviceState` and runs
:func:`device_read` and :func:`device_write`, written in the subset numba
compiles: as Python with the equations (:class:`PythonProjectSteps`), or compiled
with the plant step and the chain as C kernels (:mod:`bilateral.realtime.native`).
"""

from __future__ import annotations

import math
from enum import IntEnum
from functools import partial
from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np

from bilateral.models.chain import actuate, chain_of, initial_state, layout, packet_width, sense
from bilateral.models.noise import sensor_noise
from bilateral.models.signals import piece_index
from bilateral.sim.plants.project import piece_rate, robot_force, robot_plant, robot_step

#: the run time whose sensor noise a simulated device draws at once (a longer run draws more as it goes)
NOISE_PLANNED_S = 60.0


class DeviceError(ValueError):
    """A device cannot be built or used as asked (the message says why)."""


class Reading(NamedTuple):
    """One read of a device's sensors."""

    time_s: float             #: when it was taken (the site's clock, s)
    q: np.ndarray             #: joint angles, rad
    qd: np.ndarray            #: joint speeds (or their estimate), rad/s
    force: np.ndarray         #: measured contact force at the end effector, N (r): f_h on the master, f_e on the slave
    force_rate: np.ndarray | None = None   #: d/dt f^r where the device knows it (a simulation); None: unknown
    paired: np.ndarray | None = None       #: the torque applied over the tick before the reading (None: the last one
    #:                                        written, for a device that reads at once)


class DeviceLimits(NamedTuple):
    """What a device guarantees never to exceed."""

    torque_Nm: np.ndarray     #: per joint (inf: unlimited)


@runtime_checkable
class Device(Protocol):
    """One robot as a site's loop sees it (module docstring). Optional: ``brake()``, which a site calls once when it
    enters its ``brake`` mode (damping did not hold the robot; zero torque is written as well)."""

    n: int
    r: int
    limits: DeviceLimits

    def read(self) -> Reading: ...

    def write(self, tau: np.ndarray) -> np.ndarray: ...

    def enable(self) -> None: ...

    def disable(self) -> None: ...


class CheckedDevice:
    """A device from outside the project (``--device MODULE:FACTORY``), its every call checked: an exception or an
    answer of the wrong kind or shape becomes one :class:`DeviceError` naming the site, the method and what was
    wrong (the site's loop then ends as ``device fault`` with its logs and ``timing.json`` whole).

    ``n``, ``r``: the joints and force components the scenario's robot has; the device must have the same.
    """

    def __init__(self, device, site: str, n: int, r: int):
        self.inner, self.site = device, site
        self.where = f"the {site}'s device ({type(device).__name__})"
        for attr in ("n", "r", "limits", "read", "write", "enable", "disable"):
            if not hasattr(device, attr):
                raise DeviceError(f"{self.where} has no {attr!r}: a device needs n, r, limits, read(), write(), "
                                  "enable(), disable() (bilateral.realtime.devices.Device)")
        if device.n != n or device.r != r:
            raise DeviceError(f"{self.where} has n = {device.n!r} joints and r = {device.r!r} force components; the "
                              f"scenario's {site} has {n} and {r}")
        self.n, self.r = n, r
        lim = getattr(device.limits, "torque_Nm", None)
        try:
            lim = np.asarray(lim, dtype=float)
        except (TypeError, ValueError):
            lim = None
        if lim is None or lim.shape != (n,) or np.isnan(lim).any() or (lim < 0).any():
            raise DeviceError(f"{self.where}: limits.torque_Nm must be {n} non-negative numbers (inf: unlimited); "
                              f"got {getattr(device.limits, 'torque_Nm', device.limits)!r}")
        self.limits = DeviceLimits(lim)
        if hasattr(device, "brake"):
            self.brake = partial(self._call, "brake")

    def _call(self, method: str, *args):
        try:
            return getattr(self.inner, method)(*args)
        except Exception as err:
            raise DeviceError(f"{self.where}: {method}() raised {type(err).__name__}: {err}") from None

    def _vector(self, method: str, name: str, value, size: int) -> np.ndarray:
        try:
            a = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            a = None
        if a is None or a.shape != (size,):
            got = "None" if value is None else f"shape {a.shape}" if a is not None else repr(value)[:60]
            raise DeviceError(f"{self.where}: {method}() gave {name} of {got} (expected {size} numbers)")
        return a

    def read(self) -> Reading:
        rd = self._call("read")
        if not all(hasattr(rd, k) for k in ("time_s", "q", "qd", "force")):
            raise DeviceError(f"{self.where}: read() returned {type(rd).__name__} "
                              f"{repr(rd)[:60]} (expected a Reading: time_s, q, qd, force)")
        try:
            t = float(rd.time_s)
        except (TypeError, ValueError):
            raise DeviceError(f"{self.where}: read() gave time_s = {rd.time_s!r} (expected a number)") from None
        q = self._vector("read", "q", rd.q, self.n)
        qd = self._vector("read", "qd", rd.qd, self.n)
        force = self._vector("read", "force", rd.force, self.r)
        rate = getattr(rd, "force_rate", None)
        paired = getattr(rd, "paired", None)
        return Reading(t, q, qd, force, None if rate is None else self._vector("read", "force_rate", rate, self.r),
                       None if paired is None else self._vector("read", "paired", paired, self.n))

    def write(self, tau) -> np.ndarray:
        return self._vector("write", "the torque applied", self._call("write", tau), self.n)

    def enable(self) -> None:
        self._call("enable")

    def disable(self) -> None:
        self._call("disable")


def clip_torque(tau: np.ndarray, limits: DeviceLimits) -> np.ndarray:
    """``τ`` within ``±limits.torque_Nm``; a non-finite request becomes zero torque on that joint."""
    lim = limits.torque_Nm
    out = [0.0 if not math.isfinite(x) else (lim[i] if x > lim[i] else (-lim[i] if x < -lim[i] else x))
           for i, x in enumerate(tau.tolist())]
    return np.array(out)


class TickClock:
    """A clock that reads ``tick / rate_hz + within``: the lock-step runs' time (and the simulator's); ``within``
    (s, 0 by default) is how far into its tick a lock-step run is (its compute time, when it models one)."""

    def __init__(self, rate_hz: float):
        self.rate_hz = float(rate_hz)
        self.tick = 0
        self.within = 0.0

    def __call__(self) -> float:
        return self.tick / self.rate_hz + self.within


# -- a simulated device's state and tick, written once ---------------------------------------------------------------

#: the integer scalars of a :class:`DeviceState`
DI = IntEnum("DI", ["N", "R", "LAST_TICK", "NEXT_BREAK", "ENABLED", "APPLIED_AT", "NOISY", "BRAKED"], start=0)
#: its float scalars
DF = IntEnum("DF", ["T", "MAX_STEP", "READ_T"], start=0)


class DeviceState(NamedTuple):
    """A simulated device's state (named arrays; scalars in ``i``, ``f`` indexed by :data:`DI`, :data:`DF`)."""

    i: np.ndarray
    f: np.ndarray
    y: np.ndarray             #: the plant's q, q̇ (2n) at its time ``f[DF.T]``
    force: np.ndarray         #: the true contact force there (r)
    chain: np.ndarray         #: the sensors' and actuators' state (:func:`bilateral.models.chain.layout`)
    packet: np.ndarray        #: the last reading: q̃, v, f̃, τ paired (3n + r)
    rate: np.ndarray          #: ḟ^r at the last reading (r)
    flags: np.ndarray         #: per joint, 1.0 where the last write was clipped
    breaks: np.ndarray        #: the switching times of the robot's signals inside the run
    fr_starts: np.ndarray     #: the contact's f^r pieces: starts, then rows [offset | amplitude | ω | φ] (4 r each)
    fr_coef: np.ndarray
    d_starts: np.ndarray      #: the disturbance's pieces, likewise (4 n each)
    d_coef: np.ndarray
    noise: np.ndarray         #: the force sensor's unit noise per tick (ticks, r), flat
    u: np.ndarray             #: a plant step's input: t, h, τ, the f^r piece, the d piece
    out: np.ndarray           #: its output: q, q̇, the contact force at the step's end


def _select_piece(starts, coef, k, t, out):
    """The coefficients of the piece holding at t (4 k values: offset, amplitude, ω, φ) into ``out``."""
    i = piece_index(starts, t)
    for j in range(4 * k):
        out[j] = coef[i * 4 * k + j]


def advance_project(ev, ds: DeviceState, t_end):
    """The project's plant from its time to ``t_end`` under the torque it holds: steps of the run's fixed-step
    tableau of at most ``max_step``, split at every switching time, the signals of the piece in the middle (the
    simulator's :func:`~bilateral.sim.loop.integrate`, for one robot)."""
    i, f = ds.i, ds.f
    t0 = f[DF.T]
    if not t_end > t0:
        return
    n, r = i[DI.N], i[DI.R]
    nb = i[DI.NEXT_BREAK]
    while nb < ds.breaks.shape[0] and ds.breaks[nb] <= t0:
        nb += 1
    i[DI.NEXT_BREAK] = nb
    a = i[DI.APPLIED_AT]
    u = ds.u
    for j in range(n):
        u[2 + j] = ds.chain[a + j]
    if i[DI.BRAKED]:            # an ideal brake: the joints stand where they were braked; the contact force there
        for j in range(n):
            ds.y[n + j] = 0.0
        _select_piece(ds.fr_starts, ds.fr_coef, r, t_end, u[2 + n:2 + n + 4 * r])
        _select_piece(ds.d_starts, ds.d_coef, n, t_end, u[2 + n + 4 * r:2 + 5 * n + 4 * r])
        u[0], u[1] = t_end, 0.0
        eval_plant_step(ev, ds)
        for j in range(r):
            ds.force[j] = ds.out[2 * n + j]
        f[DF.T] = t_end
        return
    s0 = t0
    jb = nb
    while True:
        s1 = t_end
        if jb < ds.breaks.shape[0] and ds.breaks[jb] < t_end:     # a switching time inside: split there
            s1 = ds.breaks[jb]
            jb += 1
        tp = 0.5 * (s0 + s1)
        _select_piece(ds.fr_starts, ds.fr_coef, r, tp, u[2 + n:2 + n + 4 * r])
        _select_piece(ds.d_starts, ds.d_coef, n, tp, u[2 + n + 4 * r:2 + 5 * n + 4 * r])
        steps = max(1, int(math.ceil((s1 - s0) / f[DF.MAX_STEP] - 1e-9)))
        h = (s1 - s0) / steps
        for k in range(steps):
            u[0] = s0 + k * h
            u[1] = h
            eval_plant_step(ev, ds)
            for j in range(2 * n):
                ds.y[j] = ds.out[j]
        for j in range(r):
            ds.force[j] = ds.out[2 * n + j]
        s0 = s1
        if s1 == t_end:
            break
    f[DF.T] = t_end


def device_read(ev, ds: DeviceState, t, k) -> int:
    """The plant advanced to ``t``, then, for tick ``k``, the sensors (:func:`bilateral.models.chain.sense`): the
    reading into ``packet`` and ḟ^r into ``rate``. A tick is sensed once (a second read at its tick gives the same
    reading: before the run, during the handshake, the device's time stands at 0). Returns 1 when it sensed."""
    eval_advance(ev, ds, t)
    i = ds.i
    if k == i[DI.LAST_TICK]:
        return 0
    i[DI.LAST_TICK] = k
    ds.f[DF.READ_T] = t
    eval_sense(ev, ds, k)
    eval_rate(ev, ds, t)
    return 1


def device_write(ev, ds: DeviceState, t, tau):
    """The plant advanced to ``t`` under the old torque, then ``τ`` through the actuators
    (:func:`bilateral.models.chain.actuate`: limits, lag); a non-finite request is zero torque on that joint, a
    disabled device applies none. The torque applied is the chain's ``applied`` (held from ``t`` on)."""
    eval_advance(ev, ds, t)
    n = ds.i[DI.N]
    a = ds.i[DI.APPLIED_AT]
    if not ds.i[DI.ENABLED]:
        for j in range(n):
            ds.chain[a + j] = 0.0
            ds.flags[j] = 0.0
        return
    for j in range(n):
        if not math.isfinite(tau[j]):
            tau[j] = 0.0
    eval_actuate(ev, ds, tau)


def device_read_into(ev, ds: DeviceState, t, k, q, qd, force, rate, paired, truth):
    """:func:`device_read`, the reading then copied into a site's arrays, and the truth (the plant's q, q̇, contact
    force and disturbance at the read, ``truth``: 3n + r)."""
    device_read(ev, ds, t, k)
    n, r = ds.i[DI.N], ds.i[DI.R]
    p = ds.packet
    for j in range(n):
        q[j] = p[j]
        qd[j] = p[n + j]
        paired[j] = p[2 * n + r + j]
        truth[j] = ds.y[j]
        truth[n + j] = ds.y[n + j]
    for j in range(r):
        force[j] = p[2 * n + j]
        rate[j] = ds.rate[j]
        truth[2 * n + j] = ds.force[j]
    i = piece_index(ds.d_starts, t)                    # d(t), the piece holding at t
    for j in range(n):
        c = ds.d_coef[i * 4 * n:(i + 1) * 4 * n]
        truth[2 * n + r + j] = c[j] + c[n + j] * math.sin(c[2 * n + j] * t + c[3 * n + j])


def device_write_from(ev, ds: DeviceState, t, tau, applied, saturated):
    """:func:`device_write` of a site's torque ``tau``, the torque applied and the saturation flags copied back."""
    device_write(ev, ds, t, tau)
    n = ds.i[DI.N]
    a = ds.i[DI.APPLIED_AT]
    for j in range(n):
        applied[j] = ds.chain[a + j]
        saturated[j] = ds.flags[j]


class ProjectSteps:
    """The reference evaluator of a device on the project's plant: the equations themselves, in Python."""

    def __init__(self, plant, chain, tableau):
        self.plant, self.chain, self.tableau = plant, chain, tableau

    def advance(self, ds, t):
        advance_project(self, ds, t)

    def plant_step(self, ds):
        n, r = self.plant.n, self.plant.r
        u = ds.u
        t, h, tau = float(u[0]), float(u[1]), u[2:2 + n].copy()
        fr = tuple(u[2 + n + j * r:2 + n + (j + 1) * r].copy() for j in range(4))
        d = tuple(u[2 + n + 4 * r + j * n:2 + n + 4 * r + (j + 1) * n].copy() for j in range(4))
        y1 = robot_step(self.tableau, self.plant, t, h, ds.y.copy(), tau, fr, d)
        ds.out[:2 * n] = y1
        ds.out[2 * n:] = robot_force(self.plant, t + h, y1, fr)

    def rate(self, ds, t):
        r = self.plant.r
        c = np.zeros(4 * r)
        _select_piece(ds.fr_starts, ds.fr_coef, r, t, c)
        ds.rate[:] = piece_rate(tuple(c[j * r:(j + 1) * r] for j in range(4)), t)


class ChainSteps:
    """The sensors and actuators of a device, in Python (:mod:`bilateral.models.chain`); a plant's evaluator
    adds ``advance(ds, t)`` and ``rate(ds, t)``."""

    def sense(self, ds, k):
        c = self.chain
        n, r = c.n, c.r
        w = ds.noise[k * r:(k + 1) * r].copy() if c.noisy else None
        packet, nxt = sense(c, ds.chain.copy(), ds.y[:n].copy(), ds.y[n:].copy(), ds.force.copy(), w)
        ds.packet[:] = packet
        ds.chain[:] = nxt

    def actuate(self, ds, tau):
        applied, flags, nxt = actuate(self.chain, ds.chain.copy(), np.asarray(tau, dtype=float).copy())
        ds.flags[:] = flags
        ds.chain[:] = nxt


class PythonProjectSteps(ProjectSteps, ChainSteps):
    """The project's plant and the chain, in Python: a simulated device's reference path."""


def eval_advance(ev, ds, t):
    ev.advance(ds, t)


def eval_plant_step(ev, ds):
    ev.plant_step(ds)


def eval_sense(ev, ds, k):
    ev.sense(ds, k)


def eval_actuate(ev, ds, tau):
    ev.actuate(ds, tau)


def eval_rate(ev, ds, t):
    ev.rate(ds, t)


def device_state(chain, y0, force0, chain0, *, breaks, fr, d, noise, max_step_s: float) -> DeviceState:
    """A :class:`DeviceState` at time 0: the plant at ``y0`` with contact force ``force0``, the chain's state
    ``chain0``; ``fr``, ``d`` the :class:`~bilateral.models.signals.Piecewise` profiles of its contact's f^r and its
    disturbance; ``noise`` the unit force noise per tick ((ticks, r), or None)."""
    n, r = chain.n, chain.r
    i = np.zeros(len(DI), dtype=np.int64)
    f = np.zeros(len(DF))
    i[DI.N], i[DI.R], i[DI.LAST_TICK] = n, r, -(2 ** 62)
    i[DI.APPLIED_AT] = sum(size for name, size in layout(chain)[:3])
    i[DI.NOISY] = 1 if chain.noisy else 0
    f[DF.MAX_STEP] = float(max_step_s)

    def table(p):
        return np.ascontiguousarray(np.concatenate([p.offset, p.amplitude, p.omega_rad_s, p.phase_rad], axis=1).ravel())
    return DeviceState(i, f, np.array(y0, dtype=float), np.array(force0, dtype=float), np.array(chain0, dtype=float),
                       np.zeros(packet_width(chain)), np.zeros(r), np.zeros(n), np.array(breaks, dtype=float),
                       np.array(fr.starts_s, dtype=float), table(fr), np.array(d.starts_s, dtype=float), table(d),
                       np.zeros(0) if noise is None else np.ascontiguousarray(noise, dtype=float).ravel(),
                       np.zeros(2 + 5 * n + 4 * r), np.zeros(2 * n + r))


class SimulatedDevice:
    """A simulated robot as a device (module docstring): a :class:`DeviceState` and the evaluator that steps it.

    ``ev`` evaluates the plant and the chain (:class:`PythonProjectSteps`, a
    compiled one of :mod:`bilateral.realtime.native`, or MuJoCo's);
    ``calls``: ``(read, write)``, the functions that run :func:`device_read` and
    :func:`device_write` (the Python ones, or the same compiled). ``clock``
    gives the site's time in s; ``profiles``: the contact's f^r and the
    disturbance, for the truth the log records.
    """

    def __init__(self, ds: DeviceState, ev, chain, clock, *, rate_hz: float, force_rate: bool, seed: int, site: str,
                 profiles, calls=None):
        self.ds, self.ev, self.chain, self.clock = ds, ev, chain, clock
        self.n, self.r = chain.n, chain.r
        self.site = site
        self.rate_hz = float(rate_hz)
        self.delay_ticks = int(chain.delay)
        self._force_rate = bool(force_rate)
        self._seed = int(seed)
        self._read, self._write = calls or (device_read, device_write)
        self.compiled = calls is not None            #: the read and write are compiled (their evaluator's kernels)
        self.fr, self.disturbance = profiles
        lim = chain.limit
        self.limits = DeviceLimits(np.where(np.asarray(chain.limited), lim, np.inf))
        self._tau = np.zeros(self.n)
        self.enabled = False

    def _tick_of(self, t: float) -> int:
        k = int(math.floor(t * self.rate_hz + 0.5))
        if self.chain.noisy and (k + 1) * self.r > self.ds.noise.shape[0]:   # a run longer than planned: more noise
            self._grow_noise(k)
        return k

    def _grow_noise(self, k: int) -> None:
        have = self.ds.noise.shape[0] // self.r
        more = sensor_noise(self._seed, self.site, np.arange(have, max(k + 1, 2 * have)), self.r).ravel()
        self.ds = self.ds._replace(noise=np.concatenate((self.ds.noise, more)))

    # -- the device ---------------------------------------------------------------------------------
    def read(self) -> Reading:
        t = float(self.clock())
        self._read(self.ev, self.ds, t, self._tick_of(t))
        n, r = self.n, self.r
        p = self.ds.packet
        return Reading(float(self.ds.f[DF.READ_T]), p[:n].copy(), p[n:2 * n].copy(), p[2 * n:2 * n + r].copy(),
                       self.ds.rate.copy() if self._force_rate else None, p[2 * n + r:].copy())

    def write(self, tau) -> np.ndarray:
        """Apply ``τ`` (the actuators' limits and lag) from the current time on; returns the torque applied."""
        self._tau[:] = np.asarray(tau, dtype=float).reshape(self.n)
        self._write(self.ev, self.ds, float(self.clock()), self._tau)
        return self.applied

    @property
    def applied(self) -> np.ndarray:
        a = int(self.ds.i[DI.APPLIED_AT])
        return self.ds.chain[a:a + self.n].copy()

    @property
    def saturated(self) -> np.ndarray:
        """Per joint, 1.0 where the last write was clipped to the limits."""
        return self.ds.flags.copy()

    def enable(self) -> None:
        self.enabled = True
        self.ds.i[DI.ENABLED] = 1

    def brake(self) -> None:
        """The joints' brakes on from now (an ideal brake: the plant moves on under the old torque up to now, then
        stands where it is, its velocity zero; the contact force is that of the braked pose). Released by nothing
        but a new device: a site that brakes does not re-engage."""
        self._write(self.ev, self.ds, float(self.clock()), np.zeros(self.n))
        self.ds.i[DI.BRAKED] = 1

    def disable(self) -> None:
        """Motors off from now: the plant moves on under the old torque up to now, then under none."""
        self.enabled = False
        self.ds.i[DI.ENABLED] = 0
        self._write(self.ev, self.ds, float(self.clock()), np.zeros(self.n))

    # -- what no real device gives ------------------------------------------------------------------
    def true_state(self) -> tuple:
        """(q, q̇) of the plant at its current time."""
        n = self.n
        return self.ds.y[:n].copy(), self.ds.y[n:].copy()

    def true_force(self) -> np.ndarray:
        """The contact force at the plant's current time and state."""
        return self.ds.force.copy()

    def true_disturbance(self, t: float | None = None) -> np.ndarray:
        t = float(self.ds.f[DF.T]) if t is None else t
        return self.disturbance.value(t)

    def truth_into(self, out: np.ndarray, t: float) -> None:
        """The true q, q̇, contact force and disturbance at the last read (time ``t``) into ``out`` (3n + r)."""
        n, r, ds = self.n, self.r, self.ds
        out[:2 * n] = ds.y
        out[2 * n:2 * n + r] = ds.force
        out[2 * n + r:] = self.true_disturbance(t)

    def warm_up(self) -> None:
        """Run the compiled read and write once on a copy of the state (their first calls load them, or compile
        them once), leaving the device as it is. A device that reads and writes in Python has nothing to load (and
        a plant outside the state, MuJoCo's, would move)."""
        if not self.compiled:
            return
        ds = DeviceState(*(a.copy() for a in self.ds))
        self._read(self.ev, ds, float(ds.f[DF.T]) + 1e-3, max(int(ds.i[DI.LAST_TICK]) + 1, 0))
        ds.i[DI.ENABLED] = 1
        self._write(self.ev, ds, float(ds.f[DF.T]) + 2e-3, np.zeros(self.n))


def simulated_robot(system, site: str, clock, *, sensors=None, actuator=None, rate_hz: float = 1000.0,
                    max_step_s: float = 1e-3, duration_s: float = math.inf, force_rate: bool = True, seed: int = 0,
                    tableau=None, rest_torque=None, compiled=None) -> SimulatedDevice:
    """One robot of a scenario's system as a device on the project's plant (module docstring).

    ``site``: ``"master"`` (with the simulated operator) or ``"slave"`` (with the
    environment). ``sensors``, ``actuator``: the robot's models (default: ideal).
    ``rate_hz``: the loop's nominal rate (the chain is discretised at it).
    ``max_step_s``, ``tableau``: the plant's largest step and fixed-step tableau
    (default RK4: the simulator's). ``duration_s``: the run's length (switching
    times beyond it are ignored, as in the simulator; the noise is drawn for
    it). ``rest_torque``: ``τ₋₁``, the torque that held the robot before tick 0
    (default zero). ``compiled``: a function ``(system, site, chain, tableau) →
    (evaluator, (read, write))`` that gives the compiled plant step, chain and
    calls (:func:`bilateral.realtime.native.compiled_device`); None: Python.
    """
    from bilateral.models.actuators import Actuator
    from bilateral.models.sensors import Sensors
    from bilateral.sim.integrators import INTEGRATORS
    if site not in ("master", "slave"):
        raise ValueError(f"site must be 'master' or 'slave' (got {site!r})")
    robot = system.master if site == "master" else system.slave
    contact = system.operator if site == "master" else system.environment
    chain = chain_of(sensors or Sensors.ideal(robot.n), actuator or Actuator.ideal(robot.n), robot.n, robot.r, rate_hz)
    tab = tableau or INTEGRATORS["rk4"]
    plant = robot_plant(system, site)
    q0 = system.q_m0 if site == "master" else system.q_s0
    qd0 = system.qd_m0 if site == "master" else system.qd_s0
    y0 = np.concatenate((q0, qd0)).astype(float)
    fr, d = contact.exogenous_force, (system.disturbance_master if site == "master" else system.disturbance_slave)
    c0 = tuple(np.asarray(a[0], dtype=float) for a in (fr.offset, fr.amplitude, fr.omega_rad_s, fr.phase_rad))
    f0 = np.asarray(robot_force(plant, 0.0, y0, c0), dtype=float)
    tau0 = np.zeros(robot.n) if rest_torque is None else np.asarray(rest_torque, dtype=float)
    breaks = [b for b in system.breakpoints if 0 < b < duration_s]
    ticks = int(min(duration_s, NOISE_PLANNED_S) * rate_hz) + 2 if chain.noisy else 0
    noise = sensor_noise(seed, site, np.arange(ticks), robot.r) if chain.noisy else None
    ds = device_state(chain, y0, f0, initial_state(chain, q0, qd0, f0, tau0), breaks=breaks, fr=fr, d=d, noise=noise,
                      max_step_s=max_step_s)
    ev, calls = PythonProjectSteps(plant, chain, tab), None
    if compiled is not None:
        ev, calls = compiled(system, site, chain, tab)
    return SimulatedDevice(ds, ev, chain, clock, rate_hz=rate_hz, force_rate=force_rate, seed=seed, site=site,
                           profiles=(fr, d), calls=calls)


class HapticDeviceSkeleton:
    """What a real device needs: fill in the four methods with the vendor's SDK calls.

    Keep ``read`` and ``write`` short and non-blocking (the loop calls each once per
    tick, at 1-4 kHz). Torque limits are enforced here by :func:`clip_torque`,
    whatever the controller asks; ``disable`` must leave the device safe (brakes
    or zero torque) even when called from a signal handler. ``force`` is the
    device's force sensor expressed at the end effector in the task axes of the
    robot model the scenario gives for this site; without a sensor, return the
    estimate the site can afford (and say so in the scenario's description).
    ``paired`` may stay None (the site takes the torque it wrote last).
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


__all__ = ["Device", "DeviceError", "DeviceLimits", "Reading", "SimulatedDevice", "simulated_robot", "TickClock",
           "clip_torque", "HapticDeviceSkeleton"]
