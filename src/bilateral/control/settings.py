"""Scenario settings declared by the controllers themselves.

Each controller class carries ``settings``: a frozen dataclass whose fields are
its keys in a scenario's ``[controllers.<name>]`` table, declared with
:func:`setting` (default, size, bounds, unit, the TOML key, a description).
The scenario reader (:mod:`bilateral.studies.scenario`) validates any
controller's table from this declaration alone, so adding a controller needs
no change there. ``settings(...).options()`` gives the keyword arguments of the
controller's constructor.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, NamedTuple

from bilateral.control.base import FeedbackGains


class Setting(NamedTuple):
    """What the scenario reader needs to know of one setting."""

    size: str | None        #: None (a number), or the length of a vector: "n_m", "n_s", "r" or "2r"
    gt: float | None        #: exclusive lower bound
    ge: float | None        #: inclusive lower bound
    key: str | None         #: the TOML key, where it differs from the field name
    initial: bool           #: the string "initial" is accepted (computed from the initial pose)
    unit: str
    doc: str


def setting(default, *, size=None, gt=None, ge=None, key=None, initial=False, unit="", doc="") -> Any:
    """A dataclass field that is a scenario key (see :class:`Setting`)."""
    return field(default=default, metadata={"setting": Setting(size, gt, ge, key, initial, unit, doc)})


def declared(settings_cls):
    """``(field name, default, Setting)`` of each setting of a settings dataclass, in order."""
    return [(f.name, f.default, f.metadata["setting"]) for f in fields(settings_cls) if "setting" in f.metadata]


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
