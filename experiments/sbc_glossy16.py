"""Simulation-based calibration and unadjusted-sampler bias on a 16 x 16 glossy-close (issue 23).

The scene: glossy-close with a 16 x 16 monitor of the same screen size, seen as 24 x 24 wall
patches (``common.at_grid``). Data from the inverting LTM itself (``data="model"``: SBC checks
the sampler on its own model, so the model mismatch of honest data must be absent).

1. **SBC of the exact samplers** (:mod:`polnlos_opt.uq.sbc`): per replicate a truth from the
   posterior's own prior including its truncation, y = A x + sigma e, one chain thinned by
   ``--thin`` (several tau) to S draws (S + 1 divisible so that the 50/90/95% order-statistic
   intervals are exact); rank coverage pooled over unknowns and replicates against nominal,
   with the binomial 2-sigma band (unknowns x replicates pairs) and the replicate-level band
   (spread of per-replicate coverage: pixels are correlated). ``intensity``: exact-hmc, 256
   unknowns; ``linear``: cone-gibbs, 768 unknowns (``--linear-replicates``, 0 to skip).
2. **Bias of the unadjusted samplers** (SK-ROCK, MYULA at their default steps and MY width)
   against the exact sampler on one posterior per model (replicate 0's data): medians over
   unknowns of |mean - mean_exact| / width_exact and |width / width_exact - 1| (90% HPD
   widths), the goal being <= 5%; the exact reference is a long run (``--ref-draws``).

Writes ``sbc_glossy16_<models>.csv``, ``.json``, ``.md`` into ``--out`` (default
results/uq).

    python experiments/sbc_glossy16.py [--quick] [--replicates N] [--linear-replicates N]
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
from common import at_grid, dump_json, markdown_table, write_table, write_text  # noqa: E402
from polnlos_opt.problem import Problem  # noqa: E402
from polnlos_opt.uq import build_posterior, run_uq, uq_problem  # noqa: E402
from polnlos_opt.uq.diagnostics import LEVELS, credible_interval, integrated_time  # noqa: E402
from polnlos_opt.uq.sbc import prior_draw, rank_coverage  # noqa: E402

RESULTS = Path(__file__).resolve().parents[1] / "results" / "uq"
EXACT = {"intensity": "exact-hmc", "linear": "cone-gibbs"}


def replicate_problem(base: Problem, x: np.ndarray, y: np.ndarray, sigma: float) -> Problem:
    return Problem(A=base.A, y=y, n_components=base.n_components, I_max=base.I_max,
                   rho_max=base.rho_max, lam=base.lam, tikhonov_diag=base.tikhonov_diag,
                   constraints=base.constraints, image_shape=base.image_shape, x_true=x,
                   meta={"noise_sigma": sigma, "model": base.meta.get("model")})


def sbc(model: str, base: Problem, replicates: int, S: int, thin: int, warmup: int,
        seed: int) -> tuple[dict, Problem]:
    """Rank coverage of the exact sampler of ``model`` over ``replicates`` (module
    docstring); returns the summary and replicate 0's problem (for the bias part)."""
    from polnlos_opt.uq import cone_gibbs, exact_hmc

    post0 = build_posterior(base)
    sigma = post0.sigma
    A = base.A.toarray() if hasattr(base.A, "toarray") else np.asarray(base.A)
    rng = np.random.default_rng([seed, 23, 16])
    sampler = EXACT[model]
    mod = exact_hmc if sampler == "exact-hmc" else cone_gibbs
    per_rep, taus, first = [], [], None
    t0 = time.perf_counter()
    for r in range(replicates):
        x = prior_draw(rng, post0)
        y = A @ x + sigma * rng.standard_normal(A.shape[0])
        p = replicate_problem(base, x, y, sigma)
        first = first or p
        cs = mod.sample_posterior(build_posterior(p), S * thin, n_chains=1, seed=2000 + r,
                                  warmup=warmup)
        taus.append(float(np.nanmax(integrated_time(cs.chains))))
        thinned = cs.chains[0][thin - 1::thin]
        per_rep.append(list(rank_coverage(thinned, x, LEVELS).values()))
        print(f"{model} SBC {r + 1}/{replicates}: "
              + " ".join(f"{v:.3f}" for v in per_rep[-1]) + f", tau {taus[-1]:.1f}", flush=True)
    per_rep = np.array(per_rep)
    n_pairs = per_rep.shape[0] * base.n
    out = {"model": model, "sampler": sampler, "unknowns": base.n, "replicates": replicates,
           "ranks": S, "thin": thin, "warmup": warmup, "tau_max_median": float(np.median(taus)),
           "tau_max_max": float(np.max(taus)), "seconds": time.perf_counter() - t0, "levels": {}}
    for j, lv in enumerate(LEVELS):
        cov = float(per_rep[:, j].mean())
        band = 2 * np.sqrt(lv * (1 - lv) / n_pairs)
        band_reps = (2 * per_rep[:, j].std(ddof=1) / np.sqrt(len(per_rep))
                     if len(per_rep) > 1 else float("nan"))
        out["levels"][lv] = {"coverage": cov, "band_binomial": float(band),
                             "within_binomial": bool(abs(cov - lv) <= band),
                             "band_replicates": float(band_reps),
                             "within_replicates": bool(abs(cov - lv) <= band_reps)}
    return out, first


