"""Transparency of the linearised teleoperator: its two-port (hybrid) matrix, the impedance it transmits, Llewellyn.

The ports
    At the master the operator's contact force f_h (3) and the end-effector
    velocity v_m = ẋ_m; at the slave the environment's f_e and v_s = ẋ_s. The
    linearised loop (:mod:`bilateral.analysis.linear`) is driven by the
    exogenous forces of the two contacts, f_h^r and f_e^r, as sinusoids
    ``Re(U e^{jωt})`` — continuous in time, as the simulator applies them inside
    the tick, so that the steady response of the sampled loop at ω is

        Ŷ = (zI − A)⁻¹ B(ω) U,   P̂ = C Ŷ + D(ω) U,   z = e^{jωT},

    with B(ω), D(ω) the exact derivatives of one tick by the sinusoid's cosine and
    sine amplitudes (CasADi), and P = [f_h, f_e, v_m, v_s] at the ticks.

The hybrid matrix
    In Hannaford's variables: the force the operator applies to the master
    F_h, its velocity V_h = v_m, the force the slave applies to the environment
    F_e and its velocity V_e = v_s, so that F_h V_h and −F_e V_e are the powers
    into the teleoperator. The robots of (1) feel −σ Jᵀ f of the contact forces
    (σ: ``system.contact_sign``, NOTES item 3), hence ``F_h = −σ f_h`` and
    ``F_e = σ f_e``. Then ``[F_h; −V_e] = H [V_h; F_e]`` (r × r blocks h11 … h22).
    Two independent inputs (the two contacts' exogenous forces, r axes each)
    give the responses of all four port variables, and
    ``H = [P_Fh; −P_Ve] [P_Vh; P_Fe]⁻¹``: the operator's and the environment's
    impedances, which close the two-port in the loop, drop out. The ideal
    teleoperator of (6) (x_m = α x_s, f_h = −β f_e) has
    ``H = [[0, β], [−1/α, 0]]`` (:func:`ideal_hybrid`).

The transmitted impedance
    With the environment as the scenario has it, the impedance the operator
    feels is ``Z_t = F_h / V_h`` (r × r: for the operator's input), to compare
    with the environment's ``Z_e = F_e / V_e = −σ (b_e + k_e / (jω))`` of (3)
    scaled by (6): a transparent teleoperator has ``Z_t = (β/α) Z_e``, their
    ratio 1. (With the printed sign σ = +1 the contact of (1) is active, Z_e
    negative-real: NOTES item 3.)

Llewellyn's absolute stability
    A two-port is absolutely stable — stable with every passive operator and
    environment — when, per axis, Re h11 ≥ 0, Re h22 ≥ 0 and
    η = (2 Re h11 Re h22 − Re(h12 h21)) / abs(h12 h21) ≥ 1 (:func:`llewellyn`).
    Applied to one task axis at a time (the diagonal entries of each block): the
    axes of the planar arms are coupled, so this is the axis-wise reading.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from bilateral.analysis.linear import LinearLoop, expand_io, linearise


class TwoPort(NamedTuple):
    """The linearised loop with its ports: ``A`` (states of the delayed loop where ``delays`` is given) and the
    tick map whose ``ports`` function gives C, B(ω), D(ω)."""

    loop: LinearLoop
    tm: object
    r: int
    delays: tuple | None          #: (measurements, commands) in ticks; None: the loop as traced
    alpha: float
    beta: float
    sigma: float                  #: the contact sign of (1)
    b_e: float
    k_e: float


def two_port(system, controller, options, *, at: str = "equilibrium", time_s: float = 0.0,
             delays: tuple | None = None) -> TwoPort:
    """Linearise ``controller`` on ``system`` with its ports (module docstring); ``delays``: lengthen the
    controller's network registers to these (measurements, commands) ticks."""
    return two_port_of(linearise(system, controller, options, at=at, time_s=time_s, ports=True), system, delays)


def two_port_of(loop: LinearLoop, system, delays: tuple | None = None) -> TwoPort:
    """The :class:`TwoPort` of a loop linearised with its ports (``linearise(..., ports=True)``)."""
    tm = loop.tick
    if tm is None or tm.ports is None:
        raise ValueError("the loop was linearised without its ports (linearise(..., ports=True))")
    env = system.environment
    return TwoPort(loop, tm, system.master.r, None if delays is None else tuple(int(d) for d in delays),
                   float(system.alpha), float(system.beta), float(system.sigma), float(env.damping_Ns_m),
                   float(env.stiffness_N_m))


def port_responses(tp: TwoPort, omega) -> np.ndarray:
    """P̂ per frequency of ``omega`` (rad/s): shape (len(omega), 4 r, 2 r) — rows f_h, f_e, v_m, v_s; columns the
    inputs f_h^r (r axes) then f_e^r (module docstring)."""
    omega = np.atleast_1d(np.asarray(omega, dtype=float))
    tm, loop = tp.tm, tp.loop
    T = 1.0 / loop.rate_hz
    A = loop.A
    out = []
    for w in omega:
        if not (np.isfinite(w) and 0 < w < np.pi / T):
            raise ValueError(f"frequencies must lie in (0, π·rate) = (0, {np.pi / T:.4g}) rad/s (got {w:g})")
        mats = []
        for phase in (np.pi / 2, 0.0):             # cos, then sin, starting at the tick: phase 0 at t = time_s
            th = tm.th.copy()
            th[tm.frequency_slots] = w
            th[tm.phase_slots] = phase - w * loop.time_s
            got = tm.ports(th, tm.e, loop.point)
            mats.append((got[1], np.array(got[2], dtype=float), np.array(got[3], dtype=float)))
        C = np.array(mats[0][0], dtype=float)      # ∂P/∂y: the same at both phases (the amplitude is 0)
        B = mats[0][1] + 1j * mats[1][1]            # Re(U e^{jωt}) = Re U cos ωt − Im U sin ωt
        D = mats[0][2] + 1j * mats[1][2]
        Ad, Bd, Cd, Dd = (A, B, C, D) if tp.delays is None else expand_io(A, B, C, D, loop.registers,
                                                                          _delays_of(loop, tp.delays))
        z = np.exp(1j * w * T)
        Y = np.linalg.solve(z * np.eye(Ad.shape[0]) - Ad, Bd)
        out.append(Cd @ Y + Dd)
    return np.array(out)


