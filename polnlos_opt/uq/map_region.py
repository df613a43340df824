"""MAP-based approximate credible regions (Pereyra, "Maximum-a-posteriori estimation with
Bayesian confidence regions", SIAM J. Imaging Sci. 2017): seconds instead of a sampler's
minutes, approximate and conservative by construction.

Posterior (the samplers' own, :mod:`.langevin_target`): pi(x) ∝ exp(-U(x)) 1_K(x) with

    U(x) = f_post(x) / (2 sigma^2),   f_post(x) = ||A x - y||^2 + x^T diag(sigma^2 prior) x
                                                  + tv_weight TV(x),

``prior`` = :func:`~.posterior.prior_precision` (the Tikhonov precision lam d^2 / sigma^2
and the weak prior on the components it leaves free), sigma from
:func:`~.langevin_target.posterior_sigma`. f_post is the problem's one objective
(:meth:`Problem.objective`) of :func:`posterior_problem`, the same problem with its Tikhonov
diagonal carrying that prior, so the MAP is that problem's minimiser and U is evaluated by
nothing but ``Problem.objective``.

Region. For a log-concave pi on R^n and alpha in (4 exp(-n/3), 1), Pereyra's Theorem 3.1
bounds the highest-posterior-density region's threshold, U(x) <= gamma_alpha, by

    gamma~_alpha = U(x_MAP) + n tau_alpha + n,   tau_alpha = sqrt(16 log(3 / alpha) / n),

with gamma~_alpha >= gamma_alpha: C~_alpha = {x in K : U(x) <= gamma~_alpha} contains the exact
HPD region and so carries at least 1 - alpha of the posterior mass. The MAP comes from admm
and is **certified** on the full objective (:func:`~polnlos_opt.problem.certificate.certify`,
:func:`~polnlos_opt.problem.certificate.polish`; never the solver's own claim): with the
certified bound U(x^) - U* <= eps (required <= ``GAP_SHARE`` n), the region built on U(x^) is
a superset of the one built on U*, so the inexact MAP only makes it more conservative.

Local credible intervals (Pereyra's Section 4.2), per pixel or per b x b superpixel: the s0
range on a line through x^ that stays in C~_alpha (:mod:`.local_intervals`). Each run checks a
few endpoints against ``Problem.objective`` itself (``info["endpoint_check"]``).

What the intervals are: the region is approximate and conservative by construction (its
posterior mass is at least 1 - alpha, and far more in high dimension: its margin n (1 + tau)
against the Gaussian's exact chi2_n(1 - alpha) / 2 ~ n / 2). Its local intervals are slices
of that one joint region with every other pixel held at the MAP, not the marginal intervals a
converged sampler gives: per pixel they grow like sqrt(n) conditional standard deviations
(on glossy-close, 2,700 unknowns, every per-pixel interval is all of [0, I_max]), while a
superpixel's slice can be narrower than the sampler's interval of the superpixel's mean.
Measured against converged samplers: results/uq/map_region.md
(``experiments/map_region.py``).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from ..problem import Problem
from .diagnostics import LEVELS, calibration
from .langevin_target import posterior_sigma
from .local_intervals import (LocalIntervals, superpixel_labels, tau_alpha, threshold,
                              validity_floor)
from .posterior import prior_precision
from .posterior import WEAK_PRIOR_STD

METHOD = "map-region"
#: how every output of this method is labelled
LABEL = "approximate (MAP-based, Pereyra 2017), conservative by construction"
#: the kind of interval its coverage is measured on
INTERVAL_KIND = ("local credible interval of s0 in the MAP-based HPD region (Pereyra 2017), "
                 "per pixel or superpixel, the other pixels at the MAP")
#: the certified U(x^) - U* may be at most this share of n (the threshold's margin is
#: n (1 + tau_alpha) > n): the region then moves by less than 0.1% of its margin
GAP_SHARE = 1e-3
#: certified relative gaps the MAP solve aims for (Tikhonov: admm + polish; TV: admm, whose
#: last decades cost minutes, results/tv/README.md)
MAP_TARGET, TV_MAP_TARGET = 1e-10, 1e-7
ENDPOINT_CHECKS = 8  #: endpoints per level re-evaluated with Problem.objective
#: relative disagreement (of the margin) the endpoint check allows (rounding of U ~ m / 2)
ENDPOINT_TOL = 1e-6
FEASIBLE_TOL = 1e-12  #: violation (relative to I_max) an end point may show: rounding only
CLARABEL_MAX_N = 6000  #: Clarabel is tried (when admm's answer is not certified) up to here


def posterior_problem(problem: Problem, sigma: float,
                      weak_prior_std: float | None = WEAK_PRIOR_STD) -> Problem:
    """The problem whose objective is 2 sigma^2 U: ``problem`` with lam d'^2 = sigma^2 prior
    (lam kept when > 0) so that its Tikhonov term is the posterior's whole Gaussian prior."""
    prior = prior_precision(problem, sigma, weak_prior_std)
    pen = sigma ** 2 * prior
    lam = problem.lam if problem.lam > 0 else float(np.max(pen, initial=0.0)) or 1.0
    meta = dict(problem.meta or {})
    meta["posterior_of"] = {"sigma": float(sigma), "weak_prior_std": weak_prior_std}
    return dataclasses.replace(problem, lam=lam, tikhonov_diag=np.sqrt(pen / lam), meta=meta,
                               a_norm_given=problem.a_norm)


