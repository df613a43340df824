"""The exact samplers behind the solve interface: cone-gibbs (:mod:`.cone_gibbs`, the blocked
Gibbs sampler, the default for polarised models) and exact-hmc (:mod:`.exact_hmc`, exact HMC
on all of x, the default for one unknown per pixel), so the benchmark can schedule them
beside the Langevin samplers and emcee: the posterior mean as x, status ``optimal`` only when
every convergence check passed; ``info["chains"]`` the draws (chains, draws, n), which the
benchmark rechecks itself."""

from __future__ import annotations

import time

from ..solvers.base import Result, SolverOptions
from . import DEFAULT_SAMPLES  # draws per chain when options.extra gives none (the CLI's)
from .posterior import noise_sigma


def supports_named(problem, name: str):
    if problem.has_tv:
        return False, (f"{name}: samples the Gaussian (Tikhonov) posterior only; a TV prior "
                       f"needs skrock, myula or mala")
    if noise_sigma(problem) is None:
        return False, f"{name}: the noise std is not known from the problem"
    return True, ""


def solve_named(problem, options: SolverOptions, name: str) -> Result:
    if name == "exact-hmc":
        from .exact_hmc import diagnose, sample_posterior
    else:
        from .cone_gibbs import diagnose, sample_posterior
    from .langevin import chains_result, sampling_budget
    from .posterior import build_posterior

    extra = dict(options.extra)
    t0 = time.perf_counter()
    post = build_posterior(problem, extra.pop("sigma", None))
    build = time.perf_counter() - t0
    cs = sample_posterior(post, int(extra.pop("n_samples", DEFAULT_SAMPLES[name])),
                          n_chains=int(extra.pop("n_chains", 4)),
                          time_limit=sampling_budget(options.time_limit, build))
    diag = diagnose(cs, problem.x_true)
    return chains_result(name, problem, options, cs, diag, build=build, sigma=post.sigma,
                         empty_status="time_limit")
