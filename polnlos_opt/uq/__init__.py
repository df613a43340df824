"""Uncertainty quantification of reconstructions: posterior, samplers, diagnostics, plots.

The posterior of a :class:`~polnlos_opt.problem.Problem` (Gaussian likelihood, Tikhonov
Gaussian prior, flat on the Stokes set) is a truncated Gaussian (:mod:`.posterior`). It is
sampled by :mod:`.cone_gibbs` (blocked Gibbs: exact HMC on the pixels' s0 scales, exact
per-pixel draws of the polarisation; the default for polarised models), by :mod:`.exact_hmc`
(exact HMC on all of x: the reference, and the default for one unknown per pixel), or by the
ensemble sampler emcee (:mod:`.emcee_sampler`: small dimensions only, refused or flagged
unreliable otherwise), or, at 10^3 to 10^4 unknowns, by the preconditioned proximal Langevin
samplers of :mod:`.langevin` (MYULA, SK-ROCK, MALA on the Moreau-Yosida regularised posterior,
which also carries a TV prior: :mod:`.langevin_target`). :func:`run_uq` runs any of them and
returns samples + diagnostics. The seconds-fast alternative to sampling is
:mod:`.map_region`: Pereyra's (2017) MAP-based approximate credible region and its local
intervals, from a certified MAP (approximate and conservative by construction; no draws).
"""

from __future__ import annotations

from dataclasses import dataclass
from forward.lazy import lazy_getattr

SAMPLERS = ("cone-gibbs", "exact-hmc", "emcee", "skrock", "myula", "mala")
#: approximate credible regions without sampling (:mod:`.map_region`), chosen like a sampler
REGION_METHODS = ("map-region",)
#: the proximal Langevin samplers (:mod:`.langevin`): they take a problem's TV prior too
LANGEVIN_SAMPLERS = ("skrock", "myula", "mala")
#: above this many unknowns (or with a TV prior) the default is SK-ROCK: cone-gibbs's
#: dense per-pixel sweeps cost O(n^2) per iteration (0 draws in 8 min on glossy-close)
LANGEVIN_DIM = 1000
#: kept draws per chain when the caller gives none (cone-gibbs: tau about 12 iterations on
#: the tiny scene's linear model, so 3000 draws give > 50 tau and bulk ESS > 400)
DEFAULT_SAMPLES = {"cone-gibbs": 3000, "exact-hmc": 1000}
#: the problem a posterior is sampled on, unless told otherwise (``polnlos uq``'s defaults,
#: :func:`posterior_spec`): Gaussian noise of 1% of the peak s0 only, the
#: camera off (its likelihood states that sigma exactly), the operator chosen by size
POSTERIOR_DEFAULTS = {"noise": 0.01, "camera_noise": False, "operator": "auto"}


def default_sampler(n_components: int, n: int | None = None, tv: bool = False) -> str:
    """The measured better sampler (results/uq/README.md, results/uq/samplers.md): SK-ROCK
    above ``LANGEVIN_DIM`` unknowns or with a TV prior; else cone-gibbs for polarised models,
    exact-hmc for one unknown per pixel (there cone-gibbs is exact HMC plus extra sweeps)."""
    if tv or (n is not None and n > LANGEVIN_DIM):
        return "skrock"
    return "cone-gibbs" if n_components > 1 else "exact-hmc"

def posterior_spec(spec=None, **fields):
    """The problem spec a posterior is sampled on: ``spec``, or a
    :class:`~polnlos_opt.problem.spec.ProblemSpec` of :data:`POSTERIOR_DEFAULTS` and
    ``fields``; noise-free data are refused, and a compressed operator without rank options
    gets :func:`~.langevin_target.posterior_compression` (its rank follows the posterior)."""
    from ..problem import ProblemError
    from ..problem.spec import ProblemSpec
    from .langevin_target import posterior_compression

    spec = ProblemSpec(**{**POSTERIOR_DEFAULTS, **fields}) if spec is None else spec
    if spec.noise == 0 and not spec.effective_camera_noise and spec.data != "capture":
        raise ProblemError("noise: uncertainty quantification needs noisy data (noise > 0 "
                           "or the camera's noise, or a measured capture)")
    if spec.operator != "dense" and not spec.compression:
        spec = spec.replace(compression=posterior_compression(spec.resolved_scene))
    return spec


