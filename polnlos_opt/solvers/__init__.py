"""Solver backends, one module each, behind one interface (see :mod:`.base`)."""

from __future__ import annotations

import importlib
import time

import numpy as np

from .base import STATUSES, Result, SolverOptions, Tracer

#: backend name -> module (imported on first use, so a missing optional library only
#: disables its own backend)
BACKENDS = {
    "admm-thesis": "polnlos_opt.solvers.admm_thesis",
    "admm": "polnlos_opt.solvers.admm",
    "ipopt": "polnlos_opt.solvers.ipopt_casadi",
    "nlopt-mma": "polnlos_opt.solvers.nlopt_solver",
    "nlopt-ccsaq": "polnlos_opt.solvers.nlopt_solver",
    "scipy": "polnlos_opt.solvers.scipy_solver",
    "clarabel": "polnlos_opt.solvers.clarabel_solver",
    "emcee": "polnlos_opt.uq.emcee_sampler",
}


def backend_module(name: str):
    if name not in BACKENDS:
        raise ValueError(f"backend: unknown {name!r}; available: {sorted(BACKENDS)}")
    return importlib.import_module(BACKENDS[name])


def available_backends() -> list[str]:
    out = []
    for name in BACKENDS:
        try:
            backend_module(name)
            out.append(name)
        except ImportError:
            pass
    return out


def run(problem, backend: str, options: SolverOptions | None = None) -> Result:
    """Solve ``problem`` with ``backend``; never raises for a solver's own failure."""
    options = options or SolverOptions()
    mod = backend_module(backend)
    ok, reason = mod.supports(problem) if not hasattr(mod, "supports_named") else \
        mod.supports_named(problem, backend)
    if not ok:
        return Result(backend=backend, x=np.full(problem.n, np.nan), status="unsupported",
                      message=reason)
    t0 = time.perf_counter()
    try:
        res = mod.solve_named(problem, options, backend) if hasattr(mod, "solve_named") else \
            mod.solve(problem, options)
    except (MemoryError, KeyboardInterrupt):
        raise
    except Exception as e:  # a backend's failure is a recorded status, not a crash
        return Result(backend=backend, x=np.full(problem.n, np.nan), status="failed",
                      solve_seconds=time.perf_counter() - t0,
                      message=f"{type(e).__name__}: {e}")
    res.backend = backend
    if res.x is None or np.shape(res.x) != (problem.n,) or not np.all(np.isfinite(res.x)):
        res.status = "failed" if res.status == "optimal" else res.status
        res.message = (res.message + "; returned no finite x").strip("; ")
        res.x = np.full(problem.n, np.nan)
    else:
        res.objective = problem.objective(res.x)
    return res


__all__ = ["BACKENDS", "STATUSES", "Result", "SolverOptions", "Tracer", "available_backends",
           "backend_module", "run"]
