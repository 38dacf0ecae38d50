"""Manipulator models behind one protocol (:class:`Robot`), and the registry of those a scenario can name.

A model class that a scenario can name (``model = "<name>"`` in ``[master]`` /
``[slave]``) declares ``settings`` (its keys, :mod:`bilateral.models.settings`)
and ``from_settings(name, base_dir, **values)``; adding one is its module and a
line in :data:`ROBOT_MODELS`.
"""

from typing import Any

from bilateral.models.robots.base import Robot, RobotTerms, smallest_singular_value
from bilateral.models.robots.planar2link import Planar2Link
from bilateral.models.robots.urdf import URDFRobot

#: Registry: scenario name → robot model class.
ROBOT_MODELS: dict[str, Any] = {"planar2link": Planar2Link, "urdf": URDFRobot}

__all__ = ["Robot", "RobotTerms", "Planar2Link", "URDFRobot", "ROBOT_MODELS", "smallest_singular_value"]