def neg_log_posterior(post: Problem, sigma: float, x) -> float:
    """U(x) = f_post(x) / (2 sigma^2) (+ a constant) for x in K (``post`` from
    :func:`posterior_problem`)."""
    return post.objective(x) / (2.0 * sigma ** 2)


def certified_map(post: Problem, sigma: float, *, time_limit: float = 120.0, x0=None) -> dict:
    """The MAP of U with its certificate: admm (exact projection) to ``MAP_TARGET`` and the
    reduced-Newton polish (Tikhonov) or admm's TV dual (TV); when that is not certified and
    n <= ``CLARABEL_MAX_N``, Clarabel as well (its TV dual certifies where admm's
    first-order one does not), and the better-certified answer is kept. Returns {x,
    certificate, u_gap_bound (U units), certified, source, backend_status, seconds,
    candidates}; ``certified`` comes from the certificate alone."""
    from ..problem.certificate import certify, polish
    from ..solvers import SolverOptions, run

    t0 = time.perf_counter()
    target = TV_MAP_TARGET if post.has_tv else MAP_TARGET
    candidates = []

    def add(source, res):
        if not np.all(np.isfinite(res.x)):
            candidates.append({"source": source, "backend_status": res.status, "x": None,
                               "u_gap": float("inf"), "message": res.message})
            return
        x = post.project(res.x)
        if post.has_tv:
            cert = certify(post, x, tv_dual=res.info.get("tv_dual"))
        else:
            x, cert = polish(post, x, target=target / 10)
            source += "+polish"
        u_gap = (cert.objective - cert.bound) / (2.0 * sigma ** 2)
        candidates.append({"source": source, "backend_status": res.status, "x": x,
                           "cert": cert, "message": res.message,
                           "u_gap": float(u_gap) if np.isfinite(u_gap) else float("inf")})

    def ok(c):
        return bool(c["x"] is not None and c["u_gap"] <= GAP_SHARE * post.n
                    and c["cert"].max_violation <= FEASIBLE_TOL)

    extra = {"eps_abs": 0.0, "eps_rel": 0.0}
    if x0 is not None:
        extra["x0"] = np.asarray(x0, float)
    add("admm", run(post, "admm", SolverOptions(tol=target, max_iter=1_000_000,
                                                time_limit=time_limit, trace=False, extra=extra)))
    left = time_limit - (time.perf_counter() - t0)
    if not ok(candidates[-1]) and post.n <= CLARABEL_MAX_N and left > 1.0:
        add("clarabel", run(post, "clarabel", SolverOptions(tol=1e-10, time_limit=left,
                                                            trace=False)))
    best = min(candidates, key=lambda c: c["u_gap"])
    return {"x": best["x"], "certificate": best["cert"].as_dict() if "cert" in best else None,
            "u_gap_bound": best["u_gap"], "certified": ok(best), "source": best["source"],
            "backend_status": best["backend_status"], "backend_message": best["message"],
            "seconds": time.perf_counter() - t0,
            "candidates": [{"source": c["source"], "backend_status": c["backend_status"],
                            "u_gap_bound": c["u_gap"]} for c in candidates]}


