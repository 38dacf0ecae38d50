"""The four bilateral controllers compared by the paper and the site-local laws, behind one contract and one registry.

========== ==================================================== ==================
name       method                                               equations
========== ==================================================== ==================
proposed   NDOB composite (nonlinear, the paper's proposal)     (30), (37), (38), (27)
mdob       modal-space linear DOB composite                     (13), (19), (20)
wdob       workspace linear DOB composite                       (9), (12), (13)
baseline   nonlinear feedback linearisation                     (28), (27)
========== ==================================================== ==================

and, site-local (each site runs its half, :mod:`bilateral.control.sitelocal`;
the laws in :mod:`bilateral.control.coupling`): ``pf``, ``pp``, ``pp-tdpa``,
``wave``, ``ndob-wave``, ``ndob-tdpa``, ``4ch``, ``4ch-tdpa``.

A controller is a :class:`~bilateral.control.base.Law` in one module, registered
with :func:`~bilateral.control.base.register` (:data:`CONTROLLERS`). Importing
this package registers them all; a scenario runs the centralised ones
(:func:`centralised`) unless its ``controllers.run`` names others.
"""

from __future__ import annotations

from dataclasses import fields, replace

from bilateral.control import coupling as _coupling  # noqa: F401,E402  (registers the site-local laws)
from bilateral.control.base import (
    CONTROLLERS,
    NULL_SPACE_KD,
    NULL_SPACE_KP,
    BilateralModel,
    Controller,
    FeedbackGains,
    Law,
    Measurement,
    NullSpacePosture,
    default_postures,
    evaluate_law,
    has_law,
    law_of,
    register,
    unregister,
)
from bilateral.control.mdob import MDOBComposite
from bilateral.control.nfl import BaselineNFL
from bilateral.control.proposed import ProposedNDOB
from bilateral.control.realistic import RealisticController, RealisticParams, realistic_law
from bilateral.control.sitelocal import SiteLocalController, is_site_local
from bilateral.control.wdob import WDOBComposite


def build_controller(name: str, system, settings=None, *, null_space_kp=NULL_SPACE_KP, null_space_kd=NULL_SPACE_KD,
                     posture_master=None, posture_slave=None, **keys) -> Controller:
    """Controller ``name`` built for ``system``: its parameters made from its settings.

    ``settings``: an instance of the controller's settings dataclass (default:
    its defaults, the paper's Table 2); ``keys`` replace fields of it by name
    (``k_F=10``, ``observer_gains_master=[50, 50]``, …). Redundant robots (n > r)
    get a null-space posture controller with the given gains, resting at their
    initial posture, unless ``posture_master`` / ``posture_slave`` are given.
    """
    try:
        law = CONTROLLERS[name]
    except KeyError:
        raise ValueError(f"unknown controller {name!r}; choose from {', '.join(CONTROLLERS)}") from None
    s = settings if settings is not None else law.settings()
    if keys:
        known = {f.name for f in fields(law.settings)}
        unknown = sorted(set(keys) - known)
        if unknown:
            raise ValueError(f"the {name} controller has no setting {unknown[0]!r} (its settings: "
                             f"{', '.join(sorted(known))})")
        s = replace(s, **keys)
    pm, ps = default_postures(system, null_space_kp, null_space_kd)
    postures = (pm if posture_master is None else posture_master, ps if posture_slave is None else posture_slave)
    return Controller(law, law.params(s, system, postures), system.master, system.slave, BilateralModel.of(system))


__all__ = ["CONTROLLERS", "build_controller", "register", "unregister", "law_of", "has_law", "evaluate_law", "Law",
           "Controller", "BilateralModel", "FeedbackGains", "Measurement", "NullSpacePosture", "ProposedNDOB",
           "BaselineNFL", "MDOBComposite", "WDOBComposite", "RealisticController", "RealisticParams", "realistic_law",
           "SiteLocalController", "is_site_local", "centralised"]


def centralised() -> list:
    """The names of the registered centralised controllers (the paper's four and any like them): a scenario's
    default ``controllers.run``."""
    return [name for name, law in CONTROLLERS.items() if not is_site_local(law)]
