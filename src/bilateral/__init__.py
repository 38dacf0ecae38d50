"""bilateral — nonlinear bilateral teleoperation control.

Implements the NDOB-based nonlinear composite bilateral controller of
"Nonlinear composite bilateral control framework for n-DOF teleoperation
systems with disturbances" and its three peers (baseline NFL, WDOB, MDOB).
"""

__version__ = "0.1.0"

from bilateral.control import CONTROLLERS, build_controller  # noqa: E402
from bilateral.models.interaction import Contact  # noqa: E402
from bilateral.sim.result import Result  # noqa: E402
from bilateral.models.robots import Planar2Link  # noqa: E402
from bilateral.models.signals import Piecewise  # noqa: E402
from bilateral.sim.engine import simulate  # noqa: E402
from bilateral.sim.options import SimulationOptions  # noqa: E402
from bilateral.models.system import TeleoperationSystem  # noqa: E402

__all__ = ["__version__", "CONTROLLERS", "build_controller", "Contact", "Result", "Planar2Link", "Piecewise",
           "SimulationOptions", "simulate", "TeleoperationSystem"]
