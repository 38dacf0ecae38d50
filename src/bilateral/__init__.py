"""bilateral — nonlinear bilateral teleoperation control.

Implements the NDOB-based nonlinear composite bilateral controller of
"Nonlinear composite bilateral control framework for n-DOF teleoperation
systems with disturbances" and its three peers (baseline NFL, WDOB, MDOB).

The package is layered; each layer imports only from those above it here:

``bilateral.models``   robots, contact (3), time profiles, the plant (1)
``bilateral.control``  one module per controller, observers, the registry
``bilateral.sim``      options, the loop, kernels and engines, the kernel cache, results
``bilateral.studies``  scenario files, sweeps, metrics, the paper's claims, figures
``bilateral.cli``      the ``bilateral`` command
"""

from bilateral._version import __version__
from bilateral.control import CONTROLLERS, BaselineNFL, MDOBComposite, ProposedNDOB, WDOBComposite, build_controller
from bilateral.models.interaction import Contact
from bilateral.models.robots import Planar2Link
from bilateral.models.signals import Piecewise
from bilateral.models.system import TeleoperationSystem
from bilateral.sim.engine import simulate
from bilateral.sim.options import SimulationOptions
from bilateral.sim.result import Result
from bilateral.studies.scenario import load_scenario

__all__ = ["__version__", "CONTROLLERS", "build_controller", "ProposedNDOB", "BaselineNFL", "MDOBComposite",
           "WDOBComposite", "Contact", "Planar2Link", "Piecewise", "TeleoperationSystem", "simulate",
           "SimulationOptions", "Result", "load_scenario"]


def __dir__():
    return sorted(__all__ + ["models", "control", "sim", "studies"])
