"""Kernels of the simulation loop: traced with CasADi, compiled as C, cached.

The loop (:func:`bilateral.sim.loop.run_rows`) calls up to six functions of the
closed loop per controller and pair of robots; each is traced from the very
function the reference path runs (:mod:`bilateral.sim.trace`):

============ ============================== ===================================================
kernel       traced from (``sim/loop.py``)  inputs → output
============ ============================== ===================================================
row          ``row_values``                 th, e, t, y → row, ċ, τ_m, τ_s, J_m, J_s (flat)
closed       ``derivative``                 th, e, t, y → ẏ of the closed loop
step_closed  ``fixed_step``                 th, e, t, h, y → y(t + h), closed loop
step_open    ``fixed_step``                 th, e, t, h, y_plant, τ_m, τ_s → y_plant(t + h)
adaptive     ``adaptive_step``              th, e, t, h, y, k1 → y(t + h), error, k_2 … k_s
tick         ``sampled_tick``               th, e, t, h, y → row, ċ, τ_m, τ_s, J_m, J_s, y_plant(t + h)
============ ============================== ===================================================

``tick`` (sampled mode) is ``row`` and ``step_open`` in one: the plant terms
at y serve the row and the step's first stage, and the loop makes one call per
tick instead of two. A run needs two or three of them (:func:`loop_kernels`):
only those are traced and compiled.

The steps are those of the run's tableaus (:mod:`bilateral.sim.integrators`):
the fixed-step one (``step_closed``, ``step_open``, ``tick``) or the embedded
pair (``adaptive``), part of that kernel's key.

``th`` holds the floats of the law's and the plant's parameters (walk order of
:func:`bilateral.sim.trace.walk`) and then, per signal (f_h^r, f_e^r, d_m, d_s),
the offset, amplitude, ω and φ of the piece that holds (``4 k`` slots, filled in
by the loop). ``e`` is the row's external input vector (``Measurement.ext``).

Every kernel has one C signature, CasADi's
``int f(const double** arg, double** res, long long* iw, double* w, int mem)``:
the compiled loop calls them by address (:mod:`bilateral.sim.native`). Without a C
compiler the same ``casadi.Function`` objects run on CasADi's virtual machine.

Each kernel is compiled once into the kernel cache (:mod:`bilateral.sim.cache`),
as its own library named by the hash of its code; a run that needs several
compiles them side by side, one compiler per core (:func:`compile_many`).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from bilateral.sim import cache
from bilateral.sim.trace import Traced, expression, flat, parameter_values, require_casadi, symbolic_copy, symbols

#: the loop's kernels (the module docstring's table); a run uses those of :func:`loop_kernels`
KERNELS = ("row", "closed", "step_closed", "step_open", "adaptive", "tick")
SIGNALS = ("fr_h", "fr_e", "d_m", "d_s")

#: C compiler optimisation for kernels up to / above this many characters of C (large kernels compile
#: several times faster at -O1 for a few per cent of speed)
LARGE_KERNEL_CHARS = 400_000

#: compile speed used for the estimate printed before a compilation (measured: 150-210 kB at -O2 in 1.5-2.2 s,
#: 1.5 MB at -O1 in 13-18 s on the 2-core reference machine)
C_BYTES_PER_SECOND = 95_000

#: further compiler flags for the kernels (``$BILATERAL_CFLAGS``, split on spaces)
EXTRA_CFLAGS = tuple(os.environ.get("BILATERAL_CFLAGS", "").split())


class KernelError(RuntimeError):
    """Kernels could not be built (no C compiler, a compiler error, ...); the message says why."""


def c_compiler() -> str | None:
    """The C compiler used for kernels: ``$CC``, else ``cc``, ``gcc`` or ``clang`` on the PATH (None: none)."""
    key = (os.environ.get("CC"), os.environ.get("PATH"))
    if key not in _COMPILERS:
        found = None
        for name in (key[0], "cc", "gcc", "clang"):
            if name and shutil.which(name):
                found = shutil.which(name)
                break
        _COMPILERS[key] = found
    return _COMPILERS[key]


_COMPILERS: dict = {}


def host_flags(cc: str) -> tuple[str, ...]:
    """``-march=native`` where the compiler takes it (kernels tuned for this CPU, e.g. fused multiply-adds:
    18 % off the 7-DOF tick), else nothing. The numba-compiled loop is tuned for the host CPU the same way."""
    if cc not in _HOST_FLAGS:
        flags: tuple[str, ...] = ()
        with tempfile.TemporaryDirectory() as d:
            src = Path(d) / "probe.c"
            src.write_text("double f(double a, double b, double c) { return a * b + c; }\n")
            try:
                ok = subprocess.run([cc, "-march=native", "-c", "-o", str(Path(d) / "probe.o"), str(src)],
                                    capture_output=True, timeout=60).returncode == 0
            except (OSError, subprocess.SubprocessError):
                ok = False
            if ok:
                flags = ("-march=native",)
        _HOST_FLAGS[cc] = flags
    return _HOST_FLAGS[cc]


_HOST_FLAGS: dict = {}


def host_cpu() -> str:
    """This CPU's name and features (LLVM's view): part of a kernel's cache key when it is tuned for the host,
    so that a cache shared between different machines never hands one a library it cannot run."""
    try:
        from llvmlite import binding
        return f"{binding.get_host_cpu_name()}:{binding.get_host_cpu_features().flatten()}"
    except Exception:            # no llvmlite: the platform's description
        import platform
        return f"{platform.machine()}:{platform.processor()}"


# -- parameters and structure ------------------------------------------------------

def _plant_without_signals(pl):
    """The plant tuple without what ``th`` does not carry as parameters (signals, switching times)."""
    return pl._replace(fr_h=None, fr_e=None, d_m=None, d_s=None, breaks=None)


def signal_sizes(pl) -> tuple:
    """Components k of each signal (f_h^r, f_e^r, d_m, d_s)."""
    return tuple(int(getattr(pl, s)[1].shape[1]) for s in SIGNALS)


def signal_tables(pl) -> tuple:
    """Per signal, its pieces as rows ``[offset | amplitude | ω | φ]`` (P, 4k): what the loop copies into ``th``."""
    return tuple(np.ascontiguousarray(np.concatenate(getattr(pl, s)[1:5], axis=1)) for s in SIGNALS)


def parameters_and_structure(lp, pl):
    """The parameter part of ``th`` and the structure key of (law, plant), from one walk.

    The key names the law's class, the integers, booleans, ``None``, strings
    and shapes of the parameters, and the signal sizes: what the code depends on.
    """
    desc: list[str] = [type(lp).__module__, type(lp).__qualname__, "|"]
    values = parameter_values((lp, _plant_without_signals(pl)), desc)
    desc.append(f"|signals{signal_sizes(pl)}")
    return np.array(values, dtype=float), "".join(desc)


# -- tracing -------------------------------------------------------------------------

def _symbolic_plant(lp, pl, n_par):
    """Symbolic law and plant: ``th`` (parameters then signal slots) as CasADi input and as copies."""
    sizes = signal_sizes(pl)
    th, th_entries = symbols("th", n_par + 4 * sum(sizes))
    (lp_s, pl_s), used = symbolic_copy((lp, _plant_without_signals(pl)), th_entries)
    assert used == n_par
    o = n_par
    pieces = {}
    for name, k in zip(SIGNALS, sizes):    # one piece starting at 0 with the slots' coefficients
        arrays = [th_entries[o + a * k:o + (a + 1) * k].reshape(1, k) for a in range(4)]
        pieces[name] = (np.zeros(1),) + tuple(arrays)
        o += 4 * k
    return th, lp_s, pl_s._replace(breaks=np.zeros(0), **pieces)


def loop_kernels(sampled: bool, adaptive: bool) -> tuple[str, ...]:
    """The kernels :func:`~bilateral.sim.loop.run_rows` calls in a run of this kind, and no others.

    Sampled mode: ``tick`` (a fused tick), ``row`` (the last row, and ticks with a
    switching time inside) and ``step_open`` (the plant's steps of those ticks).
    Continuous mode with an embedded pair: ``row``, ``closed`` (the first stage)
    and ``adaptive``; with a fixed-step method: ``row`` and ``step_closed``. A run
    traces and compiles only these (a fixed-step run skips the embedded pair, the
    largest kernel: 550 of the 1394 kB of C of the 3-DOF proposed controller).
    """
    if sampled:
        return ("row", "tick", "step_open")
    if adaptive:
        return ("row", "closed", "adaptive")
    return ("row", "step_closed")


def _kernel_tableau(name: str, fixed, adaptive):
    """The tableau a kernel is traced with (None: it has no steps)."""
    return {"step_closed": fixed, "step_open": fixed, "tick": fixed, "adaptive": adaptive}.get(name)


def trace_kernel(name: str, lp, pl, state_size: int, n_ext: int, n_par: int, fixed, adaptive) -> Traced:
    """Trace one of the loop's functions (see the module docstring) into a :class:`~bilateral.sim.trace.Traced`."""
    from bilateral.sim.loop import adaptive_step, derivative, fixed_step, row_values, sampled_tick

    n_m, n_s = pl.n_m, pl.n_s
    n_plant = 2 * (n_m + n_s)
    th, lp_s, pl_s = _symbolic_plant(lp, pl, n_par)
    e, e_s = symbols("e", n_ext)
    t, t_s = symbols("t", 1)
    h, h_s = symbols("h", 1)
    y, y_s = symbols("y", n_plant if name == "step_open" else n_plant + state_size)
    zero_m, zero_s = np.zeros(n_m), np.zeros(n_s)
    if name == "row":
        return Traced([th, e, t, y], ("th", "e", "t", "y"),
                      expression(flat(row_values(lp_s, pl_s, t_s[0], 0.0, y_s, e_s))))
    if name == "closed":
        return Traced([th, e, t, y], ("th", "e", "t", "y"),
                      expression(flat((derivative(lp_s, pl_s, t_s[0], 0.0, y_s, e_s, n_plant, True,
                                                  zero_m, zero_s),))))
    if name == "step_closed":
        return Traced([th, e, t, h, y], ("th", "e", "t", "h", "y"),
                      expression(flat((fixed_step(fixed, lp_s, pl_s, t_s[0], 0.0, h_s[0], y_s, e_s, n_plant, True,
                                                  zero_m, zero_s),))))
    if name == "step_open":
        tau_m, tau_m_s = symbols("tau_m", n_m)
        tau_s, tau_s_s = symbols("tau_s", n_s)
        return Traced([th, e, t, h, y, tau_m, tau_s], ("th", "e", "t", "h", "y", "tau_m", "tau_s"),
                      expression(flat((fixed_step(fixed, lp_s, pl_s, t_s[0], 0.0, h_s[0], y_s, e_s, n_plant, False,
                                                  tau_m_s, tau_s_s),))))
    if name == "adaptive":
        k1, k1_s = symbols("k1", n_plant + state_size)
        return Traced([th, e, t, h, y, k1], ("th", "e", "t", "h", "y", "k1"),
                      expression(flat((adaptive_step(adaptive, lp_s, pl_s, t_s[0], 0.0, h_s[0], y_s, e_s, k1_s,
                                                     n_plant),))))
    if name == "tick":
        return Traced([th, e, t, h, y], ("th", "e", "t", "h", "y"),
                      expression(flat(sampled_tick(fixed, lp_s, pl_s, t_s[0], 0.0, h_s[0], y_s, e_s))))
    raise ValueError(f"unknown kernel {name!r} (one of {', '.join(KERNELS)})")


# -- C code, compiled and loaded -----------------------------------------------------

def c_source(functions: dict) -> str:
    """C code of the ``casadi.Function`` objects ``functions`` (name → Function), in one translation unit."""
    ca = require_casadi()
    with tempfile.TemporaryDirectory() as d:
        cg = ca.CodeGenerator("kernels.c", {"with_header": False, "casadi_int": "long long int"})
        for f in functions.values():
            cg.add(f)
        path = cg.generate(str(Path(d)) + "/")
        return Path(path).read_text()


class CompiledLibrary:
    """A loaded kernel library: the address and work size of each function."""

    def __init__(self, path: Path, names):
        self.path = path
        self._lib = ctypes.CDLL(str(path))
        self.addresses = {}
        self.work = 0
        for name in names:
            fn = getattr(self._lib, name)
            self.addresses[name] = ctypes.cast(fn, ctypes.c_void_p).value
            work = getattr(self._lib, f"{name}_work")
            work.argtypes = [ctypes.POINTER(ctypes.c_longlong)] * 4
            sz = [ctypes.c_longlong(0) for _ in range(4)]
            work(*[ctypes.byref(s) for s in sz])
            if sz[2].value:
                raise KernelError(f"kernel {name} needs integer work space, which the loop does not provide")
            self.work = max(self.work, int(sz[3].value))


def _flags_for(source: str) -> tuple[str, ...]:
    cc = c_compiler()
    if cc is None:
        raise KernelError("no C compiler found (set CC, or install gcc or clang)")
    opt = "-O1" if len(source) > LARGE_KERNEL_CHARS else "-O2"
    return (opt, *host_flags(cc), *EXTRA_CFLAGS)


def compile_c(source: str, label: str, notify=None) -> Path:
    """The shared library of ``source`` in the kernel cache: found, or compiled once (under a file lock)."""
    return _compile_c(source, label, notify)[0]


def _compile_c(source: str, label: str, notify=None) -> tuple[Path, bool]:
    """:func:`compile_c`, and whether this call compiled it (False: found, perhaps after waiting for another)."""
    cc = c_compiler()
    flags = _flags_for(source)
    tuned = ("-march=native" in flags) and host_cpu()
    digest = hashlib.sha256("\0".join((source, *flags, str(tuned))).encode()).hexdigest()[:24]
    path = cache.kernel_path(digest)
    if path.exists():
        cache.touch(path)
        return path, False
    with cache.lock(digest):
        if path.exists():                # another process compiled it while this one waited
            cache.touch(path)
            return path, False
        t0 = time.perf_counter()
        if notify:
            notify(f"compiling {label} ({len(source) // 1000} kB of C, {flags[0]}; about "
                   f"{max(1, round(len(source) / C_BYTES_PER_SECOND))} s on a 2-core machine) ...")
        tmp_dir = Path(tempfile.mkdtemp(dir=path.parent, prefix=".build-"))
        try:
            src = tmp_dir / "kernels.c"
            src.write_text(source)
            lib = tmp_dir / path.name
            proc = subprocess.run([str(cc), *flags, "-fPIC", "-shared", "-fno-math-errno", "-o", str(lib), str(src),
                                   "-lm"], capture_output=True, text=True)
            if proc.returncode != 0:
                first = (proc.stderr.strip().splitlines() or ["(no output)"])[0]
                raise KernelError(f"the C compiler failed on {label}: {first}")
            lib.replace(path)             # atomic: other processes never see half a library
        finally:
            shutil.rmtree(tmp_dir, ignore_errors=True)
        if notify:
            notify(f"compiled {label} in {time.perf_counter() - t0:.1f} s")
        cache.evict()
    return path, True


def compile_many(sources: dict, label: str, notify=None) -> dict:
    """:func:`compile_c` of each of ``sources`` (name → C code), as many compilers at once as there are cores.

    Reports the whole as one compilation (``label``); returns name → library path.
    """
    if not sources:
        return {}
    workers = max(1, min(len(sources), os.cpu_count() or 1))
    sizes = sorted((len(src) for src in sources.values()), reverse=True)
    t0 = time.perf_counter()
    if notify:
        estimate = max(sizes[0], sum(sizes) / min(workers, 2)) / C_BYTES_PER_SECOND
        notify(f"compiling {label} ({', '.join(sources)}: {sum(sizes) // 1000} kB of C, {workers} at once; "
               f"about {max(1, round(estimate))} s on a 2-core machine) ...")
    if workers == 1:
        done = {name: _compile_c(src, label) for name, src in sources.items()}
    else:
        from concurrent.futures import ThreadPoolExecutor
        with ThreadPoolExecutor(workers) as pool:    # each compiler is a process: the threads only wait
            futures = {name: pool.submit(_compile_c, src, f"{label}: {name}") for name, src in sources.items()}
            done = {name: f.result() for name, f in futures.items()}
    if notify:
        built = [name for name, (_, b) in done.items() if b]
        others = [name for name in done if name not in built]
        dt = time.perf_counter() - t0
        by_other = f"{', '.join(others)} compiled by another process meanwhile"
        notify(f"compiled {label} in {dt:.1f} s: {', '.join(built)}" + (f"; {by_other}" if others else "")
               if built else f"{label}: {by_other} (waited {dt:.1f} s)")
    return {name: path for name, (path, _) in done.items()}


# -- the kernels of a run --------------------------------------------------------------

class KernelSet(NamedTuple):
    """The kernels a run asked for, by name: CasADi functions and, where compiled, their libraries."""

    functions: dict            #: name → casadi.Function (None where it came from the cache as a library only)
    libraries: dict            #: name → CompiledLibrary (compiled runs; empty otherwise)
    n_par: int
    n_th: int
    signal_offset: int         #: index of the first signal slot in th
    th_par: np.ndarray | None = None   #: the parameter part of th for the run that asked

    def addresses(self, names) -> dict:
        """name → address of the compiled kernels ``names``."""
        return {n: self.libraries[n].addresses[n] for n in names}

    def work(self, names) -> int:
        """The largest CasADi work vector of the kernels ``names``."""
        return max((self.libraries[n].work for n in names), default=0)


#: this process's kernels by kernel key: ``{"function": casadi.Function, "library": CompiledLibrary}`` (either)
_LOADED: dict = {}


def kernel_set(lp, pl, state_size: int, n_ext: int, *, names, compiled: bool, label: str, notify=None,
               fixed=None, adaptive=None) -> KernelSet:
    """The kernels ``names`` for (law, plant): from this process, from the cache, or traced and compiled now.

    ``names``: usually :func:`loop_kernels` of the run. ``compiled=False`` skips
    the C compiler (CasADi's virtual machine runs them). Each kernel is keyed by
    the structure, its name and the tableau it steps with, so runs with other
    integrators share the kernels that do not step (``row``, ``closed``).
    Raises :class:`~bilateral.sim.trace.TracingError` when the law or a model
    cannot be traced, :class:`KernelError` when compilation fails.
    """
    from bilateral.sim.integrators import INTEGRATORS
    fixed = INTEGRATORS["rk4"] if fixed is None else fixed
    adaptive = INTEGRATORS["dopri5"] if adaptive is None else adaptive
    th_par, structure = parameters_and_structure(lp, pl)
    n_par = th_par.size
    need = "library" if compiled else "function"
    keys = {}
    for n in names:
        tab = _kernel_tableau(n, fixed, adaptive)
        keys[n] = f"{structure}|state{state_size}|ext{n_ext}|{n}" + (f"|{tab.name}" if tab is not None else "")
    got = {n: _LOADED.setdefault(k, {}) for n, k in keys.items()}
    digests = {n: hashlib.sha256(f"{k}|{cache.equations_hash()}".encode()).hexdigest()[:24] for n, k in keys.items()}
    if compiled:
        for n in names:
            known = None if need in got[n] else cache.index_get(digests[n])   # compiled for these equations?
            if known is not None and cache.kernel_path(known).exists():
                path = cache.kernel_path(known)
                cache.touch(path)
                got[n]["library"] = CompiledLibrary(path, (n,))
    to_build = [n for n in names if need not in got[n]]
    if to_build:
        t0 = time.perf_counter()
        if notify and compiled:
            notify(f"tracing {label}: {', '.join(to_build)} (the first run of this structure; compiled kernels "
                   f"are cached) ...")
        for n in to_build:
            if "function" not in got[n]:
                got[n]["function"] = trace_kernel(n, lp, pl, state_size, n_ext, n_par, fixed, adaptive).function(n)
        if compiled:
            sources = {n: c_source({n: got[n]["function"]}) for n in to_build}
            if notify:
                notify(f"traced {label} in {time.perf_counter() - t0:.1f} s")
            for n, path in compile_many(sources, label, notify).items():
                cache.index_put(digests[n], path.stem)
                got[n]["library"] = CompiledLibrary(path, (n,))
    n_th = n_par + 4 * sum(signal_sizes(pl))
    return KernelSet({n: g.get("function") for n, g in got.items()},
                     {n: g["library"] for n, g in got.items()} if compiled else {}, n_par, n_th, n_par, th_par)


def notify_stderr(message: str) -> None:
    """How compilation reports itself: one line on standard error."""
    print(f"bilateral: {message}", file=sys.stderr, flush=True)



# -- a traced function called from Python ---------------------------------------------------------

class TracedKernel:
    """A traced function ``(th, state, u, period) → out`` compiled as C and called from Python.

    ``th`` holds the floats of ``params`` (walk order of :func:`bilateral.sim.trace.parameter_values`);
    ``build(params_sym, state_sym, u_sym, period_sym)`` returns the output parts (traced as one flat
    column). Calls go through the compiled loop's kernel call when numba is installed, else through ctypes.
    """

    def __init__(self, params, build, state_size: int, u_size: int, label: str, kind: str, notify=None):
        desc: list[str] = [kind, "|"]
        values = parameter_values(params, desc)
        th, th_entries = symbols("th", len(values))
        params_s, _ = symbolic_copy(params, th_entries)
        state, state_s = symbols("state", state_size)
        u, u_s = symbols("u", u_size)
        period, period_s = symbols("period", 1)
        out = flat(build(params_s, state_s, u_s, period_s[0]))
        fn = Traced([th, state, u, period], ("th", "state", "u", "period"), expression(out)).function("tick")
        path = compile_c(c_source({"tick": fn}), label, notify)
        self.library = CompiledLibrary(path, ("tick",))
        self.th = np.array(values, dtype=float)
        self._address = self.library.addresses["tick"]
        self._n_out, self._n_u, self._n_state = len(out), u_size, state_size
        self._state_shape, self._u_shape = (state_size,), (u_size,)
        self._w = np.zeros(self.library.work + 1)   # CasADi's work vector, then the period's slot (native.tick)
        self._tick: Any = None
        try:
            from bilateral.sim import native
            self._tick = native.tick
        except ImportError:
            pass

    def _out(self, state, u, period) -> np.ndarray:
        out = np.empty(self._n_out)               # fresh per call: the results are views of it
        if self._tick is not None:
            try:
                if state.shape == self._state_shape and u.shape == self._u_shape:
                    self._tick(self._address, self.th, state, u, period, out, self._w)
                    return out
            except Exception:                     # not float64 arrays of the right sizes: converted below
                pass
        state = np.ascontiguousarray(state, dtype=float)
        u = np.ascontiguousarray(u, dtype=float)
        for name, v, n in (("state", state, self._n_state), ("u", u, self._n_u)):
            if v.shape != (n,):
                raise ValueError(f"{type(self).__name__}: {name} must hold {n} values (got shape {v.shape})")
        if self._tick is not None:
            self._tick(self._address, self.th, state, u, float(period), out, self._w)
        else:
            self._call_ctypes(state, u, float(period), out)
        return out

    def _call_ctypes(self, state, u, period, out):
        p = np.array([period])
        args = (ctypes.c_void_p * 4)(*(a.ctypes.data for a in (self.th, state, u, p)))
        res = (ctypes.c_void_p * 1)(out.ctypes.data)
        fn = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                              ctypes.c_int)(self.library.addresses["tick"])
        fn(args, res, None, self._w.ctypes.data, 0)
        return out
