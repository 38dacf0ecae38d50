"""The site's tick and a simulated device compiled: the functions of :mod:`bilateral.realtime.tick` and
:mod:`bilateral.realtime.devices` by numba, the equations they evaluate as C kernels.

The tick and the device are written once, in the subset numba compiles; where
they evaluate equations they call ``eval_*`` functions. This module compiles
them as they are (:data:`SITE_CALL`, :func:`bind_site`, :data:`DEVICE_CALLS`) and gives
the ``eval_*`` functions, for the evaluators built here, implementations that
call the kernels traced from the equations themselves (through
:func:`bilateral.sim.native.call_kernel`):

=================  ====================================================================
kernel             traced from
=================  ====================================================================
the tick's init    :func:`bilateral.control.tick.tick_init`
its command        :func:`bilateral.control.tick.tick_command` (torques, logged signals)
its step           the command and :func:`bilateral.control.tick.tick_observe` (next state)
the safe hold      :func:`bilateral.realtime.site.safe_hold`
a plant step       :func:`bilateral.sim.plants.project.robot_step` and the contact force
the sensors        :func:`bilateral.models.chain.sense`
the actuators      :func:`bilateral.models.chain.actuate`
=================  ====================================================================

The kernels are cached as every kernel is (:mod:`bilateral.sim.kernels`); the
compiled functions in the kernel cache's loop folder, stamped with the source
of the modules they hold (once per version of the package).
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import numpy as np
from numba import njit, typeof
from numba.core import types
from numba.extending import overload, register_jitable

from bilateral.models.signals import piece_index
from bilateral.realtime import devices as D
from bilateral.realtime import packets as P
from bilateral.realtime import site as S
from bilateral.realtime import tick as T
from bilateral.sim.kernels import TracedKernel
from bilateral.sim.native import CACHED, call_kernel

# -- the tick's and the device's helpers, compiled as written ------------------------------------------------------

for _f in (P.write_packet, P._put, P.check_packet, P._u16, P.body_at, P.body_words, T.put, T.take, T.set_mode,
           T.enter_mode, T.queue_event, T.holding, T.hold_force, T.damp_into, T.watch_modes, T.all_finite, T.begin,
           T.receive, T.send, T.watch, T.command, T.observe, T.log_row, T.clip_into,
           D._select_piece, D.advance_project, D.device_read, D.device_write, D.device_read_into,
           D.device_write_from):
    register_jitable(_f)


# -- the controller's tick and the hold as kernels -------------------------------------------------------------------

class _Readings:
    """Cuts a kernel's input ``u`` (traced) into the controller's readings and ḟ^r, as the site lays them out."""

    def __init__(self, nm: int, ns: int, r: int):
        self.nm, self.ns, self.r = nm, ns, r
        self.size = 2 * nm + 2 * ns + 4 * r

    def __call__(self, u):
        from bilateral.control.tick import Readings
        nm, ns, r = self.nm, self.ns, self.r
        o = [0, nm, 2 * nm, 2 * nm + r, 2 * nm + r + ns, 2 * nm + r + 2 * ns, 2 * nm + 2 * ns + 2 * r]
        reads = Readings(*(u[o[j]:o[j + 1]] for j in range(6)))
        return reads, (u[o[6]:o[6] + r], u[o[6] + r:o[6] + 2 * r])


def _tick_kernels(tick, nm: int, ns: int, notify):
    """The init, command and step kernels of a controller's tick, and the size of what the command hands the step.

    The command kernel gives the torques, the logged signals and what the step needs of its work (the robot terms
    at the readings, the observers' input, the force channel's next state: :func:`~bilateral.sim.trace.tree_leaves`),
    so that the step does not compute the command again.
    """
    from bilateral.control.base import Measurement
    from bilateral.control.tick import Aux, layout, state_size, tick_command, tick_init, tick_observe
    from bilateral.models.chain import split
    from bilateral.sim.trace import tree_leaves, tree_like
    cut = _Readings(nm, ns, tick.r)
    ss = state_size(tick)
    label = f"the {type(tick.inner).__name__} site tick ({nm}/{ns} DOF)"
    template = {}

    def handed(aux):
        return (aux.tm, aux.ts, aux.u, aux.sig, aux.channel)

    def init(p, _, u, t):
        reads, dfr = cut(u)
        return (tick_init(p, t, reads, dfr),)

    def command(p, state, u, t):
        reads, dfr = cut(u)
        tau_m, tau_s, aux = tick_command(p, state, t, reads, dfr)
        template["aux"] = handed(aux)
        return (tau_m, tau_s, aux.sig, *tree_leaves(handed(aux)))

    def step(p, state, u, t):
        reads, dfr = cut(u)
        o = cut.size
        (tm, ts, u_cmd, sig, channel), o = tree_like(template["aux"], u, o)
        meas = Measurement(t, reads.q_m, reads.qd_m, reads.q_s, reads.qd_s, reads.f_h, reads.f_e, dfr[0], dfr[1],
                           np.zeros(0))
        aux = Aux(meas, tm, ts, split(state, layout(p)), channel, u_cmd, sig)
        return (tick_observe(p, aux, u[o:o + nm], u[o + nm:o + nm + ns], u[o + nm + ns]),)

    kind = f"{type(tick.inner).__module__}.{type(tick.inner).__qualname__}"
    ki = TracedKernel(tick, init, 0, cut.size, label + ": init", f"tick init {kind}", notify)
    kc = TracedKernel(tick, command, ss, cut.size, label + ": command", f"tick command {kind}", notify)
    handed_size = kc._n_out - nm - ns - sum(int(k) for _, k in _signals(tick))
    ks = TracedKernel(tick, step, ss, cut.size + handed_size + nm + ns + 1, label + ": step",
                      f"tick step {kind} {handed_size}", notify)
    return ki, kc, ks, handed_size


def _half_kernels(half, n: int, r: int, notify):
    """The init and tick kernels of a site-local half (:func:`~bilateral.control.sitelocal.half_init`,
    :func:`~bilateral.control.sitelocal.half_tick`): input ``u`` = the reading (q̃, v, f̃, τ_a: 3n + r) and the peer
    half's payload; the tick's state = the half's state and its port; its output τ, the next state, the next
    port, the payload, the signals (as the site lays them out)."""
    from bilateral.control.base import law_of
    from bilateral.control.passivity import PORT
    from bilateral.control.sitelocal import SiteReading, half_init, half_tick
    law = law_of(half.inner)
    other = "slave" if half.site == "master" else "master"
    ss = int(law.local_state_size(half.inner, half.site))
    ppw = law.payload_size(half.inner, other) + 1
    label = f"the {type(half.inner).__name__} {half.site} half ({n} DOF)"
    kind = f"half {half.site} {type(half.inner).__module__}.{type(half.inner).__qualname__}"

    def reading(u):
        return SiteReading(u[:n], u[n:2 * n], u[2 * n:2 * n + r], u[2 * n + r:3 * n + r])

    def init(h, _, u, t):
        return (half_init(h, reading(u))[0],)

    def tick(h, state, u, t):
        return half_tick(h, state[:ss], state[ss:ss + len(PORT)], reading(u), u[3 * n + r:3 * n + r + ppw])

    ki = TracedKernel(half, init, 0, 3 * n + r + ppw, label + ": init", kind + " init", notify)
    kt = TracedKernel(half, tick, ss + len(PORT), 3 * n + r + ppw, label + ": tick", kind + " tick", notify)
    return ki, kt, ss


def _signals(tick):
    from bilateral.control.base import law_of
    return law_of(tick.inner).signals(tick.inner)


class NativeSiteSteps(NamedTuple):
    """A site's evaluator for the compiled tick: the kernels' addresses, parameters, work and scratch arrays."""

    a_init: int
    a_command: int
    a_step: int
    a_hold: int
    th_init: np.ndarray
    th_command: np.ndarray
    th_step: np.ndarray
    th_hold: np.ndarray
    w: np.ndarray            #: CasADi's work vector (the largest any kernel needs)
    u: np.ndarray            #: the controller kernels' input: readings, ḟ^r, then (step) the observers' torques, the flag
    t1: np.ndarray           #: the tick's time
    y_hold: np.ndarray       #: the hold's q‖q̇
    u_hold: np.ndarray       #: its f‖σ‖D
    out_hold: np.ndarray
    none: np.ndarray         #: an empty state (the init kernel's)
    out_state: np.ndarray    #: the step kernel's output
    limits: np.ndarray       #: the device's torque limits (the hold is clipped to them)
    out: np.ndarray          #: the command kernel's output: τ_m, τ_s, the logged signals, what it hands the step
    a_half_init: int         #: a site-local half's kernels (0: none)
    a_half: int
    th_half_init: np.ndarray
    th_half: np.ndarray
    half_state: np.ndarray   #: the half kernel's state: the half's state, then its port
    half_out: np.ndarray     #: its output: τ, the next state and port, the payload, the signals

    def copy(self):
        return NativeSiteSteps(*(a.copy() if isinstance(a, np.ndarray) else a for a in self))


def site_steps(tick, model, n: int, r: int, limits, notify=None, half=None) -> NativeSiteSteps:
    """The compiled evaluator of a site: its controller's tick (the controller site) or its half (a site-local
    law's), and its safe hold."""
    from bilateral.control.tick import state_size
    hold = S.SafeHoldKernel(model.traceable_model(), n, r, notify)
    zero = np.zeros(1)
    halves = (0, 0, zero, zero, zero, zero)
    half_work = 0
    if half is not None:
        hi, ht, hss = _half_kernels(half, n, r, notify)
        halves = (hi._address, ht._address, hi.th, ht.th, np.zeros(hss + 5), np.zeros(ht._n_out))
        half_work = max(hi._w.size, ht._w.size)
    if tick is not None:
        nm, ns = tick.n_m, tick.n_s
        ki, kc, ks, handed = _tick_kernels(tick, nm, ns, notify)
        u = np.zeros(2 * nm + 2 * ns + 4 * tick.r + handed + nm + ns + 1)
        addr = (ki._address, kc._address, ks._address)
        th = (ki.th, kc.th, ks.th)
        work = max(ki._w.size, kc._w.size, ks._w.size, hold._w.size)
        ss, out = state_size(tick), np.zeros(kc._n_out)
    else:
        addr, th, u, work, ss, out = (0, 0, 0), (zero, zero, zero), zero, hold._w.size, 0, zero
    return NativeSiteSteps(*addr, hold._address, *th, hold.th, np.zeros(max(work, half_work)), u, np.zeros(1),
                           np.zeros(2 * n), np.zeros(r + 2), np.zeros(n), np.zeros(0), np.zeros(max(ss, 1)),
                           np.array(limits, dtype=float), out, *halves)


