"""What every controller sees and how it is called.

A controller is a frozen parameter object. Its state is an explicit flat array
(observer / filter states; empty for the baseline). Per tick it is called as a
pure function::

    tau_m, tau_s, state_dot, signals = controller.evaluate(state, meas, tm, ts)

``tm``/``ts`` are the controller's own robot models evaluated at the measured
joint states (:class:`~bilateral.models.robots.RobotTerms`), ``state_dot`` is the
continuous-time derivative of the state (integrated with the plant in
continuous mode, one forward-Euler step per tick in sampled mode) and
``signals`` is one flat array of logged internal signals (estimates), named by
``signal_names`` with sizes ``signal_sizes``.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol

import numpy as np

from bilateral.models.ops import mv
from bilateral.models.robots.base import Robot, RobotTerms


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


#: The parts of each registered law, by the class of its parameters: the controller class, whose
#: ``command``, ``observer_input`` and ``observe`` split its law so that its observers can be fed the
#: torque actually applied (:mod:`bilateral.control.realistic`). Filled in by the controller modules.
LAW_PARTS: dict = {}


def split_signals(controller, flat) -> tuple:
    """The flat signal array of ``evaluate`` as one array per name in ``signal_names``."""
    edges = np.cumsum((0,) + tuple(controller.signal_sizes))
    return tuple(flat[..., a:b] for a, b in zip(edges[:-1], edges[1:]))


class Controller(Protocol):
    name: str
    master: Robot
    slave: Robot
    signal_names: tuple[str, ...]
    signal_sizes: tuple[int, ...]

    @property
    def state_size(self) -> int: ...

    def init(self, meas: Measurement, tm: RobotTerms, ts: RobotTerms) -> np.ndarray: ...

    def evaluate(self, state: np.ndarray, meas: Measurement, tm: RobotTerms, ts: RobotTerms): ...


def positive_vector(name: str, value, size: int) -> np.ndarray:
    """A vector of ``size`` positive gains (a scalar is broadcast)."""
    v = np.broadcast_to(np.asarray(value, dtype=float), (size,)).copy()
    for i, x in enumerate(v):
        if not (np.isfinite(x) and x > 0):
            raise ValueError(f"{name}[{i}] must be > 0 (got {x})")
    v.setflags(write=False)
    return v
