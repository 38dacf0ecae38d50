"""The measurement chain of one robot: encoders, velocity estimation, force sensing.

A real controller never sees q̇ or f exactly. Per tick of period T it reads

* **encoders**: ``q̃ = Δ round(q / Δ)`` with ``Δ = 2π / counts`` (counts per
  revolution, per joint; 0 = exact);
* a **velocity estimate** from the encoder readings (``velocity``):

  - ``"exact"``: the true q̇ (what the paper's analysis assumes);
  - ``"backward_difference"``: ``v_k = (q̃_k − q̃_{k−1}) / T``;
  - ``"filtered"``: the pseudo-derivative ``g s / (s + g)`` of DOB practice,
    here a first-order low-pass of the backward difference, discretised exactly
    for a signal held over the tick (zero-order hold)::

        v_k = a v_{k−1} + (1 − a) (q̃_k − q̃_{k−1}) / T,   a = exp(−g T)

    Its response to a ramp ``q = c t`` from rest is ``v_k = c (1 − a^k)``; to a
    step of height Q at tick 1 it is ``v_k = (1 − a) a^{k−1} Q / T``;

* a **force sensor** (operator side on the master, environment side on the
  slave): ``u_k = f + bias + σ w_k`` with w_k standard normal noise
  (:mod:`bilateral.models.noise`), then a first-order low-pass of cutoff ω_c
  (0: none), ``f̃_k = b f̃_{k−1} + (1 − b) u_k`` with ``b = exp(−ω_c T)``;
* an optional **measurement delay** of whole ticks (the packet of tick k − d is
  what the controller reads at tick k).

The chain's filter states start at rest at the initial reading (no start-up
transient): ``q̃_{−1} = q̃_0``, ``v_{−1} = q̇(0)`` and ``f̃_{−1} = f(0) + bias``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from bilateral.models.ops import floor
from bilateral.models.settings import setting

VELOCITY_ESTIMATORS = ("exact", "backward_difference", "filtered")


@dataclass(frozen=True)
class SensorSettings:
    """Keys of ``[master.sensors]`` / ``[slave.sensors]`` (every default: an ideal sensor, the paper)."""

    encoder_counts: object = setting(0.0, size="n", ge=0, unit="counts/rev",
                                     doc="encoder counts per revolution, per joint (0: exact angles)")
    velocity: str = setting("exact", choices=VELOCITY_ESTIMATORS,
                            doc="joint velocity estimate: exact, backward_difference or filtered")
    velocity_cutoff_rad_s: float = setting(90.0, gt=0, unit="rad/s",
                                           doc="g of the filtered derivative g s / (s + g) (velocity = \"filtered\")")
    force_rate_cutoff_rad_s: float = setting(90.0, gt=0, unit="rad/s",
                                             doc="g of the filtered derivative g s / (s + g) that the reconstructed "
                                                 "force channel (simulation.exogenous_force_rate = \"reconstructed\") "
                                                 "takes of f^r, whatever the velocity estimate")
    delay_ticks: float = setting(0.0, ge=0, unit="ticks", doc="measurement delay in whole controller ticks")
    force_noise_N: object = setting(0.0, size="r", ge=0, unit="N", doc="σ of the force sensor's Gaussian noise, per axis")
    force_bias_N: object = setting(0.0, size="r", unit="N", doc="constant bias of the force sensor, per axis")
    force_cutoff_rad_s: float = setting(0.0, ge=0, unit="rad/s",
                                        doc="cutoff of the force sensor's first-order low-pass (0: unfiltered)")


@dataclass(frozen=True)
class Sensors:
    """The measurement chain of one robot (see the module docstring); SI units, vectors per joint / axis."""

    encoder_counts: np.ndarray
    velocity: str = "exact"
    velocity_cutoff_rad_s: float = 90.0
    delay_ticks: int = 0
    force_noise_N: np.ndarray | float = 0.0
    force_bias_N: np.ndarray | float = 0.0
    force_cutoff_rad_s: float = 0.0
    force_rate_cutoff_rad_s: float = 90.0

    def __post_init__(self):
        counts = np.array(self.encoder_counts, dtype=float).reshape(-1)
        if not np.all(np.isfinite(counts) & (counts >= 0)):
            raise ValueError("encoder_counts must be >= 0 and finite")
        if not np.all((counts == 0) | ((counts >= 1) & (counts == np.round(counts)))):
            raise ValueError(f"encoder_counts must be whole numbers of counts per turn, >= 1 (0: an exact encoder; "
                             f"got {', '.join(f'{c:g}' for c in counts)})")
        object.__setattr__(self, "encoder_counts", counts)
        if self.velocity not in VELOCITY_ESTIMATORS:
            raise ValueError(f"velocity must be one of {', '.join(VELOCITY_ESTIMATORS)} (got {self.velocity!r})")
        if not (math.isfinite(self.velocity_cutoff_rad_s) and self.velocity_cutoff_rad_s > 0):
            raise ValueError(f"velocity_cutoff_rad_s must be > 0 (got {self.velocity_cutoff_rad_s})")
        d = float(self.delay_ticks)
        if not (math.isfinite(d) and d >= 0 and d == int(d)):
            raise ValueError(f"delay_ticks must be a whole number >= 0 (got {self.delay_ticks})")
        object.__setattr__(self, "delay_ticks", int(d))
        for key in ("force_noise_N", "force_bias_N"):
            v = np.array(getattr(self, key), dtype=float).reshape(-1)
            if not np.all(np.isfinite(v)) or (key == "force_noise_N" and np.any(v < 0)):
                raise ValueError(f"{key} must be finite" + (" and >= 0" if key == "force_noise_N" else ""))
            object.__setattr__(self, key, v)
        if not (math.isfinite(self.force_rate_cutoff_rad_s) and self.force_rate_cutoff_rad_s > 0):
            raise ValueError(f"force_rate_cutoff_rad_s must be > 0 (got {self.force_rate_cutoff_rad_s})")
        if not (math.isfinite(self.force_cutoff_rad_s) and self.force_cutoff_rad_s >= 0):
            raise ValueError(f"force_cutoff_rad_s must be >= 0 (got {self.force_cutoff_rad_s})")

    @classmethod
    def ideal(cls, n: int) -> Sensors:
        return cls(np.zeros(n))

    @property
    def is_ideal(self) -> bool:
        return (not np.any(self.encoder_counts) and self.velocity == "exact" and self.delay_ticks == 0
                and not np.any(self.force_noise_N) and not np.any(self.force_bias_N) and self.force_cutoff_rad_s == 0)

    @property
    def noisy(self) -> bool:
        return bool(np.any(self.force_noise_N))

    def params(self, n: int, r: int, rate_hz: float) -> SensorParams:
        """The sensors of a robot of n joints and r task dimensions as :func:`read_sensors` takes them, discretised at
        the tick rate ``rate_hz``."""
        T = 1.0 / rate_hz
        step, quantised = self.encoder(n)
        return SensorParams(n, r, float(rate_hz), step, quantised, self.velocity,
                            filter_factor(self.velocity_cutoff_rad_s, T) if self.velocity == "filtered" else 0.0,
                            self.noisy, np.broadcast_to(self.force_noise_N, (r,)).astype(float),
                            np.broadcast_to(self.force_bias_N, (r,)).astype(float), self.force_cutoff_rad_s > 0,
                            filter_factor(self.force_cutoff_rad_s, T), int(self.delay_ticks))

    def encoder(self, n: int) -> tuple:
        """What :func:`quantise` takes for n joints: Δ = 2π / counts per joint (1 where the encoder is exact)
        and, per joint, whether it is quantised."""
        c = np.broadcast_to(self.encoder_counts, (n,))
        quantised = tuple(bool(x > 0) for x in c)
        return np.where(c > 0, 2 * math.pi / np.where(c > 0, c, 1.0), 1.0), quantised


def quantise(q, step, quantised):
    """Encoder reading ``Δ round(q / Δ)`` (round half up) for the joints marked in ``quantised``; q elsewhere.

    ``step`` holds Δ per joint (any positive value where a joint is not quantised).
    """
    return np.array([step[i] * floor(q[i] / step[i] + 0.5) if quantised[i] else q[i] for i in range(len(quantised))],
                    dtype=q.dtype)


def filter_factor(cutoff_rad_s: float, period_s: float) -> float:
    """``exp(−ω T)``: the pole of a first-order low-pass of cutoff ω discretised exactly over a tick T (0: none)."""
    return math.exp(-cutoff_rad_s * period_s) if cutoff_rad_s > 0 else 0.0


def lowpass_step(y_prev, u, a):
    """One tick of the first-order low-pass: ``y_k = a y_{k−1} + (1 − a) u_k``."""
    return a * y_prev + (1.0 - a) * u


def velocity_step(q_prev, v_prev, q, rate_hz, a):
    """One tick of the filtered derivative: ``v_k = a v_{k−1} + (1 − a) (q_k − q_{k−1}) / T``.

    ``a = 0`` gives the backward difference.
    """
    return a * v_prev + (1.0 - a) * ((q - q_prev) * rate_hz)


# -- one tick of the sensors: what :mod:`bilateral.models.chain` runs --------------------------------------------

class SensorParams(NamedTuple):
    """A robot's sensors as :func:`read_sensors` takes them (flags, sizes and the delay are structure)."""

    n: int
    r: int
    rate: float               #: the tick rate, Hz
    step: np.ndarray          #: encoder Δ per joint (1 where exact)
    quantised: tuple          #: per joint: is it quantised
    velocity: str             #: "exact", "backward_difference" or "filtered"
    a_v: float                #: pole of the filtered derivative, exp(−g T)
    noisy: bool
    noise: np.ndarray         #: σ of the force noise per axis
    bias: np.ndarray          #: force bias per axis
    force_filtered: bool
    a_f: float                #: pole of the force low-pass
    delay: int                #: measurement delay, ticks (the packets' delay: :mod:`bilateral.models.chain`)

    @property
    def ideal(self) -> bool:
        return (not any(self.quantised) and self.velocity == "exact" and not self.noisy and not np.any(self.bias)
                and not self.force_filtered and not self.delay)


