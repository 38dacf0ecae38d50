import numpy as np
import pytest

from bilateral.models.signals import Piecewise


def paper_disturbance():
    z = [0.0, 0.0]
    return Piecewise.from_pieces([(0, z, z, z, z), (2, [10, 10], [-5, 5], [2, 2], z), (4, [10, 10], z, z, z)])


def test_pieces_follow_table3_with_left_continuity():
    d = paper_disturbance()
    np.testing.assert_array_equal(d.value(2.0), [0, 0])          # t ≤ 2 is disturbance free
    np.testing.assert_allclose(d.value(3.0), [10 - 5 * np.sin(6), 10 + 5 * np.sin(6)])
    np.testing.assert_allclose(d.value(4.0), [10 - 5 * np.sin(8), 10 + 5 * np.sin(8)])
    np.testing.assert_array_equal(d.value(4.0 + 1e-9), [10, 10])
    np.testing.assert_array_equal(d.breakpoints, [2.0, 4.0])
    # the piece can be chosen explicitly (what the integrator does inside a segment)
    np.testing.assert_allclose(d.value(2.0, t_piece=2.5), [10 - 5 * np.sin(4), 10 + 5 * np.sin(4)])
    t = np.array([0.0, 2.0, 3.0, 4.0, 5.0])
    np.testing.assert_allclose(d.values(t), np.array([d.value(x) for x in t]))


def test_rate_is_the_time_derivative():
    p = Piecewise.from_pieces([(0.0, [15.0, 10.0], [-20.0, -20.0], [2 * np.pi] * 2, [np.pi / 2, 0.0])])
    for t in np.linspace(0.1, 3, 17):
        fd = (p.value(t + 1e-6) - p.value(t - 1e-6)) / 2e-6
        np.testing.assert_allclose(p.rate(t), fd, rtol=1e-7, atol=1e-6)
    np.testing.assert_allclose(p.value(0.3), [15 - 20 * np.cos(0.6 * np.pi), 10 - 20 * np.sin(0.6 * np.pi)])


@pytest.mark.parametrize("starts", [[1.0], [0.0, 2.0, 2.0]])
def test_bad_starts_are_refused(starts):
    k = len(starts)
    with pytest.raises(ValueError, match="start"):
        Piecewise(starts, np.zeros((k, 1)), np.zeros((k, 1)), np.zeros((k, 1)), np.zeros((k, 1)))