def _delays_of(loop: LinearLoop, delays) -> list:
    d = {"measurements": delays[0], "commands": delays[1]}
    return [int(d[r.channel]) for r in loop.registers]


def blocks(P: np.ndarray, r: int) -> dict:
    """The r × r blocks of :func:`port_responses` by (output, input) name."""
    rows = {"f_h": 0, "f_e": 1, "v_m": 2, "v_s": 3}
    cols = {"h": 0, "e": 1}
    return {(o, i): P[..., a * r:(a + 1) * r, b * r:(b + 1) * r] for o, a in rows.items() for i, b in cols.items()}


def hannaford(P: np.ndarray, r: int, sigma: float) -> np.ndarray:
    """The port responses in Hannaford's variables, rows F_h, F_e, V_h, V_e (module docstring)."""
    out = np.array(P, dtype=complex)
    out[..., 0:r, :] *= -sigma
    out[..., r:2 * r, :] *= sigma
    return out


def hybrid_matrix(P: np.ndarray, r: int, sigma: float) -> np.ndarray:
    """H with ``[F_h; −V_e] = H [V_h; F_e]`` from the port responses (module docstring); shape (…, 2 r, 2 r)."""
    Q = hannaford(P, r, sigma)
    Fh, Fe, Vh, Ve = (Q[..., k * r:(k + 1) * r, :] for k in range(4))
    return np.concatenate([Fh, -Ve], axis=-2) @ np.linalg.inv(np.concatenate([Vh, Fe], axis=-2))


def transmitted_impedance(P: np.ndarray, r: int, sigma: float) -> np.ndarray:
    """``Z_t = F_h / V_h`` with the environment in place (the operator's input only): (…, r, r)."""
    Q = hannaford(P, r, sigma)
    return Q[..., 0:r, 0:r] @ np.linalg.inv(Q[..., 2 * r:3 * r, 0:r])


def environment_impedance(tp: TwoPort, omega) -> np.ndarray:
    """``Z_e = F_e / V_e = −σ (b_e + k_e / (jω))`` of the contact (3), per frequency (the same on every axis)."""
    omega = np.asarray(omega, dtype=float)
    return -tp.sigma * (tp.b_e + tp.k_e / (1j * omega))


def llewellyn(H: np.ndarray, r: int, axis: int = 0) -> dict:
    """Llewellyn's criterion on task axis ``axis`` of H (module docstring): ``re_h11``, ``re_h22``, ``eta`` and
    ``absolutely_stable`` (per frequency)."""
    h11 = H[..., axis, axis]
    h22 = H[..., r + axis, r + axis]
    p = H[..., axis, r + axis] * H[..., r + axis, axis]
    with np.errstate(divide="ignore", invalid="ignore"):
        eta = (2 * h11.real * h22.real - p.real) / np.abs(p)
    return {"re_h11": h11.real, "re_h22": h22.real, "eta": eta,
            "absolutely_stable": (h11.real >= 0) & (h22.real >= 0) & (eta >= 1)}


def llewellyn_two_port(h11, h12, h21, h22) -> dict:
    """Llewellyn's criterion for a scalar two-port given by its hybrid parameters (arrays over frequency)."""
    H = np.zeros(np.shape(h11) + (2, 2), dtype=complex)
    H[..., 0, 0], H[..., 0, 1], H[..., 1, 0], H[..., 1, 1] = h11, h12, h21, h22
    return llewellyn(H, 1, 0)


def as_frd(values, omega):
    """python-control's frequency-response data of ``values`` (shape (len(omega), outputs, inputs), or
    (len(omega),) for one channel) at ``omega`` (rad/s): H, Z_t or a ratio handed to its tools
    (``bode_plot``, ``nyquist_plot``, ``stability_margins`` for one channel)."""
    try:
        import control as ct
    except ImportError:
        raise ImportError('python-control is not installed (pip install "bilateral[analysis]")') from None
    v = np.asarray(values)
    data = v if v.ndim == 1 else np.moveaxis(v, 0, -1)
    return ct.frd(data, np.asarray(omega, dtype=float))


def ideal_hybrid(alpha: float, beta: float, r: int = 1) -> np.ndarray:
    """The hybrid matrix of the ideal teleoperator of (6), ``F_h = β F_e`` and ``V_e = V_h / α``:
    ``[[0, β], [−1/α, 0]]`` per axis (Llewellyn's η = 1: lossless, absolutely stable at the margin)."""
    eye = np.eye(r)
    return np.block([[0 * eye, beta * eye], [-eye / alpha, 0 * eye]])


__all__ = ["TwoPort", "two_port", "two_port_of", "port_responses", "blocks", "hannaford", "hybrid_matrix", "transmitted_impedance",
           "environment_impedance", "llewellyn", "llewellyn_two_port", "ideal_hybrid", "as_frd"]
