"""Manipulator models behind one protocol (:class:`Robot`)."""

from bilateral.models.robots.base import Robot, RobotTerms, smallest_singular_value
from bilateral.models.robots.planar2link import Planar2Link

__all__ = ["Robot", "RobotTerms", "Planar2Link", "smallest_singular_value"]
