"""Exact delay margins of the sampled loop, in ticks.

The delay margin of a family of delays is the least delay d (whole ticks) at
which the loop with its delay states appended
(:meth:`~bilateral.analysis.linear.LinearLoop.with_delays`) has an eigenvalue of
modulus above 1. Three families:

============== ===================================================================
family         delays (measurements, commands), d = 0, 1, 2, …
============== ===================================================================
measurements   (d, c₀): only the packets to the master's site are late
commands       (m₀, d): only the packets to the slave's site
split          (d, d): both directions, a round trip of 2 d ticks (the delay study's)
============== ===================================================================

``c₀ = m₀ = 0`` for a centralised controller, 1 for a site-local law (each
site reads the other's packet of the last tick at the earliest). d = 0 (both
channels without delay) is the loop with no network at all, linearised on its own.

Two exact tests, the same answer
    A delayed loop of up to :data:`SCAN_STATES` states is tested by its
    eigenvalues (LAPACK). Beyond, the characteristic polynomial is counted on
    the circle of radius 1 + :data:`~bilateral.analysis.linear.MARGINAL_TOLERANCE`:
    with the register's reads r and writes w = G(z) r of the loop without that
    register's delay, the delayed loop's eigenvalues outside the circle are the
    unstable eigenvalues of the rest, P, less the winding number of
    ``det(I − z^{−d} G(z))`` about 0 as z goes round it (the argument principle;
    no Padé approximation), the eigenvalues again where a root lies too near the
    circle for the samples. A margin found is confirmed by the eigenvalues at it
    and one tick below (up to :data:`DENSE_STATES` states). Where every
    eigenvalue of G(z) has modulus below 1 on the whole circle, no delay can put
    a root on it: the loop is stable for every delay as it is for one
    (:attr:`WindingTest.delay_independent`). The tests agree where both run
    (``tests/test_analysis.py``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from bilateral.analysis.linear import MARGINAL_TOLERANCE, LinearLoop, expand, feeding_states, loop_radius

#: a margin found is confirmed by the delayed loop's eigenvalues up to this many states
DENSE_STATES = 1500
#: delays are tested by the eigenvalues while the delayed loop has at most this many states, then by the winding
SCAN_STATES = 240
#: samples of the upper half of the circle per tick of delay and per state (at least MIN_SAMPLES)
SAMPLES_PER_TICK = 12
MIN_SAMPLES = 2048
#: samples of the upper half circle for the small-gain (delay-independence) test, beside those near G's poles
COARSE_SAMPLES = 768
#: where about each pole p of G the circle is sampled too, in units of its distance 1 − abs(p) to the circle
POLE_OFFSETS = np.array([-8.0, -4.0, -2.0, -1.0, 0.0, 1.0, 2.0, 4.0, 8.0])
#: delays tested at once by the winding test (memory: CHUNK × samples × channels complex values)
CHUNK = 16
FAMILIES = ("measurements", "commands", "split")


class Margin(NamedTuple):
    """A delay margin: the first unstable delay ``ticks`` (None: stable up to ``searched``), the spectral radius
    there and at the delay before, the method of the last test."""

    family: str
    ticks: int | None
    searched: int
    radius: float | None           #: the loop's spectral radius at ``ticks`` (None when stable throughout)
    radius_before: float | None    #: at ``ticks − 1`` (or at ``searched`` when stable throughout)
    method: str                    #: "eigenvalues" or "winding"
    rate_hz: float
    every_delay: bool = False      #: stable whatever the delay (the small-gain condition of :class:`WindingTest`)
    least: int = 0                 #: the least delay of the family (1 for a site-local law)

    @property
    def seconds(self) -> float | None:
        """The margin as a one-way delay of that family, s."""
        return None if self.ticks is None else self.ticks / self.rate_hz

    def describe(self) -> str:
        if self.ticks is None:
            if self.every_delay:
                return "stable for every delay"
            return f"stable to {self.searched} ticks ({1e3 * self.searched / self.rate_hz:g} ms)"
        out = f"unstable at {self.ticks} ticks ({1e3 * self.ticks / self.rate_hz:g} ms"
        out += f"; ρ = {self.radius:.6f})" if self.radius is not None and math.isfinite(self.radius) else ")"
        if self.ticks == self.least:
            return out + (", without any delay" if self.least == 0 else ", the least delay")
        before = f" (ρ = {self.radius_before:.6f})" if self.radius_before is not None and \
            math.isfinite(self.radius_before) else ""
        return out + f", stable at {self.ticks - 1}{before}"


def family_delays(family: str, d: int, min_delay: int) -> tuple[int, int]:
    """(measurements, commands) delays of ``family`` at d ticks."""
    if family == "measurements":
        return d, min_delay
    if family == "commands":
        return min_delay, d
    if family == "split":
        return d, d
    raise ValueError(f"unknown delay family {family!r}; choose from {', '.join(FAMILIES)}")


def radius_at(loop: LinearLoop, d_meas: int, d_cmd: int) -> float:
    """The spectral radius of the states that feed back of the loop delayed by (d_meas, d_cmd) (eigenvalues)."""
    return loop_radius(loop.with_delays(d_meas, d_cmd))


class WindingTest:
    """The argument-principle test of one family on one loop (module docstring), for every d ≥ 1 at once.

    The varying registers are one tick long in the base loop (the other channel at its fixed delay folded into
    the states); ``G`` is evaluated once, on the circle of radius 1 + :data:`MARGINAL_TOLERANCE` (so that a
    mode on the unit circle for every delay — z = 1, a direction of equilibria — counts as marginal, as the
    eigenvalue test counts it), at angles fine enough for ``max_ticks`` and finer near z = 1.
    """

    def __init__(self, loop: LinearLoop, family: str, max_ticks: int, samples: int | None = None):
        varying = {"measurements": ("measurements",), "commands": ("commands",),
                   "split": ("measurements", "commands")}[family]
        regs = loop.registers
        delays = [1 if r.channel in varying else loop.min_delay for r in regs]
        A = expand(loop.A, regs, delays)
        pos, o = [], A.shape[0] - sum(r.width * d for r, d in zip(regs, delays))
        for r, d in zip(regs, delays):               # the varying registers' single stages (expand's order)
            if r.channel in varying:
                pos.extend(range(o, o + r.width))
            o += r.width * d
        keep = feeding_states(A)
        A = A[np.ix_(keep, keep)]
        is_reg = np.isin(keep, pos)
        ri, xi = np.flatnonzero(is_reg), np.flatnonzero(~is_reg)
        self.width = ri.size
        self.radius = 1.0 + MARGINAL_TOLERANCE
        AXX, AXr, ArX, Arr = (A[np.ix_(a, b)] for a, b in ((xi, xi), (xi, ri), (ri, xi), (ri, ri)))
        lam = np.linalg.eigvals(AXX) if AXX.size else np.zeros(0)
        self.unstable_open = int(np.sum(np.abs(lam) > self.radius))
        n = samples or max(MIN_SAMPLES, SAMPLES_PER_TICK * (max_ticks + xi.size))
        uniform = np.pi * (np.arange(n) + 0.5) / n
        near_one = np.geomspace(MARGINAL_TOLERANCE / 100, 20 * np.pi / n, 400)
        near_poles = [np.abs(np.angle(p)) + max(abs(1.0 - abs(p)), 1e-7) * POLE_OFFSETS
                      for p in lam if abs(p) > 0.5]            # a lightly damped mode's resonance, sampled
        self.theta = np.unique(np.clip(np.concatenate([[0.0], near_one, uniform, [np.pi]] + near_poles), 0, np.pi))
        z = self.radius * np.exp(1j * self.theta)
        if ri.size == 0:
            self.mu = np.zeros((z.size, 0), dtype=complex)
        else:
            G = transfer_at(AXX, AXr, ArX, Arr, z)
            self.mu = np.linalg.eigvals(G)               # det(I − z^{−d} G) = Π (1 − z^{−d} μ_i)
        self.z = z

    @property
    def delay_independent(self) -> bool:
        """True when no eigenvalue of G reaches modulus 1 on the circle: then ``det(I − c G(z))`` never vanishes
        there for any abs(c) = 1, the winding is the same for every delay, and so is the stability."""
        return bool(self.mu.size == 0 or np.abs(self.mu).max() < 1.0 - 1e-9)

    @property
    def largest_gain(self) -> float:
        """max abs(μ_i) over the circle (below 1: :attr:`delay_independent`)."""
        return float(np.abs(self.mu).max()) if self.mu.size else 0.0

    def unstable_counts(self, ds) -> list:
        """Per delay of ``ds`` (ticks), the eigenvalues of modulus above 1 + :data:`MARGINAL_TOLERANCE` of the
        loop delayed by it (None: not resolved, a root too near the circle for the grid)."""
        log_z = np.log(self.z)
        out = []
        for chunk in np.array_split(np.asarray(ds, dtype=float), max(1, len(ds) // CHUNK)):
            zd = np.exp(-chunk[:, None] * log_z[None, :])                       # (d, θ)
            f = np.prod(1.0 - zd[:, :, None] * self.mu[None], axis=2)
            ok = np.all(np.isfinite(f), axis=1) & np.all(np.abs(f) > 1e-300, axis=1)
            dph = np.diff(np.unwrap(np.angle(f), axis=1), axis=1)
            ok &= np.abs(dph).max(axis=1) <= np.pi / 3                         # fine enough for this d
            winding = np.rint(2.0 * dph.sum(axis=1) / (2.0 * np.pi)).astype(int)   # f(z̄) = conj f(z)
            out += [self.unstable_open - int(w) if good else None for w, good in zip(winding, ok)]
        return out


def transfer_at(A, B, C, D, z) -> np.ndarray:
    """``C (zI − A)⁻¹ B + D`` at every point of ``z``, shape (len(z), outputs, inputs): one batched LAPACK solve
    (python-control's ``StateSpace.__call__`` solves point by point: 3.4 s of the 7 s of an analysis of the paper's
    thirteen controllers, against 0.1 s for this)."""
    z = np.asarray(z, dtype=complex)
    if A.size == 0:
        return np.broadcast_to(D, (z.size,) + D.shape).astype(complex)
    n = A.shape[0]
    M = z[:, None, None] * np.eye(n)[None] - A[None]
    X = np.linalg.solve(M, np.broadcast_to(B.astype(complex), (z.size,) + B.shape))
    return np.einsum("ij,njk->nik", C, X) + D[None]


def delay_margin(loop: LinearLoop, family: str, *, ideal: LinearLoop | None = None, max_ticks: int = 500,
                 progress: Callable | None = None) -> Margin:
    """The least delay of ``family`` (module docstring) at which ``loop`` is unstable, searched from the least
    delay up to ``max_ticks``; ``ideal`` is the loop without a network (its d = 0 of a centralised controller).

    Each delay is tested by the winding number (the eigenvalues where it does not resolve); the margin found
    is confirmed by the eigenvalues at it and the delay before where the loop has at most
    :data:`DENSE_STATES` states (their spectral radii are the margin's ``radius``, ``radius_before``).
    """
    start = loop.min_delay
    unstable = 1.0 + MARGINAL_TOLERANCE
    if start == 0:
        r0 = radius_of(ideal) if ideal is not None else radius_at(loop, 0, 0)
        if r0 > unstable:
            return Margin(family, 0, max_ticks, r0, None, "eigenvalues", loop.rate_hz, least=0)
        start = 1
    found, method = None, "eigenvalues"
    ds = list(range(start, max_ticks + 1))
    coarse = WindingTest(loop, family, max_ticks, samples=COARSE_SAMPLES)
    if coarse.delay_independent:      # the stability at one delay is the stability at every delay
        ds = ds[:1]
    done, test = 0, None
    for d in ds:                      # small loops: the eigenvalues themselves
        dm, dc = family_delays(family, d, loop.min_delay)
        if states_at(loop, dm, dc) > SCAN_STATES and not coarse.delay_independent:
            break
        done += 1
        if radius_at(loop, dm, dc) > unstable:
            found = d
            break
    if found is None and done < len(ds):
        test = WindingTest(loop, family, max_ticks)
    while found is None and done < len(ds):
        block = ds[done:done + 4 * CHUNK]
        for d, count in zip(block, test.unstable_counts(block)):
            if count is None:
                bad, method = radius_at(loop, *family_delays(family, d, loop.min_delay)) > unstable, "eigenvalues"
            else:
                bad, method = count > 0, "winding"
            if bad:
                found = d
                break
        done += len(block)
        if progress is not None:
            progress(min(done, len(ds)), len(ds))
    independent = coarse.delay_independent and found is None
    def confirmed(d):
        if d < loop.min_delay:
            return None
        if d == 0:
            return radius_of(ideal) if ideal is not None else radius_at(loop, 0, 0)
        dm, dc = family_delays(family, d, loop.min_delay)
        if states_at(loop, dm, dc) > DENSE_STATES:
            return None
        return radius_at(loop, dm, dc)
    if found is None:
        method = "small gain" if independent else method
        return Margin(family, None, max_ticks, None, confirmed(min(max_ticks, ds[-1])), method, loop.rate_hz,
                      independent, loop.min_delay)
    r, before = confirmed(found), confirmed(found - 1)
    if r is not None and r <= unstable:
        raise AssertionError(f"the winding test and the eigenvalues disagree at {found} ticks ({family})")
    return Margin(family, found, max_ticks, r, before, method, loop.rate_hz, False, loop.min_delay)


def states_at(loop: LinearLoop, d_meas: int, d_cmd: int) -> int:
    """How many states the loop delayed by (d_meas, d_cmd) has."""
    return loop.size + sum(r.width * ((d_meas if r.channel == "measurements" else d_cmd) - 1) for r in loop.registers)


def radius_of(loop: LinearLoop) -> float:
    """The spectral radius of the states of ``loop.A`` that feed back."""
    return loop_radius(loop.A)


__all__ = ["FAMILIES", "Margin", "WindingTest", "delay_margin", "family_delays", "radius_at", "radius_of"]
