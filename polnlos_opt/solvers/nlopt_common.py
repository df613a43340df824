"""What both NLopt modules share (:mod:`.nlopt_solver`: MMA and CCSAQ and the family's
dispatch; :mod:`.nlopt_polar`: the polar map and AUGLAG): NLopt's return codes and the
quadratic objective with its gradient, evaluation count, trace and best feasible point."""

from __future__ import annotations

import nlopt
import numpy as np

FEASIBILITY_TOL = 1e-9  #: scaled (relative to I_max) violation accepted for the kept iterate
#: NLopt return codes counted as its claim of an optimum
OPTIMAL_CODES = (nlopt.SUCCESS, nlopt.STOPVAL_REACHED, nlopt.FTOL_REACHED, nlopt.XTOL_REACHED)
CODE_NAMES = {nlopt.SUCCESS: "SUCCESS", nlopt.STOPVAL_REACHED: "STOPVAL_REACHED",
              nlopt.FTOL_REACHED: "FTOL_REACHED", nlopt.XTOL_REACHED: "XTOL_REACHED",
              nlopt.MAXEVAL_REACHED: "MAXEVAL_REACHED", nlopt.MAXTIME_REACHED: "MAXTIME_REACHED",
              nlopt.FAILURE: "FAILURE", nlopt.INVALID_ARGS: "INVALID_ARGS",
              nlopt.OUT_OF_MEMORY: "OUT_OF_MEMORY", nlopt.ROUNDOFF_LIMITED: "ROUNDOFF_LIMITED",
              nlopt.FORCED_STOP: "FORCED_STOP"}


def quadratic_objective(Q, q, c0: float, constraints, tracer, best: dict, evals: list, *,
                        max_evals: int | None = None, feasibility_tol: float = FEASIBILITY_TOL):
    """NLopt's objective f(u) = u^T Q u - 2 q^T u + c0 (scaled units) with its gradient,
    counting evaluations in ``evals[0]``, tracing, and keeping in ``best`` the lowest f whose
    point violates ``constraints`` by at most ``feasibility_tol``; past ``max_evals`` it
    stops NLopt (its maxeval lets LBFGS evaluate once more)."""
    def objective(u, grad):
        if max_evals is not None and evals[0] >= max_evals:
            raise nlopt.ForcedStop()
        Qu = Q @ u
        if grad.size:
            grad[:] = 2.0 * (Qu - q)
        f = float(u @ Qu - 2.0 * (q @ u) + c0)
        evals[0] += 1
        tracer.maybe(evals[0], u)
        if f < best["f"] and constraints.max_violation(u) <= feasibility_tol:
            best["f"], best["u"] = f, np.array(u)
        return f
    return objective