def _is_site(ev):
    return getattr(ev, "instance_class", None) is NativeSiteSteps


@register_jitable
def _load_reads(ev, s):
    k = s.reads.shape[0]
    for j in range(k):
        ev.u[j] = s.reads[j]
    ev.t1[0] = s.i[T.I.TICK] * s.f[T.F.PERIOD]
    return k


@overload(T.eval_init)
def _eval_init(ev, s):
    if not _is_site(ev):
        return None

    def impl(ev, s):
        _load_reads(ev, s)
        call_kernel(ev.a_init, (ev.th_init, ev.none, ev.u, ev.t1), s.ctl_state, ev.w)
    return impl


@overload(T.eval_command)
def _eval_command(ev, s):
    if not _is_site(ev):
        return None

    def impl(ev, s):
        _load_reads(ev, s)
        call_kernel(ev.a_command, (ev.th_command, s.ctl_state, ev.u, ev.t1), ev.out, ev.w)
        for j in range(s.ctl_out.shape[0]):
            s.ctl_out[j] = ev.out[j]
    return impl


@overload(T.eval_step)
def _eval_step(ev, s, applied):
    if not _is_site(ev):
        return None

    def impl(ev, s, applied):
        k = _load_reads(ev, s)
        c = s.ctl_out.shape[0]
        h = ev.out.shape[0] - c
        for j in range(h):                     # what the command handed on: its terms, inputs, signals, channel
            ev.u[k + j] = ev.out[c + j]
        k += h
        m = s.obs.shape[0]
        for j in range(m):
            ev.u[k + j] = s.obs[j]
        ev.u[k + m] = 1.0 if applied else 0.0
        call_kernel(ev.a_step, (ev.th_step, s.ctl_before, ev.u, ev.t1), ev.out_state, ev.w)
        for j in range(s.ctl_state.shape[0]):
            s.ctl_state[j] = ev.out_state[j]
    return impl