def summaries(flat: np.ndarray, p: Problem):
    lo, hi = credible_interval(flat, 0.9, *p.constraint_set.entry_bounds(p.n))
    return flat.mean(0), hi - lo


def bias_rows(model: str, p: Problem, ref_draws: int, budget: float, quick: bool) -> list[dict]:
    """The unadjusted samplers against a long exact run on ``p`` (module docstring, part 2)."""
    from polnlos_opt.uq.langevin_target import LangevinTarget

    t0 = time.perf_counter()
    ref = run_uq(build_posterior(p), EXACT[model], n_samples=ref_draws, n_chains=4, seed=7,
                 time_limit=budget)
    ref_s = time.perf_counter() - t0
    m_ref, w_ref = summaries(ref.chains.flat, p)
    d = ref.diagnostics
    rows = [{"model": model, "sampler": EXACT[model], "role": "exact reference",
             "converged": d.converged, "seconds": ref_s, "ess_bulk_min": d.ess_bulk_min,
             "rhat_max": d.rhat_max}]
    ok = w_ref > 0
    for name in ("skrock", "myula"):
        t0 = time.perf_counter()
        res = run_uq(LangevinTarget(p), name, seed=3, time_limit=budget,
                     n_samples=300 if quick else None)
        secs = time.perf_counter() - t0
        dd = res.diagnostics
        row = {"model": model, "sampler": name, "role": "unadjusted, default step",
               "converged": dd.converged, "reason": dd.reason, "seconds": secs,
               "ess_bulk_min": dd.ess_bulk_min, "rhat_max": dd.rhat_max}
        if res.chains.flat.shape[0]:
            m, w = summaries(res.chains.flat, p)
            row["bias_mean"] = float(np.median(np.abs(m - m_ref)[ok] / w_ref[ok]))
            row["bias_width"] = float(np.median(np.abs(w / w_ref - 1)[ok]))
            row["width_ratio_median"] = float(np.median((w / w_ref)[ok]))
            row["goal_met"] = bool(row["bias_mean"] <= 0.05 and row["bias_width"] <= 0.05)
        rows.append(row)
        print(f"{model} bias {name}: {row}", flush=True)
    return rows


