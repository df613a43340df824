"""Uncertainty quantification of reconstructions: posterior, samplers, diagnostics, plots.

The posterior of a :class:`~polnlos_opt.problem.Problem` (Gaussian likelihood, Tikhonov
Gaussian prior, flat on the Stokes set) is a truncated Gaussian (:mod:`.posterior`). It is
sampled exactly by :mod:`.exact_hmc` (the reference, and the sampler for full-size problems)
or by the ensemble sampler emcee (:mod:`.emcee_sampler`: small dimensions only, refused or
flagged unreliable otherwise). :func:`run_uq` runs either and returns samples + diagnostics.
"""

from __future__ import annotations

from dataclasses import dataclass
from forward.lazy import lazy_getattr

SAMPLERS = ("exact-hmc", "emcee")

#: names loaded from their submodule on first use (keeps ``import polnlos_opt.uq`` cheap)
_EXPORTS = {"Posterior": "posterior", "TruncatedGaussian": "posterior",
            "build_posterior": "posterior", "uq_problem": "posterior",
            "Diagnostics": "diagnostics", "ChainSet": "exact_hmc"}


__getattr__ = lazy_getattr(__name__, _EXPORTS)


@dataclass
class UQRun:
    posterior: Posterior
    chains: ChainSet  #: (n_chains, n_draws, n) in physical units (emcee: per ensemble)
    diagnostics: Diagnostics


def run_uq(post, sampler: str = "exact-hmc", *, n_samples: int = 1000,
           n_chains: int = 4, seed: int = 0, time_limit: float = 300.0,
           emcee_settings=None) -> UQRun:
    """Sample ``post`` with ``sampler``. exact-hmc: ``n_samples`` draws per chain; emcee:
    ``n_chains`` ensembles run to the N > 50 tau rule (``emcee_settings`` overrides)."""
    if sampler == "exact-hmc":
        from .exact_hmc import diagnose, sample_posterior

        cs = sample_posterior(post, n_samples, n_chains=n_chains, seed=seed,
                              time_limit=time_limit)
        return UQRun(post, cs, diagnose(cs, post.problem.x_true))
    if sampler == "emcee":
        from .emcee_sampler import EmceeSettings, sample

        settings = emcee_settings or EmceeSettings(n_ensembles=n_chains, seed=seed,
                                                   time_limit=time_limit)
        run = sample(post, settings)
        return UQRun(post, run.chains, run.diagnostics)
    raise ValueError(f"sampler: must be one of {SAMPLERS}, got {sampler!r}")


__all__ = ["SAMPLERS", "Posterior", "TruncatedGaussian", "UQRun", "build_posterior", "run_uq",
           "uq_problem"]