@overload(T.eval_half_init)
def _eval_half_init(ev, s):
    if not _is_site(ev):
        return None

    def impl(ev, s):
        ev.t1[0] = 0.0
        call_kernel(ev.a_half_init, (ev.th_half_init, ev.none, s.reads, ev.t1), s.ctl_state, ev.w)
    return impl


@overload(T.eval_half)
def _eval_half(ev, s):
    if not _is_site(ev):
        return None

    def impl(ev, s):
        ss = s.ctl_state.shape[0]
        n = s.q.shape[0]
        for j in range(ss):
            ev.half_state[j] = s.ctl_state[j]
        for j in range(s.port.shape[0]):
            ev.half_state[ss + j] = s.port[j]
        ev.t1[0] = 0.0
        call_kernel(ev.a_half, (ev.th_half, ev.half_state, s.reads, ev.t1), ev.half_out, ev.w)
        o = ev.half_out                        # τ, the state, the port, the payload, the signals
        for j in range(n):
            s.ctl_out[j] = o[j]
        for j in range(ss):
            s.ctl_state[j] = o[n + j]
        k = n + ss
        for j in range(s.port.shape[0]):
            s.port[j] = o[k + j]
        k += s.port.shape[0]
        for j in range(s.pay.shape[0]):
            s.pay[j] = o[k + j]
        k += s.pay.shape[0]
        for j in range(s.ctl_out.shape[0] - n):
            s.ctl_out[n + j] = o[k + j]
    return impl


