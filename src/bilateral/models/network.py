"""The network between the two sites of a teleoperator: delay, jitter, loss, and what the receiver reads.

The controller runs at one site (``placement``); the other site's robot is
*remote*. Every tick the remote site sends its measurement packet to the
controller (the ``measurements`` channel) and the controller sends the remote
robot its torque command (the ``commands`` channel). Each channel, per packet
sent at tick j (period T):

* arrives after ``delay_s + jitter_j`` (jitter drawn from ``jitter`` on
  ``[0, jitter_bound_s]``: ``"uniform"``, or ``"exponential"`` of mean
  ``jitter_mean_s`` truncated at the bound), i.e. at the first tick
  ``k ≥ j + (delay_s + jitter_j) / T``;
* is lost with probability ``loss_probability``: independently per packet, or
  in bursts of mean length ``loss_burst_packets`` (a two-state Gilbert chain
  whose stationary loss probability is ``loss_probability``).

The receiver uses the newest packet that has arrived (a packet older than one
already used is ignored). At a tick when no new packet arrived it holds the
last one (``on_loss = "hold"``) or reads zeros (``"zero"``). Before the first
packet arrives nothing is new either: under ``"hold"`` a controller reads the
remote robot's initial state and a remote actuator holds the gravity torque of
the controller's model at the initial pose (a site at rest, waiting).

What reaches the loop is a *schedule*: per tick, the age (in ticks) of the
packet that is new at that tick, or −1 when none is. It depends only on the
seed, so it is computed before the run (:func:`receive_ages`) and passed to
the kernels as an external input; the kernels pick the packet of that age from
a history of the sent values, at most :func:`oldest_age` ticks long.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bilateral.models.noise import uniform
from bilateral.models.settings import setting

PLACEMENTS = ("none", "slave", "master")
JITTER_DISTRIBUTIONS = ("uniform", "exponential")
LOSS_POLICIES = ("hold", "zero")

#: the longest history (ticks) the kernels keep per channel: a packet older than this cannot be read
MAX_HISTORY_TICKS = 2048
#: delay lines longer than this (values kept, both directions) run on the python engine under ``engine = "auto"``:
#: their kernels take longer to compile than the run takes in Python (measured, a site-local law on ``paper``:
#: 1 s to compile at 50 ms each way, 100 s at 500 ms, against about 1 ms a tick in Python)
KERNEL_DELAY_LINE_VALUES = 2000
#: the largest delay or jitter bound a channel takes, s (an hour: any real link's is far below)
MAX_DELAY_S = 3600.0


@dataclass(frozen=True)
class ChannelSettings:
    """Keys of ``[network.measurements]`` and ``[network.commands]``: one direction of the network."""

    delay_s: float = setting(0.0, ge=0, le=MAX_DELAY_S, unit="s", doc="one-way delay")
    jitter_bound_s: float = setting(0.0, ge=0, le=MAX_DELAY_S, unit="s",
                                    doc="largest extra delay of a packet (0: no jitter)")
    jitter: str = setting("uniform", choices=JITTER_DISTRIBUTIONS, doc="distribution of the extra delay")
    jitter_mean_s: float = setting(0.0, ge=0, le=MAX_DELAY_S, unit="s",
                                   doc="mean of the exponential jitter (0: a quarter of the bound)")
    loss_probability: float = setting(0.0, ge=0, unit="", doc="probability that a packet is lost, in [0, 1)")
    loss_burst_packets: float = setting(1.0, ge=1, unit="packets",
                                        doc="mean length of a loss burst (1: independent losses)")
    on_loss: str = setting("hold", choices=LOSS_POLICIES, doc="no new packet at a tick: hold the last one, or zero")


@dataclass(frozen=True)
class Channel:
    """One direction of the network (see the module docstring); SI units."""

    delay_s: float = 0.0
    jitter_bound_s: float = 0.0
    jitter: str = "uniform"
    jitter_mean_s: float = 0.0
    loss_probability: float = 0.0
    loss_burst_packets: float = 1.0
    on_loss: str = "hold"

    def __post_init__(self):
        for key in ("delay_s", "jitter_bound_s", "jitter_mean_s"):
            v = float(getattr(self, key))
            if not (math.isfinite(v) and 0 <= v <= MAX_DELAY_S):
                raise ValueError(f"{key} must be in [0, {MAX_DELAY_S:g}] s (got {v:g})")
            object.__setattr__(self, key, v)
        if self.jitter not in JITTER_DISTRIBUTIONS:
            raise ValueError(f"jitter must be one of {', '.join(JITTER_DISTRIBUTIONS)} (got {self.jitter!r})")
        if self.on_loss not in LOSS_POLICIES:
            raise ValueError(f"on_loss must be one of {', '.join(LOSS_POLICIES)} (got {self.on_loss!r})")
        p = float(self.loss_probability)
        if not (0 <= p < 1):
            raise ValueError(f"loss_probability must be in [0, 1) (got {p:g})")
        b = float(self.loss_burst_packets)
        if not (math.isfinite(b) and b >= 1):
            raise ValueError(f"loss_burst_packets must be >= 1 (got {b:g})")
        if b > 1 and p > 0 and p / (b * (1 - p)) > 1:
            raise ValueError(f"loss_burst_packets = {b:g} is too short for loss_probability = {p:g} "
                             f"(bursts must average at least 1 / (1 - p) = {1 / (1 - p):.3g} packets)")

    @property
    def is_ideal(self) -> bool:
        return self.delay_s == 0 and self.jitter_bound_s == 0 and self.loss_probability == 0


@dataclass(frozen=True)
class Network:
    """Where the controller runs and the two channels between the sites."""

    placement: str = "none"
    measurements: Channel = Channel()
    commands: Channel = Channel()

    def __post_init__(self):
        if self.placement not in PLACEMENTS:
            raise ValueError(f"placement must be one of {', '.join(PLACEMENTS)} (got {self.placement!r})")
        if self.placement == "none" and not (self.measurements.is_ideal and self.commands.is_ideal):
            raise ValueError('a delay, jitter or loss needs placement = "slave" or "master" (where the controller runs)')

    @property
    def remote(self) -> str | None:
        """The robot at the other site than the controller: "master", "slave" or None (one site)."""
        return {"slave": "master", "master": "slave"}.get(self.placement)


def arrival_ticks(ch: Channel, ticks: int, rate_hz: float, seed: int, stream: int) -> np.ndarray:
    """The tick at which each packet sent at ticks 0 … ticks−1 can first be used (a huge value: lost).

    Random numbers: per packet, two uniforms of ``stream`` (:mod:`bilateral.models.noise`): its jitter, its loss.
    """
    j = np.arange(ticks)
    u = uniform(seed, stream, j, 2) if ch.jitter_bound_s > 0 or ch.loss_probability > 0 else None
    extra = np.zeros(ticks)
    if ch.jitter_bound_s > 0:
        if ch.jitter == "uniform":
            extra = u[:, 0] * ch.jitter_bound_s
        else:                                  # exponential of the given mean, truncated at the bound
            mean = ch.jitter_mean_s or ch.jitter_bound_s / 4
            cap = 1.0 - math.exp(-ch.jitter_bound_s / mean)
            extra = -mean * np.log1p(-u[:, 0] * cap)
    lag = np.ceil((ch.delay_s + extra) * rate_hz - 1e-9).astype(np.int64)
    arrive = j + np.maximum(lag, 0)
    if ch.loss_probability > 0:
        arrive[_losses(ch, u[:, 1])] = np.iinfo(np.int64).max // 2
    return arrive


def _losses(ch: Channel, u: np.ndarray) -> np.ndarray:
    """Which packets are lost, from one uniform per packet: independently, or in Gilbert bursts."""
    p = ch.loss_probability
    if ch.loss_burst_packets <= 1:
        return u < p
    stay = 1.0 - 1.0 / ch.loss_burst_packets        # P(lost | previous lost)
    start = p / (ch.loss_burst_packets * (1 - p))   # P(lost | previous arrived): stationary loss probability p
    lost = np.empty(u.shape[0], dtype=bool)
    prev = u[0] < p                                  # the chain starts in its stationary distribution
    lost[0] = prev
    for k in range(1, u.shape[0]):
        prev = u[k] < (stay if prev else start)
        lost[k] = prev
    return lost


def receive_ages(arrive: np.ndarray) -> np.ndarray:
    """Per tick k, the age k − j of the packet j that is new at tick k (float), or −1 when none is.

    A packet is new when it is the newest arrived by tick k and was not already
    used (a packet older than one used is ignored). At a tick with −1 the
    receiver applies its ``on_loss`` policy (hold its last packet, or zeros),
    also before the first arrival (held: the initial values).
    """
    ticks = arrive.shape[0]
    newest = np.full(ticks, -1, dtype=np.int64)
    ok = arrive < ticks
    # newest[k] = max{j : arrive[j] <= k}: scatter each packet to its arrival tick, then a running maximum
    np.maximum.at(newest, arrive[ok], np.nonzero(ok)[0])
    newest = np.maximum.accumulate(newest)
    fresh = newest >= 0
    fresh[1:] &= newest[1:] != newest[:-1]
    return np.where(fresh, np.arange(ticks) - newest, -1).astype(float)


def youngest_age(ch: Channel, rate_hz: float) -> int:
    """The least age a new packet can have: the delay in ticks (no packet arrives sooner; a pick starts there)."""
    return int(math.ceil(ch.delay_s * rate_hz - 1e-9))


def oldest_age(ch: Channel, rate_hz: float) -> int:
    """The largest age a new packet can have: the delay and the jitter bound in ticks (the history to keep)."""
    return int(math.ceil((ch.delay_s + ch.jitter_bound_s) * rate_hz - 1e-9))
