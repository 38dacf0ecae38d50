"""Time-domain passivity (bilateral.control.passivity): the observer is the energy sum of the port's powers, the
controller adds no damping while the channel is passive, and keeps the observed energy at zero or above when it is
not (within its cap)."""

import numpy as np
import pytest

from bilateral.control.passivity import (
    PORT,
    admittance_controller,
    impedance_controller,
    observe,
    observed_energy,
    port_state,
)

T = 1e-3


def test_the_observer_is_the_energy_sum_of_the_port_powers():
    rng = np.random.default_rng(1)
    p = rng.normal(size=5000) * 3.0
    p[::7] = 0.0
    port = port_state()
    e_in, e_out = [], []
    for x in p:
        port = observe(port, x, T)
        e_in.append(port[PORT.E_IN])
        e_out.append(port[PORT.E_OUT])
    # summed here on their own: the positive and the negative parts, in order, times T
    ref_in = np.cumsum(np.clip(p, 0, None)) * T
    ref_out = np.cumsum(np.clip(-p, 0, None)) * T
    assert np.allclose(e_in, ref_in, rtol=1e-12, atol=1e-15) and np.allclose(e_out, ref_out, rtol=1e-12, atol=1e-15)
    assert observed_energy(port, ref_out[-1] + 2.0) == pytest.approx(2.0, rel=1e-9)


def port_pair(power, n, rng):
    """A force and a velocity of n joints whose power into the channel (−f·v) is ``power``."""
    v = rng.normal(size=n)
    return -power / (v @ v) * v, v


def channel(gain, d, ticks, controller, cap=np.inf, seed=2, n=3):
    """Energy enters at the master (random inflow) and leaves at the slave ``d`` ticks later scaled by ``gain``
    (below 1: a lossy, passive channel; above: an active one); the slave port under ``controller``."""
    rng = np.random.default_rng(seed)
    inflow = np.abs(rng.normal(size=ticks)) * 5.0 * (rng.random(ticks) < 0.6)
    master, slave = port_state(), port_state()
    e_in_m = np.zeros(ticks)
    damping, w, out_uncontrolled, out = [], [], 0.0, 0.0
    for k in range(ticks):
        master = observe(master, inflow[k], T)
        e_in_m[k] = master[PORT.E_IN]
        peer = e_in_m[k - d] if k >= d else 0.0               # what the slave knows of the master's E_in
        want = -gain * inflow[k - d] if k >= d else 0.0        # the slave port's power: an outflow
        f, v = port_pair(want, n, rng)
        out_uncontrolled += max(-want, 0.0) * T
        slave, corrected, gamma = controller(slave, f, v, peer, T, cap)
        f, v = (corrected, v) if controller is impedance_controller else (f, corrected)
        damping.append(gamma)
        out += max(f @ v, 0.0) * T
        w.append(slave[PORT.W])
    return np.array(damping), np.array(w), slave, out_uncontrolled, out, e_in_m


@pytest.mark.parametrize("controller", [impedance_controller, admittance_controller])
def test_no_damping_while_the_channel_is_passive(controller):
    damping, w, slave, _, _, _ = channel(0.9, 20, 3000, controller)
    assert np.all(damping == 0.0) and slave[PORT.DISSIPATED] == 0.0
    assert w.min() >= 0.0


@pytest.mark.parametrize("controller", [impedance_controller, admittance_controller])
def test_an_active_channel_is_held_passive_and_the_excess_is_what_the_controller_dissipates(controller):
    damping, w, slave, out_free, out, e_in_m = channel(1.5, 20, 3000, controller)
    assert damping.max() > 0.0
    assert w.min() >= -1e-9                                   # the observed energy never below −1e-9 J
    assert slave[PORT.E_OUT] <= e_in_m[-1 - 20] + 1e-9        # no more out than came in, one delay before
    # what the controller took is the outflow it refused: dissipated = uncontrolled − controlled outflow
    assert slave[PORT.DISSIPATED] == pytest.approx(out_free - out, rel=1e-9)
    assert out == pytest.approx(slave[PORT.E_OUT], rel=1e-12)


def test_a_capped_controller_stays_within_its_cap_and_says_the_channel_went_active():
    damping, w, slave, _, _, _ = channel(1.5, 20, 3000, impedance_controller, cap=0.5)
    assert damping.max() == pytest.approx(0.5) and np.all(damping <= 0.5)
    assert w.min() < -1e-6                                    # (reported, not hidden)
