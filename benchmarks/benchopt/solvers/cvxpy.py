"""CVXPY (registry backend ``cvxpy``, best formulation reduced-clarabel). Tolerance schedule:
its solver tolerances 1, 0.1, ... down to the tol parameter."""

import cvxpy  # noqa: F401  (benchopt marks the solver unavailable without it)
from benchmark_utils.wrappers import ToleranceSolver


class Solver(ToleranceSolver):
    name = "cvxpy"
    backend = "cvxpy"
    requirements = ["pip::cvxpy"]
