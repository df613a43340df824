"""Convergence diagnostics, credible intervals and coverage for sample sets.

* R-hat: rank-normalised split R-hat (arviz, Vehtari et al. 2021) across independent chains
  (for emcee: independent ensembles, never the walkers of one ensemble).
* ESS: arviz bulk and tail effective sample sizes (totals over chains; for emcee every walker
  is a chain: walkers of one ensemble are weakly dependent, so it is approximate).
* tau: integrated autocorrelation time (emcee's estimator, averaged over chains or walkers);
  trusted only when each chain is longer than ``TAU_RULE`` tau.
* reliable: every check passes; otherwise ``reasons`` says which failed, in words.
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import asdict, dataclass, field

import numpy as np

RHAT_MAX = 1.01  #: rank-normalised split R-hat must stay below this
MIN_ESS = 400  #: bulk and tail ESS (total over chains) must reach this
TAU_RULE = 50  #: chain length must exceed TAU_RULE integrated autocorrelation times
MIN_CHAINS = 4  #: independent chains (emcee: ensembles) needed for a trusted R-hat
LEVELS = (0.5, 0.9, 0.95)  #: central credible-interval levels reported


def _arviz():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        import arviz

    if arviz.Numba.numba_flag:  # its JIT costs seconds per process and is no faster here
        arviz.Numba.disable_numba()
    return arviz


def _dataset(chains):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "more chains than draws": intended for ESS
        return _arviz().convert_to_dataset(np.asarray(chains, float))


def rhat(chains: np.ndarray) -> np.ndarray:
    """Rank-normalised split R-hat per parameter; chains (n_chains, n_draws, d)."""
    ds = _dataset(chains)
    return np.asarray(_arviz().rhat(ds, method="rank")["x"].values, float).reshape(-1)


def ess(chains: np.ndarray, method: str = "bulk") -> np.ndarray:
    """Bulk or tail ESS per parameter (total over chains); chains (n_chains, n_draws, d)."""
    ds = _dataset(chains)
    return np.asarray(_arviz().ess(ds, method=method)["x"].values, float).reshape(-1)


def integrated_time(chains: np.ndarray) -> np.ndarray:
    """Integrated autocorrelation time per parameter (draws); chains (n_chains, n_draws, d)."""
    import emcee

    x = np.swapaxes(np.asarray(chains, float), 0, 1)
    log = logging.getLogger("emcee.autocorr")  # the N < 50 tau warning: assess() reports it
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        with np.errstate(invalid="ignore", divide="ignore"):  # a constant chain gives NaN
            return np.asarray(emcee.autocorr.integrated_time(x, quiet=True), float)
    finally:
        log.setLevel(level)


def credible_interval(samples: np.ndarray, level: float) -> tuple[np.ndarray, np.ndarray]:
    """Central credible interval per parameter; samples (S, d)."""
    if not 0 < level < 1:
        raise ValueError(f"level: must be in (0, 1), got {level}")
    lo, hi = np.quantile(samples, [(1 - level) / 2, (1 + level) / 2], axis=0)
    return lo, hi


def coverage(samples: np.ndarray, truth: np.ndarray, levels=LEVELS) -> dict:
    """Fraction of parameters whose true value lies in the central interval, per level."""
    out = {}
    for lev in levels:
        lo, hi = credible_interval(samples, lev)
        out[float(lev)] = float(np.mean((truth >= lo) & (truth <= hi)))
    return out


@dataclass
class Diagnostics:
    """One sampler run's diagnostics; ``reliable`` is False with ``reasons`` when any check fails."""

    sampler: str
    dim: int
    n_chains: int  #: independent chains (emcee: ensembles)
    n_draws: int  #: kept draws per chain (emcee: steps after burn-in x walkers / thinning)
    seconds: float  #: sampling wall time
    acceptance: float  #: mean acceptance fraction (exact HMC: 1, no rejection)
    tau: float  #: max integrated autocorrelation time (in the chain's own steps)
    n_over_tau: float  #: chain length / tau (must exceed TAU_RULE)
    rhat_max: float
    ess_bulk_min: float
    ess_tail_min: float
    ess_per_second: float  #: ess_bulk_min / seconds
    coverage: dict | None = None  #: {level: fraction of x_true inside}, when x_true is known
    reliable: bool = True
    reasons: list = field(default_factory=list)
    info: dict = field(default_factory=dict)

    @property
    def reason(self) -> str:
        return "; ".join(self.reasons) if self.reasons else "all diagnostics passed"

    def as_dict(self) -> dict:
        d = asdict(self)
        d["reason"] = self.reason
        d["coverage_90"] = None if self.coverage is None else self.coverage.get(0.9)
        return d


