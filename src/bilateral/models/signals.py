"""Time profiles: exogenous forces f^r(t) of eq. (3) and disturbance torques d(t) of eq. (1).

A profile is piecewise in time. Each piece holds from its ``start_s`` until the
next piece starts and is, per component,

    value(t) = offset + amplitude · sin(ω t + φ)

(a constant piece has zero amplitude). Time derivatives are analytic, which the
force-error dynamics (26) need for ḟ^r (NOTES item 4).

Convention at a switching time: a piece holds on ``(start_s, next start]``, as the
paper's Table 3 writes them (``t ≤ 2``, ``2 < t ≤ 4``, ``4 < t ≤ 6``): at exactly a
switching time the earlier piece still holds (left-continuous). This matches the
phases of the metrics, which are closed on the right. The integrator never
samples a profile across a jump: it stops at every switching time (NOTES item 8)
and evaluates each segment with the piece that holds inside it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def piece_index(starts_s, t):
    """Index of the piece holding at t: pieces hold on (start, next start] (left-continuous)."""
    return max(int(np.searchsorted(starts_s, t, side="left")) - 1, 0)


def piecewise_value(starts_s, offset, amplitude, omega, phase, t, t_piece):
    """``offset + amplitude · sin(ω t + φ)`` of the piece holding at ``t_piece``."""
    i = piece_index(starts_s, t_piece)
    return offset[i] + amplitude[i] * np.sin(omega[i] * t + phase[i])


def piecewise_rate(starts_s, offset, amplitude, omega, phase, t, t_piece):
    """Analytic time derivative ``amplitude · ω cos(ω t + φ)`` of the piece holding at ``t_piece``."""
    i = piece_index(starts_s, t_piece)
    return amplitude[i] * omega[i] * np.cos(omega[i] * t + phase[i])


@dataclass(frozen=True)
class Piecewise:
    """Piecewise sinusoid-plus-offset profile with k components.

    Arrays have one row per piece: ``starts_s`` (P,), ``offset``, ``amplitude``,
    ``omega_rad_s``, ``phase_rad`` (P, k). ``starts_s[0]`` must be 0 and starts
    must increase strictly.
    """

    starts_s: np.ndarray
    offset: np.ndarray
    amplitude: np.ndarray
    omega_rad_s: np.ndarray
    phase_rad: np.ndarray

    def __post_init__(self):
        starts = np.atleast_1d(np.asarray(self.starts_s, dtype=float))
        arrays = [np.atleast_2d(np.asarray(a, dtype=float)) for a in
                  (self.offset, self.amplitude, self.omega_rad_s, self.phase_rad)]
        shape = arrays[0].shape
        if any(a.shape != shape for a in arrays) or shape[0] != starts.size:
            raise ValueError("profile: every piece needs offset, amplitude, frequency and phase of one length")
        if starts[0] != 0.0 or np.any(np.diff(starts) <= 0):
            raise ValueError("profile: the first piece must start at 0 s and starts must increase")
        for a in arrays + [starts]:
            if not np.all(np.isfinite(a)):
                raise ValueError("profile: values must be finite")
            a.setflags(write=False)
        object.__setattr__(self, "starts_s", starts)
        for name, a in zip(("offset", "amplitude", "omega_rad_s", "phase_rad"), arrays):
            object.__setattr__(self, name, a)

    # -- constructors -----------------------------------------------------

    @classmethod
    def constant(cls, value) -> Piecewise:
        """A profile that is ``value`` at all times."""
        v = np.atleast_1d(np.asarray(value, dtype=float))
        z = np.zeros_like(v)
        return cls([0.0], [v], [z], [z], [z])

    @classmethod
    def from_pieces(cls, pieces) -> Piecewise:
        """From a list of ``(start_s, offset, amplitude, omega_rad_s, phase_rad)``."""
        cols = list(zip(*pieces))
        return cls(*(np.array(c, dtype=float) for c in cols))

    # -- evaluation -------------------------------------------------------

    @property
    def size(self) -> int:
        """Number of components k."""
        return self.offset.shape[1]

    @property
    def breakpoints(self) -> np.ndarray:
        """Switching times (all starts after the first)."""
        return self.starts_s[1:]

    @property
    def arrays(self):
        """``(starts_s, offset, amplitude, omega_rad_s, phase_rad)``, the arguments of :func:`piecewise_value`."""
        return self.starts_s, self.offset, self.amplitude, self.omega_rad_s, self.phase_rad

    def piece_at(self, t: float) -> int:
        """Index of the piece that holds at time t (left-continuous, see the module docstring)."""
        return piece_index(self.starts_s, t)

    def value(self, t: float, t_piece: float | None = None) -> np.ndarray:
        """Value at time t using the piece that holds at ``t_piece`` (default: t)."""
        return piecewise_value(*self.arrays, t, t if t_piece is None else t_piece)

    def rate(self, t: float, t_piece: float | None = None) -> np.ndarray:
        """Analytic time derivative at t (piece chosen as in :meth:`value`)."""
        return piecewise_rate(*self.arrays, t, t if t_piece is None else t_piece)

    def values(self, t: np.ndarray) -> np.ndarray:
        """Vectorised evaluation on an array of times, (T, k)."""
        t = np.asarray(t, dtype=float)
        i = np.maximum(np.searchsorted(self.starts_s, t, side="left") - 1, 0)
        return self.offset[i] + self.amplitude[i] * np.sin(self.omega_rad_s[i] * t[:, None] + self.phase_rad[i])
