"""Optimisation backends, one module each, behind one interface (see :mod:`.base`).

This registry holds the optimisers only; :mod:`polnlos_opt.backends` (the layer above) adds
the samplers of :mod:`polnlos_opt.uq` that also answer the interface, so nothing here imports
from above.
"""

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
}


def backend_module(name: str, registry: dict | None = None):
    """The module of backend ``name`` in ``registry`` (default: the optimisers)."""
    registry = BACKENDS if registry is None else registry
    if name not in registry:
        raise ValueError(f"backend: unknown {name!r}; available: {sorted(registry)}")
    return importlib.import_module(registry[name])


def available_backends(registry: dict | None = None) -> list[str]:
    """Names of ``registry`` whose module (and its library) imports."""
    out = []
    for name in (BACKENDS if registry is None else registry):
        try:
            backend_module(name, registry)
            out.append(name)
        except ImportError:
            pass
    return out


def run(problem, backend: str, options: SolverOptions | None = None, *,
        registry: dict | None = None) -> Result:
    """Solve ``problem`` with ``backend`` (looked up in ``registry``, default the optimisers);
    never raises for a solver's own failure."""
    options = options or SolverOptions()
    mod = backend_module(backend, registry)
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
