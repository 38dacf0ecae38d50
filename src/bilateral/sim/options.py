"""Settings of a run and the reasons a run stops."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

MODES = ("continuous", "sampled")

from bilateral.models.settings import setting  # noqa: E402
from bilateral.sim.integrators import INTEGRATORS as _REGISTRY  # noqa: E402
from bilateral.sim.plants import PLANTS  # noqa: E402

#: names of the integrators (:mod:`bilateral.sim.integrators`)
INTEGRATORS = tuple(_REGISTRY)
FORCE_RATE_SOURCES = ("analytic", "zero", "reconstructed")

#: default bounds on the work one run may ask for (not the paper's; NOTES item 9): a scenario that asks
#: for more is refused before it starts, with the key to raise to confirm it
MAX_ROWS = 5_000_000
MAX_STEPS = 100_000_000


class SimulationError(ValueError):
    """A run that cannot be made as asked (too large for memory); the message says which key to change."""


@dataclass(frozen=True)
class SimulationOptions:
    """Settings of one run (the paper gives none of them, NOTES item 9).

    Parameters
    ----------
    duration_s : simulated time.
    mode : ``"continuous"`` or ``"sampled"``.
    rate_hz : controller rate in sampled mode.
    max_step_s : largest step: the RK4 step (continuous mode; the plant between
        ticks in sampled mode), or the largest adaptive step of ``dopri5``.
    output_rate_hz : rows per second in continuous mode.
    integrator : a name of :data:`bilateral.sim.integrators.INTEGRATORS`. A
        fixed-step method (``"rk4"``, classical Runge-Kutta, the default) steps
        at most ``max_step_s``, split at every row and switching time; an
        embedded pair (``"dopri5"``, Dormand-Prince 5(4)) takes adaptive steps
        (``rtol``, ``atol``) in continuous mode that may span several rows, rows
        read from its continuous extension, steps still ending on every
        switching time. Sampled mode steps the plant between ticks with the
        fixed-step method (RK4 when an embedded pair is named).
    rtol, atol : error tolerances of an embedded pair (per state component:
        ``atol + rtol·|y|``).
    min_singular_value : a Jacobian whose smallest singular value falls below this
        stops the run (m/rad for the planar arms).
    max_joint_speed_rad_s : a faster joint stops the run as a runaway.
    exogenous_force_rate : ``"analytic"`` feeds the exact ḟ^r into F_F of (26) (the
        paper's implicit assumption); ``"zero"`` feeds zero, as a real loop that
        cannot measure it would (NOTES item 4); ``"reconstructed"`` (sampled mode)
        recovers f^r from the measured force by inverting (3) with the controller's
        assumed B, K and differentiates it with a filtered derivative
        (:mod:`bilateral.control.realistic`).
    seed : seed of the run's random numbers (sensor noise, network jitter and
        losses; :mod:`bilateral.models.noise`), a whole number in [0, 2**63).
    plant : the physics the controller acts on (:mod:`bilateral.sim.plants`):
        ``"project"`` (eq. (1) integrated here) or ``"mujoco"`` (sampled mode).
    max_rows, max_steps : bounds on the rows (``duration_s × output_rate_hz``, or
        ``× rate_hz`` in sampled mode) and the integration steps a run may ask for
        (:data:`MAX_ROWS`, :data:`MAX_STEPS`); a larger run is refused before it
        starts, so raising them is the explicit confirmation.
    """

    duration_s: float = setting(6.0, gt=0, unit="s", required=True, doc="simulated time")
    mode: str = setting("continuous", choices=MODES, doc="continuous (the paper's analysis) or sampled (a digital "
                                                         "controller, zero-order hold)")
    rate_hz: float = setting(1000.0, gt=0, unit="Hz", doc="controller rate in sampled mode")
    max_step_s: float = setting(1e-3, gt=0, unit="s", doc="largest integration step (NOTES item 9)")
    output_rate_hz: float = setting(1000.0, gt=0, unit="Hz", doc="rows per second in continuous mode")
    min_singular_value: float = setting(1e-2, gt=0, doc="a Jacobian with a smaller singular value stops the run")
    max_joint_speed_rad_s: float = setting(100.0, gt=0, unit="rad/s", doc="a faster joint stops the run (runaway)")
    exogenous_force_rate: str = setting("analytic", choices=FORCE_RATE_SOURCES,
                                        doc="d/dt f^r fed to F_F of (26) (NOTES item 4)")
    integrator: str = setting("rk4", choices=INTEGRATORS, doc="rk4 (fixed step) or dopri5 (adaptive, rtol/atol)")
    rtol: float = setting(1e-6, gt=0, doc="relative error tolerance of an embedded pair")
    atol: float = setting(1e-8, gt=0, doc="absolute error tolerance of an embedded pair")
    max_rows: float = setting(MAX_ROWS, gt=0, doc="a run asking for more rows is refused (raise it to confirm)")
    max_steps: float = setting(MAX_STEPS, gt=0, doc="a run asking for more integration steps is refused")
    seed: int = setting(0, ge=0, whole=True, doc="seed of the run's noise, jitter and losses")
    plant: str = setting("project", choices=PLANTS, doc="the physics: the project's equations of motion, or MuJoCo's "
                                                        "(sampled mode; bilateral[mujoco])")

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES} (got {self.mode!r})")
        if self.integrator not in _REGISTRY:
            raise ValueError(f"integrator must be one of {tuple(_REGISTRY)} (got {self.integrator!r})")
        if self.plant not in PLANTS:
            raise ValueError(f"plant must be one of {PLANTS} (got {self.plant!r})")
        if self.plant != "project" and self.mode != "sampled":
            raise ValueError(f'plant = "{self.plant}" needs mode = "sampled" (the controller ticks against its physics)')
        if self.exogenous_force_rate not in FORCE_RATE_SOURCES:
            raise ValueError(f"exogenous_force_rate must be one of {FORCE_RATE_SOURCES} "
                             f"(got {self.exogenous_force_rate!r})")
        if self.exogenous_force_rate == "reconstructed" and self.mode != "sampled":
            raise ValueError('exogenous_force_rate = "reconstructed" needs mode = "sampled" (it filters the '
                             "measured force tick by tick)")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or not 0 <= self.seed < 2 ** 63:
            raise ValueError(f"seed must be a whole number in [0, 2**63) (got {self.seed!r})")
        for key in ("duration_s", "rate_hz", "max_step_s", "output_rate_hz", "min_singular_value",
                    "max_joint_speed_rad_s", "rtol", "atol", "max_rows", "max_steps"):
            v = getattr(self, key)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{key} must be a finite number > 0 (got {v!r})")
        key = "rate_hz" if self.mode == "sampled" else "output_rate_hz"
        n = self.duration_s * self.row_rate
        if not n < 10 * self.max_rows:          # also inf: decided before any rounding
            raise ValueError(f"duration_s × {key} asks for {n:.3g} rows, more than max_rows = {self.max_rows:g} "
                             f"(raise max_rows to confirm, or lower {key})")
        if n < 1 - 1e-9:
            raise ValueError(f"duration_s × {key} must be at least 1 (got {n:.3g}): the run would be a single row")
        if abs(n - round(n)) > 1e-9 * max(1.0, n):
            raise ValueError(f"duration_s × {key} must be a whole number of ticks (got {n:g})")
        if self.row_count > self.max_rows:
            raise ValueError(f"duration_s × {key} asks for {self.row_count:,} rows, more than max_rows = "
                             f"{self.max_rows:,.0f} (raise max_rows to confirm, or lower {key})")
        steps = self.step_count
        if steps > self.max_steps:
            raise ValueError(f"max_step_s = {self.max_step_s:g} s over duration_s = {self.duration_s:g} s asks for "
                             f"{steps:.3g} integration steps, more than max_steps = {self.max_steps:.3g} (raise "
                             f"max_steps to confirm, or take a larger max_step_s)")

    @property
    def step_count(self) -> float:
        """The integration steps the run asks for at least: per row (tick) ⌈1 / (rate · max_step_s)⌉ fixed
        steps, or ``duration_s / max_step_s`` for an adaptive pair (which may take more)."""
        if self.mode != "sampled" and _REGISTRY[self.integrator].adaptive:
            span, intervals = self.duration_s, 1.0
        else:
            span, intervals = 1.0 / self.row_rate, float(self.row_count - 1)
        x = span / self.max_step_s                # may overflow to inf: a step count no bound admits
        return intervals * max(1.0, float(math.ceil(x - 1e-9))) if math.isfinite(x) else math.inf

    @property
    def row_rate(self) -> float:
        """Rows per second: the control rate in sampled mode, the output rate in continuous mode."""
        return self.rate_hz if self.mode == "sampled" else self.output_rate_hz

    @property
    def row_count(self) -> int:
        return int(round(self.duration_s * self.row_rate)) + 1


class StopCode(IntEnum):
    """Why :func:`~bilateral.sim.loop.run_rows` stopped a run (``info[Info.CODE]``)."""

    NONE = 0
    NEAR_SINGULAR = 1      #: a Jacobian's smallest singular value fell below min_singular_value
    DET_SIGN = 2           #: det J changed sign between two rows (passed through a singular pose)
    RUNAWAY = 3            #: a joint speed exceeded max_joint_speed_rad_s
    NON_FINITE = 4         #: the state, a recorded signal or a torque became non-finite
    STEP_SIZE = 5          #: the adaptive step size collapsed (the error test failed down to 1e-12 t)
    WORK = 6               #: the adaptive integrator tried more than max_steps steps
    LINALG = -1            #: a linear solve failed on the reference path


def stop_message(code, robot, value, options: SimulationOptions) -> str:
    """Text of a stop report (without the time), shared by every engine."""
    side = ("master", "slave")[int(robot)] if robot >= 0 else "state"
    if code == 1:
        return (f"{side} Jacobian near-singular (smallest singular value {value:.3g} "
                f"< min_singular_value {options.min_singular_value:g})")
    if code == 2:
        return f"{side} Jacobian passed through a singular pose (det J changed sign)"
    if code == 3:
        return (f"{side} joint speed {value:.3g} rad/s exceeds max_joint_speed_rad_s "
                f"{options.max_joint_speed_rad_s:g} (runaway)")
    if code == 6:
        return (f"the adaptive integrator tried more than max_steps = {options.max_steps:.3g} steps (raise max_steps "
                f"to confirm, or loosen rtol {options.rtol:g}, atol {options.atol:g})")
    if code == 5:
        return (f"the adaptive step size collapsed (rtol {options.rtol:g}, atol {options.atol:g} cannot be met "
                f"in float64 here, or the right-hand side is stiff or discontinuous)")
    return "the state or the torques became non-finite"
