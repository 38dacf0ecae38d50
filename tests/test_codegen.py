"""The tracer of :mod:`bilateral.codegen` records the equations as they are written.

These tests run without numba: an emitted kernel is plain Python, so it is
executed as it is and compared with the equation function it was traced from.
"""

import math

import numpy as np
import pytest

from bilateral import codegen
from bilateral.codegen import Tape, TracingError, emit_kernel, traced_solve
from bilateral.robots.planar2link import Planar2LinkParams, planar2link_terms


def _run_kernel(name, tape, args, outputs, values):
    src = emit_kernel(name, tape, args, outputs)
    ns = {"math": math}
    exec(src, ns)
    return ns[name](*values, np.empty(len(outputs)))


def _sym_vector(tape, name, n):
    v = np.empty(n, dtype=object)
    for i in range(n):
        v[i] = tape.input(name, i)
    return v


def test_an_emitted_kernel_reproduces_the_traced_model_function():
    rng = np.random.default_rng(1)
    tape = Tape()
    p = Planar2LinkParams(*_sym_vector(tape, "th", 5))
    q, qd = _sym_vector(tape, "q", 2), _sym_vector(tape, "qd", 2)
    terms = planar2link_terms(p, q, qd)
    outputs = [x for a in terms for x in np.asarray(a, dtype=object).ravel()]
    for _ in range(20):
        th = np.array([2.0, 1.0, 1.0, 0.8, 9.81]) * rng.uniform(0.5, 1.5, 5)
        qv, qdv = rng.uniform(-3, 3, 2), rng.uniform(-2, 2, 2)
        got = _run_kernel("k", tape, ("th", "q", "qd"), outputs, (th, qv, qdv))
        want = np.concatenate([np.ravel(a) for a in planar2link_terms(Planar2LinkParams(*th), qv, qdv)])
        assert np.allclose(got, want, rtol=1e-14, atol=1e-14)


@pytest.mark.parametrize("n", [1, 2, 3, 5, 7])
def test_traced_solve_matches_lapack(n):
    rng = np.random.default_rng(n)
    tape = Tape()
    A_sym = np.array([[tape.input("A", i * n + j) for j in range(n)] for i in range(n)], dtype=object)
    B_sym = np.array([[tape.input("B", i * 2 + j) for j in range(2)] for i in range(n)], dtype=object)
    X = traced_solve(A_sym, B_sym)
    for _ in range(10):
        R = rng.normal(size=(n, n))
        A = R @ R.T + n * np.eye(n) if n > 3 else R + 2 * np.eye(n)   # n > 3: the SPD matrices it is used on
        B = rng.normal(size=(n, 2))
        got = _run_kernel("k", tape, ("A", "B"), list(X.ravel()), (A.ravel(), B.ravel())).reshape(n, 2)
        assert np.allclose(got, np.linalg.solve(A, B), rtol=1e-12, atol=1e-12)


def test_equal_operations_are_recorded_once_and_constants_fold():
    tape = Tape()
    a, b = tape.input("x", 0), tape.input("x", 1)
    assert (a * b).i == (b * a).i and (a + b).i == (b + a).i
    assert (a * 1.0).i == a.i and (a + 0.0).i == a.i
    assert tape.value_of((tape.const(2.0) * 3.0).i) == 6.0


def test_branching_on_a_traced_value_is_refused():
    tape = Tape()
    x = tape.input("x", 0)
    with pytest.raises(TracingError, match="branches on or compares"):
        if x > 0:
            pass
    with pytest.raises(TracingError):
        max(x, 0.0)
    with pytest.raises(TracingError):
        float(x)


def test_guarded_trigonometry_is_exact_for_constant_pieces():
    tape = Tape()
    amp, w, t = tape.input("s", 0), tape.input("s", 1), tape.input("t", 0)
    out = [amp * (w * t).sin() + 1.0]
    src = emit_kernel("k", tape, ("s", "t"), out)
    assert "if" in src                               # the sine is evaluated only for a non-zero amplitude
    for s in (np.array([0.0, 3.0]), np.array([2.0, 3.0])):
        got = _run_kernel("k", tape, ("s", "t"), out, (s, 0.7))[0]
        assert got == s[0] * math.sin(s[1] * 0.7) + 1.0


def test_a_draw_changes_the_parameters_not_the_structure():
    from bilateral.scenario import load_scenario
    from bilateral.simulate import build_plant, compiled_models

    def th_key(overrides):
        sc = load_scenario("paper", overrides)
        ctl = sc.controller("proposed")
        pl = build_plant(sc.system, sc.options, compiled_models(sc.system))
        th, key = codegen.parameters_and_structure(ctl.params, pl)
        n_th = codegen._symbolic_inputs(Tape(), ctl.params, pl)[2]
        assert th.size == n_th + sum(p[0].size * 4 * p[1].shape[1] for p in (pl.fr_h, pl.fr_e, pl.d_m, pl.d_s))
        return th, key
    th0, key0 = th_key({})
    th1, key1 = th_key({"slave.masses_kg": [5.0, 2.0], "system.beta": 0.7})
    assert key1 == key0 and th1.shape == th0.shape and not np.array_equal(th1, th0)
    assert 5.0 in th1 and 0.7 in th1
