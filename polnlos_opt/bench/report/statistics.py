"""Statistics of a benchmark's runs (qpbenchmark's conventions).

* Summary per backend and scenario: success rate
  (:func:`polnlos_opt.problem.verdict.success_flags`, verifiable tiers only),
  shifted geometric mean of time (shift 10 s; a failed run is charged its time limit), median
  relative gap, image error and PSNR. ``unsupported`` runs are n/a: excluded from rates and
  means, counted apart.
* The verdict (:func:`verdict_rows`): per scenario and tier the fastest backend that solved
  every run, its margin over the next, a reason per failed backend; among the samplers the
  fastest whose every run succeeded by the sampler rule (converged on the recheck of its
  draws AND within the tier against the reference posterior, :mod:`..posterior_reference`).
* Dolan-More performance profiles over the instances (scenario x seed x tier): for solver s,
  rho_s(tau) = fraction of instances solved within tau times the fastest solver's time.
* The Pareto front of (time, error) points and the fitted scaling exponent.
"""

from __future__ import annotations

import numpy as np

from ...backends import SAMPLER_BACKENDS as SAMPLERS  # backends judged by what they estimate

SHIFT = 10.0  #: s, shift of the shifted geometric mean (qpbenchmark)


def shifted_geometric_mean(times, shift: float = SHIFT) -> float:
    """exp(mean(log(t + shift))) - shift (s)."""
    t = np.asarray(list(times), float)
    if t.size == 0:
        return float("nan")
    return float(np.exp(np.mean(np.log(t + shift))) - shift)


def charged_times(df) -> np.ndarray:
    """Run times with failures charged their time limit (qpbenchmark)."""
    t = np.where(df["success"].to_numpy(), df["seconds"].to_numpy(float), df["time_limit"].to_numpy(float))
    return np.where(np.isfinite(t), t, df["time_limit"].to_numpy(float))


def supported(g):
    """The runs that count: ``unsupported`` ones are n/a (excluded from rates and means)."""
    return g[g["status"] != "unsupported"]


def _rate(g, col: str = "success") -> float:
    return float(g[col].mean()) if len(g) else float("nan")


def _sgm(g) -> float:
    return shifted_geometric_mean(charged_times(g)) if len(g) else float("nan")


def summary_table(res):
    """One row per (scenario, tier, backend); rates and time means over supported runs."""
    import pandas as pd

    rows = []
    for (scen, tier, backend), g_all in res.groupby(["scenario", "tier", "backend"], sort=False):
        statuses = g_all["status"].value_counts()
        g = supported(g_all)
        rows.append({"scenario": scen, "tier": tier, "backend": backend, "runs": len(g),
                     "n/a": len(g_all) - len(g),
                     "unverifiable": int((g_all["verdict"] == "unverifiable").sum()),
                     "success_rate": _rate(g),
                     "sgm_seconds": _sgm(g),
                     "median_seconds": float(np.nanmedian(g["seconds"])) if g["seconds"].notna().any()
                     else float("nan"),
                     "median_gap": nanmedian(g["relative_gap"]),
                     "median_violation": nanmedian(g["max_violation"]),
                     "median_error": nanmedian(g["relative_error"]),
                     "median_psnr": nanmedian(g["psnr"].replace(np.inf, np.nan)),
                     "statuses": ", ".join(f"{k} {v}" for k, v in statuses.items())})
    return pd.DataFrame(rows)


def backend_table(res):
    """One row per (tier, backend) over every scenario."""
    import pandas as pd

    rows = []
    for (tier, backend), g_all in res.groupby(["tier", "backend"], sort=False):
        g = supported(g_all)
        rows.append({"tier": tier, "backend": backend,
                     "formulation": ", ".join(sorted({str(f) for f in g_all["formulation"]
                                                      if isinstance(f, str) and f}))
                     if "formulation" in g_all else "",
                     "runs": len(g), "n/a": len(g_all) - len(g),
                     "success_rate": _rate(g),
                     "success_low": _rate(g, "success_low"),
                     "success_mid": _rate(g, "success_mid"),
                     "success_high": _rate(g, "success_high"),
                     "sgm_seconds": _sgm(g),
                     "median_error": nanmedian(g["relative_error"]),
                     "crashed": int((g["status"] == "crashed").sum()),
                     "killed": int(g["killed"].sum())})
    return pd.DataFrame(rows)


def verdict_rows(res, samplers=SAMPLERS) -> list[dict]:
    """Per (scenario, tier): the fastest backend whose every supported run succeeded
    (shifted geometric mean of time), its margin over the next (time ratio), one reason per
    backend that failed, and the backends that are n/a (unsupported). Samplers (backend_name
    in ``samplers``) are not ranked on the gap: ``sampler_winner`` is the fastest whose every
    run succeeded by the sampler rule (:func:`sampler_estimates`)."""
    rows = []
    for (scen, tier), g in res.groupby(["scenario", "tier"], sort=False):
        times, failed, na, sampled = {}, {}, [], {}
        for backend, gb in g.groupby("backend", sort=False):
            sup = supported(gb)
            if not len(sup):
                na.append(backend)
                continue
            if is_sampler_run(gb, samplers).any():
                sampled[backend] = sampler_estimates(sup)
                continue
            if sup["success"].all():
                times[backend] = _sgm(sup)
            else:
                failed[backend] = failure_reason(sup[~sup["success"]])
        ranked = sorted(times, key=times.get)
        winner = ranked[0] if ranked else None
        margin = (times[ranked[1]] / max(times[winner], 1e-12)) if len(ranked) > 1 else None
        fit = {b: e["sgm_seconds"] for b, e in sampled.items() if e["solved"]}
        rows.append({"scenario": scen, "tier": tier, "winner": winner,
                     "sampler_winner": min(fit, key=fit.get) if fit else None,
                     "winner_seconds": times.get(winner), "runner_up": ranked[1] if len(ranked) > 1
                     else None, "margin": margin, "ranked": ranked, "failed": failed, "na": na,
                     "samplers": sampled})
    return rows