@dataclass
class MapRegion:
    """A MAP-based region and its local intervals of s0 (pixels' order; superpixels' values
    repeated over their pixels). ``status``: "certified" (the MAP's certificate holds and the
    intervals are computed) or "failed" with ``reason``."""

    status: str
    reason: str
    x_map: np.ndarray | None
    sigma: float
    sigma_source: str
    n: int
    superpixel: int
    levels: dict = field(default_factory=dict)  #: level -> {"lower", "upper", threshold parts}
    #: level -> fraction of pixels whose true s0 (superpixels: their superpixel's mean true
    #: s0) lies inside the interval
    coverage: dict | None = None
    #: the values coverage is judged on (n_pixels,): true s0, or its superpixel's mean
    truth_s0: np.ndarray | None = None
    map_solve: dict = field(default_factory=dict)
    seconds: float = 0.0  #: MAP solve + intervals, s
    info: dict = field(default_factory=dict)
    problem: Problem | None = field(default=None, repr=False)  #: the problem it is of

    @property
    def certified(self) -> bool:
        return self.status == "certified"

    def bounds(self, level: float = 0.9) -> tuple[np.ndarray, np.ndarray]:
        row = self.levels[float(level)]
        return row["lower"], row["upper"]

    def summary(self) -> dict:
        """JSON form (no arrays): method label, certificate, thresholds, widths, coverage."""
        widths = {}
        for lev, row in self.levels.items():
            w = row["upper"] - row["lower"]
            widths[lev] = {"median": float(np.nanmedian(w)) if np.any(np.isfinite(w)) else None,
                           "max": float(np.nanmax(w)) if np.any(np.isfinite(w)) else None}
        cert = self.map_solve.get("certificate") or {}
        cal = calibration(self.coverage, self.info.get("n_pixels", 1)) if self.coverage \
            else calibration(None, 0)
        cal["interval"] = INTERVAL_KIND
        if cal.get("checked"):
            cal["meaning"] = ("conservative by construction: coverage at or above nominal is "
                              "expected; " + cal["meaning"])
        return {"method": LABEL, "status": self.status, "reason": self.reason,
                "certified": self.certified, "unknowns": self.n, "superpixel": self.superpixel,
                "sigma": self.sigma, "sigma_source": self.sigma_source,
                "seconds": self.seconds, "map_seconds": self.map_solve.get("seconds"),
                "map_source": self.map_solve.get("source"),
                "map_backend_status": self.map_solve.get("backend_status"),
                "certified_gap": cert.get("certified_gap"),
                "u_gap_bound": self.map_solve.get("u_gap_bound"),
                "thresholds": {lev: {k: v for k, v in row.items()
                                     if k not in ("lower", "upper")}
                               for lev, row in self.levels.items()},
                "widths": widths, "coverage": self.coverage,
                "coverage_90": None if not self.coverage else self.coverage.get(0.9),
                "calibration": cal, "info": self.info}


