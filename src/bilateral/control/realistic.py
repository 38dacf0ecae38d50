"""A controller as a real teleoperator runs it: sensors, actuators and a network around any registered law.

:class:`RealisticController` wraps a controller (``inner``) in the effects the
paper leaves out, once per controller tick (sampled mode only). It is composed
of the functions each site of a real two-site loop runs, so that a lock-step
run of the sites (:mod:`bilateral.realtime`) takes the same numbers:

1. **Sensing at each robot's site** (:func:`bilateral.models.chain.sense`):
   encoder quantisation, a velocity estimate, a noisy, biased, filtered force
   sensor, a measurement delay. Each robot's packet of tick k is
   ``[q̃, v, f̃, τ_a]``: its readings and the torque its actuators applied over
   the tick that ended at the reading.
2. **What the controller reads**: the local robot's packet as its sensors give
   it; the remote robot's through the ``measurements`` channel of
   :mod:`bilateral.models.network` (its age per tick is an external input,
   computed before the run from the seed), held or zeroed when nothing new
   arrived (before the first arrival: the remote robot's packet at rest at its
   initial state).
3. **The controller's tick** (:mod:`bilateral.control.tick`): the force channel
   ``ḟ^r``, then the inner law's command at the readings with the controller's
   own robot models.
4. **The commands**: the local robot's at once, the remote robot's through the
   ``commands`` channel (held or zeroed likewise; before the first arrival the
   remote actuator holds ``τ₋₁``, the gravity torque of the controller's model
   at the initial reading).
5. **Actuation** (:func:`bilateral.models.chain.actuate`): saturation, then
   lag; the applied torque moves the plant.
6. **The observers** of the inner law take, per robot, the torque the
   controller knows was applied: the local robot's of this tick where it reads
   its sensors without delay (after its actuators applied it), else the torque
   in the packet it read; with ideal actuators and nothing delayed or remote,
   the law's own command (``sees_command``). Their state takes one forward-Euler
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

from bilateral.control.base import WRAPPERS
from bilateral.control.tick import FORCE_CHANNELS, Readings, TickParams, tick_command, tick_init, tick_observe, tick_params
from bilateral.control.tick import layout as tick_layout
from bilateral.models.chain import (
    Chain,
    actuate,
    chain_of,
    initial_state,
    join,
    packet_width,
    rest_packet,
    sense,
    split,
    unpack,
)
from bilateral.models.chain import state_size as chain_size
from bilateral.models.network import (
    KERNEL_DELAY_LINE_VALUES,
    MAX_HISTORY_TICKS,
    Network,
    arrival_ticks,
    oldest_age,
    receive_ages,
    youngest_age,
)
from bilateral.models.noise import STREAMS, sensor_noise
from bilateral.models.ops import equal, is_traced, less
from bilateral.models.robots.base import model_terms

__all__ = ["FORCE_CHANNELS", "AroundLaw", "RealisticController", "RealisticParams", "realistic_law", "pick"]

#: the readings the wrapper logs, in order (the standard trajectory's reading columns)
READING_SIGNALS = ("q_m_meas", "qd_m_meas", "f_h_meas", "q_s_meas", "qd_s_meas", "f_e_meas")


class RealisticParams(NamedTuple):
    """The wrapper's parameters as its law takes them (flags, sizes and where the robots are: structure)."""

    tick: TickParams          #: the controller's tick (the inner law, its models, the force channel)
    chain_m: Chain            #: the master's sensors and actuators
    chain_s: Chain
    remote: str               #: the robot at the other site than the controller: "master", "slave" or "none"
    history: int              #: packets of the remote robot kept (the oldest age its channel delivers)
    hold_measurements: bool   #: no new packet at a tick: hold the last one (else zeros)
    command_history: int      #: commands to the remote robot kept
    hold_commands: bool
    youngest: int = 0         #: the least age a remote packet arrives with (its channel's delay in ticks): the
    cmd_youngest: int = 0     #: candidates of a pick start there (a constant delay picks from one)


def _chains(p: RealisticParams):
    return (("m", p.chain_m), ("s", p.chain_s))


