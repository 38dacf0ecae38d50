"""Manipulator models behind one protocol (:class:`Robot`)."""

from .base import Robot, RobotTerms, smallest_singular_value
from .planar2link import Planar2Link

__all__ = ["Robot", "RobotTerms", "Planar2Link", "smallest_singular_value"]
