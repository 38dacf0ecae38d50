"""Reproducible random numbers addressed by (seed, stream, tick, component): a counter-based generator.

A sample is a pure function of its address, never of how many were drawn
before it: the noise at tick k of a run is the same whether the run is
simulated whole or in chunks, on any engine, in any worker of a sweep (and, for
a real-time site, tick by tick). Each random quantity of a run (the force
sensors' noise, a channel's jitter and losses) has its own ``stream`` number.

The bits are those of Philox4x64-10 (Salmon, Moraes, Dror and Shaw, "Parallel
random numbers: as easy as 1, 2, 3", SC 2011), numpy's implementation: a
counter-based generator whose output number i under a key is a keyed bijection
of i. The key is ``(seed, stream)``; the 64-bit output number
``tick × components + component`` is the sample's. Uniforms take the top 53
bits; normals are made from pairs of uniforms by the Box-Muller transform (both
its outputs used).
"""

from __future__ import annotations

import numpy as np

#: stream numbers of a run's random quantities: each robot's force sensor has its own (r components per tick,
#: :func:`sensor_noise`); a channel's stream gives two uniforms per packet: its jitter, then its loss
STREAMS = {"force_master": 1, "force_slave": 2, "measurements": 3, "commands": 5}

#: 64-bit outputs per Philox counter step (numpy's Philox4x64 advances by blocks of four)
_BLOCK = 4


def random_bits(seed: int, stream: int, ticks, components: int) -> np.ndarray:
    """64 random bits per (tick, component): shape ``(len(ticks), components)``, uint64."""
    if not (isinstance(seed, (int, np.integer)) and 0 <= int(seed) < 2 ** 63):
        raise ValueError(f"seed must be a whole number in [0, 2**63) (got {seed!r})")
    ticks = np.asarray(ticks, dtype=np.int64).reshape(-1)
    if ticks.size == 0 or components == 0:
        return np.zeros((ticks.size, components), dtype=np.uint64)
    lo, hi = int(ticks.min()), int(ticks.max()) + 1
    first = lo * components                      # output number of (lo, 0)
    bg = np.random.Philox(key=[int(seed), int(stream)])
    bg.advance(first // _BLOCK)
    skip = first % _BLOCK
    raw = bg.random_raw(skip + (hi - lo) * components)[skip:].reshape(hi - lo, components)
    return raw[ticks - lo]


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


def sensor_noise(seed: int, robot: str, ticks, r: int) -> np.ndarray:
    """The unit force noise of ``robot``'s sensor ("master" or "slave") at ``ticks``: shape ``(len(ticks), r)``.

    The one place a run's sensor noise is drawn: the simulator takes every tick's at once, a device the one of
    the tick it reads, and both get the same numbers.
    """
    return standard_normal(seed, STREAMS[f"force_{robot}"], ticks, r)