def state_layout(p: RealisticParams) -> list:
    """``(name, size)`` of the parts of the wrapper's state, in order."""
    remote = {"master": p.chain_m, "slave": p.chain_s}.get(p.remote)
    width = packet_width(remote) if remote is not None else 0
    n = remote.n if remote is not None else 0
    return [("tick", sum(k for _, k in tick_layout(p.tick))), ("chain_m", chain_size(p.chain_m)),
            ("chain_s", chain_size(p.chain_s)), ("hist", p.history * width), ("held", width),
            ("cmd", p.command_history * n), ("heldcmd", n)]


def input_layout(p: RealisticParams) -> list:
    """``(name, size)`` of the external inputs per tick: unit force noise, packet ages (−1: none new)."""
    remote = 1 if p.remote != "none" else 0
    return [("noise_h", p.tick.r if p.chain_m.noisy else 0), ("noise_e", p.tick.r if p.chain_s.noisy else 0),
            ("age", remote), ("cmd_age", remote)]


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


def _rows(flat, count, width):
    return [flat[j * width:(j + 1) * width] for j in range(count)]


def _read(p: RealisticParams, parts: dict, meas):
    """This tick's sensing at both robots and what reaches the controller: ``(readings, the torques in the
    packets read (master's, slave's), the remote robot's tag or None, the next state's parts so far)``."""
    ext = split(meas.ext, input_layout(p))
    nxt = dict(parts)
    packets = {}
    for tag, chain, q, qd, f, w in (("m", p.chain_m, meas.q_m, meas.qd_m, meas.f_h, ext["noise_h"]),
                                    ("s", p.chain_s, meas.q_s, meas.qd_s, meas.f_e, ext["noise_e"])):
        packets[tag], nxt[f"chain_{tag}"] = sense(chain, parts[f"chain_{tag}"], q, qd, f, w if chain.noisy else None)
    read = dict(packets)                                   # what reaches the controller
    remote = {"master": "m", "slave": "s"}.get(p.remote)
    if remote is not None:
        chain = p.chain_m if remote == "m" else p.chain_s
        width = packet_width(chain)
        rows = [packets[remote]] + _rows(parts["hist"], p.history, width)
        read[remote] = pick(rows[p.youngest:], ext["age"][0] - p.youngest,
                            parts["held"] if p.hold_measurements else np.zeros(width))
        if p.history:
            nxt["hist"] = np.concatenate(rows[:p.history])
        nxt["held"] = read[remote]
    (q_m, v_m, f_h, pkt_m), (q_s, v_s, f_e, pkt_s) = unpack(p.chain_m, read["m"]), unpack(p.chain_s, read["s"])
    return Readings(q_m, v_m, f_h, q_s, v_s, f_e), (pkt_m, pkt_s), remote, ext, nxt


def realistic_law(p: RealisticParams, state, meas, tm, ts):
    """One controller tick with sensors, network and actuators around the inner law (module docstring).

    ``meas`` holds the true state and contact forces (and ``ext``, this tick's
    external inputs); ``tm``, ``ts`` are not used (the controller's terms are its
    own models at the readings). Returns the torques applied to the plant
    ``τ_a,m, τ_a,s``, the state of the next tick and the logged signals: the
    inner law's, then the commanded torques, per-joint saturation flags and the
    readings the controller used (:data:`READING_SIGNALS`).
    """
    parts = split(state, state_layout(p))
    reads, (pkt_m, pkt_s), remote, ext, nxt = _read(p, parts, meas)
    q_m, v_m, f_h, q_s, v_s, f_e = reads
    tau_c_m, tau_c_s, aux = tick_command(p.tick, parts["tick"], meas.t, reads, (meas.dfr_h, meas.dfr_e))

    recv = {"m": tau_c_m, "s": tau_c_s}                   # what reaches the actuators
    if remote is not None:
        n = (p.chain_m if remote == "m" else p.chain_s).n
        cands = [recv[remote]] + _rows(parts["cmd"], p.command_history, n)
        recv[remote] = pick(cands[p.cmd_youngest:], ext["cmd_age"][0] - p.cmd_youngest,
                            parts["heldcmd"] if p.hold_commands else np.zeros(n))
        nxt["heldcmd"] = recv[remote]
        if p.command_history:
            nxt["cmd"] = np.concatenate(cands[:p.command_history])
    applied, flags = {}, {}
    for tag, chain in _chains(p):
        applied[tag], flags[tag], nxt[f"chain_{tag}"] = actuate(chain, nxt[f"chain_{tag}"], recv[tag])

    if p.tick.sees_command:
        nxt["tick"] = tick_observe(p.tick, aux)
    else:                                                  # the torque the controller knows was applied
        obs = {tag: applied[tag] if (tag != remote and chain.delay == 0) else pkt
               for (tag, chain), pkt in zip(_chains(p), (pkt_m, pkt_s))}
        nxt["tick"] = tick_observe(p.tick, aux, obs["m"], obs["s"])
    next_state = join(nxt, state_layout(p))
    signals = np.concatenate((aux.sig, tau_c_m, tau_c_s, flags["m"], flags["s"], q_m, v_m, f_h, q_s, v_s, f_e))
    return applied["m"], applied["s"], next_state, signals


