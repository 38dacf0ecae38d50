"""Random closed-loop states: true accelerations of the plant under a controller's torques."""

import numpy as np

from bilateral.control import build_controller
from bilateral.control.base import Measurement, split_signals
from bilateral.models.interaction import Contact, contact_force
from bilateral.models.robots import Planar2Link
from bilateral.models.signals import Piecewise
from bilateral.models.system import TeleoperationSystem, joint_acceleration


def random_system(rng, sign="paper"):
    """A 2-link pair with random masses, lengths, scaling and contact parameters."""
    def arm():
        return Planar2Link(tuple(rng.uniform(0.5, 5, 2)), tuple(rng.uniform(0.5, 1.5, 2)))
    fr = Piecewise.from_pieces([(0.0, rng.normal(0, 10, 2), rng.normal(0, 10, 2), [2 * np.pi] * 2,
                                 rng.uniform(0, 3, 2))])
    fe = Piecewise.from_pieces([(0.0, rng.normal(0, 5, 2), rng.normal(0, 5, 2), [3.0] * 2, [0.0, 1.0])])
    z = Piecewise.constant([0.0, 0.0])
    return TeleoperationSystem(arm(), arm(), Contact(rng.uniform(50, 150), rng.uniform(500, 2000), fr),
                               Contact(rng.uniform(20, 80), rng.uniform(200, 1500), fe), z, z,
                               q_m0=[1.0, -1.0], q_s0=[1.0, -0.9], alpha=rng.uniform(0.5, 2),
                               beta=rng.uniform(0.2, 2), contact_sign=sign)


class Snapshot:
    """One random instant: state, torques and the true plant accelerations."""

    def __init__(self, system, controller, rng):
        m, s = system.master, system.slave
        self.t = t = rng.uniform(0, 5)
        # stay away from the folded singularity: q2 in ±(0.4, 2.6)
        q_m = np.array([rng.uniform(-np.pi, np.pi), rng.choice([-1, 1]) * rng.uniform(0.4, 2.6)])
        q_s = np.array([rng.uniform(-np.pi, np.pi), rng.choice([-1, 1]) * rng.uniform(0.4, 2.6)])
        qd_m, qd_s = rng.uniform(-2, 2, 2), rng.uniform(-2, 2, 2)
        self.tm, self.ts = tm, ts = m.terms(q_m, qd_m), s.terms(q_s, qd_s)
        op, env = system.operator, system.environment
        self.xd_m, self.xd_s = tm.J @ qd_m, ts.J @ qd_s
        f_h = contact_force(op.exogenous_force.value(t), tm.x, self.xd_m, op.damping_Ns_m, op.stiffness_N_m,
                            system.anchor_h)
        f_e = contact_force(env.exogenous_force.value(t), ts.x, self.xd_s, env.damping_Ns_m, env.stiffness_N_m,
                            system.anchor_e)
        self.meas = Measurement(t, q_m, qd_m, q_s, qd_s, f_h, f_e, op.exogenous_force.rate(t),
                                env.exogenous_force.rate(t))
        self.state = rng.normal(0, 20, controller.state_size)
        self.d_m, self.d_s = rng.normal(0, 15, 2), rng.normal(0, 15, 2)
        self.tau_m, self.tau_s, self.state_dot, flat = controller.evaluate(self.state, self.meas, tm, ts)
        self.signals = split_signals(controller, flat)
        self.qdd_m = joint_acceleration(tm, self.tau_m, self.d_m, f_h, system.sigma)
        self.qdd_s = joint_acceleration(ts, self.tau_s, self.d_s, f_e, system.sigma)
        self.xdd_m = tm.J @ self.qdd_m + tm.Jdqd
        self.xdd_s = ts.J @ self.qdd_s + ts.Jdqd
        a, b = system.alpha, system.beta
        self.e_P = tm.x - a * ts.x
        self.ed_P = self.xd_m - a * self.xd_s
        self.edd_P = self.xdd_m - a * self.xdd_s
        self.e_F = f_h + b * f_e
        # ė_F from differentiating (3) along the true motion
        self.ed_F = (self.meas.dfr_h - op.damping_Ns_m * self.xdd_m - op.stiffness_N_m * self.xd_m
                     + b * (self.meas.dfr_e - env.damping_Ns_m * self.xdd_s - env.stiffness_N_m * self.xd_s))
        self.f1 = tm.J @ np.linalg.inv(tm.M)
        self.f2 = ts.J @ np.linalg.inv(ts.M)


def snapshots(rng, name, count=40, **options):
    for i in range(count):
        sign = "paper" if i % 2 == 0 else "applied"
        system = random_system(rng, sign)
        ctl = build_controller(name, system, **options)
        yield system, ctl, Snapshot(system, ctl, rng)