def sensor_layout(p: SensorParams) -> list:
    """``(name, size)`` of the sensors' filter states: the last encoder reading and velocity estimate (where the
    velocity is estimated), the force filter (where filtered)."""
    return [("enc", p.n if p.velocity != "exact" else 0), ("vel", p.n if p.velocity == "filtered" else 0),
            ("force", p.r if p.force_filtered else 0)]


def rest_reading(p: SensorParams, q0, qd0, f0) -> tuple:
    """``(q̃, v, f̃)`` of a robot at rest at its initial state: quantised angles, its initial speed, the force with the
    sensor's bias; every filter starts there (module docstring)."""
    q0 = np.asarray(q0, dtype=float)
    return quantise(q0, p.step, p.quantised), np.asarray(qd0, dtype=float), np.asarray(f0, dtype=float) + p.bias


def read_sensors(p: SensorParams, s: dict, q, qd, f, w=None):
    """One tick of the sensors (module docstring): ``(q̃, v, f̃)`` and the filter states of the next tick (``s``
    the parts of :func:`sensor_layout`; ``w`` the tick's unit force noise, where noisy)."""
    nxt = {}
    qt = quantise(q, p.step, p.quantised) if any(p.quantised) else q
    if p.velocity == "exact":
        v = qd
    else:
        filtered = p.velocity == "filtered"
        v = velocity_step(s["enc"], s["vel"] if filtered else 0.0, qt, p.rate, p.a_v)
        nxt["enc"] = qt
        if filtered:
            nxt["vel"] = v
    u = f + p.bias + p.noise * w if p.noisy else f + p.bias
    if p.force_filtered:
        ft = lowpass_step(s["force"], u, p.a_f)
        nxt["force"] = ft
    else:
        ft = u
    return (qt, v, ft), nxt
