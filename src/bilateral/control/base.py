"""What every controller sees and how it is called.

A controller is a registered :class:`Law` (its scenario keys and the static
functions of its parameters) built for a system into a :class:`Controller`. Its
state is an explicit flat array (observer / filter states; empty for the
baseline). Per tick it is called as a pure function::

    tau_m, tau_s, state_dot, signals = controller.evaluate(state, meas, tm, ts)

``tm``/``ts`` are the controller's own robot models evaluated at the measured
joint states (:class:`~bilateral.models.robots.RobotTerms`), ``state_dot`` is the
continuous-time derivative of the state (integrated with the plant in
continuous mode, one forward-Euler step per tick in sampled mode) and
``signals`` is one flat array of logged internal signals (estimates), named by
``signal_names`` with sizes ``signal_sizes``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from bilateral.models.ops import mv
from bilateral.models.robots.base import Robot


class Measurement(NamedTuple):
    """Measured quantities at one instant."""

    t: float
    q_m: np.ndarray
    qd_m: np.ndarray
    q_s: np.ndarray
    qd_s: np.ndarray
    f_h: np.ndarray      #: measured operator contact force
    f_e: np.ndarray      #: measured environment contact force
    dfr_h: np.ndarray    #: d/dt f_h^r, feed-forward needed by F_F in (26) (NOTES item 4)
    dfr_e: np.ndarray    #: d/dt f_e^r
    ext: np.ndarray = np.zeros(0)   #: external inputs of this tick (noise samples, remote measurements, ...)


class BilateralModel(NamedTuple):
    """The controller's knowledge of the scaling and the contact impedances of (3), (6)."""

    alpha: float
    beta: float
    b_h: float
    k_h: float
    b_e: float
    k_e: float
    sigma: float   #: contact sign of eq. (1), shared with the plant

    @classmethod
    def of(cls, system) -> BilateralModel:
        return cls(system.alpha, system.beta, system.operator.damping_Ns_m, system.operator.stiffness_N_m,
                   system.environment.damping_Ns_m, system.environment.stiffness_N_m, system.sigma)


class FeedbackGains(NamedTuple):
    """k_PD, k_PP, k_F of (13) and (28); Table 2 values by default."""

    k_PD: float = 40.0
    k_PP: float = 400.0
    k_F: float = 20.0

    def check(self) -> FeedbackGains:
        for key, v in self._asdict().items():
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{key} must be > 0 (got {v})")
        return self


class NullSpacePosture(NamedTuple):
    """Null-space posture controller of a redundant robot (n > r).

    ``τ₀ = M (−k_P (q − q_rest) − k_D q̇) + C q̇ + G (+ d̂)``. Only its projection
    ``(I − Jᵀ J̄ᵀ) τ₀`` is applied; it leaves the task-space motion untouched and
    makes the self-motion obey ``N q̈ = N (−k_P (q − q_rest) − k_D q̇) − N M⁻¹ (d − d̂)``
    with ``N = I − J̄ J``: the model's nonlinear terms are cancelled in the null
    space too, and the NDOB estimate, where the controller has one, rejects the
    disturbance there. Acceleration-level gains give the same self-motion
    bandwidth on heavy and on light joints.
    """

    kp_1_s2: float
    kd_1_s: float
    q_rest: np.ndarray


def posture_torque(posture, terms, q, qd, d_hat=None):
    """``τ₀ = M (−k_P (q − q_rest) − k_D q̇) + C q̇ + G (+ d̂)`` of :class:`NullSpacePosture`."""
    tau0 = mv(terms.M, -posture.kp_1_s2 * (q - posture.q_rest) - posture.kd_1_s * qd) + terms.Cqd + terms.G
    if d_hat is None:
        return tau0
    return tau0 + d_hat


#: Default null-space gains: k_P in 1/s², k_D in 1/s (a critically damped 5 rad/s self-motion).
NULL_SPACE_KP = 25.0
NULL_SPACE_KD = 10.0


