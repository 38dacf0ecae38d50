"""Reproducible random numbers addressed by (seed, stream, tick, component): a counter-based generator.

A sample is a pure function of its address, never of how many were drawn
before it: the noise at tick k of a run is the same whether the run is
simulated whole or in chunks, on any engine, in any worker of a sweep. Each
random quantity of a run (a force sensor's noise, a channel's jitter, its
losses) has its own ``stream`` number.

The bits are SplitMix64's (Steele, Lea and Flood, "Fast splittable
pseudorandom number generators", OOPSLA 2014): the output for counter k of a
key is its finaliser, a bijection of 64-bit words with full avalanche, applied
to ``key + (k + 1) γ``; the key hashes (seed, stream) the same way, and the
counter of (tick, component) is ``tick × components + component``. Uniforms
take the top 53 bits; normals are made from pairs of uniforms by the
Box-Muller transform (both its outputs used).
"""

from __future__ import annotations

import numpy as np

#: stream numbers of a run's random quantities
STREAMS = {"force_master": 1, "force_slave": 2, "uplink_jitter": 3, "uplink_loss": 4,
           "downlink_jitter": 5, "downlink_loss": 6}

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)


def _mix(x):
    """SplitMix64's finaliser, elementwise on uint64 (wrapping arithmetic)."""
    x = x ^ (x >> np.uint64(30))
    x = x * _M1
    x = x ^ (x >> np.uint64(27))
    x = x * _M2
    return x ^ (x >> np.uint64(31))


def random_bits(seed: int, stream: int, ticks, components: int) -> np.ndarray:
    """64 random bits per (tick, component): shape ``(len(ticks), components)``, uint64."""
    if not (isinstance(seed, (int, np.integer)) and 0 <= int(seed) < 2 ** 63):
        raise ValueError(f"seed must be a whole number in [0, 2**63) (got {seed!r})")
    ticks = np.asarray(ticks, dtype=np.uint64).reshape(-1, 1)
    comp = np.arange(components, dtype=np.uint64).reshape(1, -1)
    with np.errstate(over="ignore"):
        key = _mix(np.uint64(int(seed)) * _GOLDEN + np.uint64(stream))
        return _mix(key + (ticks * np.uint64(components) + comp + np.uint64(1)) * _GOLDEN)


def uniform(seed: int, stream: int, ticks, components: int) -> np.ndarray:
    """Uniform samples in [0, 1), one per (tick, component)."""
    return (random_bits(seed, stream, ticks, components) >> np.uint64(11)).astype(float) * 2.0 ** -53


def standard_normal(seed: int, stream: int, ticks, components: int) -> np.ndarray:
    """Standard normal samples, one per (tick, component) (Box-Muller: a pair of uniforms gives two)."""
    pairs = (components + 1) // 2
    u = uniform(seed, stream, ticks, 2 * pairs)
    rad = np.sqrt(-2.0 * np.log(1.0 - u[:, :pairs]))         # 1 − u in (0, 1]: the logarithm is finite
    ang = 2.0 * np.pi * u[:, pairs:]
    return np.concatenate((rad * np.cos(ang), rad * np.sin(ang)), axis=1)[:, :components]
