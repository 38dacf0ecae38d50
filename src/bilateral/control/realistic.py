"""A controller as a real teleoperator runs it: sensors, actuators and a network around any of the four laws.

:class:`RealisticController` wraps a controller (``inner``) in the effects the
paper leaves out, once per controller tick (sampled mode only):

1. **Sensing at each robot's site** (:mod:`bilateral.models.sensors`): encoder
   quantisation, a velocity estimate, a noisy, biased, filtered force sensor.
   The packet of robot i at tick k is ``(q̃, v, f̃, τ_a)``: readings and the
   torque its actuators applied over the tick.
2. **What the controller reads**: the local robot's packet ``delay_ticks``
   old; the remote robot's packet through the ``measurements`` channel of
   :mod:`bilateral.models.network` (its age per tick is an external input,
   computed before the run from the seed), held or zeroed when nothing new
   arrived. The controller's robot terms are its *own* models evaluated at
   the readings, never at the true state.
3. **The force channel** ``ḟ^r`` that F_F of (26) needs: the plant's analytic
   value (``"analytic"``, an oracle, the paper), zero, or ``"reconstructed"``
   from the readings by inverting (3) with the controller's assumed B, K,
   ``f̂^r = f̃ + B ẋ̂ + K (x̂ − x̂⁰)``, and the same filtered derivative as the
   velocities (cutoff of that robot's ``velocity_cutoff_rad_s``).
4. **The inner law's torques** (its ``command``), sent to the actuators: the
   local robot's at once, the remote robot's through the ``commands`` channel.
5. **Actuation** (:mod:`bilateral.models.actuators`): saturation, then lag; the
   applied torque moves the plant.
6. **The observers** of the inner law are fed the torque *applied* to each
   robot at the time of the packet they read (its ``observer_input`` of the
   applied torques, then ``observe``), and their state takes one forward-Euler
   step, as in sampled mode without this wrapper.

The wrapper's state is discrete: the law returns the state of the next tick
(``discrete = True``: the loop copies it instead of integrating it). With every
effect ideal it reproduces the inner controller's sampled run.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import NamedTuple

import numpy as np

from bilateral.control.base import LAW_PARTS, Measurement
from bilateral.models.actuators import Actuator, saturate
from bilateral.models.interaction import intended_force
from bilateral.models.network import MAX_HISTORY_TICKS, Network, arrival_ticks, oldest_age, receive_ages
from bilateral.models.noise import STREAMS, standard_normal
from bilateral.models.ops import absolute, equal, greater, is_traced, less, mv, select
from bilateral.models.robots.base import model_terms
from bilateral.models.sensors import Sensors, filter_factor, lowpass_step, quantise, velocity_step

FORCE_CHANNELS = ("analytic", "zero", "reconstructed")


class SiteParams(NamedTuple):
    """One robot's measurement chain, actuator and link, as the law takes them (flags and sizes are structure)."""

    n: int
    step: np.ndarray          #: encoder Δ per joint (1 where exact)
    quantised: tuple          #: per joint: is it quantised
    velocity: str             #: "exact", "backward_difference" or "filtered"
    a_v: float                #: pole of the filtered derivative, exp(−g T)
    noisy: bool
    noise: np.ndarray         #: σ of the force noise per axis
    bias: np.ndarray          #: force bias per axis
    force_filtered: bool
    a_f: float                #: pole of the force low-pass
    limit: np.ndarray         #: torque limits (0 where unlimited)
    limited: tuple            #: per joint: is its torque limited
    lagged: bool
    a_lag: float              #: pole of the actuator lag
    remote: bool              #: the robot is at the other site than the controller
    delay: int                #: measurement delay, ticks
    history: int              #: packets of history kept (the oldest age that can be read)
    hold_measurements: bool   #: remote: hold the last packet when none is new (else zeros)
    command_history: int      #: remote: commands of history kept
    hold_commands: bool


