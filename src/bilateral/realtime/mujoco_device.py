"""A robot on MuJoCo's physics as a device (optional extra ``bilateral[mujoco]``).

:class:`MujocoRobot` is a :class:`~bilateral.realtime.devices.SimulatedDevice` whose
plant is :class:`~bilateral.sim.plants.mujoco.MujocoPlant` (the model, the contact
of eq. (3) or a wall, the sign conventions: :mod:`bilateral.sim.plants.mujoco`),
read and written through the same sensors and actuators as the project's plant
(:mod:`bilateral.models.chain`): a site's loop runs on it unchanged.
:func:`mujoco_device` builds one site's robot from a scenario.
"""

from __future__ import annotations

import numpy as np

from bilateral.models.chain import chain_of, initial_state
from bilateral.models.noise import sensor_noise
from bilateral.models.signals import Piecewise
from bilateral.realtime.devices import DF, DI, ChainSteps, SimulatedDevice, device_state
from bilateral.sim.plants.mujoco import (  # noqa: F401  (the plant's names, where a device's user looks for them)
    INTEGRATOR_NAMES,
    MujocoPlant,
    MujocoSettings,
    Obstacle,
    free_motion,
    mujoco_timestep,
    mujoco_xml,
    robot_plant,
)


class MujocoSteps(ChainSteps):
    """A device's evaluator on MuJoCo: the plant stepped by MuJoCo, the chain in Python."""

    def __init__(self, plant: MujocoPlant, chain):
        self.plant, self.chain = plant, chain

    def advance(self, ds, t):
        if not t > ds.f[DF.T]:
            return
        a = int(ds.i[DI.APPLIED_AT])
        self.plant.applied = ds.chain[a:a + self.chain.n].copy()
        self.plant.advance(t)
        q, qd = self.plant.state()
        ds.y[:self.chain.n], ds.y[self.chain.n:] = q, qd
        ds.force[:] = self.plant.contact_force()
        ds.f[DF.T] = t

    def rate(self, ds, t):
        rate = self.plant.force_rate(t)
        ds.rate[:] = 0.0 if rate is None else rate


def _torque_limits(torque_limit_Nm, n: int) -> np.ndarray:
    if torque_limit_Nm is None:
        return np.zeros(n)
    lim = np.broadcast_to(np.asarray(torque_limit_Nm, dtype=float), (n,)).copy()
    if np.any(np.isnan(lim)) or np.any(lim < 0):
        raise ValueError("torque_limit_Nm must be >= 0 (0 or inf: unlimited)")
    return np.where(np.isfinite(lim), lim, 0.0)


