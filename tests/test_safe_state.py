"""The safe state is bounded: the hold's contact-force compensation and torque are bounded whatever the readings,
the speed, drift and workspace checks run in every mode, a hold that does not hold escalates (damping only, then
zero torque and the brake) with its cause logged, and a site re-engages only near rest, a bounded number of times."""

import math

import numpy as np
import pytest

from bilateral.models.robots.base import model_terms
from bilateral.realtime import tick as T
from bilateral.realtime.lockstep import run_lockstep
from bilateral.realtime.settings import TeleopSettings
from bilateral.realtime.tick import F, I, Mode
from bilateral.studies.scenario import load_scenario

SAFE, DAMPING, BRAKE = Mode.SAFE, Mode.DAMPING, Mode.BRAKE


def watched_state():
    """A remote site's tick state with the default settings (a watchdog of 1 s, a 5-tick handshake)."""
    s = T.site_state(controller=False, site=1, n=2, pn=2, r=2, ss=0, nsig=0, words=64)
    d = TeleopSettings()
    vals = {F.WATCHDOG: 1.0, F.MAX_SPEED: d.max_joint_speed_rad_s, F.HOLD_SPEED: d.hold_speed_rad_s,
            F.HOLD_DRIFT: d.hold_drift_rad, F.MAX_TRAVEL: d.max_joint_travel_rad, F.REST_SPEED: d.reengage_speed_rad_s,
            F.ESCALATE_AFTER: d.escalate_after_s, F.RESYNC_TICKS: 5}
    for k, v in vals.items():
        s.f[k] = v
    s.i[I.HEARD], s.i[I.PEER_KNOWN] = 1, 1
    return s


def step(s, now, qd=(0.0, 0.0), q=None, peer=Mode.SAFE, fresh=1):
    """One watch of the modes at ``now`` with these readings, a fresh packet from a peer in ``peer``."""
    s.f[F.T_BEGIN] = now
    s.f[F.LAST_VALID] = now
    s.qd[:] = qd
    if q is not None:
        s.q[:] = q
    s.i[I.PEER_MODE] = peer
    s.i[I.FRESH_RUN] = s.i[I.FRESH_RUN] + 1 if fresh else 0
    s.i[I.TICK] += 1
    T.watch_modes(s, now, False)
    return Mode(int(s.i[I.MODE]))


def events(s):
    out = [(Mode(int(s.ev_i[4 * j])), Mode(int(s.ev_i[4 * j + 1])), T.Cause(int(s.ev_i[4 * j + 2])))
           for j in range(int(s.i[I.N_EVENTS]))]
    s.i[I.N_EVENTS] = 0
    return out


def test_a_hold_that_does_not_hold_escalates_after_its_time_and_a_braked_site_never_reengages():
    s = watched_state()
    s.q[:] = 1.0
    T.begin(s, 0, 0.0)                                     # the workspace's centre: the reading at tick 0
    assert step(s, 0.0, peer=Mode.ENGAGED) == Mode.ENGAGED
    assert step(s, 0.001, q=(1.0, 1.0 + 2 * math.pi + 0.01), peer=Mode.ENGAGED) == SAFE      # out of its workspace
    assert events(s)[-1] == (Mode.ENGAGED, SAFE, T.Cause.WORKSPACE)
    s.q[:] = 1.0
    T.enter_mode(s, Mode.SAFE)
    t0 = s.f[F.HOLD_SINCE]
    after = TeleopSettings().escalate_after_s
    assert step(s, t0 + 0.5 * after, qd=(9.0, 0.0), fresh=0) == SAFE      # too fast, but the hold has its time
    assert step(s, t0 + after, qd=(9.0, 0.0), fresh=0) == DAMPING
    assert events(s) == [(SAFE, DAMPING, T.Cause.HOLD_SPEED)]
    t1 = s.f[F.HOLD_SINCE]                                  # drift is measured from where the damping began
    assert step(s, t1 + after, q=(1.15, 1.0), fresh=0) == DAMPING
    assert step(s, t1 + 2 * after, q=(1.25, 1.0), fresh=0) == BRAKE
    assert events(s) == [(DAMPING, BRAKE, T.Cause.DRIFT)]
    for k in range(20):                                     # at rest, packets fresh, the peer ready: still braked
        assert step(s, t1 + 3 * after + k, peer=Mode.RESYNC) == BRAKE
    assert events(s) == []


