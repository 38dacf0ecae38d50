"""Static dispatch for the simulation loop: which model and which law to call.

``call_terms(model, q, qd)`` and ``call_law(params, state, meas, tm, ts)`` pick the
robot model and the controller law by the type of their first argument. On the
reference path this is a dictionary lookup (or the robot object's own ``terms``);
inside compiled kernels numba resolves it once, at compile time, to a direct
call of the same function, so that the kernels can be inlined and cached.
"""

from __future__ import annotations

from ._jit import HAVE_NUMBA
from .controllers import LAWS
from .robots.base import COMPILED_MODELS, model_terms


def call_terms(model, q, qd):
    """Model terms of ``model`` at (q, q̇)."""
    return model_terms(model, q, qd)


def call_law(params, state, meas, tm, ts):
    """The controller law of ``params`` at one instant (``params`` may also be an :class:`EvaluateAdapter`)."""
    if type(params) is EvaluateAdapter:
        return params.evaluate(state, meas, tm, ts)
    return LAWS[type(params)](params, state, meas, tm, ts)


class EvaluateAdapter:
    """Runs any object with ``evaluate(state, meas, tm, ts)`` on the reference path."""

    def __init__(self, evaluate):
        self.evaluate = evaluate


if HAVE_NUMBA:  # pragma: no cover - compiled path
    from ._jit import overload

    @overload(call_terms)
    def _call_terms(model, q, qd):
        fn = COMPILED_MODELS[model.instance_class]

        def impl(model, q, qd):
            return fn(model, q, qd)
        return impl

    @overload(call_law)
    def _call_law(params, state, meas, tm, ts):
        law = LAWS[params.instance_class]

        def impl(params, state, meas, tm, ts):
            return law(params, state, meas, tm, ts)
        return impl
