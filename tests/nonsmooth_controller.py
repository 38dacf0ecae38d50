"""A controller module written as a user would add one: this file plus one registry line.

It is the baseline law with its torques passed through a dead zone (master), a
quantiser and a saturation (slave), plus the external input clamped and
scaled — every non-smooth operation of :mod:`bilateral.models.ops`. Its logged
signal ``branches`` says which side of each operation was taken, so that a test
can check that every branch was exercised. Registering it::

    CONTROLLERS["nonsmooth"] = NonsmoothController
"""

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from bilateral.control.base import BilateralModel
from bilateral.control.nfl import BaselineNFL, BaselineParams, baseline_law
from bilateral.control.settings import FeedbackSettings, setting
from bilateral.models.ops import absolute, clip, floor, greater, less, maximum, minimum, select, sign


class NonsmoothParams(NamedTuple):
    base: BaselineParams
    limit: float
    dead_band: float
    step: float


def nonsmooth_law(p, state, meas, tm, ts):
    """Baseline torques (28), (27), then a dead zone, a quantiser, a saturation and the external input."""
    tau_m, tau_s, _, _ = baseline_law(p.base, state, meas, tm, ts)
    e = meas.ext
    small = less(absolute(tau_m), p.dead_band)
    dead = select(small, 0.0 * tau_m, tau_m - sign(tau_m) * p.dead_band)
    quant = p.step * floor(tau_s / p.step + 0.5)
    tau_s2 = clip(quant, -p.limit, p.limit)
    tau_m2 = dead + minimum(maximum(e, -1.0), 1.0) + 0.1 * absolute(e) * sign(e)
    branches = np.concatenate((select(small, 1.0, 0.0),
                               select(greater(quant, p.limit), 1.0, 0.0) + select(less(quant, -p.limit), 1.0, 0.0),
                               select(greater(e, 1.0), 1.0, 0.0)))
    return tau_m2, tau_s2, np.zeros(0), branches


@dataclass(frozen=True)
class NonsmoothSettings(FeedbackSettings):
    """Keys of ``[controllers.nonsmooth]``."""

    limit: float = setting(25.0, gt=0, key="torque_limit_Nm", unit="N·m", doc="slave torque saturation")
    dead_band: float = setting(3.0, ge=0, key="dead_band_Nm", unit="N·m", doc="master torque dead zone")
    step: float = setting(0.5, gt=0, key="quantum_Nm", unit="N·m", doc="slave torque quantisation step")


@dataclass(frozen=True)
class NonsmoothController:
    master: object
    slave: object
    params: NonsmoothParams
    name: str = "nonsmooth"
    signal_names: tuple = ("branches",)
    signal_sizes: tuple = (6,)
    state_size: int = 0

    Params = NonsmoothParams
    law = staticmethod(nonsmooth_law)
    settings = NonsmoothSettings
    style = {"ls": "-", "color": "C4", "label": "non-smooth"}

    @classmethod
    def from_system(cls, system, gains, limit, dead_band, step, posture_master=None, posture_slave=None, **_):
        base = BaselineNFL(system.master, system.slave, BilateralModel.of(system), gains,
                           posture_master=posture_master, posture_slave=posture_slave)
        return cls(system.master, system.slave, NonsmoothParams(base.params, limit, dead_band, step))

    def init(self, meas, tm, ts):
        return np.zeros(0)

    def evaluate(self, state, meas, tm, ts):
        return nonsmooth_law(self.params, state, meas, tm, ts)

