"""Convergence diagnostics, credible intervals and coverage for sample sets.

* R-hat: rank-normalised split R-hat (Vehtari et al. 2021; arviz's estimator, vectorised in
  :mod:`.rank_diagnostics`) across independent chains (for emcee: independent ensembles,
  never the walkers of one ensemble).
* ESS: bulk and tail effective sample sizes, the same way (totals over chains; for emcee every
  walker is a chain: walkers of one ensemble are weakly dependent, so it is approximate).
* tau: integrated autocorrelation time (emcee's estimator, averaged over chains or walkers);
  trusted only when each chain is longer than ``TAU_RULE`` tau.
* converged (field ``reliable``): every convergence check passes; otherwise ``reasons``
  says which failed, in words. It answers "did the sampler converge", nothing more.
* calibration: "do the intervals contain the truth" (coverage against x_true of highest-
  density intervals, one-sided at a constraint bound, against nominal; :func:`calibration`
  says what a low value means). A separate question from convergence.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, field

import numpy as np

from .rank_diagnostics import bulk_ess, rank_rhat, tail_ess

RHAT_MAX = 1.01  #: rank-normalised split R-hat must stay below this
MIN_ESS = 400  #: bulk and tail ESS (total over chains) must reach this
TAU_RULE = 50  #: chain length must exceed TAU_RULE integrated autocorrelation times
MIN_CHAINS = 4  #: independent chains (emcee: ensembles) needed for a trusted R-hat
LEVELS = (0.5, 0.9, 0.95)  #: credible-interval levels reported


#: parameters per block of the rank diagnostics: their temporaries (ranks, sort orders, FFTs)
#: are a few times the block's draws, so blocks bound the memory (16 chains x 342 draws x
#: 12,288 unknowns in one block peaked at 7.2 GB)
DIAGNOSTIC_BLOCK = 1024


def _by_blocks(fun, chains: np.ndarray) -> np.ndarray:
    x = np.asarray(chains)
    d = x.shape[2]
    return np.concatenate([fun(x[:, :, j:j + DIAGNOSTIC_BLOCK])
                           for j in range(0, d, DIAGNOSTIC_BLOCK)]) if d else np.empty(0)


def rhat(chains: np.ndarray) -> np.ndarray:
    """Rank-normalised split R-hat per parameter; chains (n_chains, n_draws, d)."""
    return _by_blocks(rank_rhat, chains)


def ess(chains: np.ndarray, method: str = "bulk") -> np.ndarray:
    """Bulk or tail ESS per parameter (total over chains); chains (n_chains, n_draws, d)."""
    if method not in ("bulk", "tail"):
        raise ValueError(f"method: 'bulk' or 'tail', got {method!r}")
    return _by_blocks(bulk_ess if method == "bulk" else tail_ess, chains)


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


#: a one-sided interval at a bound is used when at most this factor wider than the shortest
ONE_SIDED_SLACK = 1.1
#: the interval kind every coverage uses (it can reach the constraint boundary)
INTERVAL_KIND = "highest-density (shortest), one-sided at a bound"


def credible_interval(samples: np.ndarray, level: float, lower=None,
                      upper=None) -> tuple[np.ndarray, np.ndarray]:
    """Highest-density credible interval per parameter: the shortest window holding ``level``
    of the samples (S, d). When that window starts at the smallest sample and a ``lower``
    bound (d,) is given (or ends at the largest with ``upper``), it is one-sided and reaches
    the bound: a truncated posterior piles its mass at the wall, and a truth on the wall
    (a black pixel, s0 = 0) lies outside every equal-tailed interval by construction.
    "About as short": within ``ONE_SIDED_SLACK`` of the shortest window's width (the shortest
    window of a finite sample starts a few draws above the wall by chance)."""
    if not 0 < level < 1:
        raise ValueError(f"level: must be in (0, 1), got {level}")
    X = np.sort(np.asarray(samples, float), axis=0)
    S = X.shape[0]
    k = min(S - 1, max(1, int(np.ceil(level * S)) - 1))
    widths = X[k:] - X[:S - k]
    start = np.argmin(widths, axis=0)
    cols = np.arange(X.shape[1])
    lo, hi = X[start, cols].copy(), X[start + k, cols].copy()
    width = hi - lo
    if lower is not None:  # one-sided [bound, q_level] when about as short as the HPD window
        lower = np.broadcast_to(np.asarray(lower, float), lo.shape)
        at = np.isfinite(lower) & (X[k] - lower <= ONE_SIDED_SLACK * width)
        lo[at], hi[at] = lower[at], X[k][at]
    if upper is not None:
        upper = np.broadcast_to(np.asarray(upper, float), hi.shape)
        at = np.isfinite(upper) & (upper - X[S - 1 - k] <= ONE_SIDED_SLACK * width)
        lo[at], hi[at] = X[S - 1 - k][at], upper[at]
    return lo, hi


def summaries(flat: np.ndarray, bounds, levels=LEVELS) -> dict:
    """Mean, std and highest-density interval bounds per unknown of draws ``flat`` (S, n):
    {"mean", "std", (level, "lower"), (level, "upper")}."""
    out = {"mean": flat.mean(0), "std": flat.std(0)}
    for lev in levels:
        out[(lev, "lower")], out[(lev, "upper")] = credible_interval(flat, lev, *bounds)
    return out


def bias_against(s: dict, ref: dict, level: float = 0.9) -> dict:
    """A posterior's :func:`summaries` ``s`` against a reference's ``ref``: medians over the
    unknowns with a positive reference width and std of |mean - mean_ref| / width_ref
    (``bias_mean``), |std / std_ref - 1| (``bias_std``), |width / width_ref - 1|
    (``bias_width``) and width / width_ref (``width_ratio_median``), widths of the ``level``
    intervals."""
    w = s[(level, "upper")] - s[(level, "lower")]
    wr, sr = ref[(level, "upper")] - ref[(level, "lower")], ref["std"]
    ok = (wr > 0) & (sr > 0)
    return {"bias_mean": float(np.median(np.abs(s["mean"] - ref["mean"])[ok] / wr[ok])),
            "bias_std": float(np.median(np.abs(s["std"] / sr - 1)[ok])),
            "bias_width": float(np.median(np.abs(w / wr - 1)[ok])),
            "width_ratio_median": float(np.median((w / wr)[ok]))}


def coverage(samples: np.ndarray, truth: np.ndarray, levels=LEVELS, lower=None,
             upper=None) -> dict:
    """Fraction of parameters whose true value lies in its :func:`credible_interval`."""
    out = {}
    for lev in levels:
        lo, hi = credible_interval(samples, lev, lower, upper)
        out[float(lev)] = float(np.mean((truth >= lo) & (truth <= hi)))
    return out


def calibration(cov: dict | None, n: int) -> dict:
    """Do the intervals contain the truth? Coverage per level against its nominal value with
    a 3-sigma binomial band over ``n`` unknowns (indicative: neighbouring pixels are not
    independent), a verdict and what a low value means."""
    if cov is None:
        return {"interval": INTERVAL_KIND, "checked": False, "calibrated": None,
                "meaning": "no truth known: coverage cannot be measured"}
    rows = {}
    for lev, frac in cov.items():
        band = 3.0 * np.sqrt(lev * (1 - lev) / max(n, 1))
        rows[float(lev)] = {"coverage": frac, "nominal": float(lev),
                            "low": bool(frac < lev - band), "band": float(band)}
    low = [lev for lev, r in rows.items() if r["low"]]
    if low:
        meaning = (f"coverage below nominal at level(s) {', '.join(f'{v:g}' for v in low)}: the "
                   "intervals miss the truth too often. With a converged sampler this means "
                   "the posterior itself is wrong for these data: the prior (Tikhonov weight, "
                   "flat Stokes set) or the noise model (sigma, the LTM's model error) does not "
                   "match how the data were made; it is not a sampler failure")
    else:
        meaning = "coverage within the binomial band of nominal at every level"
    return {"interval": INTERVAL_KIND, "checked": True, "calibrated": not low,
            "levels": rows, "meaning": meaning}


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
    #: the sampler converged (every R-hat / ESS / tau check passed); NOT that the intervals
    #: are right: that is :attr:`calibration`
    reliable: bool = True
    reasons: list = field(default_factory=list)  #: convergence checks that failed, in words
    #: facts about the run that are not failures (a time limit that cut the chains short: the
    #: checks above decide on the draws it returned)
    notes: list = field(default_factory=list)
    info: dict = field(default_factory=dict)
    calibration: dict = field(default_factory=dict)  #: :func:`calibration` of the coverage

    @property
    def converged(self) -> bool:
        return self.reliable

    @property
    def reason(self) -> str:
        text = "; ".join(self.reasons) if self.reasons else "all convergence checks passed"
        return f"{text} ({'; '.join(self.notes)})" if self.notes else text

    def calibrate(self, samples, truth, lower=None, upper=None) -> "Diagnostics":
        """Set coverage (highest-density intervals, one-sided at the bounds) and calibration."""
        if truth is not None:
            self.coverage = coverage(samples, np.asarray(truth, float), lower=lower, upper=upper)
        self.calibration = calibration(self.coverage, self.dim)
        return self

    def as_dict(self) -> dict:
        """JSON form: ``converged`` (+ ``reason``) and ``calibration`` are separate answers."""
        d = asdict(self)
        d.pop("reliable")
        d["converged"] = self.converged
        d["reason"] = self.reason
        d["coverage_90"] = None if self.coverage is None else self.coverage.get(0.9)
        d["calibration"] = self.calibration or calibration(self.coverage, self.dim)
        return d


def assess(sampler: str, rhat_chains: np.ndarray, seconds: float, *, tau: np.ndarray,
           chain_length: int, ess_chains: np.ndarray | None = None, acceptance: float = 1.0,
           acceptance_range: tuple | None = None, truth: np.ndarray | None = None,
           reasons: list | None = None, notes: list | None = None,
           rhat_max: float = RHAT_MAX, min_ess: float = MIN_ESS,
           tau_rule: float = TAU_RULE, info: dict | None = None,
           bounds: tuple | None = None, checked: dict | None = None) -> Diagnostics:
    """Run every check. ``rhat_chains`` (C, N, d) independent chains; ``ess_chains`` the
    array ESS is computed on (default the same); ``tau`` per parameter in steps of a chain
    of ``chain_length`` steps; ``reasons`` already known failures (kept first); ``notes``
    facts that are not failures (:attr:`Diagnostics.notes`); ``bounds``
    (lower, upper) per parameter make the intervals one-sided at a bound; ``checked``
    {"rhat_max", "ess_bulk_min"} already computed on these very chains (a sampler's own
    recheck) is used instead of computing them again."""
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
        if checked is not None and ess_chains is None:
            r_max, e_bulk = float(checked["rhat_max"]), float(checked["ess_bulk_min"])
        else:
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
    lower, upper = bounds if bounds is not None else (None, None)
    cov = None
    if truth is not None and N > 0:
        cov = coverage(rhat_chains.reshape(-1, d), np.asarray(truth, float), lower=lower,
                       upper=upper)
    return Diagnostics(sampler=sampler, dim=d, n_chains=C, n_draws=N, seconds=float(seconds),
                       acceptance=float(acceptance), tau=tau_max, n_over_tau=float(n_over),
                       rhat_max=r_max, ess_bulk_min=e_bulk, ess_tail_min=e_tail,
                       ess_per_second=e_bulk / seconds if seconds > 0 else float("nan"),
                       coverage=cov, reliable=not reasons, reasons=reasons,
                       notes=list(notes or []), info=dict(info or {}),
                       calibration=calibration(cov, d))
