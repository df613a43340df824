"""Optimisation backends, one module each, behind one interface (see :mod:`.base`).

This registry holds the optimisers only; :mod:`polnlos_opt.backends` (the layer above) adds
the samplers of :mod:`polnlos_opt.uq` that also answer the interface, so nothing here imports
from above.
"""

from __future__ import annotations

import dataclasses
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
    "nlopt": "polnlos_opt.solvers.nlopt_solver",
    "cvxpy": "polnlos_opt.solvers.cvxpy_solver",
    "pdhg": "polnlos_opt.solvers.pdhg_tv",
    "fista": "polnlos_opt.solvers.fista_tv",
}

#: backend name -> its named formulations, the default (its best measured one,
#: results/formulations.md) first. A formulation is a benchmark axis like the backend:
#: ``name:formulation`` (e.g. ``ipopt:factor-perspective``) in the CLI and benchmark files,
#: ``SolverOptions.formulation`` in code, recorded in every run. The backend module documents
#: what each name means. Names not listed have the one formulation :data:`STANDARD`.
FORMULATIONS = {
    "admm-thesis": ("thesis-clipping",),
    "admm": ("exact-projection",),
    "ipopt": ("factor-perspective", "factor-squared", "dense-perspective", "dense-squared"),
    "nlopt": ("lbfgs-polar", "auglag-lbfgs", "mma-constrained", "ccsaq-constrained"),
    "nlopt-mma": ("mma-constrained",),
    "nlopt-ccsaq": ("ccsaq-constrained",),
    "scipy": ("lsq-trust-constr",),
    "clarabel": ("quadratic-soc",),
    "cvxpy": ("reduced-clarabel", "natural-clarabel", "reduced-scs", "natural-scs"),
    "pdhg": ("diag-precond",),
    "fista": ("dual-tv-prox",),
}
STANDARD = "standard"  #: the formulation name of a backend without named alternatives
#: registry names that are another backend's named formulation: the same run, kept as names
#: (the benchmark's labels and run ids use them)
ALIASES = {"nlopt-mma": "nlopt:mma-constrained", "nlopt-ccsaq": "nlopt:ccsaq-constrained"}


def split_backend(spec: str) -> tuple[str, str]:
    """``"ipopt:factor-perspective"`` -> ("ipopt", "factor-perspective"); no colon -> (spec, "")."""
    name, _, formulation = str(spec).partition(":")
    return name, formulation


def formulations(name: str, table: dict | None = None) -> tuple:
    """The named formulations of backend ``name``, its default first."""
    return (FORMULATIONS if table is None else table).get(name, (STANDARD,))


def resolve_formulation(name: str, formulation: str = "", table: dict | None = None) -> str:
    """The formulation ``name`` runs: ``formulation`` if it is one of its names, its default
    if empty; ValueError naming the choices otherwise."""
    choices = formulations(name, table)
    if not formulation:
        return choices[0]
    if formulation not in choices:
        raise ValueError(f"formulation: {name} has no formulation {formulation!r}; "
                         f"choices: {list(choices)} (default {choices[0]})")
    return formulation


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
        registry: dict | None = None, formulation_table: dict | None = None) -> Result:
    """Solve ``problem`` with ``backend`` (looked up in ``registry``, default the optimisers;
    ``name:formulation`` picks a named formulation, as does ``options.formulation``); never
    raises for a solver's own failure (an unknown backend or formulation is a ValueError)."""
    options = options or SolverOptions()
    backend, named = split_backend(backend)
    if named and options.formulation and named != options.formulation:
        raise ValueError(f"formulation: {named!r} (from the backend name) and "
                         f"{options.formulation!r} (options.formulation) disagree")
    formulation = resolve_formulation(backend, named or options.formulation, formulation_table)
    options = dataclasses.replace(options, formulation=formulation)
    res = _run(problem, backend, options, registry)
    res.formulation = formulation
    return res


def _run(problem, backend: str, options: SolverOptions, registry: dict | None) -> Result:
    mod = backend_module(backend, registry)
    if hasattr(mod, "supports_formulation"):  # support that depends on the formulation
        ok, reason = mod.supports_formulation(problem, backend, options.formulation)
    elif hasattr(mod, "supports_named"):
        ok, reason = mod.supports_named(problem, backend)
    else:
        ok, reason = mod.supports(problem)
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


__all__ = ["ALIASES", "BACKENDS", "FORMULATIONS", "STATUSES", "Result", "SolverOptions", "Tracer",
           "available_backends", "backend_module", "formulations", "resolve_formulation", "run",
           "split_backend"]
