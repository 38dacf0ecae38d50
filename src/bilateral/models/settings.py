"""Scenario settings declared by the classes that use them (robot models, controllers).

A class that can be built from a scenario table carries ``settings``: a frozen
dataclass whose fields are its keys, declared with :func:`setting` (default,
size, bounds, choices, unit, the TOML key, a description). The scenario reader
(:mod:`bilateral.studies.scenario`) validates a table from this declaration
alone, so adding a robot model or a controller needs no change there.
"""

from __future__ import annotations

from dataclasses import field, fields
from typing import Any, NamedTuple

#: default of a setting that has none: the key is required
REQUIRED = object()


class Setting(NamedTuple):
    """What the scenario reader needs to know of one setting."""

    size: str | int | None  #: None (a scalar), a fixed length, or the name of a length: "n_m", "n_s", "r", "2r"
    gt: float | None        #: exclusive lower bound
    ge: float | None        #: inclusive lower bound
    key: str | None         #: the TOML key, where it differs from the field name
    initial: bool           #: the string "initial" is accepted (computed from the initial pose)
    choices: tuple | None   #: a string setting: the values allowed (None: a number or a vector)
    unit: str
    doc: str
    le: float | None = None  #: inclusive upper bound
    whole: bool = False      #: a whole number (an int)
    required: bool = False   #: a scenario must give it (the class's default serves the Python API)


def setting(default=REQUIRED, *, size=None, gt=None, ge=None, le=None, key=None, initial=False, choices=None,
            text=False, unit="", doc="", whole=False, required=False) -> Any:
    """A dataclass field that is a scenario key (see :class:`Setting`); ``text=True`` for a free string."""
    if text and choices is None:
        choices = ()
    return field(default=default, metadata={"setting": Setting(size, gt, ge, key, initial, choices, unit, doc, le,
                                                               whole, required)})


def declared(settings_cls):
    """``(field name, default, Setting)`` of each setting of a settings dataclass, in order."""
    return [(f.name, f.default, f.metadata["setting"]) for f in fields(settings_cls) if "setting" in f.metadata]


class SettingError(ValueError):
    """A setting's value is unusable; ``key`` names the setting (the reader adds the table's path)."""

    def __init__(self, key: str | None, message: str):
        super().__init__(message)
        self.key = key
