"""The reference posterior of a sampler scenario, and the samplers' verdict against it.

A sampler is judged like a solver: against a reference answer to the same question. The
question is the posterior the samplers sample (the problem's likelihood by
:func:`polnlos_opt.uq.posterior.likelihood_problem`, its Tikhonov prior, flat on the Stokes
set); the reference answer comes from an exact sampler run long (:func:`reference_posterior`:
cone-gibbs for polarised models, exact HMC for one unknown per pixel; a pilot measures its
ESS per draw, then it runs to ``REFERENCE_ESS``) and is checked like any run (R-hat, bulk and
tail ESS) with its own Monte Carlo error: per unknown sd / sqrt(bulk ESS) for the mean and
the spread of the 90% interval width between its chains for the widths.

Each sampler run is then judged (:func:`judge_draws`, in the worker, from the draws it
returned, never from its own diagnostics) by

* ``converged``: R-hat < 1.01 across its independent chains and bulk and tail ESS >= 400,
  recomputed from its draws;
* ``mean_error``: RMS over the unknowns of (its posterior mean - the reference's) / the
  reference's posterior std;
* ``width_error``: RMS over the unknowns of the relative error of its 90% highest-density
  interval widths against the reference's.

At a tier (:data:`SAMPLER_TIERS`, tolerances on both errors, as the optimisers' tiers are on
the gap) a run succeeds when it claims convergence (status ``optimal``), converged on the
recheck AND both errors are within the tolerance
(:func:`sampler_verdicts`); a tier tighter than ``VERIFY_FACTOR`` x the reference's own
Monte Carlo error is ``unverifiable``, as is every tier without a converged reference (too
big for an exact sampler, or a TV prior: said so). The fastest successful sampler wins the
scenario's sampler verdict (:mod:`.report.statistics`). Coverage of the truth stays apart: it
is a property of the scene and the model (a truth on the cone's boundary, model mismatch),
not of the sampler.
"""

from __future__ import annotations

import math
import time

import numpy as np

from .record import as_float

#: tolerance of each tier on mean_error (posterior stds) and width_error (relative): a
#: converged exact sampler at the minimum ESS of 400 sits near 0.05 on both
SAMPLER_TIERS = {"low": 0.3, "mid": 0.1, "high": 0.03}
#: a tier is verifiable when the reference's Monte Carlo error is at most tol / VERIFY_FACTOR
#: (mid: MC error <= 0.05, a reference of bulk ESS >= 400 in every unknown)
VERIFY_FACTOR = 2.0
#: bulk and tail ESS the reference aims at (with a 1.5 margin on the pilot's rate; MC error
#: about 0.035 std, so the mid tier is verifiable), within its budget: exact HMC on the
#: default benchmark's glossy-close intensity posterior (900 unknowns, 2,100-2,800 bounces
#: per iteration, 8 us each on an idle core) measured 5-7 worst ESS per CPU second at load 4
REFERENCE_ESS = 600
#: independent chains of the reference (its width error from their spread): 4 long chains
#: rather than 8 short ones, whose split R-hat stayed above 1.01 on glossy-close intensity
#: (8 x 135 draws: R-hat 1.018 at bulk ESS 434)
REFERENCE_CHAINS = 4
PILOT_DRAWS = 200  #: draws per chain of the pilot that measures the reference's ESS per draw
#: exact samplers scale as n^2 per iteration: above this many unknowns no reference is made
REFERENCE_MAX_N = 1000
#: the reference's budget in the benchmark, s (pilot included); it stops at REFERENCE_ESS
POSTERIOR_TIME_LIMIT = 90.0
#: the interval the widths are of
LEVEL = 0.9


def reference_sampler(problem) -> str | None:
    """The exact sampler of the reference, or None when there is none for this problem."""
    if problem.has_tv or problem.n > REFERENCE_MAX_N:
        return None
    return "cone-gibbs" if problem.n_components > 1 else "exact-hmc"


def no_reference_reason(problem) -> str:
    if problem.has_tv:
        return "no exact sampler for a TV prior: the samplers are judged on convergence only"
    return (f"too big for an exact sampler (n = {problem.n} > {REFERENCE_MAX_N}, O(n^2) per "
            f"iteration): the samplers are judged on convergence only")


