"""Wave variables (bilateral.control.waves): the power identity at both ends, and a channel whose stored energy is
exactly the energy of the waves in transit (≥ 0) for every constant delay."""

import math

import numpy as np
import pytest

from bilateral.control.waves import master_wave, slave_wave, wave_filter, wave_power


def test_the_power_at_each_end_is_carried_by_the_waves():
    rng = np.random.default_rng(4)
    for _ in range(100):
        b = float(rng.uniform(0.5, 200.0))
        qd, v_in = rng.normal(size=3), rng.normal(size=3) * 5
        f_m, u = master_wave(qd, v_in, b)
        assert qd @ f_m == pytest.approx(wave_power(u, v_in), rel=1e-12, abs=1e-12)
        f_s, u_in = rng.normal(size=3) * 20, rng.normal(size=3) * 5
        qd_sd, v = slave_wave(f_s, u_in, b)
        assert qd_sd @ f_s == pytest.approx(wave_power(u_in, v), rel=1e-12, abs=1e-12)
        # the waves are the velocity and force they were made from: u, v of (ẋ, F) at each end
        r = math.sqrt(2 * b)
        assert np.allclose(u, (b * qd + f_m) / r) and np.allclose(v_in, (b * qd - f_m) / r)
        assert np.allclose(u_in, (b * qd_sd + f_s) / r) and np.allclose(v, (b * qd_sd - f_s) / r)


@pytest.mark.parametrize("d", [1, 7, 50, 400])
def test_the_channel_stores_exactly_the_energy_in_transit_for_any_constant_delay(d):
    """A master moved by the operator, a slave in a spring and damper, the waves delayed d ticks each way: at every
    checkpoint the energy that entered the channel at both ends equals ½ T Σ over the last d ticks of
    ‖u_m‖² + ‖v_s‖² (the waves in flight), which is what makes the channel passive at any delay."""
    rng = np.random.default_rng(d)
    T, b, ticks, k_env, b_env = 1e-3, 20.0, 3000, 1e3, 10.0   # the environment: a spring and a damper
    u_line, v_line = [np.zeros(2)] * d, [np.zeros(2)] * d      # the waves in flight
    x_s = np.zeros(2)
    energy, us, vs, checked = 0.0, [], [], 0
    for k in range(ticks):
        qd_m = np.array([np.sin(0.01 * k), np.cos(0.013 * k)]) + 0.1 * rng.normal(size=2)
        f_m, u_m = master_wave(qd_m, v_line.pop(0), b)
        u_line.append(u_m)
        u_s = u_line.pop(0)
        qd_e = (math.sqrt(2 * b) * u_s - k_env * x_s) / (b + b_env)     # the slave's speed into the environment
        f_s = k_env * x_s + b_env * qd_e                               # and the force it meets there
        qd_s, v_s = slave_wave(f_s, u_s, b)
        assert np.allclose(qd_s, qd_e)
        x_s = x_s + T * qd_s
        v_line.append(v_s)
        us.append(u_m)
        vs.append(v_s)
        energy += T * (qd_m @ f_m - qd_s @ f_s)                   # into the channel at the master, out at the slave
        if k % 500 == 499:
            in_flight = 0.5 * T * (sum(x @ x for x in us[-d:]) + sum(x @ x for x in vs[-d:]))
            assert energy == pytest.approx(in_flight, rel=1e-9, abs=1e-12), k
            checked += 1
    assert checked == 6 and 1e-3 < np.abs(x_s).max() < 1.0        # (the slave moved, and stayed bounded)


def test_the_wave_filter_has_gain_at_most_one_and_keeps_the_energy_it_passes_below_what_came_in():
    rng = np.random.default_rng(0)
    w = rng.normal(size=(5000, 2))
    y, out = np.zeros(2), []
    for x in w:
        y = wave_filter(y, x, 0.8)
        out.append(y)
    out = np.array(out)
    assert np.sum(out ** 2) <= np.sum(w ** 2)
    assert np.allclose(out[-1], 0.8 * out[-2] + 0.2 * w[-1])
