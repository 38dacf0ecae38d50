"""Site-local (decentralised) bilateral laws, the passivity layer around them, and their simulation.

The four laws of the paper cancel both robots' dynamics in one centralised map
(27): whatever runs it needs both robots' readings of the same instant, which a
network cannot give. A **site-local** law is written as two halves, one per
site. Each half uses only its own robot's readings (``q̃, v, f̃`` and the torque
its actuators applied, :class:`SiteReading`) and the newest packet that reached
it from the other site, and runs at the site of its robot. Per tick, at each
site (:class:`SiteLaw`):

1. :meth:`SiteLaw.coupling`: from the reading and the packet received, the
   **coupling force** ``F_c`` (r values, task space) the channel applies to the
   robot, the half's next state and the **payload** it sends to the other site;
2. the **passivity layer** (:func:`bilateral.control.passivity.port_step`): the
   port's passivity observer on the power ``−F_c·ẋ`` (ẋ = J v) and, where the law
   runs with ``passivity = "tdpa"``, its passivity controller, the damping that
   keeps the port's observed energy ``W = E_in(peer) − E_out ≥ 0``; the peer's
   ``E_in`` arrives as the last value of every payload (the wrapper appends the
   site's own). Without the controller the observer still runs and is logged:
   ``W < 0`` says when a channel generated energy;
3. :meth:`SiteLaw.torque`: the joint torque with the (corrected) coupling force,
   and the half's observers stepped.

The energies are counted in the slave's units: the master's power is divided by
``α β`` (a scaled teleoperator with ``x_m = α x_s``, ``f_h = −β f_e`` is lossless
in those units).

**Simulation** (:class:`SiteLocalController`, sampled mode only): both halves
tick by tick, each robot's sensors and actuators as in
:mod:`bilateral.control.realistic` (:mod:`bilateral.models.chain`), the payloads
through the scenario's network in both directions. A packet sent at tick k
with a delay of d ticks is read at tick k + max(d, 1): two sites cannot use
each other's packets of the same tick (that would be an algebraic loop); the
channel's jitter and loss (:mod:`bilateral.models.network`) as for the
centralised laws. The ``commands`` channel
carries the payloads from the site of ``network.placement`` (the master when it
says none), the ``measurements`` channel the other way. Before the first
packet arrives a site reads the other's payload at rest at its initial state.

Logged per tick, per site (``m``/``s``): the law's signals, the commanded and
applied torques' saturation, the readings, and ``passivity_m``/``passivity_s``:
the port's state (:data:`bilateral.control.passivity.PORT`: E_in, E_out, the
energy its controller dissipated, the damping of the tick and W).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import NamedTuple

import numpy as np

from bilateral.control.base import WRAPPERS, Law, law_of
from bilateral.control.passivity import PORT, port_state, port_step
from bilateral.control.realistic import AroundLaw, pick
from bilateral.control.tick import traceable_or_robot
from bilateral.models.chain import (
    Chain,
    actuate,
    initial_state,
    join,
    rest_packet,
    sense,
    split,
    unpack,
)
from bilateral.models.chain import state_size as chain_size
from bilateral.models.network import (
    KERNEL_DELAY_LINE_VALUES,
    MAX_HISTORY_TICKS,
    Channel,
    Network,
    oldest_age,
    receive_ages,
    youngest_age,
)
from bilateral.models.noise import STREAMS, sensor_noise
from bilateral.models.ops import mv
from bilateral.models.robots.base import model_terms

SITES = ("master", "slave")

PASSIVITY = ("none", "tdpa")
#: the readings logged, in order (the standard trajectory's reading columns)
READING_SIGNALS = ("q_m_meas", "qd_m_meas", "f_h_meas", "q_s_meas", "qd_s_meas", "f_e_meas")


class SiteReading(NamedTuple):
    """What a site reads of its own robot at one tick."""

    q: np.ndarray        #: joint angles (the encoders)
    qd: np.ndarray       #: joint speeds (the velocity estimate)
    f: np.ndarray        #: its contact force (the force sensor): f_h at the master, f_e at the slave
    applied: np.ndarray  #: the torque its actuators applied over the tick that ended at the reading


class ChannelParams(NamedTuple):
    """The passivity layer of a site-local law (every site-local law's parameters have one, ``channel``)."""

    tdpa: bool           #: the passivity controllers run (else the observers only)
    damping_max: float   #: the cap on their damping, N·s/m


class SiteLaw(Law):
    """A site-local bilateral law: two halves, one per site (module docstring).

    Beside :class:`~bilateral.control.base.Law`'s ``name``, ``settings``,
    ``Params`` and :meth:`params` (whose result has a ``channel`` field,
    :class:`ChannelParams`), a site-local law gives, per site (``"master"`` or
    ``"slave"``):

    :meth:`payload_size`, :meth:`local_state_size`, :meth:`site_signals`
        what it sends, the size of its state, its logged signals;
    :meth:`local_init`
        its state and the payload it would send at rest at its first reading;
    :meth:`coupling`, :meth:`torque`
        the tick, split where the passivity layer acts on the coupling force.

    Every function is written with numpy and :mod:`bilateral.models.ops` (the
    simulator traces them). The centralised :meth:`command` does not exist.
    """

    site_local = True

    @staticmethod
    def payload_size(p, site: str) -> int:
        raise NotImplementedError

    @staticmethod
    def local_state_size(p, site: str) -> int:
        return 0

    @staticmethod
    def site_signals(p, site: str) -> tuple:
        return ()

    @staticmethod
    def local_init(p, site: str, reading: SiteReading, terms):
        raise NotImplementedError

    @staticmethod
    def port_in_law(p, site: str) -> bool:
        """True where the law runs this site's port itself (:meth:`coupling_port`: a passivity controller of
        admittance causality acts inside the law, on what the coupling outputs)."""
        return False

    @staticmethod
    def coupling_port(p, site: str, state, port, reading: SiteReading, received, terms, T: float, cap: float,
                      scale: float):
        """``(F_c, next state, payload, next port)``, where :meth:`port_in_law`; ``received`` with its E_in."""
        raise NotImplementedError

    @staticmethod
    def coupling(p, site: str, state, reading: SiteReading, received, terms, T: float):
        """``(F_c, next state, payload)``: the coupling force on the robot (task space), the half's state after
        the coupling, what it sends. ``received``: the other site's newest payload (its energy cut off)."""
        raise NotImplementedError

    @staticmethod
    def torque(p, site: str, state, reading: SiteReading, terms, force, T: float):
        """``(τ, next state, signals)``: the joint torque with the coupling force ``force`` (after the passivity
        layer), the half's observers stepped, its logged signals (flat)."""
        raise NotImplementedError

    @staticmethod
    def command(p, state, meas, tm, ts):
        raise TypeError("a site-local law has no centralised command: it runs as two halves "
                        "(bilateral.control.sitelocal.SiteLocalController, or the two sites of bilateral teleop)")


def is_site_local(law) -> bool:
    """True for a registered site-local law (a :class:`SiteLaw`)."""
    return bool(getattr(law, "site_local", False))


class SiteLocalParams(NamedTuple):
    """The simulation wrapper's parameters as its law takes them (sizes and flags: structure)."""

    inner: object             #: the site-local law's parameters
    ctl_m: object             #: the controller's robot models (traceable parameters or robot objects)
    ctl_s: object
    chain_m: Chain
    chain_s: Chain
    T: float                  #: the tick, s
    scale_m: float            #: 1 / (α β): the master's power in the slave's units
    w_m: int                  #: a master → slave packet's values (the payload and E_in)
    w_s: int
    hist_m: int               #: master → slave packets kept (the oldest age the channel delivers)
    min_m: int                #: the youngest age a master → slave packet arrives with (≥ 1)
    hist_s: int
    min_s: int
    hold_m: bool              #: the slave holds the last master packet when none is new (else zeros)
    hold_s: bool


def state_layout(p: SiteLocalParams) -> list:
    law = law_of(p.inner)
    return [("local_m", law.local_state_size(p.inner, "master")), ("local_s", law.local_state_size(p.inner, "slave")),
            ("chain_m", chain_size(p.chain_m)), ("chain_s", chain_size(p.chain_s)),
            ("port_m", len(PORT)), ("port_s", len(PORT)),
            ("sent_m", p.hist_m * p.w_m), ("held_s", p.w_m), ("sent_s", p.hist_s * p.w_s), ("held_m", p.w_s)]


def input_layout(p: SiteLocalParams) -> list:
    """The external inputs per tick: unit force noise, the age of the packet new at each site (−1: none)."""
    return [("noise_h", p.chain_m.r if p.chain_m.noisy else 0), ("noise_e", p.chain_s.r if p.chain_s.noisy else 0),
            ("age_at_s", 1), ("age_at_m", 1)]


def _rows(flat, count, width):
    return [flat[j * width:(j + 1) * width] for j in range(count)]


def _receive(rows, age, youngest, fallback):
    """The packet of ``age`` ticks (rows[j]: sent j + 1 ticks ago), ``fallback`` for −1: only the ages the channel
    can deliver (``youngest`` … len(rows)) are candidates."""
    return pick(rows[youngest - 1:], age - youngest, fallback)


class HalfParams(NamedTuple):
    """One site's half as its tick takes it: the law's parameters, the site, its robot model, the tick."""

    inner: object             #: the site-local law's parameters
    site: str                 #: "master" or "slave"
    ctl: object               #: the site's model of its robot (traceable parameters or a robot object)
    T: float                  #: the tick, s
    scale: float              #: the port's power in the channel's (slave's) units: 1 / (α β) at the master


def half_tick(h: HalfParams, state, port, reading: SiteReading, received):
    """One tick of one site's half (module docstring, steps 1-3): ``(τ, next state, next port, payload with its
    E_in, signals (:func:`half_signals`))``; ``received``: the other site's newest payload, its E_in last. What
    the simulation runs at both sites, and what a site of the real loop runs at its own."""
    law = law_of(h.inner)
    terms = model_terms(h.ctl, reading.q, reading.qd)
    ch = h.inner.channel
    cap = ch.damping_max if ch.tdpa else 0.0
    if law.port_in_law(h.inner, h.site):          # the law runs its port itself (admittance causality)
        force, local, payload, port = law.coupling_port(h.inner, h.site, state, port, reading, received, terms,
                                                        h.T, cap, h.scale)
    else:
        force, local, payload = law.coupling(h.inner, h.site, state, reading, received[:-1], terms, h.T)
        port, force, _ = port_step(port, force, mv(terms.J, reading.qd), received[-1], h.T, cap, True, h.scale)
    tau, local, sig = law.torque(h.inner, h.site, local, reading, terms, force, h.T)
    return tau, local, port, np.concatenate((payload, port[PORT.E_IN:PORT.E_IN + 1])), np.concatenate((sig, force))


def half_signals(inner, site: str, r: int) -> tuple:
    """``(name, size)`` of a half's logged signals: its law's, then ``coupling_m`` / ``coupling_s``, the coupling
    force its robot got (task space, r values, after the passivity controller)."""
    law = law_of(inner)
    return tuple(law.site_signals(inner, site)) + ((f"coupling_{site[0]}", int(r)),)


def half_init(h: HalfParams, reading: SiteReading):
    """A half at its first reading: its state and the payload it sends at rest (its E_in zero)."""
    local, payload = law_of(h.inner).local_init(h.inner, h.site, reading, model_terms(h.ctl, reading.q, reading.qd))
    return np.asarray(local), np.concatenate((np.asarray(payload), np.zeros(1)))


def halves(p: SiteLocalParams) -> dict:
    """The :class:`HalfParams` of both sites, by tag (``"m"``, ``"s"``)."""
    return {"m": HalfParams(p.inner, "master", p.ctl_m, p.T, p.scale_m), "s": HalfParams(p.inner, "slave", p.ctl_s,
                                                                                        p.T, 1.0)}


def sitelocal_law(p: SiteLocalParams, state, meas, tm, ts):
    """One tick of both sites (module docstring): the applied torques, the next state and the logged signals."""
    parts = split(state, state_layout(p))
    ext = split(meas.ext, input_layout(p))
    nxt = dict(parts)
    reads = {}
    for tag, chain, q, qd, f, w in (("m", p.chain_m, meas.q_m, meas.qd_m, meas.f_h, ext["noise_h"]),
                                    ("s", p.chain_s, meas.q_s, meas.qd_s, meas.f_e, ext["noise_e"])):
        pkt, nxt[f"chain_{tag}"] = sense(chain, parts[f"chain_{tag}"], q, qd, f, w if chain.noisy else None)
        reads[tag] = SiteReading(*unpack(chain, pkt))
    rows_m, rows_s = _rows(parts["sent_m"], p.hist_m, p.w_m), _rows(parts["sent_s"], p.hist_s, p.w_s)
    got = {"s": _receive(rows_m, ext["age_at_s"][0], p.min_m, parts["held_s"] if p.hold_m else np.zeros(p.w_m)),
           "m": _receive(rows_s, ext["age_at_m"][0], p.min_s, parts["held_m"] if p.hold_s else np.zeros(p.w_s))}
    nxt["held_s"], nxt["held_m"] = got["s"], got["m"]
    applied, flags, commanded, payloads, sigs = {}, {}, {}, {}, {}
    for tag, h in halves(p).items():
        chain = p.chain_m if tag == "m" else p.chain_s
        tau, nxt[f"local_{tag}"], nxt[f"port_{tag}"], payloads[tag], sigs[tag] = half_tick(
            h, parts[f"local_{tag}"], parts[f"port_{tag}"], reads[tag], got[tag])
        commanded[tag] = tau
        applied[tag], flags[tag], nxt[f"chain_{tag}"] = actuate(chain, nxt[f"chain_{tag}"], tau)
    if p.hist_m:
        nxt["sent_m"] = np.concatenate([payloads["m"]] + rows_m[:p.hist_m - 1])
    if p.hist_s:
        nxt["sent_s"] = np.concatenate([payloads["s"]] + rows_s[:p.hist_s - 1])
    rm, rs = reads["m"], reads["s"]
    signals = np.concatenate((sigs["m"], sigs["s"], commanded["m"], commanded["s"], flags["m"], flags["s"],
                              rm.q, rm.qd, rm.f, rs.q, rs.qd, rs.f, nxt["port_m"], nxt["port_s"]))
    return applied["m"], applied["s"], join(nxt, state_layout(p)), signals


WRAPPERS[SiteLocalParams] = sitelocal_law


def energy_reserve(p: SiteLocalParams, state, joules: float) -> np.ndarray:
    """``state`` with ``joules`` more in each port's E_in, wherever the loop holds it (the ports, the payloads in
    flight and held), and so in each port's observed energy W: the channel at rest with a passive reserve. At
    rest W is zero and the passivity controller sits on its threshold; with a reserve it is idle."""
    parts = split(np.array(state, dtype=float), state_layout(p))
    for tag in ("m", "s"):
        parts[f"port_{tag}"][PORT.E_IN] += joules
        parts[f"port_{tag}"][PORT.W] += joules
    for sent, width, count, held in (("sent_m", p.w_m, p.hist_m, "held_s"), ("sent_s", p.w_s, p.hist_s, "held_m")):
        for j in range(count):
            parts[sent][(j + 1) * width - 1] += joules      # a payload's last value is its site's E_in
        parts[held][-1] += joules
    return np.asarray(join(parts, state_layout(p)), dtype=float)


def directions(network: Network) -> dict:
    """The channel of each direction, ``{"to_slave": Channel, "to_master": Channel}`` (module docstring)."""
    if network.placement == "slave":
        return {"to_slave": network.measurements, "to_master": network.commands}
    if network.placement == "master":
        return {"to_slave": network.commands, "to_master": network.measurements}
    return {"to_slave": Channel(), "to_master": Channel()}


def _youngest(ch: Channel, rate_hz: float) -> int:
    """The least age (ticks) a packet of ``ch`` arrives with: its delay, one tick at least."""
    return max(1, youngest_age(ch, rate_hz))


@dataclass(frozen=True)
class SiteLocalController(AroundLaw):
    """A site-local law (``inner``: a built :class:`~bilateral.control.base.Controller` whose law is a
    :class:`SiteLaw`) run as two sites with their sensors, actuators and the network (module docstring)."""

    inner: object
    sensors_master: object
    sensors_slave: object
    actuator_master: object
    actuator_slave: object
    network: Network
    rate_hz: float
    q_m0: np.ndarray
    q_s0: np.ndarray
    seed: int = 0
    name: str = field(init=False)
    discrete = True           #: the law returns the next tick's state (sampled mode only)
    sampled_only = "is site-local: each site runs its half tick by tick, so it"

    def __post_init__(self):
        object.__setattr__(self, "name", self.inner.name)
        if not is_site_local(self.inner.law):
            raise ValueError(f"the {self.inner.name} controller is not a site-local law")
        if not (np.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"rate_hz must be > 0 (got {self.rate_hz})")
        p = self.params
        for h in (p.hist_m, p.hist_s):
            if h > MAX_HISTORY_TICKS:
                raise ValueError(f"a delay of {h} ticks is longer than the {MAX_HISTORY_TICKS} ticks of history "
                                 "a run keeps (lower the delay, the jitter bound or the rate)")

    @property
    def law(self):
        return self.inner.law

    @property
    def prefers_python(self) -> str | None:
        """Why ``engine = "auto"`` runs this on the python engine (None: the kernels are worth compiling)."""
        p = self.params
        kept = p.hist_m * p.w_m + p.hist_s * p.w_s
        if kept > KERNEL_DELAY_LINE_VALUES:
            return (f"a delay line of {kept} values compiles slower than it runs in Python "
                    f"(more than {KERNEL_DELAY_LINE_VALUES})")
        return None

    @property
    def signal_names(self) -> tuple:
        ip = self.inner.params
        own = tuple(n for site in SITES for n, _ in half_signals(ip, site, self.master.r))
        return own + ("tau_cmd_m", "tau_cmd_s", "saturated_m", "saturated_s") + READING_SIGNALS + \
            ("passivity_m", "passivity_s")

    @property
    def signal_sizes(self) -> tuple:
        ip = self.inner.params
        own = tuple(int(k) for site in SITES for _, k in half_signals(ip, site, self.master.r))
        n_m, n_s, r = self.master.n, self.slave.n, self.master.r
        return own + (n_m, n_s, n_m, n_s, n_m, n_m, r, n_s, n_s, r, len(PORT), len(PORT))

    @property
    def state_size(self) -> int:
        return sum(size for _, size in state_layout(self.params))

    @cached_property
    def params(self) -> SiteLocalParams:
        law, ip = self.inner.law, self.inner.params
        cm, cs = self.chain("master"), self.chain("slave")
        d = directions(self.network)
        model = self.inner.model
        ab = model.alpha * model.beta
        if not (np.isfinite(ab) and ab > 0):
            raise ValueError(f"α β must be > 0 for the channel's energies (got α = {model.alpha:g}, β = {model.beta:g})")
        ys, ym = _youngest(d["to_slave"], self.rate_hz), _youngest(d["to_master"], self.rate_hz)
        return SiteLocalParams(ip, traceable_or_robot(self.master), traceable_or_robot(self.slave), cm, cs,
                               1.0 / self.rate_hz, 1.0 / ab, law.payload_size(ip, "master") + 1,
                               law.payload_size(ip, "slave") + 1,
                               max(ys, oldest_age(d["to_slave"], self.rate_hz)), ys,
                               max(ym, oldest_age(d["to_master"], self.rate_hz)), ym,
                               d["to_slave"].on_loss == "hold", d["to_master"].on_loss == "hold")

    def _rest(self, chain: Chain, model, q, qd, f):
        """The chain's state before tick 0 and the robot's packet at rest
        (:func:`~bilateral.models.chain.rest_packet`: no noise), with the torque that held it, the gravity of the
        site's model."""
        tau0 = np.asarray(model_terms(model, rest_packet(chain, q, np.zeros(chain.n), np.zeros(chain.r),
                                                         np.zeros(chain.n))[:chain.n], np.zeros(chain.n)).G, float)
        return initial_state(chain, q, qd, f, tau0), rest_packet(chain, q, qd, f, tau0)

    def init(self, meas, tm, ts):
        """The state at tick 0: every filter at rest at the initial reading, each half started at its first
        reading (tick 0's), the histories full of the payload each site sends at rest (its rest packet's: as if
        the sites had been exchanging packets at rest before tick 0)."""
        p = self.params
        ext = split(meas.ext, input_layout(p))
        values = {}
        hp = halves(p)
        for tag, chain, ctl, q, qd, f, w in (
                ("m", p.chain_m, p.ctl_m, meas.q_m, meas.qd_m, meas.f_h, ext["noise_h"]),
                ("s", p.chain_s, p.ctl_s, meas.q_s, meas.qd_s, meas.f_e, ext["noise_e"])):
            values[f"chain_{tag}"], rest = self._rest(chain, ctl, q, qd, f)
            pkt, _ = sense(chain, values[f"chain_{tag}"], q, qd, f, w if chain.noisy else None)
            values[f"local_{tag}"] = half_init(hp[tag], SiteReading(*unpack(chain, pkt)))[0]
            sent = half_init(hp[tag], SiteReading(*unpack(chain, rest)))[1]
            values[f"port_{tag}"] = port_state()
            hist = p.hist_m if tag == "m" else p.hist_s
            values[f"sent_{tag}"] = np.tile(sent, hist)
            values["held_s" if tag == "m" else "held_m"] = sent
        return join(values, state_layout(p))

    def external_inputs(self, rows: int) -> np.ndarray:
        """Unit force noise and, per site, the age of the packet new at each tick (module docstring)."""
        from bilateral.models.network import arrival_ticks
        p = self.params
        ticks = np.arange(rows)
        cols = []
        for robot, chain in (("master", p.chain_m), ("slave", p.chain_s)):
            if chain.noisy:
                cols.append(sensor_noise(self.seed, robot, ticks, chain.r))
        d = directions(self.network)
        names = {"to_slave": "commands", "to_master": "measurements"}   # the streams of a lock-step run's link
        for key in ("to_slave", "to_master"):
            arrive = np.maximum(arrival_ticks(d[key], rows, self.rate_hz, self.seed, STREAMS[names[key]]), ticks + 1)
            cols.append(receive_ages(arrive).reshape(-1, 1))
        return np.concatenate(cols, axis=1)

    def evaluate(self, state, meas, tm, ts):
        return sitelocal_law(self.params, state, meas, tm, ts)


__all__ = ["SiteLaw", "SiteReading", "ChannelParams", "SiteLocalController", "SiteLocalParams", "sitelocal_law",
           "HalfParams", "half_tick", "half_init", "halves", "half_signals",
           "is_site_local", "directions", "PASSIVITY", "energy_reserve"]
