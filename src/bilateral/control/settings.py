"""Scenario settings of the controllers (:mod:`bilateral.models.settings`), and the gains they share.

Each controller class carries ``settings``: a frozen dataclass whose fields are
its keys in a scenario's ``[controllers.<name>]`` table. The scenario reader
validates any controller's table from this declaration alone, so adding a
controller needs no change there. ``settings(...).options()`` gives the keyword
arguments of the controller's constructor.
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

    def options(self) -> dict:
        """Keyword arguments of the controller's constructor."""
        out = {"gains": FeedbackGains(self.k_PD, self.k_PP, self.k_F)}
        for name, _, _ in declared(type(self)):
            if name not in ("k_PD", "k_PP", "k_F"):
                out[name] = getattr(self, name)
        return out
