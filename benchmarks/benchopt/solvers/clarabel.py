"""Clarabel (registry backend ``clarabel``): interior point on the quadratic form with the exact
second-order cones. Tolerance schedule: Clarabel's own gap and feasibility tolerances 1, 0.1,
..., 1e-9 through its settings, then the harness's run (tolerance 1e-10, the project's
reference setting: the backend never runs looser than that on its own)."""

import clarabel  # noqa: F401  (benchopt marks the solver unavailable without it)
from benchmark_utils.wrappers import ToleranceSolver


class Solver(ToleranceSolver):
    name = "clarabel"
    backend = "clarabel"

    def tolerance_options(self, tol):
        from polnlos_opt import backends

        return backends.SolverOptions(tol=tol, time_limit=self.time_limit, extra={
            "tol_gap_abs": tol, "tol_gap_rel": tol, "tol_feas": tol,
            "tol_ktratio": min(1e-8, tol)})