@overload(T.eval_hold)
def _eval_hold(ev, s, out):
    if not _is_site(ev):
        return None

    def impl(ev, s, out):
        n = s.q.shape[0]
        r = s.force.shape[0]
        for j in range(n):
            ev.y_hold[j] = s.q[j]
            ev.y_hold[n + j] = s.qd[j]
        for j in range(r):
            ev.u_hold[j] = T.hold_force(s, j)
        ev.u_hold[r] = s.f[T.F.SIGMA]
        ev.u_hold[r + 1] = s.f[T.F.DAMPING]
        ev.t1[0] = 0.0
        call_kernel(ev.a_hold, (ev.th_hold, ev.y_hold, ev.u_hold, ev.t1), ev.out_hold, ev.w)
        T.clip_into(ev.out_hold, ev.limits, out)
    return impl


register_jitable(S.site_call)


# -- the compiled entry ---------------------------------------------------------------------------------------------

#: :func:`bilateral.realtime.site.site_call_device` compiled (once per version of the package, then from the cache)
#: without numba's runtime: the tick allocates nothing, so no array carries a reference count (as in the simulation
#: loop, :mod:`bilateral.sim.native`), and a call unboxes the state's ~70 arrays in about 2 µs rather than 5-7
SITE_CALL = njit(cache=CACHED, _nrt=False)(S.site_call_device)

#: the argument types of the entry after the four states (as the site passes them: a received packet is a read-only
#: view)
_ARGS = (types.int64, types.int64, types.int64, types.float64, types.float64, types.boolean,
         types.Array(types.uint8, 1, "C", readonly=True), types.Array(types.float64, 1, "C"))


def no_device():
    """A simulated device's evaluator and state of the types a compiled one has, empty: the entry of a site whose
    device is not a compiled simulated one (a real device, MuJoCo) has the signature of the others', so that one
    compilation serves every site."""
    ints = {name for name, t in NativeDeviceSteps.__annotations__.items()
            if getattr(t, "__forward_arg__", t) in ("int", int)}
    ev = NativeDeviceSteps(*(0 if name in ints else np.zeros(0) for name in NativeDeviceSteps._fields))
    ds = D.DeviceState(*(np.zeros(0, dtype=np.int64) if name == "i" else np.zeros(0) for name in D.DeviceState._fields))
    return ev, ds