class RealisticParams(NamedTuple):
    inner: object             #: the inner law's parameters
    ctl_m: object             #: the controller's own robot models (traceable parameters or robot objects)
    ctl_s: object
    site_m: SiteParams
    site_s: SiteParams
    rate: float               #: controller rate, Hz
    force_channel: str
    anchor_h: np.ndarray      #: the controller's estimate of the contact anchors x⁰ of (3)
    anchor_e: np.ndarray
    a_fr_h: float             #: pole of the filtered derivative of f̂_h^r
    a_fr_e: float
    observer_sees_command: bool   #: applied = commanded, read at once: feed the observers the command itself
    inner_size: int
    r: int


def _packet_width(site: SiteParams, r: int) -> int:
    return 3 * site.n + r


def state_layout(p: RealisticParams) -> list:
    """``(name, size)`` of the parts of the wrapper's state, in order."""
    parts = [("inner", p.inner_size)]
    for tag, site in (("m", p.site_m), ("s", p.site_s)):
        n = site.n
        parts += [(f"enc_{tag}", n if site.velocity != "exact" else 0),
                  (f"vel_{tag}", n if site.velocity == "filtered" else 0),
                  (f"force_{tag}", p.r if site.force_filtered else 0),
                  (f"lag_{tag}", n if site.lagged else 0),
                  (f"hist_{tag}", site.history * _packet_width(site, p.r)),
                  (f"held_{tag}", _packet_width(site, p.r) if site.remote else 0),
                  (f"cmd_{tag}", site.command_history * n),
                  (f"heldcmd_{tag}", n if site.remote else 0)]
    recon = p.force_channel == "reconstructed"
    parts += [("fr_h", p.r if recon else 0), ("dfr_h", p.r if recon else 0),
              ("fr_e", p.r if recon else 0), ("dfr_e", p.r if recon else 0)]
    return parts


def input_layout(p: RealisticParams) -> list:
    """``(name, size)`` of the external inputs per tick: unit force noise, packet ages (−1: none new)."""
    return [("noise_h", p.r if p.site_m.noisy else 0), ("noise_e", p.r if p.site_s.noisy else 0),
            ("age_m", 1 if p.site_m.remote else 0), ("age_s", 1 if p.site_s.remote else 0),
            ("cmd_age_m", 1 if p.site_m.remote else 0), ("cmd_age_s", 1 if p.site_s.remote else 0)]


def _split(v, layout):
    out, o = {}, 0
    for name, size in layout:
        out[name] = v[o:o + size]
        o += size
    return out


def pick(candidates, age, fallback):
    """``candidates[age]`` (a list of equal-length arrays, index = age in ticks), or ``fallback`` for age −1.

    On numbers this is indexing; on traced values (the age is an input of the
    kernels) a sum of the candidates weighted by ``age == j`` (0 or 1), and
    ``age < 0`` for the fallback: one comparison per candidate, then
    multiply-adds, several times cheaper in the kernels than a chain of selects
    per component.
    """
    if not is_traced(age):
        a = int(age)
        return fallback if a < 0 else candidates[a]
    out = less(age, 0.0) * fallback
    for j, cand in enumerate(candidates):
        out = out + equal(age, float(j)) * cand
    return out


def _sense(site: SiteParams, part, tag, q, qd, f, w, rate):
    """Readings of one robot at this tick: ``q̃, v, f̃`` and the filter states of the next tick."""
    qt = quantise(q, site.step, site.quantised) if any(site.quantised) else q
    nxt = {}
    if site.velocity == "exact":
        v = qd
    else:
        v = velocity_step(part[f"enc_{tag}"], part[f"vel_{tag}"] if site.velocity == "filtered" else 0.0, qt, rate,
                          site.a_v if site.velocity == "filtered" else 0.0)
        nxt[f"enc_{tag}"] = qt
        if site.velocity == "filtered":
            nxt[f"vel_{tag}"] = v
    u = f + site.bias + site.noise * w if site.noisy else f + site.bias
    if site.force_filtered:
        ft = lowpass_step(part[f"force_{tag}"], u, site.a_f)
        nxt[f"force_{tag}"] = ft
    else:
        ft = u
    return qt, v, ft, nxt


