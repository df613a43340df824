"""What both NLopt modules share (:mod:`.nlopt_solver`: MMA and CCSAQ and the family's
dispatch; :mod:`.nlopt_polar`: the polar map and AUGLAG): NLopt's return codes and their
statuses, the quadratic objective with its gradient, evaluation count, trace and best feasible
point, the callbacks' own errors, and the answer from that point and NLopt's last."""

from __future__ import annotations

import nlopt
import numpy as np

FEASIBILITY_TOL = 1e-9  #: scaled (relative to I_max) violation accepted for the kept iterate
#: NLopt return codes counted as its claim of an optimum
OPTIMAL_CODES = (nlopt.SUCCESS, nlopt.STOPVAL_REACHED, nlopt.FTOL_REACHED, nlopt.XTOL_REACHED)
CODE_NAMES = {getattr(nlopt, name): name for name in (  # return code -> its NLopt name
    "SUCCESS", "STOPVAL_REACHED", "FTOL_REACHED", "XTOL_REACHED", "MAXEVAL_REACHED",
    "MAXTIME_REACHED", "FAILURE", "INVALID_ARGS", "OUT_OF_MEMORY", "ROUNDOFF_LIMITED",
    "FORCED_STOP")}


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


def kept_errors(errors: list, fun, stop=None):
    """``fun`` appending its own error to ``errors`` before raising it (NLopt re-raises a
    callback's error as a bare SystemError: the caller raises ``errors[0]`` instead); once
    ``stop()`` is True, NLopt's ForcedStop instead, unrecorded (as is what NLopt raises then)."""
    def call(*args):
        if stop is not None and stop():
            raise nlopt.ForcedStop()
        try:
            return fun(*args)
        except Exception as e:
            errors.append(e)
            raise
    return call


def status_of(code) -> str:
    """The status NLopt's return ``code`` claims (:data:`OPTIMAL_CODES`: optimal)."""
    return ("optimal" if code in OPTIMAL_CODES else "max_iter" if code == nlopt.MAXEVAL_REACHED
            else "time_limit" if code == nlopt.MAXTIME_REACHED else "failed")


def best_point(sc, best_u, u_final: np.ndarray, lo, hi, tracer) -> np.ndarray:
    """The lower objective of ``best_u`` (the best feasible evaluated point, or None) and
    NLopt's last point projected onto K and clipped to [lo, hi] (if finite), traced; NaN if
    neither (scaled units)."""
    cands = [] if best_u is None else [best_u]
    if u_final.shape == (sc.n,) and np.all(np.isfinite(u_final)):
        cands.append(np.clip(sc.constraints.project(u_final), lo, hi))
    if not cands:
        return np.full(sc.n, np.nan)
    u = min(cands, key=sc.objective)
    tracer.add(u)
    return u