def default_postures(system, kp=NULL_SPACE_KP, kd=NULL_SPACE_KD):
    """Posture controllers for the redundant robots of ``system`` (None where n = r)."""
    out = []
    for robot, q0 in ((system.master, system.q_m0), (system.slave, system.q_s0)):
        if robot.n > robot.r:
            for key, v in (("null_space_kp", kp), ("null_space_kd", kd)):
                if not (np.isfinite(v) and v >= 0):
                    raise ValueError(f"{key} must be >= 0 (got {v})")
            out.append(NullSpacePosture(float(kp), float(kd), np.array(q0, dtype=float)))
        else:
            out.append(None)
    return tuple(out)


def split_signals(controller, flat) -> tuple:
    """The flat signal array of ``evaluate`` as one array per name in ``signal_names``."""
    edges = np.cumsum((0,) + tuple(controller.signal_sizes))
    return tuple(flat[..., a:b] for a, b in zip(edges[:-1], edges[1:]))


# -- the contract of a controller, and its registry ---------------------------------------------

class Law:
    """What a registered controller is: its scenario keys and static functions of its parameters.

    A controller module subclasses this once and registers it (:func:`register`);
    nothing else in the package names it. The class holds

    ``name``, ``style``
        its name in scenarios, results and figures; its line style in the figures;
    ``settings``
        the frozen dataclass of its scenario keys (:mod:`bilateral.control.settings`):
        defaults, sizes, bounds and units, from which the scenario reader validates
        ``[controllers.<name>]`` and the gains come;
    ``Params``, :meth:`params`
        the per-tick parameters (a ``NamedTuple`` the tracer can walk) and how they
        are made from the settings, the system and the null-space postures;
    :meth:`signals`, :meth:`state_size`, :meth:`init`
        the logged signals ``(name, size)``, the observer state's size and its
        initial value;
    :meth:`command`, :meth:`observer_input`, :meth:`observe`
        the law, split where the observers take the torque: ``command`` gives the
        torques, what the observers take for them (``u``) and the logged signals;
        ``observer_input`` what they take for torques the actuators applied instead
        (saturated, lagged, delayed); ``observe`` the state derivative for ``u``.

    Every function is written with numpy and :mod:`bilateral.models.ops`, so that
    every engine traces it. The defaults suit a stateless law.
    """

    name: str = ""
    settings: type | None = None
    Params: type | None = None
    style: dict = {}
    order: float = 100.0          #: position among the registered controllers (the figures' order)

    @staticmethod
    def params(s, system, postures):
        """The :attr:`Params` of settings ``s`` for ``system``; ``postures``: the null-space posture controllers
        of the master and the slave (:class:`NullSpacePosture`, None where n = r)."""
        raise NotImplementedError

    @staticmethod
    def signals(p) -> tuple:
        """``(name, size)`` of each logged signal, in the order of ``command``'s flat signal array."""
        return ()

    @staticmethod
    def state_size(p) -> int:
        return 0

    @staticmethod
    def init(p, meas, tm, ts):
        """The observer state at the first measurement (NOTES item 10)."""
        return np.zeros(0)

    @staticmethod
    def command(p, state, meas, tm, ts):
        """``τ_m, τ_s, u, signals`` at one instant: torques, the observers' input for them, logged signals (flat)."""
        raise NotImplementedError

    @staticmethod
    def observer_input(p, meas, tm, ts, tau_m, tau_s):
        """What the observers take for joint torques ``τ_m, τ_s`` actually applied."""
        return tau_m, tau_s

    @staticmethod
    def observe(p, state, meas, tm, ts, u, sig):
        """The observer state's derivative for the input ``u`` (default: a stateless law, nothing changes)."""
        return 0.0 * state


def run_law(law, p, state, meas, tm, ts):
    """The whole law at one instant: ``τ_m, τ_s, ẋ, signals`` (its observers fed the torques it commands)."""
    tau_m, tau_s, u, sig = law.command(p, state, meas, tm, ts)
    return tau_m, tau_s, law.observe(p, state, meas, tm, ts, u, sig), sig


