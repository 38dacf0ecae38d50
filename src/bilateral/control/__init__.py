"""The four bilateral controllers compared by the paper, behind one calling convention.

========== ==================================================== ==================
name       method                                               equations
========== ==================================================== ==================
proposed   NDOB composite (nonlinear, the paper's proposal)     (30), (37), (38), (27)
baseline   nonlinear feedback linearisation                     (28), (27)
mdob       modal-space linear DOB composite                     (13), (19), (20)
wdob       workspace linear DOB composite                       (9), (12), (13)
========== ==================================================== ==================
"""

from __future__ import annotations

from typing import Any

from bilateral.control.base import (
    NULL_SPACE_KD,
    NULL_SPACE_KP,
    BilateralModel,
    Controller,
    FeedbackGains,
    Measurement,
    NullSpacePosture,
    default_postures,
)
from bilateral.control.mdob import MDOBComposite
from bilateral.control.nfl import BaselineNFL
from bilateral.control.proposed import ProposedNDOB
from bilateral.control.realistic import RealisticController, RealisticParams, realistic_law
from bilateral.control.wdob import WDOBComposite

#: Registry: controller name → class. The order is the paper's (Figs. 5-8). A controller class declares
#: ``Params`` (the NamedTuple its law takes), ``law``, ``settings`` (its scenario keys,
#: :mod:`bilateral.control.settings`) and ``style`` (its line style in the figures).
CONTROLLERS: dict[str, Any] = {"proposed": ProposedNDOB, "mdob": MDOBComposite, "wdob": WDOBComposite, "baseline": BaselineNFL}

#: Controller laws by the class of their parameters: ``law(params, state, meas, tm, ts)`` (see :func:`law_for`).
LAWS = {cls.Params: cls.law for cls in CONTROLLERS.values()}
LAWS[RealisticParams] = realistic_law       # a registered controller inside sensors, actuators and a network


def law_for(params):
    """The law that takes ``params`` (None if no registered controller has that parameter type)."""
    t = type(params)
    law = LAWS.get(t)
    if law is None:
        for cls in CONTROLLERS.values():          # a controller registered after import
            if getattr(cls, "Params", None) is t:
                law = LAWS[t] = cls.law
    return law


def build_controller(name: str, system, *, null_space_kp=NULL_SPACE_KP, null_space_kd=NULL_SPACE_KD,
                     **options) -> Controller:
    """Build controller ``name`` for ``system`` with the given options (gains, observer gains, ...).

    Redundant robots (n > r) get a null-space posture controller with the given
    gains, resting at their initial posture, unless ``posture_master`` /
    ``posture_slave`` are passed explicitly.
    """
    try:
        cls = CONTROLLERS[name]
    except KeyError:
        raise ValueError(f"unknown controller {name!r}; choose from {', '.join(CONTROLLERS)}") from None
    pm, ps = default_postures(system, null_space_kp, null_space_kd)
    options.setdefault("posture_master", pm)
    options.setdefault("posture_slave", ps)
    if hasattr(cls, "from_system"):
        return cls.from_system(system, **options)
    return cls(system.master, system.slave, BilateralModel.of(system), **options)


__all__ = ["CONTROLLERS", "LAWS", "law_for", "build_controller", "BilateralModel", "Controller", "FeedbackGains",
           "Measurement", "NullSpacePosture", "ProposedNDOB", "RealisticController", "BaselineNFL", "MDOBComposite",
           "WDOBComposite"]