def map_region(problem: Problem, sigma: float | None = None, *,
               weak_prior_std: float | None = WEAK_PRIOR_STD, levels=LEVELS,
               superpixel: int = 1, time_limit: float = 120.0, x0=None) -> MapRegion:
    """The MAP-based region of ``problem``'s posterior at every level of ``levels`` and the
    local intervals of s0 (module docstring). ``time_limit`` caps the MAP solve, s."""
    t0 = time.perf_counter()
    sigma, source = posterior_sigma(problem, sigma)
    labels = superpixel_labels(problem, superpixel)
    levels = tuple(float(v) for v in levels)
    for lev in levels:  # refuse a level outside the bound's validity before any work
        tau_alpha(1.0 - lev, problem.n)
    if not time_limit > 0:
        raise ValueError(f"time_limit: must be > 0, got {time_limit}")
    post = posterior_problem(problem, sigma, weak_prior_std)
    sol = certified_map(post, sigma, time_limit=time_limit, x0=x0)
    out = MapRegion(status="failed", reason="", x_map=sol["x"], sigma=sigma,
                    sigma_source=source, n=problem.n, superpixel=int(superpixel),
                    problem=problem,
                    map_solve={k: v for k, v in sol.items() if k != "x"},
                    info={"n_pixels": problem.n_pixels, "n_superpixels": int(labels.max()) + 1,
                          "weak_prior_std": weak_prior_std, "prior": "tikhonov + tv"
                          if problem.has_tv else "tikhonov", "label": LABEL})
    if not sol["certified"]:
        gap = sol["u_gap_bound"]
        out.reason = (f"the MAP is not certified: {sol['source']} ended '{sol['backend_status']}'"
                      f" and the certified bound on U(x) - U* is {gap:.3g} (needs <= "
                      f"{GAP_SHARE:g} n = {GAP_SHARE * problem.n:.3g}, and a violation <= "
                      f"{FEASIBLE_TOL:g}): no "
                      f"region is computed from an uncertified MAP")
        out.seconds = time.perf_counter() - t0
        return out
    x = sol["x"]
    u_map = neg_log_posterior(post, sigma, x)
    loc = LocalIntervals(post, sigma, x, labels)
    truth = None  # a superpixel's interval is of its constant value: judged on the truth's mean
    if problem.x_true is not None:
        t0_true = problem.x_true[0::problem.n_components]
        count = np.bincount(labels)
        truth = (np.bincount(labels, weights=t0_true) / count)[labels]
    cover, checks = {}, []
    for lev in levels:
        lo_s, hi_s, parts = loc.interval(1.0 - lev, u_map)
        checks.append(_check_endpoints(loc, post, sigma, lo_s, hi_s, parts, u_map))
        lo, hi = lo_s[labels], hi_s[labels]
        out.levels[lev] = {"lower": lo, "upper": hi, **parts}
        if truth is not None:
            eps = 1e-12 * problem.I_max
            cover[lev] = float(np.mean((truth >= lo - eps) & (truth <= hi + eps)))
    worst = max(c["max_mismatch"] for c in checks)
    out.info["endpoint_check"] = {"checked": sum(c["checked"] for c in checks),
                                  "max_mismatch": worst, "tolerance": ENDPOINT_TOL,
                                  "meaning": "|U(end) - gamma| / margin by "
                                             "Problem.objective at inner ends (an end at 0 or "
                                             "I_max: U(end) <= gamma), every end feasible"}
    out.coverage = cover or None
    out.truth_s0 = truth
    out.seconds = time.perf_counter() - t0
    if not worst <= ENDPOINT_TOL:
        out.reason = (f"endpoint check failed: U at an interval end differs from the "
                      f"threshold by {worst:.3g} of the margin (> {ENDPOINT_TOL:g})")
        return out
    out.status = "certified"
    out.reason = (f"MAP certified (U gap <= {sol['u_gap_bound']:.3g}, relative "
                  f"{sol['certificate']['certified_gap']:.3g}); {LABEL}")
    return out


def _check_endpoints(loc, post, sigma, lo, hi, parts, u_map) -> dict:
    """Re-evaluate U at up to ENDPOINT_CHECKS interval ends with Problem.objective: an inner
    end must sit on the threshold, an end at a bound of [0, I_max] inside the region."""
    I = float(post.I_max)
    finite = np.flatnonzero(np.isfinite(lo))
    if finite.size == 0:
        return {"checked": 0, "max_mismatch": 0.0}
    width = hi[finite] - lo[finite]
    picks = np.unique(np.concatenate([finite[np.argsort(width)[-ENDPOINT_CHECKS // 2:]],
                                      finite[np.linspace(0, finite.size - 1,
                                                         ENDPOINT_CHECKS // 2).astype(int)]]))
    worst, checked = 0.0, 0
    for j in picks:
        for xi, at_bound in ((lo[j], lo[j] <= 0.0), (hi[j], hi[j] >= I)):
            x = loc.point(int(j), xi)
            u = neg_log_posterior(post, sigma, x)
            ex = (u - u_map - parts["margin"]) / parts["margin"]
            worst = max(worst, max(ex, 0.0) if at_bound else abs(ex))
            # an end point must also be feasible (the line stays in K by construction)
            if post.max_violation(x) > FEASIBLE_TOL:
                worst = float("inf")
            checked += 1
    return {"checked": checked, "max_mismatch": float(worst)}


__all__ = ["GAP_SHARE", "LABEL", "METHOD", "LocalIntervals", "MapRegion", "certified_map",
           "map_region", "neg_log_posterior", "posterior_problem", "superpixel_labels",
           "tau_alpha", "threshold", "validity_floor"]
