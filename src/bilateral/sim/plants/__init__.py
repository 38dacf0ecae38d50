"""The physics a run's controller acts on: the project's equations of motion, or MuJoCo's.

A plant is chosen by ``simulation.plant`` (:data:`PLANTS`) and honoured by every
entry point that runs a scenario: the simulator (:func:`bilateral.sim.engine.simulate`),
and the devices of a teleoperation site (:mod:`bilateral.realtime.devices`).

``project`` (:mod:`bilateral.sim.plants.project`)
    eq. (1) with the contact (3), the disturbances and the joints' friction,
    integrated by the run's own integrator (:mod:`bilateral.sim.integrators`):
    the whole teleoperator inside the simulation loop, or one robot at a time
    on a device.
``mujoco`` (:mod:`bilateral.sim.plants.mujoco`, extra ``bilateral[mujoco]``)
    MuJoCo's physics of each robot, with its contact (3) or a wall it touches
    (sampled mode).
"""

PLANTS = ("project", "mujoco")


class PlantError(ValueError):
    """A plant that cannot run here or for this system (the message says why and what to install)."""


def require_plant(name: str) -> None:
    """Raise :class:`PlantError` in one line when plant ``name`` cannot run on this installation."""
    if name not in PLANTS:
        raise PlantError(f"simulation.plant must be one of {', '.join(PLANTS)} (got {name!r})")
    if name == "mujoco":
        try:
            import mujoco  # noqa: F401
        except ImportError:
            raise PlantError('simulation.plant = "mujoco" needs MuJoCo: pip install "bilateral[mujoco]"') from None