def bind_site(ev, s, dev=None, ds=None):
    """The compiled entry of a site's tick on its state ``s`` (and, where given, a compiled simulated device's
    evaluator and state): ``call(phase, k, k_dev, now, t_dev, flag, raw, row)``,
    :func:`~bilateral.realtime.site.site_call_device` with the states bound. Compiled, or loaded from the cache,
    once here; then called through the compiled wrapper of that signature (numba's ``CompileResult.entry_point``),
    without the dispatcher's per-call type resolution (about 25 µs for these arguments)."""
    if dev is None:
        dev, ds = no_device()
    states = (ev, s, dev, ds)
    return partial(SITE_CALL.compile(tuple(typeof(x) for x in states) + _ARGS), *states)


def compiled_site(notify=None):
    """What :class:`~bilateral.realtime.site.Site` takes as ``compiled``: its tick's kernels and :func:`bind_site`."""
    def make(tick, model, n, r, limits, half=None):
        return site_steps(tick, model, n, r, limits, notify, half), bind_site
    return make


class TypedCall:
    """A compiled function called with the argument types of its first call.

    numba's dispatcher resolves the type of every argument at every call (for a
    device's state and evaluator, named tuples of about 30 arrays, ~10 µs). The
    types never change within a device, so the first call dispatches as usual
    (compiling, or loading from the cache) and the ones after it call the compiled
    wrapper of that signature (numba's ``CompileResult.entry_point``) directly.
    """

    def __init__(self, dispatcher):
        self.dispatcher = dispatcher
        self.entry = None

    def __call__(self, *args):
        if self.entry is not None:
            return self.entry(*args)
        out = self.dispatcher(*args)
        cres = self.dispatcher.overloads.get(tuple(self.dispatcher.typeof_pyval(a) for a in args))
        if cres is not None:
            self.entry = cres.entry_point
        return out


def compiled_device(notify=None):
    """What :func:`~bilateral.realtime.devices.simulated_robot` takes as ``compiled``: the kernels and calls."""
    def make(system, site, chain, tableau):
        return device_steps(system, site, chain, tableau, notify), tuple(TypedCall(f) for f in DEVICE_CALLS)
    return make


# -- a simulated device ----------------------------------------------------------------------------------------------

class NativeDeviceSteps(NamedTuple):
    """A simulated device's evaluator on the project's plant: its three kernels and their arrays."""

    a_step: int
    a_sense: int
    a_actuate: int
    th_step: np.ndarray
    th_sense: np.ndarray
    th_actuate: np.ndarray
    w: np.ndarray
    h1: np.ndarray           #: a step's length
    u_sense: np.ndarray      #: q, q̇, f, w
    out_sense: np.ndarray    #: packet, the chain's next state
    out_actuate: np.ndarray  #: τ_a, flags, the chain's next state
    y_step: np.ndarray       #: the plant's q, q̇ before the step
    u_step: np.ndarray       #: t, τ, the f^r piece, the d piece


def device_steps(system, site: str, chain, tableau, notify=None) -> NativeDeviceSteps:
    """The compiled evaluator of a simulated device of ``system`` on the project's plant."""
    from bilateral.models.chain import actuate, packet_width, sense
    from bilateral.models.chain import state_size as chain_size
    from bilateral.sim.plants.project import robot_force, robot_plant, robot_step
    plant = robot_plant(system, site, traceable=True)
    n, r = plant.n, plant.r
    cs = chain_size(chain)

    def step(pl, y, u, h):
        fr = tuple(u[1 + n + j * r:1 + n + (j + 1) * r] for j in range(4))
        d = tuple(u[1 + n + 4 * r + j * n:1 + n + 4 * r + (j + 1) * n] for j in range(4))
        y1 = robot_step(tableau, pl, u[0], h, y, u[1:1 + n], fr, d)
        return y1, robot_force(pl, u[0] + h, y1, fr)

    def sense_k(c, state, u, _):
        return sense(c, state, u[:n], u[n:2 * n], u[2 * n:2 * n + r], u[2 * n + r:2 * n + 2 * r] if c.noisy else None)

    def actuate_k(c, state, u, _):
        return actuate(c, state, u[:n])

    label = f"the {site} device ({n} DOF)"
    ks = TracedKernel(plant, step, 2 * n, 1 + n + 4 * r + 4 * n, f"{label}: a {tableau.name} step",
                      f"device step {tableau.name}", notify)
    kn = TracedKernel(chain, sense_k, cs, 2 * n + 2 * r, f"{label}: sensors", "device sense", notify)
    ka = TracedKernel(chain, actuate_k, cs, n, f"{label}: actuators", "device actuate", notify)
    work = max(ks._w.size, kn._w.size, ka._w.size)
    return NativeDeviceSteps(ks._address, kn._address, ka._address, ks.th, kn.th, ka.th, np.zeros(work), np.zeros(1),
                             np.zeros(2 * n + 2 * r), np.zeros(packet_width(chain) + cs), np.zeros(2 * n + cs),
                             np.zeros(2 * n), np.zeros(1 + n + 4 * r + 4 * n))