def test_a_site_reengages_only_near_rest_and_gives_up_after_its_attempts():
    s = watched_state()
    s.i[I.MAX_ATTEMPTS] = 2
    s.q[:] = 0.3
    T.set_mode(s, SAFE, T.Cause.WATCHDOG, 0.0, 0.0)
    events(s)
    now = 0.0
    for attempt in range(2):
        now += 1.0
        assert step(s, now, qd=(0.7, 0.0)) == SAFE             # packets again, but the robot is moving
        assert step(s, now + 0.001, qd=(0.2, -0.3)) == Mode.RESYNC
        assert events(s) == [(SAFE, Mode.RESYNC, T.Cause.AGAIN)]
        assert s.i[I.ATTEMPTS] == attempt + 1
        T.set_mode(s, SAFE, T.Cause.WATCHDOG, now + 0.002, 0.0)    # lost again
        events(s)
    assert step(s, now + 1.0, qd=(0.0, 0.0)) == SAFE             # a third re-engagement: refused, and said so
    assert events(s) == [(SAFE, SAFE, T.Cause.GAVE_UP)] and s.i[I.GAVE_UP] == 1
    assert step(s, now + 2.0) == SAFE and events(s) == []


def test_the_hold_compensates_the_contact_force_within_its_bound_and_its_torque_within_the_cap():
    sc = load_scenario("paper", {"simulation.mode": "sampled"})
    robot = sc.system.slave
    from functools import partial

    from bilateral.realtime.site import safe_hold
    cap, bound = 80.0, 30.0
    s = T.site_state(controller=False, site=1, n=2, pn=2, r=2, ss=0, nsig=0, words=64)
    s.f[F.SIGMA], s.f[F.DAMPING], s.f[F.FORCE_BOUND] = 1.0, 5.0, bound
    ev = T.PythonSteps(None, partial(safe_hold, robot), np.array([cap, np.inf]))
    rng = np.random.default_rng(7)
    out = np.zeros(2)
    for _ in range(50):
        q, qd, f = rng.normal(size=2), rng.normal(size=2), rng.normal(size=2) * 200
        s.q[:], s.qd[:], s.force[:] = q, qd, f
        T.eval_hold(ev, s, out)
        tt = model_terms(robot, q, qd)
        want = tt.G + tt.J.T @ np.clip(f, -bound, bound) - 5.0 * qd
        assert np.allclose(out, [np.clip(want[0], -cap, cap), want[1]], rtol=1e-13, atol=1e-12)
        T.damp_into(ev, s, out)
        assert np.allclose(out, [np.clip(-5.0 * qd[0], -cap, cap), -5.0 * qd[1]])


@pytest.mark.parametrize("compiled", [False, True])
def test_every_packet_lost_from_half_a_second_the_paper_disturbances_are_held_within_the_bound(compiled):
    """A delay spike longer than the run from 0.5 s: both sites hold from the watchdog on; the disturbances of
    Table 3 start at 2 s and the paper's contact (σ = +1, an active element: NOTES item 3) pushes the arms off;
    the escalation catches them, with every torque within ``safe_torque_Nm`` and the brakes holding at the end."""
    sc = load_scenario("paper", {"simulation.mode": "sampled"})
    settings = TeleopSettings(transport="inprocess", safe_torque_Nm=250.0)
    res, sites = run_lockstep(sc, "proposed", ticks=2501, spike=(0.5, 10.0, 10.0), settings=settings,
                              compiled=compiled)
    for name, site in sites.items():
        sfx = "m" if name == "master" else "s"
        modes = [e["to"] for e in site.events]
        assert modes[:2] == ["engaged", "safe"] and "brake" in modes, (name, site.events)
        assert modes.index("damping") < modes.index("brake")
        assert all("did not hold" in e["cause"] for e in site.events if e["to"] in ("damping", "brake"))
        mode = res[f"mode_{sfx}"][:, 0]
        tau, qd = res[f"tau_{sfx}"], res[f"qd_{sfx}"]
        held = mode >= SAFE
        assert held[600:].all() and np.abs(tau[held]).max() <= 250.0
        braked = mode == BRAKE
        assert np.all(tau[braked] == 0.0) and np.all(qd[np.nonzero(braked)[0][5:]] == 0.0)
        assert np.isfinite(res[f"q_{sfx}"]).all()


def test_an_engaged_command_is_written_within_max_torque_whatever_the_controller_asks():
    """A remote site engaged, the command it received 1e5 N·m (a controller diverging between its runaway checks,
    or a device without limits): it writes at most ``max_torque_Nm``; a non-finite command is zero torque."""
    s = T.site_state(controller=False, site=1, n=2, pn=2, r=2, ss=0, nsig=0, words=64)
    s.f[F.MAX_TORQUE] = 1000.0
    T.set_mode(s, Mode.ENGAGED, T.Cause.START, 0.0, 0.0)
    s.i[I.TARGET] = 1
    s.command[:] = [1e5, float("nan")]
    T.command(None, s, 0.0)
    assert list(s.want) == [1000.0, 0.0]
    s.command[:] = [-250.0, 999.0]
    T.command(None, s, 0.0)
    assert list(s.want) == [-250.0, 999.0]
