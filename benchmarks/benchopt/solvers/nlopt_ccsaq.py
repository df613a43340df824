"""NLopt CCSAQ with the cones as constraint rows (registry backend ``nlopt-ccsaq``). Curve: its
trace samples (:class:`benchmark_utils.wrappers.CallbackSolver`)."""

import nlopt  # noqa: F401  (benchopt marks the solver unavailable without it)
from benchmark_utils.wrappers import CallbackSolver


class Solver(CallbackSolver):
    name = "nlopt-ccsaq"
    backend = "nlopt-ccsaq"