WRAPPERS[RealisticParams] = realistic_law


class AroundLaw:
    """What a controller built around a law (``inner``) with each robot's sensors and actuators at ``rate_hz``
    shares: its robots and style are the law's, each robot's chain is made here."""

    @property
    def master(self):
        return self.inner.master

    @property
    def slave(self):
        return self.inner.slave

    @property
    def style(self):
        return self.inner.style

    def chain(self, robot: str) -> Chain:
        """The :class:`~bilateral.models.chain.Chain` of ``robot`` ("master" or "slave")."""
        m = robot == "master"
        rb = self.master if m else self.slave
        return chain_of(self.sensors_master if m else self.sensors_slave,
                        self.actuator_master if m else self.actuator_slave, rb.n, rb.r, self.rate_hz)


@dataclass(frozen=True)
class RealisticController(AroundLaw):
    """A controller with sensors, actuators and a network (module docstring).

    ``inner`` is a built controller (:class:`~bilateral.control.base.Controller`)
    on the controller's view of the system (its own robot models and assumed
    contact impedances).
    """

    inner: object
    sensors_master: object
    sensors_slave: object
    actuator_master: object
    actuator_slave: object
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
        p = self.params                                  # computed once, kept (cached_property)
        for h in (p.history, p.command_history):
            if h > MAX_HISTORY_TICKS:
                raise ValueError(f"a delay of {h} ticks is longer than the {MAX_HISTORY_TICKS} ticks of history "
                                 "a run keeps (lower the delay, the jitter bound or the rate)")

    # -- what the engine asks of a controller --------------------------------------------
    @property
    def prefers_python(self) -> str | None:
        """Why ``engine = "auto"`` runs this on the python engine (None: the kernels are worth compiling): a delay
        line longer than :data:`~bilateral.models.network.KERNEL_DELAY_LINE_VALUES` compiles slower than it
        runs."""
        p = self.params
        remote = {"master": p.chain_m, "slave": p.chain_s}.get(p.remote)
        if remote is None:
            return None
        kept = p.history * packet_width(remote) + p.command_history * remote.n
        if kept > KERNEL_DELAY_LINE_VALUES:
            return (f"a delay line of {kept} values compiles slower than it runs in Python "
                    f"(more than {KERNEL_DELAY_LINE_VALUES})")
        return None

    @property
    def signal_names(self) -> tuple:
        return tuple(self.inner.signal_names) + ("tau_cmd_m", "tau_cmd_s", "saturated_m", "saturated_s") + \
            READING_SIGNALS

    @property
    def signal_sizes(self) -> tuple:
        n_m, n_s, r = self.master.n, self.slave.n, self.master.r
        return tuple(self.inner.signal_sizes) + (n_m, n_s, n_m, n_s, n_m, n_m, r, n_s, n_s, r)

    @property
    def state_size(self) -> int:
        return sum(size for _, size in state_layout(self.params))

    def _anchor(self, robot, q0, anchor, chain):
        if anchor != "initial":
            return np.zeros(robot.r)
        return np.asarray(robot.h(rest_packet(chain, q0, np.zeros(robot.n), np.zeros(robot.r),
                                              np.zeros(robot.n))[:robot.n]), dtype=float)

    @cached_property
    def params(self) -> RealisticParams:
        cm, cs = self.chain("master"), self.chain("slave")
        net = self.network
        remote = net.remote or "none"
        local_delays = [c.delay for tag, c in (("master", cm), ("slave", cs)) if tag != remote]
        sees = cm.ideal and cs.ideal and remote == "none" and not any(local_delays)
        tick = tick_params(self.inner, rate_hz=self.rate_hz, force_channel=self.force_channel,
                           anchors=(self._anchor(self.master, self.q_m0, self.anchors[0], cm),
                                    self._anchor(self.slave, self.q_s0, self.anchors[1], cs)),
                           velocity_cutoffs=(self.sensors_master.force_rate_cutoff_rad_s,
                                             self.sensors_slave.force_rate_cutoff_rad_s), sees_command=sees)
        hist = oldest_age(net.measurements, self.rate_hz) if remote != "none" else 0
        cmds = oldest_age(net.commands, self.rate_hz) if remote != "none" else 0
        return RealisticParams(tick, cm, cs, remote, hist, net.measurements.on_loss == "hold", cmds,
                               net.commands.on_loss == "hold",
                               youngest_age(net.measurements, self.rate_hz) if remote != "none" else 0,
                               youngest_age(net.commands, self.rate_hz) if remote != "none" else 0)

    def rest_torque(self, robot: str, chain: Chain, q0) -> np.ndarray:
        """``τ₋₁``: the gravity torque of the controller's model of ``robot`` at its initial reading (what held it
        before tick 0)."""
        model = self.params.tick.ctl_m if robot == "master" else self.params.tick.ctl_s
        qt = rest_packet(chain, q0, np.zeros(chain.n), np.zeros(chain.r), np.zeros(chain.n))[:chain.n]
        return np.asarray(model_terms(model, qt, np.zeros(chain.n)).G, dtype=float)

    def init(self, meas, tm, ts):
        """The state at tick 0 (``meas``: the true state and tick 0's external inputs): every filter at rest at the
        initial reading, histories full of it, and the controller's tick started at the readings it has at tick 0
        (as a controller site starts at its first readings)."""
        p = self.params
        packets, values = {}, {}
        for tag, robot, chain, q, qd, f in (("m", "master", p.chain_m, meas.q_m, meas.qd_m, meas.f_h),
                                            ("s", "slave", p.chain_s, meas.q_s, meas.qd_s, meas.f_e)):
            tau0 = self.rest_torque(robot, chain, q)
            packets[tag] = rest_packet(chain, q, qd, f, tau0)
            values[f"chain_{tag}"] = initial_state(chain, q, qd, f, tau0)
        remote = {"master": "m", "slave": "s"}.get(p.remote)
        if remote is not None:
            held = packets[remote]
            tau0 = unpack(p.chain_m if remote == "m" else p.chain_s, held)[3]
            values.update(hist=np.tile(held, p.history), held=held, cmd=np.tile(tau0, p.command_history),
                          heldcmd=tau0)
        values["tick"] = np.zeros(sum(k for _, k in tick_layout(p.tick)))
        parts = split(join(values, state_layout(p)), state_layout(p))
        reads = _read(p, parts, meas)[0]                 # what the controller reads at tick 0
        values["tick"] = tick_init(p.tick, meas.t, reads, (meas.dfr_h, meas.dfr_e))
        return join(values, state_layout(p))

    def external_inputs(self, rows: int) -> np.ndarray:
        """The run's external inputs (:func:`input_layout`): unit force noise and packet ages, from ``seed``."""
        p = self.params
        ticks = np.arange(rows)
        cols = []
        for robot, chain in (("master", p.chain_m), ("slave", p.chain_s)):
            if chain.noisy:
                cols.append(sensor_noise(self.seed, robot, ticks, chain.r))
        if p.remote != "none":
            for ch, name in ((self.network.measurements, "measurements"), (self.network.commands, "commands")):
                cols.append(receive_ages(arrival_ticks(ch, rows, self.rate_hz, self.seed,
                                                       STREAMS[name])).reshape(-1, 1))
        return np.concatenate(cols, axis=1) if cols else np.zeros((rows, 0))

    def evaluate(self, state, meas, tm, ts):
        return realistic_law(self.params, state, meas, tm, ts)
