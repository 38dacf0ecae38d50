"""Analysis of the sampled closed loop from the traced models: linearisation, exact delay margins.

:mod:`bilateral.analysis.linear` linearises one tick of the simulator (both robots, the contact (3), the controller
with its observers, the zero-order hold, the sensors and the packets in flight) with CasADi's exact Jacobian, and
appends whole-tick delays as shift registers; :mod:`bilateral.analysis.margins` finds the delay at which that
loop first becomes unstable. ``bilateral analyse SCENARIO`` (:mod:`bilateral.studies.analyse`) reports them.
"""

from bilateral.analysis.linear import LinearisationError, LinearLoop, linearise
from bilateral.analysis.margins import FAMILIES, Margin, delay_margin

__all__ = ["FAMILIES", "LinearLoop", "LinearisationError", "Margin", "delay_margin", "linearise"]
