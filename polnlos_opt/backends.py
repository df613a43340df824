"""Every backend behind the one solve interface: the optimisers of :mod:`.solvers` and the
samplers of :mod:`.uq` that report a posterior mean as their answer.

This module sits above both (the harness and the CLI use it), so neither imports the other's
registry: ``solvers`` never imports from ``uq``.
"""

from __future__ import annotations

import numpy as np

from . import solvers
from .solvers import STATUSES, Result, SolverOptions

#: backend name -> module, imported on first use (a missing library disables its backend only)
BACKENDS = {**solvers.BACKENDS, "emcee": "polnlos_opt.uq.emcee_sampler",
            "skrock": "polnlos_opt.uq.langevin", "myula": "polnlos_opt.uq.langevin",
            "mala": "polnlos_opt.uq.langevin", "cone-gibbs": "polnlos_opt.uq.cone_gibbs_backend",
            "exact-hmc": "polnlos_opt.uq.cone_gibbs_backend"}
#: backends that sample a posterior (judged by what they estimate, not ranked on a gap)
SAMPLER_BACKENDS = ("emcee", "skrock", "myula", "mala", "cone-gibbs", "exact-hmc")
#: backend name -> named formulations, default first (:data:`polnlos_opt.solvers.FORMULATIONS`)
FORMULATIONS = {**solvers.FORMULATIONS, **{name: ("posterior-mean",) for name in SAMPLER_BACKENDS}}


def backend_module(name: str):
    """The module of backend ``name``; ValueError naming the choices for an unknown one."""
    return solvers.backend_module(name, BACKENDS)


def available_backends() -> list[str]:
    return solvers.available_backends(BACKENDS)


def register(name: str, module: str) -> None:
    """Add a backend module (``solve(problem, options)`` and ``supports(problem)``) by name."""
    BACKENDS[name] = module


def formulations(name: str) -> tuple:
    """The named formulations of backend ``name`` (samplers included), its default first."""
    return solvers.formulations(name, FORMULATIONS)


def resolve_formulation(name: str, formulation: str = "") -> str:
    """:func:`polnlos_opt.solvers.resolve_formulation` over every backend."""
    return solvers.resolve_formulation(name, formulation, FORMULATIONS)


def run(problem, backend: str, options: SolverOptions | None = None) -> Result:
    """:func:`polnlos_opt.solvers.run` over every backend, samplers included. A sampler gets
    the problem whose likelihood it states (:func:`polnlos_opt.uq.posterior.likelihood_problem`:
    whitened when the noise std is per entry, unless ``options.extra["sigma"]`` fixes one
    scalar sigma); its ``info["likelihood"]`` says which, and its objective and trace are
    those of ``problem`` itself."""
    if solvers.split_backend(backend)[0] not in SAMPLER_BACKENDS:
        return solvers.run(problem, backend, options, registry=BACKENDS,
                           formulation_table=FORMULATIONS)
    from .solvers.base import trace_point
    from .uq.posterior import likelihood_problem

    sampled, likelihood = likelihood_problem(problem, None if options is None
                                             else options.extra.get("sigma"))
    res = solvers.run(sampled, backend, options, registry=BACKENDS,
                      formulation_table=FORMULATIONS)
    res.info = {**(res.info or {}), "likelihood": likelihood}
    if sampled is not problem and np.all(np.isfinite(res.x)):
        res.objective = problem.objective(res.x)
        if res.trace:
            res.trace = trace_point(problem, res.x, res.trace[-1][0])
    return res


__all__ = ["BACKENDS", "FORMULATIONS", "STATUSES", "Result", "SolverOptions", "available_backends",
           "backend_module", "formulations", "register", "resolve_formulation", "run"]