def check_draws(chains, ess_chains=None) -> dict:
    """R-hat across ``chains`` (C, N, n) and bulk / tail ESS (on ``ess_chains`` when given:
    emcee's walkers), the convergence rule of :mod:`polnlos_opt.uq.diagnostics`."""
    from ..uq.diagnostics import MIN_CHAINS, MIN_ESS, RHAT_MAX, ess, rhat

    chains = None if chains is None else np.asarray(chains, float)
    few = chains is None or chains.ndim != 3 or chains.shape[0] < 2 or chains.shape[1] < 4
    if few or not np.all(np.isfinite(chains)):
        shape = "none" if chains is None else "x".join(map(str, chains.shape))
        return {"converged": False, "rhat_max": float("nan"), "ess_bulk_min": float("nan"),
                "ess_tail_min": float("nan"), "n_chains": 0 if chains is None else chains.shape[0],
                "reason": f"too few draws to check ({shape})" if few
                else "the draws contain NaN or Inf"}
    src = chains if ess_chains is None else np.asarray(ess_chains, float)
    r = float(np.nanmax(rhat(chains)))
    eb, et = float(np.nanmin(ess(src, "bulk"))), float(np.nanmin(ess(src, "tail")))
    why = []
    if chains.shape[0] < MIN_CHAINS:
        why.append(f"only {chains.shape[0]} chains (R-hat needs >= {MIN_CHAINS})")
    if not r < RHAT_MAX:
        why.append(f"R-hat {r:.4f} >= {RHAT_MAX}")
    if not (eb >= MIN_ESS and et >= MIN_ESS):
        why.append(f"ESS bulk {eb:.0f} / tail {et:.0f} below {MIN_ESS}")
    return {"converged": not why, "rhat_max": r, "ess_bulk_min": eb, "ess_tail_min": et,
            "n_chains": int(chains.shape[0]),
            "reason": "; ".join(why) or "R-hat and ESS pass on the returned draws"}


def summary_arrays(flat: np.ndarray, bounds) -> dict:
    """Posterior mean, std and the 90% highest-density interval (one-sided at a bound) of
    draws (S, n)."""
    from ..uq.diagnostics import credible_interval

    lo, hi = credible_interval(flat, LEVEL, *bounds)
    return {"mean": flat.mean(axis=0), "std": flat.std(axis=0), "lower_90": lo, "upper_90": hi}


def errors_against(summary: dict, ref: dict, I_max: float) -> dict:
    """mean_error and width_error (module docstring) of ``summary`` against the reference's
    arrays, with their maxima over the unknowns."""
    tiny = 1e-12 * I_max
    z = (summary["mean"] - ref["mean"]) / np.maximum(ref["std"], tiny)
    w_ref = np.maximum(ref["upper_90"] - ref["lower_90"], tiny)
    dw = (summary["upper_90"] - summary["lower_90"] - w_ref) / w_ref
    return {"mean_error": float(np.sqrt(np.mean(z * z))), "width_error": float(np.sqrt(np.mean(dw * dw))),
            "mean_error_max": float(np.max(np.abs(z))), "width_error_max": float(np.max(np.abs(dw)))}