class MujocoRobot(SimulatedDevice):
    """One robot as a device, its physics MuJoCo's (module docstring).

    ``read`` returns the chain's readings of MuJoCo's state (exact without
    sensor models), the contact force of the obstacle and of eq. (3) (their sum),
    and ``force_rate``, the analytic ``ḟ^r`` of eq. (3)'s profile (None without
    ``contact``).

    Parameters
    ----------
    robot
        a :class:`~bilateral.models.robots.planar2link.Planar2Link` or a
        :class:`~bilateral.models.robots.urdf.URDFRobot`.
    clock
        a callable giving the site's time in s; ``read`` (and ``write``) advance MuJoCo up to it by whole steps,
        from 0 at construction.
    q0, qd0, timestep_s, obstacle, disturbance, sigma, integrator, contact, anchor_m, friction
        the plant's (:class:`~bilateral.sim.plants.mujoco.MujocoPlant`).
    torque_limit_Nm
        abs(τ) limit, per joint or one for all (None or 0: unlimited; default: the actuator's).
    sensors, actuator, rate_hz
        the robot's :class:`~bilateral.models.sensors.Sensors` and :class:`~bilateral.models.actuators.Actuator`
        (default: ideal), discretised at the loop's rate.
    seed, site
        the sensor noise's seed and the robot ("master" or "slave": its noise stream).
    rest_torque
        ``τ₋₁``, the torque that held the robot before tick 0 (default zero).

    """

    def __init__(self, robot, clock, *, q0, qd0=None, timestep_s: float = 1e-4, obstacle: Obstacle | None = None,
                 torque_limit_Nm=None, disturbance: Piecewise | None = None, sigma: float = 1.0,
                 integrator: str = "RK4", contact=None, anchor_m=None, actuator=None, rate_hz: float = 1000.0,
                 friction=None, sensors=None, seed: int = 0, site: str = "slave", rest_torque=None,
                 duration_s: float = 60.0, plant: MujocoPlant | None = None):
        from bilateral.models.actuators import Actuator
        from bilateral.models.sensors import Sensors
        if plant is None:
            plant = MujocoPlant(robot, q0=q0, qd0=qd0, timestep_s=timestep_s, obstacle=obstacle,
                                disturbance=disturbance, sigma=sigma, integrator=integrator, contact=contact,
                                anchor_m=anchor_m, friction=friction)
        disturbance, contact, obstacle, sigma = plant.disturbance, plant.contact, plant.obstacle, plant.sigma
        n, r = plant.n, plant.r
        act = actuator or Actuator.ideal(n)
        if torque_limit_Nm is not None:
            act = Actuator(_torque_limits(torque_limit_Nm, n), act.lag_time_constant_s)
        chain = chain_of(sensors or Sensors.ideal(n), act, n, r, rate_hz)
        q, qd = plant.state()
        f0 = plant.contact_force()
        tau0 = np.zeros(n) if rest_torque is None else np.asarray(rest_torque, dtype=float)
        noise = sensor_noise(seed, site, np.arange(int(duration_s * rate_hz) + 2), r) if chain.noisy else None
        zero = Piecewise.constant(np.zeros(r))
        fr = contact.exogenous_force if contact is not None else zero
        d = disturbance if disturbance is not None else Piecewise.constant(np.zeros(n))
        ds = device_state(chain, np.concatenate((q, qd)), f0, initial_state(chain, q, qd, f0, tau0), breaks=[],
                          fr=fr, d=d, noise=noise, max_step_s=timestep_s)
        super().__init__(ds, MujocoSteps(plant, chain), chain, clock, rate_hz=rate_hz, force_rate=contact is not None,
                         seed=seed, site=site, profiles=(fr, d))
        self.plant = plant
        self.robot, self.obstacle, self.contact, self.sigma = robot, obstacle, contact, float(sigma)
        self.model, self.data, self.timestep_s = plant.model, plant.data, plant.timestep_s

    @property
    def time_s(self) -> float:
        """MuJoCo's time: a whole number of steps."""
        return self.plant.time_s

    def contact_force(self) -> np.ndarray:
        """The contact force at MuJoCo's current state (:meth:`~bilateral.sim.plants.mujoco.MujocoPlant.contact_force`)."""
        return self.plant.contact_force()

    def true_state(self) -> tuple:
        """(q, q̇) at MuJoCo's current time."""
        return self.plant.state()

    def true_disturbance(self, t: float | None = None) -> np.ndarray:
        """d(t) of eq. (1) (zero without a disturbance)."""
        return self.plant.disturbance_at(self.plant.time_s if t is None else t)

    def end_effector(self) -> np.ndarray:
        """The end-effector site's position in the task axes (MuJoCo's kinematics)."""
        return self.plant.end_effector()


def mujoco_device(scenario, site: str, clock, *, timestep_s: float | None = None, integrator: str | None = None,
                  settings: MujocoSettings | None = None, rest_torque=None) -> MujocoRobot:
    """The robot of one site of a scenario on MuJoCo's physics (``simulation.plant = "mujoco"``).

    The scenario's robot, initial state, disturbance, σ, joint friction, sensors
    and actuator (limits, lag) and contact of eq. (3) (the operator on the
    master, the environment on the slave, anchored as the system has it) or the
    slave's wall (``[mujoco]``), MuJoCo stepping at
    :func:`~bilateral.sim.plants.mujoco.mujoco_timestep` of the scenario's rate.
    """
    if site not in ("master", "slave"):
        raise ValueError(f"site must be 'master' or 'slave' (got {site!r})")
    system, rw = scenario.system, scenario.realism
    master = site == "master"
    rate = float(scenario.options.rate_hz)
    ms = settings or getattr(scenario, "mujoco", None) or MujocoSettings()
    p = robot_plant(system, site, rate, ms, timestep_s=timestep_s, integrator=integrator)
    return MujocoRobot(p.robot, clock, plant=p, q0=p.state()[0], timestep_s=p.timestep_s,
                       actuator=None if rw is None else (rw.actuator_master if master else rw.actuator_slave),
                       sensors=None if rw is None else (rw.sensors_master if master else rw.sensors_slave),
                       rate_hz=rate, seed=scenario.options.seed, site=site, rest_torque=rest_torque,
                       duration_s=scenario.options.duration_s)
