"""Scenario settings of the controllers (:mod:`bilateral.models.settings`), and the gains they share.

Each controller (:class:`~bilateral.control.base.Law`) carries ``settings``: a
frozen dataclass whose fields are its keys in a scenario's ``[controllers.<name>]``
table. The scenario reader validates any controller's table from this
declaration alone, so adding a controller needs no change there; the
controller's parameters are made from an instance of it
(:func:`bilateral.control.build_controller`).
"""

from __future__ import annotations

from dataclasses import dataclass

from bilateral.control.base import FeedbackGains
from bilateral.models.settings import declared, setting

__all__ = ["FeedbackSettings", "declared", "setting"]


@dataclass(frozen=True)
class FeedbackSettings:
    """The feedback gains every controller shares: k_PD, k_PP of C_P and k_F of C_F in (13), (28)."""

    k_PD: float = setting(40.0, gt=0, unit="1/s", doc="position derivative gain (Table 2: 40)")
    k_PP: float = setting(400.0, gt=0, unit="1/s²", doc="position proportional gain (Table 2: 400)")
    k_F: float = setting(20.0, gt=0, unit="1/s", doc="force gain (Table 2: 20)")

    @property
    def gains(self) -> FeedbackGains:
        """k_PD, k_PP, k_F as the laws take them (checked: each > 0)."""
        return FeedbackGains(float(self.k_PD), float(self.k_PP), float(self.k_F)).check()
