"""scipy (registry backend ``scipy``): lsq_linear on box models, trust-constr on small cone
models. Curve: trust-constr's trace samples; lsq_linear has none (one point, its answer)."""

from benchmark_utils.wrappers import CallbackSolver


class Solver(CallbackSolver):
    name = "scipy"
    backend = "scipy"
