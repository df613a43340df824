"""Richardson-Romberg extrapolation of an unadjusted Langevin sampler's summaries over the
Moreau-Yosida width: the MY bias removed to first order, at 1.5 x the cost of one run.

An unadjusted sampler of pi_lam (:mod:`.langevin_target`) reports summaries S(w) (posterior
mean, std, interval bounds per unknown) carrying the MY bias, which near the Stokes cone's
wall is to first order linear in the MY width w = sqrt(lam) / I_max: pi_lam leaks a layer of
thickness ~ sqrt(lam) through the wall (measured on the tiny scene's linear model,
results/uq/bias_tiny.md). Two runs at w and c w combine as

    S_RR = (c S(w) - S(c w)) / (c - 1)        (c = ``COARSE_FACTOR`` = 2: 2 S(w) - S(2 w)),

which cancels the linear term (Richardson extrapolation; for the step size of ULA: Durmus,
Simsekli, Moulines, Badeau & Richard 2016, "Stochastic gradient Richardson-Romberg Markov
chain Monte Carlo"). The coarse run costs about 1 / c of the fine one (SK-ROCK's stages scale
like 1 / w). The two runs are synchronously coupled, so that the combination does not
multiply the Monte Carlo error by sqrt(c^2 + 1): the same seed gives the same dispersed starts
and the same Gaussian increments per step (every Langevin step draws one normal vector
whatever its stages), and the coarse run takes the fine run's step size (MYULA's default
step is 1 / L, L set by the MY width), warm-up, steps and thinning; the
posterior is strongly log-concave, so the coupled chains contract onto each other and the
difference S(w) - S(c w) has a small variance.

What comes out are summaries, not draws (a signed combination of two distributions is not a
distribution): :class:`Extrapolated` holds the mean, std and the bounds of the credible
intervals at :data:`~.diagnostics.LEVELS`, clipped to the unknowns' bounds; coverage of a known
truth is judged on these intervals. Converged only when both runs are.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .diagnostics import LEVELS, calibration, summaries

COARSE_FACTOR = 2.0  #: the second run's MY width is this times the first's


def combine(fine: dict, coarse: dict, factor: float, bounds) -> dict:
    """(factor S_fine - S_coarse) / (factor - 1) per summary, then kept admissible: means and
    interval bounds clipped to the unknowns' ``bounds`` (lower, upper arrays or None), stds
    at >= 0, an interval whose bounds crossed collapsed to their midpoint."""
    if not factor > 1:
        raise ValueError(f"factor: must be > 1, got {factor}")
    lower, upper = bounds
    lo_b = -np.inf if lower is None else np.asarray(lower, float)
    hi_b = np.inf if upper is None else np.asarray(upper, float)
    out = {k: (factor * fine[k] - coarse[k]) / (factor - 1) for k in fine}
    out["mean"] = np.clip(out["mean"], lo_b, hi_b)
    out["std"] = np.maximum(out["std"], 0.0)
    for lev in {k[0] for k in out if isinstance(k, tuple)}:
        lo = np.clip(out[(lev, "lower")], lo_b, hi_b)
        hi = np.clip(out[(lev, "upper")], lo_b, hi_b)
        mid = 0.5 * (lo + hi)
        crossed = lo > hi
        lo[crossed], hi[crossed] = mid[crossed], mid[crossed]
        out[(lev, "lower")], out[(lev, "upper")] = lo, hi
    return out


@dataclass
class Extrapolated:
    """Richardson-Romberg summaries of two coupled runs (module docstring)."""

    mean: np.ndarray  #: (n,) posterior mean
    std: np.ndarray  #: (n,) posterior std
    intervals: dict  #: {level: (lower (n,), upper (n,))}
    widths: tuple  #: (fine, coarse) MY widths, units of I_max
    runs: tuple  #: (fine, coarse) UQRun
    seconds: float  #: both runs' sampling time
    coverage: dict | None = None  #: {level: fraction of the truth inside}
    info: dict = field(default_factory=dict)

    @property
    def converged(self) -> bool:
        return all(r.diagnostics.converged for r in self.runs)

    @property
    def reason(self) -> str:
        parts = [f"MY width {w:g}: {r.diagnostics.reason}" for w, r in zip(self.widths,
                                                                             self.runs)]
        return "; ".join(parts)

    def calibration(self) -> dict:
        return calibration(self.coverage, self.mean.shape[0])


def extrapolated_run(problem, sampler: str = "skrock", *, my_width: float | None = None,
                     factor: float = COARSE_FACTOR, sigma: float | None = None,
                     weak_prior_std=None, n_chains: int | None = None, seed: int = 0,
                     time_limit: float = 300.0, n_steps: int | None = None,
                     progress: bool = False, gram=None) -> Extrapolated:
    """Run ``sampler`` (skrock or myula) at MY widths w and ``factor`` w, coupled, and
    extrapolate (module docstring). The fine run (width w: ``my_width``, default
    :data:`~.langevin_target.MY_WIDTH`) takes its pilot's projection and at most
    ``factor / (factor + 1)`` of ``time_limit`` for SK-ROCK (it costs about ``factor`` x the
    coarse one), half for MYULA (same step, same cost); the coarse run repeats its steps and
    thinning in what is left. One Gram
    eigendecomposition serves both."""
    from . import UQRun
    from .langevin import DEFAULT_CHAINS, diagnose, sample
    from .langevin_target import MY_WIDTH, LangevinTarget
    from .posterior import WEAK_PRIOR_STD

    if sampler not in ("skrock", "myula"):
        raise ValueError(f"sampler: the extrapolation is for the unadjusted samplers skrock "
                         f"and myula, got {sampler!r}")
    w = MY_WIDTH if my_width is None else float(my_width)
    if not w > 0:
        raise ValueError(f"my_width: must be > 0, got {my_width}")
    wps = WEAK_PRIOR_STD if weak_prior_std is None else weak_prior_std
    C = n_chains or DEFAULT_CHAINS
    t0 = time.perf_counter()
    fine_t = LangevinTarget(problem, sigma, weak_prior_std=wps, my_width=w, gram=gram)
    coarse_t = LangevinTarget(problem, sigma, weak_prior_std=wps, my_width=factor * w,
                              gram=(fine_t.V, fine_t.s * fine_t.sigma ** 2))
    # SK-ROCK's coarse run has about 1 / factor of the stages; MYULA's the same step and cost
    fine_budget = (factor / (factor + 1) if sampler == "skrock" else 0.5) * time_limit
    cs_f = sample(fine_t, sampler, n_chains=C, seed=seed, time_limit=fine_budget,
                  n_steps=n_steps, progress=progress)
    fine = UQRun(fine_t, cs_f, diagnose(cs_f, fine_t, problem.x_true, fine_budget))
    runs = [fine]
    if cs_f.chains.shape[1] > 0:
        left = max(time_limit - (time.perf_counter() - t0), 0.05 * time_limit)
        steps = int(cs_f.info["steps_kept"])
        cs_c = sample(coarse_t, sampler, n_chains=C, seed=seed, time_limit=left,
                      n_steps=steps, thin=int(cs_f.info["thin"]), step=cs_f.info["step"],
                      warmup=cs_f.info["warmup"], progress=progress)
        runs.append(UQRun(coarse_t, cs_c, diagnose(cs_c, coarse_t, problem.x_true, left)))
    seconds = time.perf_counter() - t0
    bounds = problem.constraint_set.entry_bounds(problem.n)
    n = problem.n
    if len(runs) < 2 or runs[1].chains.chains.shape[1] == 0:
        nan = np.full(n, np.nan)
        return Extrapolated(mean=nan, std=nan, intervals={lv: (nan, nan) for lv in LEVELS},
                            widths=(w, factor * w), runs=tuple(runs), seconds=seconds,
                            info={"combined": False})
    s_f = summaries(runs[0].chains.flat, bounds)
    s_c = summaries(runs[1].chains.flat, bounds)
    rr = combine(s_f, s_c, factor, bounds)
    intervals = {lv: (rr[(lv, "lower")], rr[(lv, "upper")]) for lv in LEVELS}
    cov = None
    if problem.x_true is not None:
        x = np.asarray(problem.x_true, float)
        cov = {float(lv): float(np.mean((x >= lo) & (x <= hi)))
               for lv, (lo, hi) in intervals.items()}
    return Extrapolated(mean=rr["mean"], std=rr["std"], intervals=intervals,
                        widths=(w, factor * w), runs=tuple(runs), seconds=seconds,
                        coverage=cov, info={"combined": True, "factor": factor,
                                            "steps": int(cs_f.info["steps_kept"]),
                                            "thin": int(cs_f.info["thin"])})
