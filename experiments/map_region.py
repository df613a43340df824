"""Benchmark: how conservative the MAP-based region (Pereyra 2017; ``polnlos uq --sampler
map-region``, :mod:`polnlos_opt.uq.map_region`) is against a converged sampler (issue 23).

In one run per part, on one problem: the region (certified MAP solve + local intervals) and a
sampler at its defaults, each timed from the built problem, side by side.

* ``tiny``: the tiny scene's linear model (192 unknowns, relative Tikhonov weight
  ``--tiny-lam``); reference cone-gibbs (exact, 4 x 3000 draws).
* ``glossy``: glossy-close, linear model (2,700 unknowns) as ``polnlos uq --scene
  glossy-close`` builds it (weight by the quasi-optimality rule); reference SK-ROCK at its
  defaults (unadjusted: its own 90% widths measured 19% too wide on the tiny scene,
  results/uq/samplers.md, so a ratio against it understates the region's excess width).
* ``glossy-tv``: glossy-close with a TV prior on s0 (relative weight ``--tv-weight``, Tikhonov
  ``--tv-lam`` beside it); reference SK-ROCK with ``--tv-budget``.

For every superpixel size b of ``--superpixels`` and level (50/90/95%): per superpixel the
region's local interval of s0 (the superpixel set to one value, every other pixel at the
MAP) against the sampler's highest-density interval of the superpixel's mean s0 (one-sided
at 0 and I_max) from its draws: ratio of widths (median, 10% and 90% quantiles over
superpixels), median widths, how often each contains the truth (the superpixel's mean true
s0), and empty local intervals (no single value of the superpixel stays in the region).
Writes ``map_region_<parts>.csv``, ``.json`` and ``.md`` into ``--out`` (default results/uq).

    python experiments/map_region.py [--quick] [--parts tiny,glossy,glossy-tv]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import forward  # noqa: E402
from common import dump_json, markdown_table, write_table, write_text  # noqa: E402
from polnlos_opt.uq import build_posterior, posterior_spec, run_uq  # noqa: E402
from polnlos_opt.uq import map_region as mr  # noqa: E402
from polnlos_opt.uq.diagnostics import LEVELS, credible_interval  # noqa: E402

RESULTS = Path(__file__).resolve().parents[1] / "results" / "uq"
KEYS = ["part", "sampler", "superpixel", "level", "superpixels", "ratio_median", "ratio_q10",
        "ratio_q90", "region_width_median", "sampler_width_median", "region_coverage",
        "sampler_coverage", "region_empty"]


def superpixel_means(draws_s0: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """(S, n_super) means of each draw's s0 over every superpixel."""
    count = np.bincount(labels)
    M = np.zeros((labels.size, count.size))
    M[np.arange(labels.size), labels] = 1.0 / count[labels]
    return draws_s0 @ M


def compare(part, sampler, problem, region_by_b, flat, I_max) -> list[dict]:
    """Rows of the module docstring's comparison for every superpixel size and level."""
    c = problem.n_components
    s0 = flat[:, 0::c]
    truth = None if problem.x_true is None else problem.x_true[0::c]
    rows = []
    for b, reg in region_by_b.items():
        labels = mr.superpixel_labels(problem, b)
        first = np.unique(labels, return_index=True)[1]  # one pixel per superpixel
        means = superpixel_means(s0, labels)
        t_mean = None if truth is None else superpixel_means(truth[None], labels)[0]
        for lev in LEVELS:
            lo_s, hi_s = credible_interval(means, lev, np.zeros(means.shape[1]),
                                           np.full(means.shape[1], I_max))
            lo_r, hi_r = (v[first] for v in reg.bounds(lev))
            w_r, w_s = hi_r - lo_r, hi_s - lo_s
            ok = np.isfinite(w_r) & (w_s > 0)
            ratio = w_r[ok] / w_s[ok]
            row = {"part": part, "sampler": sampler, "superpixel": b, "level": lev,
                   "superpixels": int(first.size), "region_empty": int(np.sum(~np.isfinite(w_r))),
                   "ratio_median": float(np.median(ratio)) if ratio.size else None,
                   "ratio_q10": float(np.quantile(ratio, 0.1)) if ratio.size else None,
                   "ratio_q90": float(np.quantile(ratio, 0.9)) if ratio.size else None,
                   "region_width_median": float(np.nanmedian(w_r)) if np.any(ok) else None,
                   "sampler_width_median": float(np.median(w_s))}
            if t_mean is not None:
                eps = 1e-12 * I_max
                inside_r = (t_mean >= lo_r - eps) & (t_mean <= hi_r + eps)
                row["region_coverage"] = float(np.mean(inside_r))
                row["sampler_coverage"] = float(np.mean((t_mean >= lo_s - eps)
                                                        & (t_mean <= hi_s + eps)))
            rows.append(row)
    return rows


