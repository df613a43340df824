"""The thesis's ADMM (registry backend ``admm-thesis``, eqs 3.14-3.17): clipping step,
increasing penalty. Curve: its trace samples (:class:`benchmark_utils.wrappers.CallbackSolver`)."""

from benchmark_utils.wrappers import CallbackSolver


class Solver(CallbackSolver):
    name = "admm-thesis"
    backend = "admm-thesis"