#: The registry: controller name → its :class:`Law`, in the figures' order (the paper's: Figs. 5-8). Filled by
#: :func:`register`.
CONTROLLERS: dict = {}
_BY_PARAMS: dict = {}


def register(law):
    """Register a :class:`Law` subclass (a class decorator): the one line that adds a controller."""
    missing = [a for a in ("name", "settings", "Params") if not getattr(law, a, None)]
    if missing or law.command is Law.command or law.params is Law.params:
        raise TypeError(f"{law.__name__} is not a complete controller: it needs name, settings, Params, params() "
                        f"and command(){' (missing ' + ', '.join(missing) + ')' if missing else ''}")
    entries = dict(CONTROLLERS, **{law.name: law})
    CONTROLLERS.clear()
    CONTROLLERS.update(sorted(entries.items(), key=lambda kv: kv[1].order))
    _BY_PARAMS[law.Params] = law
    return law


def unregister(name: str) -> None:
    """Remove a controller from the registry (a test's controller, after the test)."""
    law = CONTROLLERS.pop(name, None)
    if law is not None:
        _BY_PARAMS.pop(law.Params, None)


def law_of(params):
    """The registered :class:`Law` whose parameters are ``params`` (None: no registered controller's)."""
    return _BY_PARAMS.get(type(params))


#: laws around a registered one (sensors, actuators, a network: :mod:`bilateral.control.realistic`), by the class
#: of their parameters: ``law(params, state, meas, tm, ts) -> τ_m, τ_s, next state or ẋ, signals``
WRAPPERS: dict = {}


def has_law(params) -> bool:
    """True when ``params`` are those of a registered controller or of a wrapper around one."""
    return type(params) in _BY_PARAMS or type(params) in WRAPPERS


def evaluate_law(params, state, meas, tm, ts):
    """The law whose parameters are ``params`` at one instant: ``τ_m, τ_s, ẋ (or the next state), signals``."""
    law = _BY_PARAMS.get(type(params))
    if law is not None:
        return run_law(law, params, state, meas, tm, ts)
    return WRAPPERS[type(params)](params, state, meas, tm, ts)


@dataclass(frozen=True)
class Controller:
    """One controller built for a system: its :class:`Law`, the parameters, the robot models it assumes and its
    knowledge of the scaling and the contact impedances (``model``: what the reconstructed force channel of
    :mod:`bilateral.control.tick` inverts (3) with).

    ``init(meas, tm, ts)`` returns the observer state; ``evaluate(state, meas,
    tm, ts)`` the torques, the state derivative and the logged signals (flat);
    ``signal_names``, ``signal_sizes`` and ``state_size`` say what they hold.
    """

    law: type
    params: object
    master: Robot
    slave: Robot
    model: BilateralModel

    @property
    def name(self) -> str:
        return self.law.name

    @property
    def style(self) -> dict:
        return self.law.style

    @property
    def signal_names(self) -> tuple:
        return tuple(name for name, _ in self.law.signals(self.params))

    @property
    def signal_sizes(self) -> tuple:
        return tuple(int(size) for _, size in self.law.signals(self.params))

    @property
    def state_size(self) -> int:
        return int(self.law.state_size(self.params))

    def init(self, meas, tm, ts) -> np.ndarray:
        return np.asarray(self.law.init(self.params, meas, tm, ts), dtype=float)

    def evaluate(self, state, meas, tm, ts):
        return run_law(self.law, self.params, state, meas, tm, ts)


def positive_vector(name: str, value, size: int) -> np.ndarray:
    """A vector of ``size`` positive gains (a scalar is broadcast)."""
    v = np.broadcast_to(np.asarray(value, dtype=float), (size,)).copy()
    for i, x in enumerate(v):
        if not (np.isfinite(x) and x > 0):
            raise ValueError(f"{name}[{i}] must be > 0 (got {x})")
    v.setflags(write=False)
    return v


def finite_vector(name: str, value, size: int) -> np.ndarray:
    """A vector of ``size`` finite values (a scalar is broadcast)."""
    v = np.broadcast_to(np.asarray(value, dtype=float), (size,)).copy()
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite")
    v.setflags(write=False)
    return v