def _is_device(ev):
    return getattr(ev, "instance_class", None) is NativeDeviceSteps


@overload(D.eval_advance)
def _eval_advance(ev, ds, t):
    if not _is_device(ev):
        return None

    def impl(ev, ds, t):
        D.advance_project(ev, ds, t)
    return impl


@overload(D.eval_plant_step)
def _eval_plant_step(ev, ds):
    if not _is_device(ev):
        return None

    def impl(ev, ds):
        m = ds.y.shape[0]
        for j in range(m):
            ev.y_step[j] = ds.y[j]
        ev.u_step[0] = ds.u[0]
        k = ev.u_step.shape[0]
        for j in range(1, k):
            ev.u_step[j] = ds.u[j + 1]
        ev.h1[0] = ds.u[1]
        call_kernel(ev.a_step, (ev.th_step, ev.y_step, ev.u_step, ev.h1), ds.out, ev.w)
    return impl


@overload(D.eval_sense)
def _eval_sense(ev, ds, k):
    if not _is_device(ev):
        return None

    def impl(ev, ds, k):
        n = ds.i[D.DI.N]
        r = ds.i[D.DI.R]
        for j in range(2 * n):
            ev.u_sense[j] = ds.y[j]
        for j in range(r):
            ev.u_sense[2 * n + j] = ds.force[j]
            ev.u_sense[2 * n + r + j] = ds.noise[k * r + j] if ds.i[D.DI.NOISY] else 0.0
        ev.h1[0] = 0.0
        call_kernel(ev.a_sense, (ev.th_sense, ds.chain, ev.u_sense, ev.h1), ev.out_sense, ev.w)
        w = ds.packet.shape[0]
        for j in range(w):
            ds.packet[j] = ev.out_sense[j]
        for j in range(ds.chain.shape[0]):
            ds.chain[j] = ev.out_sense[w + j]
    return impl


@overload(D.eval_actuate)
def _eval_actuate(ev, ds, tau):
    if not _is_device(ev):
        return None

    def impl(ev, ds, tau):
        n = ds.i[D.DI.N]
        ev.h1[0] = 0.0
        call_kernel(ev.a_actuate, (ev.th_actuate, ds.chain, tau, ev.h1), ev.out_actuate, ev.w)
        for j in range(n):
            ds.flags[j] = ev.out_actuate[n + j]
        for j in range(ds.chain.shape[0]):
            ds.chain[j] = ev.out_actuate[2 * n + j]
    return impl


@overload(D.eval_rate)
def _eval_rate(ev, ds, t):
    if not _is_device(ev):
        return None

    def impl(ev, ds, t):
        r = ds.i[D.DI.R]
        i = piece_index(ds.fr_starts, t)
        c = ds.fr_coef
        for j in range(r):
            amp, om, ph = c[i * 4 * r + r + j], c[i * 4 * r + 2 * r + j], c[i * 4 * r + 3 * r + j]
            ds.rate[j] = amp * om * np.cos(om * t + ph)
    return impl


#: the device's read and write, compiled (:class:`~bilateral.realtime.devices.SimulatedDevice` calls them)
DEVICE_CALLS = (njit(cache=CACHED, _nrt=False)(D.device_read), njit(cache=CACHED, _nrt=False)(D.device_write))


__all__ = ["site_steps", "device_steps", "compiled_site", "compiled_device", "bind_site", "SITE_CALL", "DEVICE_CALLS",
           "NativeSiteSteps", "NativeDeviceSteps"]