def reference_posterior(problem, *, time_limit: float, seed: int = 0,
                        target_ess: float = REFERENCE_ESS) -> tuple[dict, dict]:
    """(summary, arrays) of the reference posterior of ``problem`` (module docstring).
    ``summary``: status ("converged", "not converged" or "none"), reason, sampler,
    likelihood, chains, draws, R-hat, ESS, the Monte Carlo errors ``mc_error_mean`` (RMS
    over unknowns, posterior stds) and ``mc_error_width`` (RMS relative) and their max
    ``mc_error``, seconds. ``arrays``: mean, std, lower_90, upper_90 (n,) ({} without one)."""
    from ..uq.posterior import build_posterior, likelihood_problem

    t0 = time.perf_counter()
    sampler = reference_sampler(problem)
    base = {"sampler": sampler or "", "n": int(problem.n), "target_ess": float(target_ess)}
    if sampler is None:
        return {**base, "status": "none", "reason": no_reference_reason(problem),
                "seconds": 0.0}, {}
    sampled, likelihood = likelihood_problem(problem)
    post = build_posterior(sampled)
    if sampler == "cone-gibbs":
        from ..uq.cone_gibbs import ConeGibbs

        kernel = ConeGibbs(post)
    else:
        from ..uq.exact_hmc import ExactHMC

        kernel = ExactHMC(post.target)
    deadline = t0 + time_limit
    x0 = post.initial_points(np.random.default_rng([seed, 1]), REFERENCE_CHAINS)
    pilot = kernel.sample(PILOT_DRAWS, n_chains=REFERENCE_CHAINS, seed=seed, x0=x0,
                          time_limit=max(1.0, 0.25 * time_limit))
    iters = pilot.chains.shape[1] + pilot.info.get("warmup", 0)
    per_draw = pilot.seconds / max(iters * REFERENCE_CHAINS, 1)
    pc = check_draws(pilot.chains)
    ess_per_draw = min(pc["ess_bulk_min"], pc["ess_tail_min"]) / max(pilot.chains.size
                                                                      / problem.n, 1)
    if not (ess_per_draw > 0):
        ess_per_draw = 1.0 / 50
    total = 1.5 * target_ess / min(ess_per_draw, 1.0)  # draws over all chains, with a margin
    draws = int(min(max(total / REFERENCE_CHAINS, 2 * PILOT_DRAWS),
                    max((deadline - time.perf_counter()) / max(per_draw, 1e-9) / REFERENCE_CHAINS,
                        PILOT_DRAWS)))
    # the main run goes on from where the pilot's chains are (past their warmup), and the
    # pilot's draws are kept: each chain is the pilot's draws and then the main run's
    start = pilot.chains[:, -1] if pilot.chains.shape[1] else x0
    draws = max(draws - pilot.chains.shape[1], PILOT_DRAWS // 2)
    cs = kernel.sample(draws, n_chains=REFERENCE_CHAINS, seed=seed + 1, x0=start, warmup=10,
                       time_limit=max(1.0, deadline - time.perf_counter()))
    chains = np.concatenate([pilot.chains, cs.chains], axis=1)
    check = check_draws(chains)
    extended, sampling = 0, cs.seconds + pilot.seconds
    while not check["converged"] and chains.shape[1] and deadline - time.perf_counter() > 2.0:
        # the pilot's ESS rate was optimistic: the chains go on from where they are, each
        # extension half the draws so far, while the budget lasts (the checks decide again)
        more = kernel.sample(max(chains.shape[1] // 2, PILOT_DRAWS // 2),
                             n_chains=REFERENCE_CHAINS, seed=seed + 2 + extended,
                             x0=chains[:, -1], warmup=0,
                             time_limit=max(1.0, deadline - time.perf_counter()))
        if not more.chains.shape[1]:
            break
        chains = np.concatenate([chains, more.chains], axis=1)
        check = check_draws(chains)
        extended, sampling = extended + 1, sampling + more.seconds
    bounds = problem.constraint_set.entry_bounds(problem.n)
    arrays = summary_arrays(chains.reshape(-1, problem.n), bounds) if chains.shape[1] else {}
    summary = {**base, **check, "likelihood": likelihood, "chains": int(chains.shape[0]),
               "draws": int(chains.shape[1]),
               "sampling_seconds": float(sampling),
               "pilot_seconds": float(pilot.seconds), "extensions": extended,
               "escapes": int(cs.info.get("escapes", 0)), "stuck": int(cs.info.get("stuck", 0))}
    if not arrays or not check["converged"]:
        summary.update(status="not converged", mc_error_mean=float("nan"),
                       mc_error_width=float("nan"), mc_error=float("nan"),
                       seconds=time.perf_counter() - t0,
                       reason=f"the reference did not converge: {check['reason']}")
        return summary, arrays
    from ..uq.diagnostics import credible_interval, ess

    e_bulk = ess(chains, "bulk")
    mc_mean = float(np.sqrt(np.mean(1.0 / np.maximum(e_bulk, 1.0))))
    widths = np.stack([np.subtract(*credible_interval(ch, LEVEL, *bounds)[::-1]) for ch in chains])
    w_ref = np.maximum(arrays["upper_90"] - arrays["lower_90"], 1e-12 * problem.I_max)
    mc_width = float(np.sqrt(np.mean((widths.std(axis=0, ddof=1)
                                      / math.sqrt(chains.shape[0]) / w_ref) ** 2)))
    summary.update(status="converged", mc_error_mean=mc_mean, mc_error_width=mc_width,
                   mc_error=max(mc_mean, mc_width), seconds=time.perf_counter() - t0,
                   reason=f"{sampler}: {check['reason']}")
    return summary, arrays


def judge_draws(problem, chains, ess_chains=None, reference: dict | None = None) -> dict:
    """A sampler run's independent check from its draws (module docstring): converged (and
    the R-hat / ESS behind it), coverage of the truth, and the errors against the
    ``reference`` arrays when given."""
    from ..uq.diagnostics import calibration, coverage

    out = check_draws(chains, ess_chains)
    if chains is None or np.asarray(chains).ndim != 3 or not np.asarray(chains).shape[1] \
            or not np.all(np.isfinite(chains)):
        return out
    flat = np.asarray(chains, float).reshape(-1, problem.n)
    bounds = problem.constraint_set.entry_bounds(problem.n)
    summary = summary_arrays(flat, bounds)
    if problem.x_true is not None:
        cov = coverage(flat, problem.x_true, lower=bounds[0], upper=bounds[1])
        out["coverage_90"] = cov.get(0.9)
        out["calibrated"] = calibration(cov, problem.n)["calibrated"]
    if reference:
        out.update(errors_against(summary, reference, problem.I_max))
    return out


def sampler_verdicts(status: str, converged, mean_error, width_error, reference_status,
                     reference_mc_error) -> dict:
    """Tier -> "success" / "failed" / "unverifiable" / "n/a" of a sampler run: success =
    it claims convergence (status optimal) AND converged on the harness's recheck AND mean
    and width errors within the tier's tolerance (the optimisers' rule: claim and check); a
    tier tighter than VERIFY_FACTOR x the reference's MC error, or no converged reference,
    is unverifiable (a run that did not converge fails whatever the reference)."""
    if status == "unsupported":
        return {t: "n/a" for t in SAMPLER_TIERS}
    out = {}
    ok_ref = reference_status == "converged" and math.isfinite(as_float(reference_mc_error))
    for tier, tol in SAMPLER_TIERS.items():
        if not converged or status != "optimal":
            out[tier] = "failed"
        elif not ok_ref or VERIFY_FACTOR * reference_mc_error > tol:
            out[tier] = "unverifiable"
        else:
            out[tier] = ("success" if math.isfinite(as_float(mean_error) + as_float(width_error))
                         and mean_error <= tol and width_error <= tol else "failed")
    return out


def save_reference(path, arrays: dict):
    """The reference arrays (mean, std, lower_90, upper_90) as ``path`` (.npz, atomic)."""
    from ..outputs import save_arrays

    return save_arrays(path, {k: np.asarray(v, float) for k, v in arrays.items()})


def load_reference_arrays(path) -> dict | None:
    """The arrays :func:`save_reference` wrote, or None (no path, or no file)."""
    from pathlib import Path

    if not path or not Path(path).exists():
        return None
    with np.load(path, allow_pickle=False) as z:
        return {k: np.asarray(z[k], float) for k in ("mean", "std", "lower_90", "upper_90")}


def is_sampler(r) -> bool:
    """A run (:class:`.grid.RunSpec`) of a sampler backend: judged against the reference
    posterior."""
    from ..backends import SAMPLER_BACKENDS

    return r.backend.name in SAMPLER_BACKENDS


def posterior_path(out, post) -> str | None:
    """The reference posterior's arrays of a converged reference, else None."""
    if post is None or post.status != "converged":
        return None
    from pathlib import Path

    path = Path(out) / "cache" / "posteriors" / f"{post.problem_key}.npz"
    return str(path) if path.exists() else None


def posterior_record(task: dict, res: dict):
    """The posteriors.csv row of a posterior task's outcome (``failed`` when the worker
    died or was killed: computed again by the next sweep)."""
    from .record import PosteriorRecord

    p = res.get("posterior") or {}
    return PosteriorRecord(
        problem_key=task["id"], scenario=task["scenario"], status=p.get("status", "failed"),
        reason=p.get("reason") or res.get("message", ""), sampler=p.get("sampler", ""),
        n=p.get("n"), chains=p.get("chains"), draws=p.get("draws"), rhat_max=p.get("rhat_max"),
        ess_bulk_min=p.get("ess_bulk_min"), ess_tail_min=p.get("ess_tail_min"),
        mc_error_mean=p.get("mc_error_mean"), mc_error_width=p.get("mc_error_width"),
        mc_error=p.get("mc_error"), seconds=p.get("seconds", res.get("seconds")),
        likelihood=p.get("likelihood", ""), finished_at=time.strftime("%Y-%m-%dT%H:%M:%S"))


__all__ = ["PILOT_DRAWS", "POSTERIOR_TIME_LIMIT", "REFERENCE_CHAINS", "REFERENCE_ESS", "REFERENCE_MAX_N", "SAMPLER_TIERS",
           "VERIFY_FACTOR", "check_draws", "errors_against", "is_sampler", "judge_draws",
           "load_reference_arrays", "posterior_path", "posterior_record",
           "reference_posterior", "reference_sampler", "sampler_verdicts", "save_reference",
           "summary_arrays"]
