"""The posterior of a periscopy capture's reconstruction: one colour channel's problem
(:func:`polnlos_opt.problem.capture.capture_problem`, its prior the regulariser at the rule's
weight) sampled by a Langevin sampler (:mod:`polnlos_opt.uq.langevin`, SK-ROCK by default),
judged by the same convergence checks as every ``polnlos uq`` run
(:func:`polnlos_opt.uq.diagnostics.assess`: rank-normalised split R-hat < 1.01 over 16
independent chains, bulk and tail ESS >= 400, chain length > 50 integrated autocorrelation
times), then the uncertainty map (posterior std per block) and the truth's coverage.

The likelihood's sigma is the problem's ``noise_sigma``: the residual std of the GCV-Tikhonov
fit, model error counted as noise (9-13 x the camera's own noise on the real photo).

**The unknown scale.** x is in the units that make ``A x`` the photo (camera units); the
truth is an image in [0, 1]. The truth is compared with the intervals after one of two
scales, both reported (:func:`truth_coverage`):

* ``photo``: s fitted by the forward model, y ~ s A t + B c (:func:`forward.fit.truth_fit`,
  the problem's ``x_true``; what ``polnlos uq --capture`` scores), independent of the draws;
* ``posterior_mean``: s = (t . m) / (t . t), the least-squares scale of the truth t onto the
  posterior mean m (the scale-free score's best scale, applied to the truth).

The truth enters only these scores: the weight, model and occluder were chosen before.
"""

from __future__ import annotations

import numpy as np

from ..outputs import pyplot, save_png

#: the coverage level of the map and the summary
LEVEL = 0.9
#: seconds of sampling per channel when the caller gives none
UQ_TIME_LIMIT = 300.0


def truth_coverage(lower, upper, mean, truth, photo_scale: float) -> dict:
    """The fraction of blocks whose scaled truth lies in [lower, upper] (all (n,)), for the
    two scales of the module docstring: {"photo": {...}, "posterior_mean": {...}}, each with
    ``scale``, ``coverage`` and ``inside`` ((n,) bool)."""
    lo, hi, m, t = (np.asarray(v, float).ravel() for v in (lower, upper, mean, truth))
    if not lo.shape == hi.shape == m.shape == t.shape:
        raise ValueError(f"truth_coverage: shapes {lo.shape}, {hi.shape}, {m.shape}, {t.shape} "
                         f"differ")
    tt = float(t @ t)
    scales = {"photo": float(photo_scale),
              "posterior_mean": float(t @ m) / tt if tt > 0 else float("nan")}
    out = {}
    for name, s in scales.items():
        inside = (s * t >= lo) & (s * t <= hi)
        out[name] = {"scale": s, "coverage": float(inside.mean()), "inside": inside}
    return out


def channel_posterior(problem, truth, *, sampler: str = "skrock", time_limit: float | None = None,
                      n_steps: int | None = None, n_chains: int | None = None, seed: int = 0,
                      progress: bool = False) -> dict:
    """Sample the posterior of one channel's ``problem`` (n unknowns) with ``sampler`` (a
    Langevin sampler) for at most ``time_limit`` s (default :data:`UQ_TIME_LIMIT`);
    ``truth`` (n,) in [0, 1]. Returns the diagnostics (``converged``, ``reason``,
    ``rhat_max``, ``ess_bulk_min``, ``ess_tail_min``, ``n_over_tau``, ...), ``mean``,
    ``std``, ``lower`` and ``upper`` ((n,), the 90% highest-density intervals, one-sided at a
    bound; x's units), and ``coverage`` (:func:`truth_coverage`)."""
    from ..uq import LANGEVIN_SAMPLERS, run_uq
    from ..uq.diagnostics import INTERVAL_KIND, credible_interval
    from ..uq.langevin_target import LangevinTarget
    from ..uq.posterior import likelihood_problem

    if sampler not in LANGEVIN_SAMPLERS:
        raise ValueError(f"sampler: one of {', '.join(LANGEVIN_SAMPLERS)} (a TV prior), got "
                         f"{sampler!r}")
    truth = np.asarray(truth, float).ravel()
    if truth.shape != (problem.n,):
        raise ValueError(f"truth: expected {problem.n} blocks, got {truth.shape}")
    sampled, likelihood = likelihood_problem(problem, None)
    target = LangevinTarget(sampled, None)
    budget = UQ_TIME_LIMIT if time_limit is None else float(time_limit)
    res = run_uq(target, sampler, n_samples=n_steps, n_chains=n_chains, seed=seed,
                 time_limit=budget, progress=progress)
    d = res.diagnostics
    out = {"sampler": sampler, "converged": d.converged, "reason": d.reason,
           "rhat_max": d.rhat_max, "ess_bulk_min": d.ess_bulk_min,
           "ess_tail_min": d.ess_tail_min, "tau": d.tau, "n_over_tau": d.n_over_tau,
           "n_chains": d.n_chains, "n_draws": d.n_draws, "seconds": d.seconds,
           "sigma": target.sigma, "sigma_source": target.sigma_source, "likelihood": likelihood,
           "interval": f"{int(100 * LEVEL)}% {INTERVAL_KIND}",
           "checks": "rank-normalised split R-hat < 1.01 over independent chains, bulk and tail "
                     "ESS >= 400, chain length > 50 tau (polnlos_opt/uq/diagnostics.py)"}
    flat = res.chains.flat
    if flat.shape[0] == 0:
        nan = np.full(problem.n, np.nan)
        out.update(mean=nan, std=nan, lower=nan, upper=nan, coverage=None)
        return out
    lo, hi = credible_interval(flat, LEVEL, *problem.constraint_set.entry_bounds(problem.n))
    mean = flat.mean(0)
    out.update(mean=mean, std=flat.std(0), lower=lo, upper=hi,
               coverage=truth_coverage(lo, hi, mean, truth, problem.meta["x_true_scale"]))
    return out


