"""NLopt (registry backend ``nlopt``, its best formulation lbfgs-polar: L-BFGS on a smooth polar
map of the cone). Curve: its trace samples (:class:`benchmark_utils.wrappers.CallbackSolver`)."""

import nlopt  # noqa: F401  (benchopt marks the solver unavailable without it)
from benchmark_utils.wrappers import CallbackSolver


class Solver(CallbackSolver):
    name = "nlopt"
    backend = "nlopt"