def assess(sampler: str, rhat_chains: np.ndarray, seconds: float, *, tau: np.ndarray,
           chain_length: int, ess_chains: np.ndarray | None = None, acceptance: float = 1.0,
           acceptance_range: tuple | None = None, truth: np.ndarray | None = None,
           reasons: list | None = None, rhat_max: float = RHAT_MAX, min_ess: float = MIN_ESS,
           tau_rule: float = TAU_RULE, info: dict | None = None) -> Diagnostics:
    """Run every check. ``rhat_chains`` (C, N, d) independent chains; ``ess_chains`` the
    array ESS is computed on (default the same); ``tau`` per parameter in steps of a chain
    of ``chain_length`` steps; ``reasons`` already known failures (kept first)."""
    rhat_chains = np.asarray(rhat_chains, float)
    C, N, d = rhat_chains.shape
    ess_src = rhat_chains if ess_chains is None else ess_chains
    reasons = list(reasons or [])
    if C < 2 or N < 4:
        r_max, e_bulk, e_tail = float("nan"), float("nan"), float("nan")
        reasons.append(f"too few chains or draws for R-hat/ESS ({C} chains x {N} draws)")
    else:
        if C < MIN_CHAINS:
            reasons.append(f"only {C} independent chains: R-hat needs >= {MIN_CHAINS}")
        r_max = float(np.nanmax(rhat(rhat_chains)))
        e_bulk = float(np.nanmin(ess(ess_src, "bulk")))
        e_tail = float(np.nanmin(ess(ess_src, "tail")))
    tau = np.asarray(tau, float)
    tau_max = float(np.max(tau)) if tau.size and not np.any(np.isnan(tau)) else float("nan")
    n_over = chain_length / tau_max if tau_max > 0 else float("nan")
    if not np.isfinite(tau_max):
        reasons.append("the integrated autocorrelation time could not be estimated (a chain "
                       "never moved in some unknown: stuck walkers)")
    elif not (n_over > tau_rule):
        reasons.append(f"chain length {chain_length} is only {n_over:.1f} tau (tau = "
                       f"{tau_max:.1f}); needs > {tau_rule:g} tau: run longer")
    if not (r_max < rhat_max):
        reasons.append(f"R-hat {r_max:.4f} >= {rhat_max} across {C} independent chains")
    if not (e_bulk >= min_ess and e_tail >= min_ess):
        reasons.append(f"ESS bulk {e_bulk:.0f} / tail {e_tail:.0f} below {min_ess:g}")
    if acceptance_range is not None and not (acceptance_range[0] <= acceptance
                                             <= acceptance_range[1]):
        reasons.append(f"acceptance fraction {acceptance:.3f} outside {acceptance_range}")
    cov = None
    if truth is not None:
        cov = coverage(rhat_chains.reshape(-1, d), np.asarray(truth, float))
    return Diagnostics(sampler=sampler, dim=d, n_chains=C, n_draws=N, seconds=float(seconds),
                       acceptance=float(acceptance), tau=tau_max, n_over_tau=float(n_over),
                       rhat_max=r_max, ess_bulk_min=e_bulk, ess_tail_min=e_tail,
                       ess_per_second=e_bulk / seconds if seconds > 0 else float("nan"),
                       coverage=cov, reliable=not reasons, reasons=reasons, info=dict(info or {}))