def is_sampler_run(res, samplers=SAMPLERS):
    """Boolean Series: the runs of a sampler (a registered one, or any run the harness judged
    against a reference posterior: its ``reference_posterior`` column is set)."""
    by_name = res["backend_name"].isin(samplers) if "backend_name" in res else \
        res["backend"].isin(samplers)
    if "reference_posterior" in res:
        by_name = by_name | (res["reference_posterior"].fillna("").astype(str) != "")
    return by_name


def sampler_estimates(sup) -> dict:
    """A sampler's runs in one scenario: medians of what it estimates and of its errors
    against the reference posterior, converged count (the harness's recheck), whether every
    run succeeded (the sampler rule, column ``success``) and the shifted geometric mean of
    its time (a failed run charged its time limit)."""
    def med(k):
        return nanmedian(sup[k]) if k in sup else float("nan")

    out = {k: med(k) for k in ("relative_error", "coverage_90", "ess_per_second", "rhat_max",
                               "mean_error", "width_error", "reference_mc_error")}
    conv = sup["converged"].fillna(False).astype(bool) if "converged" in sup else None
    out["converged"] = f"{int(conv.sum())}/{len(sup)}" if conv is not None else "?"
    out["seconds"] = med("seconds")
    out["sgm_seconds"] = _sgm(sup)
    out["solved"] = bool(len(sup)) and bool(sup["success"].all())
    verdict = sup["verdict"].astype(str).replace("", "failed") if "verdict" in sup else None
    out["verdicts"] = ", ".join(f"{k} {v}" for k, v in verdict.value_counts().items()) \
        if verdict is not None else ""
    out["reference"] = ", ".join(sorted({str(v) for v in sup.get("reference_posterior", [])
                                         if str(v)})) or "none"
    return out


def failure_reason(bad) -> str:
    """One line for a backend's failed runs: the most common verdict/status and its message."""
    verdict = bad["verdict"].astype(str).replace("", "failed")
    top = verdict.value_counts().index[0]
    sub = bad[verdict == top]
    status = sub["status"].value_counts().index[0]
    gap = nanmedian(sub["relative_gap"])
    if top == "unverifiable":
        return (f"{len(sub)} of {len(bad)} unverifiable: the tier is tighter than the "
                f"reference's certified gap")
    if status == "optimal":
        return (f"claims optimal but fails the check ({len(sub)} run(s), median gap {gap:.1e}, "
                f"violation {nanmedian(sub['max_violation']):.1e})")
    msg = str(sub["message"].iloc[0]).split(" | ")[0][:90]
    return f"{status} in {len(sub)} run(s): {msg}"


def nanmedian(s) -> float:
    """Median of the finite values (NaN if none)."""
    v = np.asarray(s, float)
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else float("nan")


def performance_profile(res, samplers=SAMPLERS):
    """(taus, {backend: rho(tau)}, n_instances): Dolan-More over scenario x seed x tier.

    Each backend's fraction is over the instances it was run on and supports: unsupported
    runs are n/a and unscheduled ones absent, neither counts as unsolved. Samplers are not
    ranked on the time to an optimum they never target."""
    if "status" in res:
        res = supported(res)
    if "backend_name" in res:
        res = res[~is_sampler_run(res, samplers)]
    backends = list(dict.fromkeys(res["backend"]))
    inst = {}
    for _, r in res.iterrows():
        t = r["seconds"] if r["success"] and np.isfinite(r["seconds"]) else np.inf
        inst.setdefault((r["scenario"], r["seed"], r["tier"]), {})[r["backend"]] = max(t, 1e-6)
    ratios = {b: [] for b in backends}
    for times in inst.values():
        best = min(times.values())
        for b, t in times.items():
            ratios[b].append(t / best if np.isfinite(best) else np.inf)
    finite = [r for v in ratios.values() for r in v if np.isfinite(r)]
    top = max(finite + [2.0]) * 1.5
    taus = np.geomspace(1.0, top, 400)
    profile = {b: np.array([np.mean(np.asarray(v) <= t) for t in taus]) for b, v in ratios.items()}
    return taus, profile, len(inst)


def pareto_front(points):
    """Indices of the non-dominated points of (time, error) pairs (both minimised), by time."""
    pts = [(t, e, i) for i, (t, e) in enumerate(points) if np.isfinite(t) and np.isfinite(e)]
    pts.sort()
    front, best = [], np.inf
    for t, e, i in pts:
        if e < best:
            front.append(i)
            best = e
    return front


def fitted_slope(n, t) -> float:
    """Least-squares slope of log t against log n (NaN with fewer than two sizes)."""
    n, t = np.asarray(n, float), np.asarray(t, float)
    ok = np.isfinite(n) & np.isfinite(t) & (n > 0) & (t > 0)
    if len(set(n[ok])) < 2:
        return float("nan")
    return float(np.polyfit(np.log(n[ok]), np.log(t[ok]), 1)[0])
