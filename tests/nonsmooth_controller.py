"""A test controller that uses every non-smooth operation of :mod:`bilateral.models.ops` and an external input.

It is the baseline law with its torques passed through a dead zone, a
quantiser and a saturation, plus the external input scaled by sign and abs;
its logged signal ``branches`` says which side of each operation was taken, so
that a test can check that every branch was exercised.
"""

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from bilateral.control import LAWS
from bilateral.control.nfl import BaselineParams, baseline_law
from bilateral.models.ops import absolute, clip, floor, greater, less, maximum, minimum, select, sign


class NonsmoothParams(NamedTuple):
    base: BaselineParams
    limit: float
    dead_band: float
    step: float


def nonsmooth_law(p, state, meas, tm, ts):
    tau_m, tau_s, _, _ = baseline_law(p.base, state, meas, tm, ts)
    e = meas.ext
    # dead zone on the master torque, quantiser and saturation on the slave torque
    dead = select(less(absolute(tau_m), p.dead_band), 0.0 * tau_m, tau_m - sign(tau_m) * p.dead_band)
    quant = p.step * floor(tau_s / p.step + 0.5)
    tau_s2 = clip(quant, -p.limit, p.limit)
    tau_m2 = dead + minimum(maximum(e, -1.0), 1.0) + 0.1 * absolute(e) * sign(e)
    branches = np.concatenate((select(less(absolute(tau_m), p.dead_band), 1.0, 0.0),
                               select(greater(quant, p.limit), 1.0, 0.0) + select(less(quant, -p.limit), 1.0, 0.0),
                               select(greater(e, 1.0), 1.0, 0.0)))
    return tau_m2, tau_s2, np.zeros(0), branches


LAWS[NonsmoothParams] = nonsmooth_law


@dataclass(frozen=True)
class NonsmoothController:
    master: object
    slave: object
    params: NonsmoothParams
    name: str = "nonsmooth"
    signal_names: tuple = ("branches",)
    signal_sizes: tuple = (6,)
    state_size: int = 0

    def init(self, meas, tm, ts):
        return np.zeros(0)

    def evaluate(self, state, meas, tm, ts):
        return nonsmooth_law(self.params, state, meas, tm, ts)


def nonsmooth_controller(scenario, limit=25.0, dead_band=3.0, step=0.5):
    base = scenario.controller("baseline")
    return NonsmoothController(base.master, base.slave, NonsmoothParams(base.params, limit, dead_band, step))
