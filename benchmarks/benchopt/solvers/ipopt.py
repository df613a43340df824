"""CasADi/IPOPT (registry backend ``ipopt``, best formulation factor-perspective: low-rank factor of
A^T A, the cone as |s|^2 / s0 <= rho^2 s0). Tolerance schedule: IPOPT's tol 1, 0.1, ... down
to the tol parameter. CasADi's model cache is cleared before each solve, as a harness worker
starts without it."""

import casadi  # noqa: F401  (benchopt marks the solver unavailable without it)
from benchmark_utils.wrappers import ToleranceSolver


class Solver(ToleranceSolver):
    name = "ipopt"
    backend = "ipopt"

    def pre_run_hook(self, stop_val):
        from polnlos_opt.solvers.ipopt_casadi import clear_cache

        clear_cache()
        super().pre_run_hook(stop_val)
