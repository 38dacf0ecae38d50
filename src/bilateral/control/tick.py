"""The controller's tick: what the controller computes from the readings it has, written once.

Per tick the controller holds a reading of each robot, ``q̃, v, f̃``: its own
robot's from its sensors, the other's from the newest packet that reached it
(:class:`Readings`). From them it computes

1. **the force channel** ``ḟ^r`` that F_F of (26) needs (``force_channel``):
   the profile's analytic value (``"analytic"``, an oracle: the paper), zero, or
   ``"reconstructed"`` from the readings by inverting (3) with the controller's
   assumed B, K and anchors, ``f̂^r = f̃ + B ẋ̂ + K (x̂ − x̂⁰)``, then the filtered
   derivative of :func:`~bilateral.models.sensors.velocity_step` (pole ``a_fr``);
2. **the law's command** (:meth:`~bilateral.control.base.Law.command`) with the
   controller's own robot models evaluated at the readings, never at the true
   state (:func:`tick_command`);
3. **the observer update** (:func:`tick_observe`): one forward-Euler step of
   :meth:`~bilateral.control.base.Law.observe` for the torques the observers
   take: the law's own (its command) or, per robot, a torque actually applied
   (:meth:`~bilateral.control.base.Law.observer_input` of it).

The simulator runs these inside the realistic controller's law
(:mod:`bilateral.control.realistic`, traced into its kernels); the controller
site of ``bilateral teleop`` runs them as kernels of their own
(:mod:`bilateral.realtime`). Both call the functions of this module.

State (:func:`layout`): the law's observer state, then, for the reconstructed
channel, ``f̂_h^r``, its derivative, ``f̂_e^r`` and its derivative.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from bilateral.control.base import BilateralModel, Measurement, law_of
from bilateral.models.chain import join, split
from bilateral.models.interaction import intended_force
from bilateral.models.ops import is_traced, mv
from bilateral.models.robots.base import model_terms
from bilateral.models.sensors import velocity_step

FORCE_CHANNELS = ("analytic", "zero", "reconstructed")


class Readings(NamedTuple):
    """What the controller reads of both robots at one tick."""

    q_m: np.ndarray
    qd_m: np.ndarray
    f_h: np.ndarray
    q_s: np.ndarray
    qd_s: np.ndarray
    f_e: np.ndarray


class TickParams(NamedTuple):
    """The controller's tick as its functions take it (the flags and sizes are structure)."""

    inner: object             #: the law's parameters (its :class:`~bilateral.control.base.Law` is found from them)
    ctl_m: object             #: the controller's own robot models (traceable parameters or robot objects)
    ctl_s: object
    model: BilateralModel     #: its scaling and assumed contact impedances (the reconstructed channel's B, K)
    rate: float               #: the tick rate, Hz
    force_channel: str        #: one of :data:`FORCE_CHANNELS`
    anchor_h: np.ndarray      #: the controller's estimate of the contact anchors x⁰ of (3)
    anchor_e: np.ndarray
    a_fr_h: float             #: pole of the filtered derivative of f̂_h^r
    a_fr_e: float
    sees_command: bool        #: the observers take the law's own torques (ideal actuators, nothing delayed)
    inner_size: int
    n_m: int
    n_s: int
    r: int


def layout(p: TickParams) -> list:
    """``(name, size)`` of the parts of the tick's state, in order."""
    k = p.r if p.force_channel == "reconstructed" else 0
    return [("inner", p.inner_size), ("fr_h", k), ("dfr_h", k), ("fr_e", k), ("dfr_e", k)]


def state_size(p: TickParams) -> int:
    return sum(size for _, size in layout(p))


def _intended(p: TickParams, reads: Readings, cm, cs):
    """``f̂^r`` of both contacts from the readings: (3) inverted with the controller's assumed impedances."""
    model = p.model
    return (intended_force(reads.f_h, cm.x, mv(cm.J, reads.qd_m), model.b_h, model.k_h, p.anchor_h),
            intended_force(reads.f_e, cs.x, mv(cs.J, reads.qd_s), model.b_e, model.k_e, p.anchor_e))


def tick_init(p: TickParams, t, reads: Readings, dfr) -> np.ndarray:
    """The tick's state at its first readings (the law's :meth:`~bilateral.control.base.Law.init`, the force
    channel at rest); ``dfr = (ḟ_h^r, ḟ_e^r)``, the analytic rates (used by the ``"analytic"`` channel only)."""
    cm, cs = model_terms(p.ctl_m, reads.q_m, reads.qd_m), model_terms(p.ctl_s, reads.q_s, reads.qd_s)
    zero = np.zeros(p.r)
    rates = dfr if p.force_channel == "analytic" else (zero, zero)
    cmeas = Measurement(t, reads.q_m, reads.qd_m, reads.q_s, reads.qd_s, reads.f_h, reads.f_e, *rates)
    values = {"inner": law_of(p.inner).init(p.inner, cmeas, cm, cs), "dfr_h": zero, "dfr_e": zero}
    if p.force_channel == "reconstructed":
        values["fr_h"], values["fr_e"] = _intended(p, reads, cm, cs)
    return join(values, layout(p))