def build(part: str, args):
    """(problem, reference sampler, sampler time limit, how the weight was set)."""
    from functools import partial

    from polnlos_opt.solvers.weight_search import WeightSearch

    if part == "tiny":
        scene = forward.load_scene("tiny")
        model = "intensity" if args.quick else None
        p = posterior_spec(scene=scene, model=model, weight=args.tiny_lam, noise=0.01).build()
        return p, ("exact-hmc" if args.quick else "cone-gibbs"), args.tiny_budget, \
            f"number {args.tiny_lam:g}"
    scene = forward.load_scene("glossy-close")
    if part == "glossy":
        p = posterior_spec(scene=scene, noise=0.01, weight="quasi-optimality").build(
            search=partial(WeightSearch, time_limit=30.0))
        outcome = p.meta["weight_rule_curve"]
        return p, "skrock", args.budget, (f"quasi-optimality -> {outcome['weight']:g} in "
                                          f"{outcome['seconds']:.0f} s")
    p = posterior_spec(scene=scene, regulariser="tv", weight=args.tv_weight, lam=args.tv_lam,
                       noise=0.01).build()
    return p, "skrock", args.tv_budget, f"tv {args.tv_weight:g}, tikhonov {args.tv_lam:g}"


def run_part(part: str, args) -> tuple[list[dict], dict]:
    t0 = time.perf_counter()
    problem, sampler, budget, weight = build(part, args)
    build_s = time.perf_counter() - t0
    sizes = [b for b in args.superpixels if b <= max(problem.image_shape)]
    region_by_b, region_s = {}, {}
    x0 = None
    for b in sizes:  # the first from scratch (its time is the option's); then warm-started
        t1 = time.perf_counter()
        region_by_b[b] = mr.map_region(problem, superpixel=b, x0=x0)
        x0 = region_by_b[b].x_map
        region_s[b] = time.perf_counter() - t1
        if not region_by_b[b].certified:
            raise RuntimeError(f"{part}: {region_by_b[b].reason}")
    t1 = time.perf_counter()
    if sampler in ("skrock", "myula", "mala"):
        from polnlos_opt.uq.langevin_target import LangevinTarget

        post = LangevinTarget(problem)
    else:
        post = build_posterior(problem)
    res = run_uq(post, sampler, seed=0, time_limit=budget,
                 n_samples=500 if args.quick else None)
    sampler_s = time.perf_counter() - t1
    d = res.diagnostics
    if res.chains.flat.shape[0]:
        rows = compare(part, sampler, problem, region_by_b, res.chains.flat, problem.I_max)
    else:  # refused or stopped without draws: the region's own numbers, nothing to compare
        rows = [{"part": part, "sampler": sampler, "superpixel": b, "level": lev,
                 "superpixels": int(reg.info["n_superpixels"]),
                 "region_width_median": float(np.nanmedian(np.subtract(*reg.bounds(lev)[::-1]))),
                 "region_coverage": (reg.coverage or {}).get(lev),
                 "region_empty": reg.levels[lev]["empty"]}
                for b, reg in region_by_b.items() for lev in LEVELS]
    first = region_by_b[sizes[0]]
    meta = {"part": part, "unknowns": problem.n, "weight": weight, "prior": first.info["prior"],
            "build_seconds": build_s, "region_seconds": region_s,
            "map_seconds": first.map_solve["seconds"], "map_source": first.map_solve["source"],
            "u_gap_bound": first.map_solve["u_gap_bound"], "sampler": sampler,
            "sampler_seconds": sampler_s, "sampler_converged": d.converged,
            "sampler_reason": d.reason, "rhat_max": d.rhat_max, "ess_bulk_min": d.ess_bulk_min,
            "sampler_coverage_all_unknowns": d.coverage,
            "time_ratio": sampler_s / region_s[1] if 1 in region_s else None,
            "margins": {lev: first.levels[lev]["margin"] for lev in first.levels},
            "load_average": os.getloadavg()}
    for r in rows:
        r["sampler_converged"] = d.converged
    return rows, meta