def report(sbcs, rows, argv) -> str:
    out = ["# SBC and unadjusted-sampler bias on a 16 x 16 glossy-close", "",
           "`python experiments/sbc_glossy16.py " + " ".join(argv) + "` (load average "
           + ", ".join(f"{v:.1f}" for v in os.getloadavg()) + " at the end)", "",
           "## 1. SBC of the exact samplers (rank coverage, pooled)", ""]
    table = []
    for s in sbcs:
        for lv, r in s["levels"].items():
            table.append({"model": s["model"], "sampler": s["sampler"], "unknowns": s["unknowns"],
                          "replicates": s["replicates"], "level": lv, "coverage": r["coverage"],
                          "band_binomial": r["band_binomial"],
                          "within_binomial": r["within_binomial"],
                          "band_replicates": r["band_replicates"],
                          "within_replicates": r["within_replicates"]})
        out.append(f"- {s['model']}: {s['sampler']}, {s['replicates']} replicates, S = "
                   f"{s['ranks']} draws thinned by {s['thin']} (worst-unknown tau median "
                   f"{s['tau_max_median']:.1f}, max {s['tau_max_max']:.1f}), {s['seconds']:.0f} s")
    out += ["", markdown_table(table, list(table[0]) if table else [],
                               {k: "{:.4f}" for k in ("coverage", "band_binomial",
                                                      "band_replicates")}),
            "## 2. Unadjusted samplers against the exact one (replicate 0's posterior)", "",
            markdown_table(rows, ["model", "sampler", "role", "converged", "seconds",
                                  "ess_bulk_min", "rhat_max", "bias_mean", "bias_width",
                                  "width_ratio_median", "goal_met"],
                           {k: "{:.3g}" for k in ("seconds", "ess_bulk_min", "rhat_max",
                                                  "bias_mean", "bias_width",
                                                  "width_ratio_median")})]
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="8 x 8, 3 replicates (smoke run)")
    ap.add_argument("--replicates", type=int, default=60, help="intensity SBC replicates")
    ap.add_argument("--linear-replicates", type=int, default=20, help="linear SBC replicates")
    ap.add_argument("--ranks", type=int, default=79, help="S: draws per replicate")
    ap.add_argument("--thin", type=int, default=10)
    ap.add_argument("--linear-ranks", type=int, default=39)
    ap.add_argument("--linear-thin", type=int, default=40)
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument("--ref-draws", type=int, default=4000)
    ap.add_argument("--budget", type=float, default=300.0, help="per sampler run in part 2, s")
    ap.add_argument("--lam", type=float, default=1e-4, help="relative Tikhonov weight")
    ap.add_argument("--models", default="intensity,linear", help="intensity, linear")
    ap.add_argument("--linear-ref-draws", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(RESULTS))
    argv = sys.argv[1:] if argv is None else list(argv)
    args = ap.parse_args(argv)
    rows_n, patches = (8, 12) if args.quick else (16, 24)
    if args.quick:
        args.replicates, args.linear_replicates, args.ref_draws = 3, 0, 500
        args.ranks, args.thin = 39, 4
    scene = at_grid(forward.load_scene("glossy-close"), rows_n, patches)
    sbcs, rows = [], []
    models = args.models.split(",")
    for model, reps, S, thin, ref in (
            ("intensity", args.replicates, args.ranks, args.thin, args.ref_draws),
            ("linear", args.linear_replicates, args.linear_ranks, args.linear_thin,
             args.linear_ref_draws)):
        if reps <= 0 or model not in models:
            continue
        base = uq_problem(scene, model, noise=0.01, lam=args.lam, seed=args.seed, data="model")
        out, first = sbc(model, base, reps, S, thin, args.warmup, args.seed)
        sbcs.append(out)
        rows += bias_rows(model, first, ref, args.budget, args.quick)
    out = Path(args.out)
    stem = "sbc_glossy16_quick" if args.quick else "sbc_glossy16_" + "_".join(models)
    table = [{"model": s["model"], "level": lv, **r} for s in sbcs
             for lv, r in s["levels"].items()]
    write_table(table + rows, out / f"{stem}.csv")
    dump_json({"sbc": sbcs, "bias": rows}, out / f"{stem}.json")
    write_text(report(sbcs, rows, argv), out / f"{stem}.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