class Aux(NamedTuple):
    """What :func:`tick_command` computed that :func:`tick_observe` needs."""

    meas: Measurement         #: the controller's measurement (readings and ḟ^r)
    tm: object                #: its robot terms at the readings
    ts: object
    parts: dict               #: the tick's state, by part
    channel: dict             #: the force channel's next state
    u: object                 #: the observers' input for the law's own torques
    sig: object               #: the law's logged signals (flat)


def tick_command(p: TickParams, state, t, reads: Readings, dfr):
    """The law's torques ``τ_m, τ_s`` at this tick's readings and what the observer update needs (:class:`Aux`)."""
    law = law_of(p.inner)
    parts = split(state, layout(p))
    cm, cs = model_terms(p.ctl_m, reads.q_m, reads.qd_m), model_terms(p.ctl_s, reads.q_s, reads.qd_s)
    channel = {}
    if p.force_channel == "analytic":
        dfr_h, dfr_e = dfr
    elif p.force_channel == "zero":
        dfr_h, dfr_e = np.zeros(p.r), np.zeros(p.r)
    else:
        fr_h, fr_e = _intended(p, reads, cm, cs)
        dfr_h = velocity_step(parts["fr_h"], parts["dfr_h"], fr_h, p.rate, p.a_fr_h)
        dfr_e = velocity_step(parts["fr_e"], parts["dfr_e"], fr_e, p.rate, p.a_fr_e)
        channel = {"fr_h": fr_h, "dfr_h": dfr_h, "fr_e": fr_e, "dfr_e": dfr_e}
    cmeas = Measurement(t, reads.q_m, reads.qd_m, reads.q_s, reads.qd_s, reads.f_h, reads.f_e, dfr_h, dfr_e,
                        np.zeros(0))
    tau_m, tau_s, u, sig = law.command(p.inner, parts["inner"], cmeas, cm, cs)
    return tau_m, tau_s, Aux(cmeas, cm, cs, parts, channel, u, sig)


def tick_observe(p: TickParams, aux: Aux, tau_m=None, tau_s=None, applied=True) -> np.ndarray:
    """The tick's next state: the observers stepped (forward Euler) with the law's own torques, or, where
    ``applied`` (a flag: a number or a traced value; True by default when torques are given), with the torques
    ``τ_m, τ_s`` the actuators applied."""
    law = law_of(p.inner)
    u = aux.u
    if tau_m is not None:
        u_app = law.observer_input(p.inner, aux.meas, aux.tm, aux.ts, tau_m, tau_s)
        u = _blend(applied, u_app, u)
    inner = aux.parts["inner"]
    nxt = dict(aux.parts, **aux.channel)
    nxt["inner"] = inner + law.observe(p.inner, inner, aux.meas, aux.tm, aux.ts, u, aux.sig) / p.rate
    return join(nxt, layout(p))


def _blend(flag, a, b):
    """``a`` where ``flag`` holds, else ``b``: for a number, the choice; for a traced flag, ``flag·a + (1 − flag)·b``
    (arrays or tuples of arrays alike)."""
    if not is_traced(flag):
        return a if flag else b
    if isinstance(a, tuple):
        return tuple(_blend(flag, x, y) for x, y in zip(a, b))
    return flag * a + (1.0 - flag) * b


def tick_params(controller, *, rate_hz: float, force_channel: str, anchors=None, velocity_cutoffs=(0.0, 0.0),
                sees_command: bool = True) -> TickParams:
    """The :class:`TickParams` of a built controller (:class:`~bilateral.control.base.Controller`) at ``rate_hz``.

    ``anchors``: the controller's estimate of the contact anchors ``(x_h⁰, x_e⁰)``
    (zeros by default); ``velocity_cutoffs``: the ḟ^r filters' cutoffs (rad/s) of
    the reconstructed channel, master's then slave's.
    """
    from bilateral.models.sensors import filter_factor
    if force_channel not in FORCE_CHANNELS:
        raise ValueError(f"force channel must be one of {', '.join(FORCE_CHANNELS)} (got {force_channel!r})")
    r = controller.master.r
    T = 1.0 / rate_hz
    anchors = anchors or (np.zeros(r), np.zeros(r))
    return TickParams(controller.params, traceable_or_robot(controller.master), traceable_or_robot(controller.slave),
                      controller.model, float(rate_hz), force_channel, np.asarray(anchors[0], dtype=float),
                      np.asarray(anchors[1], dtype=float), filter_factor(velocity_cutoffs[0], T),
                      filter_factor(velocity_cutoffs[1], T), bool(sees_command), int(controller.state_size),
                      int(controller.master.n), int(controller.slave.n), int(r))


def traceable_or_robot(robot):
    """The robot's traceable model where it has one (what the kernels take), else the robot itself."""
    fn = getattr(robot, "traceable_model", None)
    return fn() if fn is not None else robot
