"""A controller module written as a user would add one: this file plus one registry line.

It is the baseline law with its torques passed through a dead zone (master), a
quantiser and a saturation (slave), plus the run's external input, where it has
one, clamped and scaled — every non-smooth operation of :mod:`bilateral.models.ops`.
Its logged signal ``branches`` says which side of each operation was taken, so
that a test can check that every branch was exercised. Registering it::

    register(NonsmoothController)          # bilateral.control.register
"""

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from bilateral.control.base import Law
from bilateral.control.nfl import BaselineNFL, BaselineParams, baseline_command
from bilateral.control.settings import FeedbackSettings, setting
from bilateral.models.ops import absolute, clip, floor, greater, less, maximum, minimum, select, sign


@dataclass(frozen=True)
class NonsmoothSettings(FeedbackSettings):
    """Keys of ``[controllers.nonsmooth]``."""

    limit: float = setting(25.0, gt=0, key="torque_limit_Nm", unit="N·m", doc="slave torque saturation")
    dead_band: float = setting(3.0, ge=0, key="dead_band_Nm", unit="N·m", doc="master torque dead zone")
    step: float = setting(0.5, gt=0, key="quantum_Nm", unit="N·m", doc="slave torque quantisation step")


class NonsmoothParams(NamedTuple):
    base: BaselineParams
    limit: float
    dead_band: float
    step: float


class NonsmoothController(Law):
    """Baseline torques (28), (27), then a dead zone, a quantiser, a saturation and the external input."""

    name = "nonsmooth"
    settings = NonsmoothSettings
    Params = NonsmoothParams
    style = {"ls": "-", "color": "C4", "label": "non-smooth"}

    @staticmethod
    def params(s, system, postures):
        return NonsmoothParams(BaselineNFL.params(s, system, postures), s.limit, s.dead_band, s.step)

    @staticmethod
    def signals(p):
        return (("branches", 6),)

    @staticmethod
    def command(p, state, meas, tm, ts):
        tau_m, tau_s, _, _ = baseline_command(p.base, state, meas, tm, ts)
        e = meas.ext[:2] if meas.ext.shape[0] >= 2 else 0.0 * tau_m     # the run's external input, where it has one
        small = less(absolute(tau_m), p.dead_band)
        dead = select(small, 0.0 * tau_m, tau_m - sign(tau_m) * p.dead_band)
        quant = p.step * floor(tau_s / p.step + 0.5)
        tau_s2 = clip(quant, -p.limit, p.limit)
        tau_m2 = dead + minimum(maximum(e, -1.0), 1.0) + 0.1 * absolute(e) * sign(e)
        branches = np.concatenate((select(small, 1.0, 0.0),
                                   select(greater(quant, p.limit), 1.0, 0.0) + select(less(quant, -p.limit), 1.0, 0.0),
                                   select(greater(e, 1.0), 1.0, 0.0)))
        return tau_m2, tau_s2, (), branches

    @staticmethod
    def observer_input(p, meas, tm, ts, tau_m, tau_s):
        return ()