def _history_rows(flat, count, width):
    return [flat[j * width:(j + 1) * width] for j in range(count)]


def realistic_law(p: RealisticParams, state, meas, tm, ts):
    """One controller tick with sensors, network and actuators around the inner law (module docstring).

    Returns the torques applied to the plant ``τ_a,m, τ_a,s``, the state of the
    next tick and the logged signals: the inner law's, then the commanded
    torques, per-joint saturation flags, the force and velocity readings the
    controller used.
    """
    inner_cls = LAW_PARTS[type(p.inner)]
    layout = state_layout(p)
    part = _split(state, layout)
    ext = _split(meas.ext, input_layout(p))
    r = p.r
    nxt = {}
    reads, history = {}, {}
    for tag, site, q, qd, f, noise in (("m", p.site_m, meas.q_m, meas.qd_m, meas.f_h, ext["noise_h"]),
                                       ("s", p.site_s, meas.q_s, meas.qd_s, meas.f_e, ext["noise_e"])):
        w = noise if site.noisy else None
        qt, v, ft, filt = _sense(site, part, tag, q, qd, f, w, p.rate)
        nxt.update(filt)
        n, width = site.n, _packet_width(site, r)
        now = np.concatenate((qt, v, ft, np.zeros(n)))      # τ_a of this tick is not known yet
        rows = [now] + _history_rows(part[f"hist_{tag}"], site.history, width)
        if site.remote:
            age = ext[f"age_{tag}"][0]
            if site.delay:                                  # the remote site's own measurement delay
                age = select(less(age, 0.0), -1.0, age + site.delay)
            read = pick(rows, age, part[f"held_{tag}"] if site.hold_measurements else np.zeros(width))
            fresh = equal(age, 0.0)
        else:
            read = rows[site.delay]
            fresh = site.delay == 0
        reads[tag] = (read, fresh)
        history[tag] = rows

    (rm, fresh_m), (rs, fresh_s) = reads["m"], reads["s"]
    n_m, n_s = p.site_m.n, p.site_s.n
    q_m, v_m, f_h, tau_old_m = rm[:n_m], rm[n_m:2 * n_m], rm[2 * n_m:2 * n_m + r], rm[2 * n_m + r:]
    q_s, v_s, f_e, tau_old_s = rs[:n_s], rs[n_s:2 * n_s], rs[2 * n_s:2 * n_s + r], rs[2 * n_s + r:]
    cm = model_terms(p.ctl_m, q_m, v_m)
    cs = model_terms(p.ctl_s, q_s, v_s)
    model = p.inner.model

    if p.force_channel == "analytic":
        dfr_h, dfr_e = meas.dfr_h, meas.dfr_e
    elif p.force_channel == "zero":
        dfr_h, dfr_e = np.zeros(r), np.zeros(r)
    else:   # (3) inverted with the assumed impedances
        fr_h = intended_force(f_h, cm.x, mv(cm.J, v_m), model.b_h, model.k_h, p.anchor_h)
        fr_e = intended_force(f_e, cs.x, mv(cs.J, v_s), model.b_e, model.k_e, p.anchor_e)
        dfr_h = velocity_step(part["fr_h"], part["dfr_h"], fr_h, p.rate, p.a_fr_h)
        dfr_e = velocity_step(part["fr_e"], part["dfr_e"], fr_e, p.rate, p.a_fr_e)
        nxt.update(fr_h=fr_h, dfr_h=dfr_h, fr_e=fr_e, dfr_e=dfr_e)
    cmeas = Measurement(meas.t, q_m, v_m, q_s, v_s, f_h, f_e, dfr_h, dfr_e, np.zeros(0))

    inner_state = part["inner"]
    tau_c_m, tau_c_s, u_cmd, sig = inner_cls.command(p.inner, inner_state, cmeas, cm, cs)

    applied, flags = {}, {}
    for tag, site, tau_c in (("m", p.site_m, tau_c_m), ("s", p.site_s, tau_c_s)):
        if site.remote:
            cands = [tau_c] + _history_rows(part[f"cmd_{tag}"], site.command_history, site.n)
            held = part[f"heldcmd_{tag}"]
            recv = pick(cands, ext[f"cmd_age_{tag}"][0], held if site.hold_commands else np.zeros(site.n))
            nxt[f"heldcmd_{tag}"] = recv
            if site.command_history:
                nxt[f"cmd_{tag}"] = np.concatenate(cands[:site.command_history])
        else:
            recv = tau_c
        sat = saturate(recv, site.limit, site.limited)
        tau_a = lowpass_step(part[f"lag_{tag}"], sat, site.a_lag) if site.lagged else sat
        if site.lagged:
            nxt[f"lag_{tag}"] = tau_a
        applied[tag] = tau_a
        over = select(greater(absolute(recv), site.limit), np.ones(site.n), np.zeros(site.n))
        flags[tag] = np.array([over[i] if site.limited[i] else 0.0 for i in range(site.n)], dtype=over.dtype)
        rows = history[tag]
        if site.history:     # this tick's packet, now with its applied torque, then the older ones
            nxt[f"hist_{tag}"] = np.concatenate([rows[0][:2 * site.n + r], tau_a] + rows[1:site.history])
        if site.remote:
            read, fresh = reads[tag]
            nxt[f"held_{tag}"] = np.concatenate((read[:2 * site.n + r], select(fresh, tau_a, read[2 * site.n + r:])))

    if p.observer_sees_command:
        u = u_cmd
    else:
        tau_obs_m = select(fresh_m, applied["m"], tau_old_m)     # the applied torque of the packet read
        tau_obs_s = select(fresh_s, applied["s"], tau_old_s)
        u = inner_cls.observer_input(p.inner, cmeas, cm, cs, tau_obs_m, tau_obs_s)
    nxt["inner"] = inner_state + inner_cls.observe(p.inner, inner_state, cmeas, cm, cs, u, sig) / p.rate

    next_state = np.concatenate([np.zeros(0)] + [nxt[name] for name, size in layout if size])
    signals = np.concatenate((sig, tau_c_m, tau_c_s, flags["m"], flags["s"], f_h, f_e, v_m, v_s))
    return applied["m"], applied["s"], next_state, signals


