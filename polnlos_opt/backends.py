"""Every backend behind the one solve interface: the optimisers of :mod:`.solvers` and the
samplers of :mod:`.uq` that report a posterior mean as their answer.

This module sits above both (the harness and the CLI use it), so neither imports the other's
registry: ``solvers`` never imports from ``uq``.
"""

from __future__ import annotations

from . import solvers
from .solvers import STATUSES, Result, SolverOptions

#: backend name -> module, imported on first use (a missing library disables its backend only)
BACKENDS = {**solvers.BACKENDS, "emcee": "polnlos_opt.uq.emcee_sampler",
            "skrock": "polnlos_opt.uq.langevin", "myula": "polnlos_opt.uq.langevin",
            "mala": "polnlos_opt.uq.langevin", "cone-gibbs": "polnlos_opt.uq.cone_gibbs_backend"}
#: backends that sample a posterior (judged by what they estimate, not ranked on a gap)
SAMPLER_BACKENDS = ("emcee", "skrock", "myula", "mala", "cone-gibbs")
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
    """:func:`polnlos_opt.solvers.run` over every backend, samplers included."""
    return solvers.run(problem, backend, options, registry=BACKENDS,
                       formulation_table=FORMULATIONS)


__all__ = ["BACKENDS", "FORMULATIONS", "STATUSES", "Result", "SolverOptions", "available_backends",
           "backend_module", "formulations", "register", "resolve_formulation", "run"]
