"""Finite-difference references for the model identities."""

import numpy as np


def fd_jacobian(fun, q, eps=1e-6):
    """Central-difference Jacobian of a vector function."""
    cols = []
    for i in range(q.size):
        dq = np.zeros_like(q)
        dq[i] = eps
        cols.append((fun(q + dq) - fun(q - dq)) / (2 * eps))
    return np.stack(cols, axis=-1)


def fd_directional(fun, q, v, eps=1e-6):
    """d/dε fun(q + ε v) at ε = 0."""
    return (fun(q + eps * v) - fun(q - eps * v)) / (2 * eps)


def christoffel_vector(robot, q, qd, eps=1e-6):
    """c_k = Σ_ij (∂M_kj/∂q_i − ½ ∂M_ij/∂q_k) q̇_i q̇_j from finite differences of M."""
    dM = fd_jacobian(robot.M, q, eps)          # dM[k, j, i] = ∂M_kj / ∂q_i
    term1 = np.einsum("kji,i,j->k", dM, qd, qd)
    term2 = 0.5 * np.einsum("ijk,i,j->k", dM, qd, qd)
    return term1 - term2


def random_state(robot, rng, speed=3.0):
    return rng.uniform(-np.pi, np.pi, robot.n), rng.uniform(-speed, speed, robot.n)


def rk4_step(f, t, y, h):
    """One classical Runge-Kutta step of ẏ = f(t, y) (for the tests' own small integrations)."""
    k1 = f(t, y)
    k2 = f(t + 0.5 * h, y + 0.5 * h * k1)
    k3 = f(t + 0.5 * h, y + 0.5 * h * k2)
    k4 = f(t + h, y + h * k3)
    return y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
