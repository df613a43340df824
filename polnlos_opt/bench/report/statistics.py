"""Statistics of a benchmark's runs (qpbenchmark's conventions).

* Summary per backend and scenario: success rate
  (:func:`polnlos_opt.problem.verdict.success_flags`),
  shifted geometric mean of time (shift 10 s; a failed run is charged its time limit), median
  relative gap, image error and PSNR.
* Dolan-More performance profiles over the instances (scenario x seed x tier): for solver s,
  rho_s(tau) = fraction of instances solved within tau times the fastest solver's time.
* The Pareto front of (time, error) points and the fitted scaling exponent.
"""

from __future__ import annotations

import numpy as np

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


def summary_table(res):
    """One row per (scenario, tier, backend)."""
    import pandas as pd

    rows = []
    for (scen, tier, backend), g in res.groupby(["scenario", "tier", "backend"], sort=False):
        statuses = g["status"].value_counts()
        rows.append({"scenario": scen, "tier": tier, "backend": backend, "runs": len(g),
                     "success_rate": float(g["success"].mean()),
                     "sgm_seconds": shifted_geometric_mean(charged_times(g)),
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
    for (tier, backend), g in res.groupby(["tier", "backend"], sort=False):
        rows.append({"tier": tier, "backend": backend, "runs": len(g),
                     "success_rate": float(g["success"].mean()),
                     "success_low": float(g["success_low"].mean()),
                     "success_mid": float(g["success_mid"].mean()),
                     "success_high": float(g["success_high"].mean()),
                     "sgm_seconds": shifted_geometric_mean(charged_times(g)),
                     "median_error": nanmedian(g["relative_error"]),
                     "crashed": int((g["status"] == "crashed").sum()),
                     "killed": int(g["killed"].sum())})
    return pd.DataFrame(rows)


def nanmedian(s) -> float:
    """Median of the finite values (NaN if none)."""
    v = np.asarray(s, float)
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else float("nan")


def performance_profile(res):
    """(taus, {backend: rho(tau)}, n_instances): Dolan-More over scenario x seed x tier."""
    backends = list(dict.fromkeys(res["backend"]))
    inst = {}
    for _, r in res.iterrows():
        t = r["seconds"] if r["success"] and np.isfinite(r["seconds"]) else np.inf
        inst.setdefault((r["scenario"], r["seed"], r["tier"]), {})[r["backend"]] = max(t, 1e-6)
    ratios = {b: [] for b in backends}
    for times in inst.values():
        best = min(times.values())
        for b in backends:
            t = times.get(b, np.inf)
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