def report(rows, metas) -> str:
    out = ["# MAP-based credible regions (Pereyra 2017) against a converged sampler",
           "", "`python experiments/map_region.py " + " ".join(sys.argv[1:]) + "`", ""]
    for m in metas:
        out += [f"## {m['part']}: {m['unknowns']} unknowns, prior {m['prior']}, weight "
                f"{m['weight']}", "",
                f"- region: MAP by {m['map_source']} in {m['map_seconds']:.1f} s, certified "
                f"U(x) - U* <= {m['u_gap_bound']:.2g}; MAP + intervals per superpixel size: "
                + ", ".join(f"b={b}: {s:.1f} s" for b, s in m["region_seconds"].items()),
                f"- sampler {m['sampler']}: {m['sampler_seconds']:.0f} s, converged "
                f"{m['sampler_converged']} ({m['sampler_reason']}), R-hat {m['rhat_max']:.4f}, "
                f"bulk ESS {m['ess_bulk_min']:.0f}",
                f"- time ratio sampler / region (b = 1): {m['time_ratio']:.1f}" if m["time_ratio"]
                else "- time ratio: n/a",
                f"- problem build (shared): {m['build_seconds']:.0f} s; load average "
                f"{', '.join(f'{v:.1f}' for v in m['load_average'])} at the end", ""]
        part_rows = [r for r in rows if r["part"] == m["part"]]
        out.append(markdown_table(part_rows, KEYS[2:], {k: "{:.3g}" for k in KEYS}))
        out.append("")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="tiny intensity model only (smoke)")
    ap.add_argument("--parts", default="tiny,glossy", help="tiny, glossy, glossy-tv")
    ap.add_argument("--superpixels", default="1,2,3,5,10", help="superpixel sizes b")
    ap.add_argument("--tiny-lam", type=float, default=1e-4)
    ap.add_argument("--tiny-budget", type=float, default=300.0)
    ap.add_argument("--budget", type=float, default=300.0, help="glossy sampler budget, s")
    ap.add_argument("--tv-weight", type=float, default=1e-3,
                    help="relative TV weight (the TV pilot of results/uq/samplers.md)")
    ap.add_argument("--tv-lam", type=float, default=1e-4)
    ap.add_argument("--tv-budget", type=float, default=600.0)
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args(argv)
    args.superpixels = [int(v) for v in args.superpixels.split(",")]
    parts = ["tiny"] if args.quick else args.parts.split(",")
    rows, metas = [], []
    for part in parts:
        r, m = run_part(part, args)
        rows += r
        metas.append(m)
        print(f"{part}: sampler {m['sampler_seconds']:.0f} s vs region "
              f"{m['region_seconds']} s", flush=True)
    out = Path(args.out)
    stem = "map_region_quick" if args.quick else "map_region_" + "_".join(parts)
    write_table(rows, out / f"{stem}.csv")
    dump_json({"rows": rows, "parts": metas}, out / f"{stem}.json")
    write_text(report(rows, metas), out / f"{stem}.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