def posterior_fields(post: dict) -> dict:
    """The JSON part of :func:`channel_posterior`'s answer (no per-block arrays), with
    ``std_relative``: the mean posterior std over the posterior mean's mean."""
    arrays = ("mean", "std", "lower", "upper")
    out = {k: v for k, v in post.items() if k not in arrays + ("coverage",)}
    m = float(np.nanmean(post["mean"]))
    out["std_relative"] = float(np.nanmean(post["std"]) / m) if m > 0 else float("nan")
    out["coverage_90"] = None if post["coverage"] is None else {
        k: {"scale": v["scale"], "coverage": v["coverage"]} for k, v in post["coverage"].items()}
    return out


def plot_posteriors(path, truth: np.ndarray, posts: dict) -> None:
    """Per channel (``posts``: channel index -> :func:`channel_posterior`), a row: the truth
    after the photo scale, the posterior mean, the posterior std (the uncertainty map, same
    units), and where the truth lies inside its 90% interval; PNG at ``path`` (atomic)."""
    from forward.periscopy import CHANNELS

    plt = pyplot()

    shape = truth.shape[:2]
    fig, axes = plt.subplots(len(posts), 4, figsize=(10.5, 2.3 * len(posts)), squeeze=False)
    for i, (c, p) in enumerate(posts.items()):
        cov = p["coverage"] or {}
        photo = cov.get("photo", {"scale": np.nan, "coverage": np.nan,
                                  "inside": np.zeros(truth[:, :, c].size, bool)})
        top = float(np.nanmax(p["upper"])) if np.any(np.isfinite(p["upper"])) else 1.0
        panels = (("truth x photo scale", photo["scale"] * truth[:, :, c], "gray", top),
                  ("posterior mean", p["mean"], "gray", top),
                  ("posterior std", p["std"], "magma", None),
                  (f"truth inside 90% ({photo['coverage']:.2f})", photo["inside"], "RdYlGn", 1))
        for j, (title, img, cmap, vmax) in enumerate(panels):
            im = axes[i, j].imshow(np.nan_to_num(np.asarray(img, float)).reshape(shape),
                                   cmap=cmap, vmin=0, vmax=vmax, interpolation="nearest")
            axes[i, j].set_title(f"{CHANNELS[c]}: {title}", fontsize=8)
            axes[i, j].axis("off")
            if j == 2:
                fig.colorbar(im, ax=axes[i, j], fraction=0.046)
    fig.suptitle("posterior (camera units); converged: " + ", ".join(
        f"{CHANNELS[c]} {p['converged']}" for c, p in posts.items()), fontsize=8)
    fig.tight_layout()
    save_png(fig, path, dpi=100)


__all__ = ["LEVEL", "UQ_TIME_LIMIT", "channel_posterior", "plot_posteriors",
           "posterior_fields", "truth_coverage"]
