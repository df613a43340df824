"""polnlos-opt's exact ADMM (registry backend ``admm``, formulation exact-projection): one
low-rank factor of A^T A, residual-balanced penalty, exact Stokes-cone projection, stops on its
own certified gap <= tol. Curve: its trace samples (:class:`benchmark_utils.wrappers.CallbackSolver`)."""

from benchmark_utils.wrappers import CallbackSolver


class Solver(CallbackSolver):
    name = "admm"
    backend = "admm"