@dataclass(frozen=True)
class RealisticController:
    """A controller with sensors, actuators and a network (module docstring); built by :meth:`build`.

    ``inner`` is one of the four controllers, built on the controller's view of
    the system (its own robot models and assumed contact impedances).
    """

    inner: object
    sensors_master: Sensors
    sensors_slave: Sensors
    actuator_master: Actuator
    actuator_slave: Actuator
    network: Network
    force_channel: str
    rate_hz: float
    q_m0: np.ndarray
    q_s0: np.ndarray
    anchors: tuple            #: ("initial" | "origin") of the operator and environment contacts
    seed: int = 0
    name: str = field(init=False)
    discrete = True           #: the law returns the next tick's state (sampled mode only)

    def __post_init__(self):
        object.__setattr__(self, "name", self.inner.name)
        if self.force_channel not in FORCE_CHANNELS:
            raise ValueError(f"force channel must be one of {', '.join(FORCE_CHANNELS)} (got {self.force_channel!r})")
        if not (np.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"rate_hz must be > 0 (got {self.rate_hz})")
        for site in (self.params.site_m, self.params.site_s):       # computed once, kept (cached_property)
            for h in (site.history, site.command_history):
                if h > MAX_HISTORY_TICKS:
                    raise ValueError(f"a delay of {h} ticks is longer than the {MAX_HISTORY_TICKS} ticks of history "
                                     "a run keeps (lower the delay, the jitter bound or the rate)")

    # -- what the engine asks of a controller --------------------------------------------
    @property
    def master(self):
        return self.inner.master

    @property
    def slave(self):
        return self.inner.slave

    law = staticmethod(realistic_law)
    Params = RealisticParams

    @property
    def style(self):
        return self.inner.style

    @property
    def signal_names(self) -> tuple:
        return tuple(self.inner.signal_names) + ("tau_cmd_m", "tau_cmd_s", "saturated_m", "saturated_s",
                                                 "f_h_meas", "f_e_meas", "qd_m_meas", "qd_s_meas")

    @property
    def signal_sizes(self) -> tuple:
        n_m, n_s, r = self.master.n, self.slave.n, self.master.r
        return tuple(self.inner.signal_sizes) + (n_m, n_s, n_m, n_s, r, r, n_m, n_s)

    @property
    def state_size(self) -> int:
        return sum(size for _, size in state_layout(self.params))

    def site_params(self, tag) -> SiteParams:
        robot = self.master if tag == "m" else self.slave
        sens = self.sensors_master if tag == "m" else self.sensors_slave
        act = self.actuator_master if tag == "m" else self.actuator_slave
        n, r, T = robot.n, robot.r, 1.0 / self.rate_hz
        remote = self.network.remote == ("master" if tag == "m" else "slave")
        step, quantised = sens.encoder(n)
        meas_ch, cmd_ch = self.network.measurements, self.network.commands
        history = sens.delay_ticks + (oldest_age(meas_ch, self.rate_hz) if remote else 0)
        limit = np.broadcast_to(act.torque_limit_Nm, (n,)).astype(float)
        return SiteParams(n, step, quantised, sens.velocity,
                          filter_factor(sens.velocity_cutoff_rad_s, T), sens.noisy,
                          np.broadcast_to(sens.force_noise_N, (r,)).astype(float),
                          np.broadcast_to(sens.force_bias_N, (r,)).astype(float),
                          sens.force_cutoff_rad_s > 0, filter_factor(sens.force_cutoff_rad_s, T), limit,
                          act.limited(n), act.lag_time_constant_s > 0, act.lag_factor(T), remote,
                          sens.delay_ticks, history, meas_ch.on_loss == "hold",
                          oldest_age(cmd_ch, self.rate_hz) if remote else 0, cmd_ch.on_loss == "hold")

    def _anchor(self, robot, q0, anchor, sens):
        if anchor != "initial":
            return np.zeros(robot.r)
        qt = quantise(np.asarray(q0, float), *sens.encoder(robot.n))
        return np.asarray(robot.h(qt), dtype=float)

    @cached_property
    def params(self) -> RealisticParams:
        sm, ss = self.site_params("m"), self.site_params("s")
        ideal_torque = not (any(sm.limited) or any(ss.limited) or sm.lagged or ss.lagged or sm.remote or ss.remote
                            or sm.delay or ss.delay)
        T = 1.0 / self.rate_hz
        return RealisticParams(
            self.inner.params, _model(self.master), _model(self.slave), sm, ss, float(self.rate_hz),
            self.force_channel,
            self._anchor(self.master, self.q_m0, self.anchors[0], self.sensors_master),
            self._anchor(self.slave, self.q_s0, self.anchors[1], self.sensors_slave),
            filter_factor(self.sensors_master.velocity_cutoff_rad_s, T),
            filter_factor(self.sensors_slave.velocity_cutoff_rad_s, T),
            ideal_torque, int(self.inner.state_size), int(self.master.r))

    def init(self, meas, tm, ts):
        """The state at tick 0: every filter at rest at the initial reading, histories full of it (module docstring)."""
        p = self.params
        r = p.r
        packets, gravity = {}, {}
        for tag, site, q, qd, f, robot in (("m", p.site_m, meas.q_m, meas.qd_m, meas.f_h, p.ctl_m),
                                           ("s", p.site_s, meas.q_s, meas.qd_s, meas.f_e, p.ctl_s)):
            qt = quantise(np.asarray(q, float), site.step, site.quantised)
            g = np.asarray(model_terms(robot, qt, np.zeros(site.n)).G, dtype=float)
            gravity[tag] = g
            packets[tag] = np.concatenate((qt, qd, f + site.bias, g))
        n_m, n_s = p.site_m.n, p.site_s.n
        pm, ps = packets["m"], packets["s"]
        cm = model_terms(p.ctl_m, pm[:n_m], pm[n_m:2 * n_m])
        cs = model_terms(p.ctl_s, ps[:n_s], ps[n_s:2 * n_s])
        f_h, f_e = pm[2 * n_m:2 * n_m + r], ps[2 * n_s:2 * n_s + r]
        analytic = p.force_channel == "analytic"
        cmeas = Measurement(meas.t, pm[:n_m], pm[n_m:2 * n_m], ps[:n_s], ps[n_s:2 * n_s], f_h, f_e,
                            meas.dfr_h if analytic else np.zeros(r), meas.dfr_e if analytic else np.zeros(r))
        model = p.inner.model
        values = {"inner": np.asarray(self.inner.init(cmeas, cm, cs), dtype=float)}
        for tag, site, packet in (("m", p.site_m, pm), ("s", p.site_s, ps)):
            n = site.n
            values.update({f"enc_{tag}": packet[:n], f"vel_{tag}": packet[n:2 * n],
                           f"force_{tag}": packet[2 * n:2 * n + r], f"lag_{tag}": gravity[tag],
                           f"hist_{tag}": np.tile(packet, site.history), f"held_{tag}": packet,
                           f"cmd_{tag}": np.tile(gravity[tag], site.command_history),
                           f"heldcmd_{tag}": gravity[tag]})
        values["fr_h"] = intended_force(f_h, cm.x, cm.J @ cmeas.qd_m, model.b_h, model.k_h, p.anchor_h)
        values["fr_e"] = intended_force(f_e, cs.x, cs.J @ cmeas.qd_s, model.b_e, model.k_e, p.anchor_e)
        values["dfr_h"], values["dfr_e"] = np.zeros(r), np.zeros(r)
        return np.concatenate([values[name][:size] if size else np.zeros(0) for name, size in state_layout(p)])

    def external_inputs(self, rows: int) -> np.ndarray:
        """The run's external inputs (:func:`input_layout`): unit force noise and packet ages, from ``seed``."""
        p = self.params
        ticks = np.arange(rows)
        sizes = dict(input_layout(p))
        cols = []
        noisy = sizes["noise_h"] + sizes["noise_e"]
        if noisy:                            # one stream: the master's axes, then the slave's
            cols.append(standard_normal(self.seed, STREAMS["force"], ticks, noisy))
        for tag in ("m", "s"):
            if sizes[f"age_{tag}"]:          # the remote robot: both channels
                for ch, name in ((self.network.measurements, "measurements"), (self.network.commands, "commands")):
                    cols.append(receive_ages(arrival_ticks(ch, rows, self.rate_hz, self.seed,
                                                           STREAMS[name])).reshape(-1, 1))
        # in the order of input_layout: noise (master, slave), then the one remote robot's two ages
        return np.concatenate(cols, axis=1) if cols else np.zeros((rows, 0))

    def evaluate(self, state, meas, tm, ts):
        return realistic_law(self.params, state, meas, tm, ts)


def _model(robot):
    fn = getattr(robot, "traceable_model", None)
    return fn() if fn is not None else robot
