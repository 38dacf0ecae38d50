"""Model identities of the planar 2-link arm at random states."""

import numpy as np
import pytest

from bilateral.models.robots import Planar2Link, Robot
from helpers import christoffel_vector, fd_directional, fd_jacobian, random_state, rk4_step

ARMS = [Planar2Link((2.0, 1.0), (1.0, 1.0)), Planar2Link((4.6, 2.3), (1.0, 1.0)),
        Planar2Link((0.7, 3.1), (0.4, 1.3), gravity_m_s2=3.7)]
N_STATES = 50


@pytest.fixture(params=range(len(ARMS)), ids=lambda i: f"arm{i}")
def arm(request):
    return ARMS[request.param]


def test_implements_protocol(arm):
    assert isinstance(arm, Robot)
    assert (arm.n, arm.r) == (2, 2)


def test_mass_matrix_symmetric_positive_definite(arm, rng):
    for _ in range(N_STATES):
        q, _ = random_state(arm, rng)
        M = arm.M(q)
        np.testing.assert_allclose(M, M.T, rtol=0, atol=1e-14)
        assert np.linalg.eigvalsh(M).min() > 0


def test_coriolis_vector_is_christoffel(arm, rng):
    for _ in range(N_STATES):
        q, qd = random_state(arm, rng)
        np.testing.assert_allclose(arm.Cqd(q, qd), christoffel_vector(arm, q, qd), rtol=1e-7, atol=1e-7)
        # the printed C (NOTES item 7) gives the same vector, the Christoffel C too
        np.testing.assert_allclose(arm.C(q, qd) @ qd, arm.Cqd(q, qd), atol=1e-12)
        np.testing.assert_allclose(arm.C_christoffel(q, qd) @ qd, arm.Cqd(q, qd), atol=1e-12)


def test_christoffel_form_makes_mdot_minus_2c_skew(arm, rng):
    for _ in range(N_STATES):
        q, qd = random_state(arm, rng)
        Md = fd_directional(arm.M, q, qd)
        S = Md - 2 * arm.C_christoffel(q, qd)
        np.testing.assert_allclose(S, -S.T, atol=1e-7)


def test_gravity_is_gradient_of_potential(arm, rng):
    for _ in range(N_STATES):
        q, _ = random_state(arm, rng)
        np.testing.assert_allclose(arm.G(q), fd_jacobian(lambda v: np.atleast_1d(arm.potential_energy(v)), q)[0],
                                   rtol=1e-7, atol=1e-7)


def test_jacobian_and_derivatives_against_finite_differences(arm, rng):
    for _ in range(N_STATES):
        q, qd = random_state(arm, rng)
        np.testing.assert_allclose(arm.J(q), fd_jacobian(arm.h, q), atol=1e-8)
        np.testing.assert_allclose(arm.Jdqd(q, qd), fd_directional(arm.J, q, qd) @ qd, atol=1e-7)
        np.testing.assert_allclose(arm.Mdqd(q, qd), fd_directional(arm.M, q, qd) @ qd, atol=1e-7)


def test_terms_agree_with_single_methods(arm, rng):
    for _ in range(N_STATES):
        q, qd = random_state(arm, rng)
        t = arm.terms(q, qd)
        for got, want in ((t.M, arm.M(q)), (t.Cqd, arm.Cqd(q, qd)), (t.G, arm.G(q)), (t.x, arm.h(q)),
                          (t.J, arm.J(q)), (t.Jdqd, arm.Jdqd(q, qd)), (t.Mdqd, arm.Mdqd(q, qd))):
            np.testing.assert_allclose(got, want, atol=1e-13)


@pytest.mark.parametrize("g", [0.0, 9.81])
def test_free_arm_conserves_energy(g, rng):
    """No torque, no disturbance: M q̈ + C q̇ + G = 0 conserves kinetic + potential energy."""
    arm = Planar2Link((2.0, 1.0), (1.0, 0.8), gravity_m_s2=g)

    def f(t, y):
        q, qd = y[:2], y[2:]
        return np.concatenate([qd, np.linalg.solve(arm.M(q), -arm.Cqd(q, qd) - arm.G(q))])

    y = np.concatenate(random_state(arm, rng, speed=2.0))
    def energy(y):
        return arm.kinetic_energy(y[:2], y[2:]) + arm.potential_energy(y[:2])
    e0 = energy(y)
    for k in range(2000):
        y = rk4_step(f, k * 1e-3, y, 1e-3)
    assert abs(energy(y) - e0) < 1e-7 * max(1.0, abs(e0))


@pytest.mark.parametrize("kw, msg", [(dict(masses_kg=(2.0, -1.0)), "masses_kg[1] must be > 0"),
                                     (dict(lengths_m=(0.0, 1.0)), "lengths_m[0] must be > 0"),
                                     (dict(gravity_m_s2=float("nan")), "gravity_m_s2")])
def test_bad_parameters_are_refused(kw, msg):
    with pytest.raises(ValueError, match=msg.replace("[", r"\[").replace("]", r"\]")):
        Planar2Link(**kw)
