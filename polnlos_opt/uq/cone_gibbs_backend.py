"""The exact samplers behind the solve interface: cone-gibbs (:mod:`.cone_gibbs`, the blocked
Gibbs sampler, the default for polarised models) and exact-hmc (:mod:`.exact_hmc`, exact HMC
on all of x, the default for one unknown per pixel), so the benchmark can schedule them
beside the Langevin samplers and emcee: the posterior mean as x, status ``optimal`` only when
every convergence check passed; ``info["chains"]`` the draws (chains, draws, n), which the
benchmark rechecks itself."""

from __future__ import annotations

import time

import numpy as np

from ..solvers.base import Result, SolverOptions, trace_point
from .posterior import noise_sigma

NAME = "cone-gibbs"
#: draws per chain when options.extra gives none (the CLI's defaults, DEFAULT_SAMPLES)
DRAWS = {"cone-gibbs": 3000, "exact-hmc": 1000}


def supports_named(problem, name: str):
    if problem.has_tv:
        return False, (f"{name}: samples the Gaussian (Tikhonov) posterior only; a TV prior "
                       f"needs skrock, myula or mala")
    if noise_sigma(problem) is None:
        return False, f"{name}: the noise std is not known from the problem"
    return True, ""


def supports(problem):
    return supports_named(problem, NAME)


def solve(problem, options: SolverOptions) -> Result:
    return solve_named(problem, options, NAME)


def solve_named(problem, options: SolverOptions, name: str) -> Result:
    if name == "exact-hmc":
        from .exact_hmc import diagnose, sample_posterior
    else:
        from .cone_gibbs import diagnose, sample_posterior
    from .diagnostics import credible_interval
    from .langevin import sampling_budget
    from .posterior import build_posterior

    extra = dict(options.extra)
    t0 = time.perf_counter()
    post = build_posterior(problem, extra.pop("sigma", None))
    build = time.perf_counter() - t0
    cs = sample_posterior(post, int(extra.pop("n_samples", DRAWS[name])),
                          n_chains=int(extra.pop("n_chains", 4)),
                          time_limit=sampling_budget(options.time_limit, build))
    diag = diagnose(cs, problem.x_true)
    flat = cs.flat
    info = {"diagnostics": diag.as_dict(), "sigma": post.sigma, "chains": cs.chains}
    if flat.shape[0] == 0:
        x, status = np.full(problem.n, np.nan), "time_limit"
    else:
        x = flat.mean(axis=0)
        status = "optimal" if diag.reliable else ("time_limit" if cs.info.get("time_limited")
                                                  else "failed")
        lo, hi = credible_interval(flat, 0.9, *problem.constraint_set.entry_bounds(problem.n))
        info.update(posterior_std=flat.std(axis=0), lower_90=lo, upper_90=hi)
    return Result(backend=name, x=x, status=status,
                  iterations=int(cs.info.get("iterations_per_chain", 0)), build_seconds=build,
                  solve_seconds=cs.seconds,
                  trace=trace_point(problem, x, cs.seconds) if options.trace else [],
                  message=f"posterior mean (not the MAP); converged={diag.converged}: "
                          f"{diag.reason}", info=info)