#: names loaded from their submodule on first use (keeps ``import polnlos_opt.uq`` cheap)
_EXPORTS = {"Posterior": "posterior", "TruncatedGaussian": "posterior",
            "build_posterior": "posterior", "posterior_compression": "langevin_target",
            "Diagnostics": "diagnostics", "ChainSet": "exact_hmc"}


__getattr__ = lazy_getattr(__name__, _EXPORTS)


@dataclass
class UQRun:
    posterior: Posterior
    chains: ChainSet  #: (n_chains, n_draws, n) in physical units (emcee: per ensemble)
    diagnostics: Diagnostics


def run_uq(post, sampler: str | None = None, *, n_samples: int | None = None,
           n_chains: int | None = None, seed: int = 0, time_limit: float = 300.0,
           emcee_settings=None, progress: bool = False) -> UQRun:
    """Sample ``post`` with ``sampler`` (None: :func:`default_sampler`). cone-gibbs and
    exact-hmc: ``n_samples`` draws per chain (None: :data:`DEFAULT_SAMPLES`); emcee:
    ``n_chains`` ensembles run to the N > 50 tau rule (``emcee_settings`` overrides).
    ``progress``: a bar or progress lines on stderr for runs longer than a few seconds.
    Langevin samplers: ``post`` may be a :class:`~.langevin_target.LangevinTarget` (no dense
    covariance built); ``n_samples`` fixes the steps per chain (None: the pilot's projection),
    ``n_chains`` None means their default (16)."""
    p = post.problem
    sampler = sampler or default_sampler(p.n_components, p.n, p.has_tv)
    if sampler in LANGEVIN_SAMPLERS:
        from .langevin import DEFAULT_CHAINS, diagnose, sample
        from .langevin_target import LangevinTarget

        target = post if isinstance(post, LangevinTarget) else LangevinTarget(
            p, post.sigma, weak_prior_std=post.weak_prior_std)
        cs = sample(target, sampler, n_chains=n_chains or DEFAULT_CHAINS, seed=seed,
                    time_limit=time_limit, n_steps=n_samples, progress=progress)
        return UQRun(target, cs, diagnose(cs, target, p.x_true, time_limit))
    if p.has_tv:
        raise ValueError(f"sampler {sampler!r} samples the Tikhonov posterior only; a TV prior "
                         f"needs one of {LANGEVIN_SAMPLERS}")
    n_chains = n_chains or 4
    if sampler in DEFAULT_SAMPLES:  # cone-gibbs, exact-hmc
        from . import cone_gibbs, exact_hmc

        chain = cone_gibbs if sampler == "cone-gibbs" else exact_hmc
        cs = chain.sample_posterior(post, n_samples or DEFAULT_SAMPLES[sampler], n_chains=n_chains,
                                    seed=seed, time_limit=time_limit, progress=progress)
        return UQRun(post, cs, chain.diagnose(cs, post.problem.x_true))
    if sampler == "emcee":
        from .emcee_sampler import EmceeSettings, sample

        settings = emcee_settings or EmceeSettings(n_ensembles=n_chains, seed=seed,
                                                   time_limit=time_limit)
        run = sample(post, settings, progress=progress)
        return UQRun(post, run.chains, run.diagnostics)
    raise ValueError(f"sampler: must be one of {SAMPLERS}, got {sampler!r}")


__all__ = ["DEFAULT_SAMPLES", "LANGEVIN_DIM", "LANGEVIN_SAMPLERS", "POSTERIOR_DEFAULTS",
           "REGION_METHODS", "SAMPLERS", "default_sampler", "Posterior", "TruncatedGaussian",
           "UQRun", "build_posterior",
           "posterior_compression", "posterior_spec", "run_uq"]
