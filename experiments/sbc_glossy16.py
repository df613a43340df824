"""Simulation-based calibration and unadjusted-sampler bias on a 16 x 16 glossy-close (issue 23).

The scene: glossy-close with a 16 x 16 monitor of the same screen size, seen as 24 x 24 wall
patches (``common.at_grid``). Data from the inverting LTM itself (``data="model"``: SBC checks
the sampler on its own model, so the model mismatch of honest data must be absent).

1. **SBC of the exact samplers** (:mod:`polnlos_opt.uq.sbc`): per replicate a truth from the
   posterior's own prior including its truncation, y = A x + sigma e, one chain thinned to
   S draws (S + 1 a multiple of 40 so that the 50/90/95% order-statistic intervals are
   exact); rank coverage pooled over unknowns and replicates against nominal, with the
   binomial 2-sigma band (unknowns x replicates pairs) and the replicate-level band (spread
   of per-replicate coverage: pixels are correlated), and the rank histogram's chi2.
   ``intensity``: exact-hmc, 256 unknowns, thinned by ``--thin``; ``linear``: cone-gibbs,
   768 unknowns (``--linear-replicates``, 0 to skip), a chain of S x ``--linear-thin``
   iterations per replicate whose draws are kept ceil(``--thin-factor`` x its own
   worst-unknown tau) apart (at most ``--linear-thin``; thin / tau reported). ``--sbc-budget`` stops starting replicates, ``--checkpoint`` keeps the
   finished ones (JSON lines) so that a later run adds to them.
2. **Bias of the unadjusted samplers** (SK-ROCK, MYULA at their default steps and MY width)
   against the exact sampler on one posterior per model (replicate 0's data): medians over
   unknowns of |mean - mean_exact| / width_exact and |width / width_exact - 1| (90% HPD
   widths), the goal being <= 5%; the exact reference is a long run (``--ref-draws``).

Writes ``sbc_glossy16_<models>.csv``, ``.json``, ``.md`` into ``--out`` (default
results/uq).

    python experiments/sbc_glossy16.py [--quick] [--replicates N] [--linear-replicates N]
        [--models linear --sbc-budget S --checkpoint FILE --no-bias]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import forward  # noqa: E402
from common import at_grid, dump_json, markdown_table, write_table, write_text  # noqa: E402
from polnlos_opt.problem import Problem  # noqa: E402
from polnlos_opt.uq import build_posterior, posterior_spec, run_uq  # noqa: E402
from polnlos_opt.uq.diagnostics import (LEVELS, bias_against, integrated_time,  # noqa: E402
                                         summaries)
from polnlos_opt.uq.sbc import prior_draw, rank_coverage, ranks  # noqa: E402

RESULTS = Path(__file__).resolve().parents[1] / "results" / "uq"
EXACT = {"intensity": "exact-hmc", "linear": "cone-gibbs"}


def replicate_problem(base: Problem, x: np.ndarray, y: np.ndarray, sigma: float) -> Problem:
    return Problem(A=base.A, y=y, n_components=base.n_components, I_max=base.I_max,
                   rho_max=base.rho_max, lam=base.lam, tikhonov_diag=base.tikhonov_diag,
                   constraints=base.constraints, image_shape=base.image_shape, x_true=x,
                   meta={"noise_sigma": sigma, "model": base.meta.get("model")})


def sampler_of(model: str, post):
    """The exact sampler object of ``model`` on ``post`` (its ``sample`` takes x0)."""
    from polnlos_opt.uq.cone_gibbs import ConeGibbs
    from polnlos_opt.uq.exact_hmc import ExactHMC

    return ExactHMC(post.target) if EXACT[model] == "exact-hmc" else ConeGibbs(post)


def replicate(model: str, base: Problem, post0, r: int, S: int, thin: int,
              thin_factor: float | None, warmup: int, seed: int) -> dict:
    """One SBC replicate: a truth from the prior, its data, one chain of S x ``thin``
    iterations of the exact sampler after ``warmup``.

    ``thin_factor`` None: every ``thin``-th draw. Else the worst-unknown tau is measured on
    that whole chain (N = S x thin iterations: long enough for a stable estimate, which a
    short pilot is not: on the 8 x 8 linear model a 300-iteration pilot measured 35 where
    the kept chain measured 73-134) and the S draws are taken ceil(thin_factor x tau) apart,
    ending at the chain's last draw (the rest is extra warm-up); when that spacing exceeds
    ``thin``, ``thin`` is used and the replicate's thin / tau says so."""
    x, y = truth_and_data(base, post0, r, seed)
    p = replicate_problem(base, x, y, post0.sigma)
    post = build_posterior(p)
    x0 = post.initial_points(np.random.default_rng([seed, 1, r]), 1)
    t0 = time.perf_counter()
    cs = sampler_of(model, post).sample(S * thin, n_chains=1, warmup=warmup, seed=2000 + r,
                                        x0=x0)
    tau = float(np.nanmax(integrated_time(cs.chains)))
    step = thin if thin_factor is None else int(min(thin, np.ceil(thin_factor * tau)))
    chain = cs.chains[0]
    kept = chain[chain.shape[0] - 1 - step * (S - 1)::step]
    cov = rank_coverage(kept, x, LEVELS)
    return {"replicate": r, "thin": step, "chain": int(chain.shape[0]), "tau": tau,
            "thin_over_tau": step / tau, "seconds": time.perf_counter() - t0,
            "coverage": [cov[lv] for lv in LEVELS],
            "ranks": ranks(kept, x).astype(int).tolist()}


def rank_histogram(all_ranks: np.ndarray, S: int, bins: int) -> dict:
    """Counts of ranks in ``bins`` equal groups of the S + 1 rank values and Pearson's chi2
    against uniform (``bins`` - 1 degrees of freedom; pairs are treated as independent, which
    pixels of one replicate are not: a reading, not a test at its nominal size)."""
    from scipy.stats import chi2

    if (S + 1) % bins:
        raise ValueError(f"bins: {bins} does not divide the {S + 1} rank values")
    counts = np.bincount(np.asarray(all_ranks) * bins // (S + 1), minlength=bins)
    expected = all_ranks.size / bins
    stat = float(np.sum((counts - expected) ** 2) / expected)
    return {"bins": bins, "counts": counts.tolist(), "chi2": stat, "dof": bins - 1,
            "p_value": float(chi2.sf(stat, bins - 1))}


def sbc(model: str, base: Problem, replicates: int, S: int, thin: int, warmup: int,
        seed: int, *, thin_factor: float | None = None,
        budget: float | None = None, checkpoint: Path | None = None) -> tuple[dict, Problem]:
    """Rank coverage of the exact sampler of ``model`` over up to ``replicates`` (module
    docstring), each replicate appended to ``checkpoint`` (JSON lines) as it finishes and the
    ones already there reused; no new replicate starts once ``budget`` seconds are spent or
    when the slowest one so far would overrun it. Returns the summary and replicate 0's
    problem (for the bias part)."""
    post0 = build_posterior(base)
    sigma = post0.sigma
    done = []
    if checkpoint is not None and checkpoint.exists():
        done = [json.loads(line) for line in checkpoint.read_text().splitlines() if line.strip()]
        done = [d for d in done if d.get("S") == S and d.get("model") == model]
        print(f"{model} SBC: {len(done)} replicates from {checkpoint}", flush=True)
    reused = len(done)
    t0 = time.perf_counter()
    slowest = max([d["seconds"] for d in done], default=0.0)
    for r in range(len(done), replicates):
        spent = time.perf_counter() - t0
        if budget is not None and spent + slowest > budget:
            print(f"{model} SBC: budget {budget:.0f} s reached after {spent:.0f} s", flush=True)
            break
        d = {"model": model, "S": S, **replicate(model, base, post0, r, S, thin, thin_factor,
                                                 warmup, seed)}
        slowest = max(slowest, d["seconds"])
        done.append(d)
        if checkpoint is not None:
            checkpoint.parent.mkdir(parents=True, exist_ok=True)
            with checkpoint.open("a") as fh:
                fh.write(json.dumps(d) + "\n")
        print(f"{model} SBC {r + 1}/{replicates}: " + " ".join(f"{v:.3f}" for v in d["coverage"])
              + f", thin {d['thin']}, tau {d['tau']:.1f}, "
              f"{d['seconds']:.0f} s", flush=True)
    first = replicate_problem(base, *truth_and_data(base, post0, 0, seed), sigma)
    per_rep = np.array([d["coverage"] for d in done])
    taus = np.array([d["tau"] for d in done])
    ratio = np.array([d["thin_over_tau"] for d in done])
    n_pairs = per_rep.shape[0] * base.n
    out = {"model": model, "sampler": EXACT[model], "unknowns": base.n,
           "replicates": len(done), "from_checkpoint": reused,
           "checkpoint": str(checkpoint) if checkpoint else None, "ranks": S,
           "thin": "fixed" if thin_factor is None else
           f"ceil({thin_factor:g} x the chain's tau), at most {thin}",
           "thin_values": [d["thin"] for d in done], "chain": sorted({d.get("chain", S * thin) for d in done}), "warmup": warmup, "tau_max_median": float(np.median(taus)),
           "tau_max_max": float(np.max(taus)), "tau_max_min": float(np.min(taus)),
           "tau": taus.tolist(),
           "thin_over_tau_min": float(ratio.min()), "thin_over_tau_median": float(np.median(ratio)),
           "seconds": float(sum(d["seconds"] for d in done)),
           "histogram": rank_histogram(np.concatenate([d["ranks"] for d in done]), S,
                                       10 if (S + 1) % 10 == 0 else S + 1),
           "levels": {}}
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


def truth_and_data(base: Problem, post0, r: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Replicate r's truth and data, as :func:`replicate` draws them."""
    A = base.A.toarray() if hasattr(base.A, "toarray") else np.asarray(base.A)
    rng = np.random.default_rng([seed, 23, 16, r])  # per replicate: runs can be resumed
    x = prior_draw(rng, post0)
    return x, A @ x + post0.sigma * rng.standard_normal(A.shape[0])


def bias_rows(model: str, p: Problem, ref_draws: int, budget: float, quick: bool) -> list[dict]:
    """The unadjusted samplers against a long exact run on ``p`` (module docstring, part 2)."""
    from polnlos_opt.uq.langevin_target import LangevinTarget

    t0 = time.perf_counter()
    ref = run_uq(build_posterior(p), EXACT[model], n_samples=ref_draws, n_chains=4, seed=7,
                 time_limit=budget)
    ref_s = time.perf_counter() - t0
    bounds = p.constraint_set.entry_bounds(p.n)
    s_ref = summaries(ref.chains.flat, bounds, (0.9,))
    d = ref.diagnostics
    rows = [{"model": model, "sampler": EXACT[model], "role": "exact reference",
             "converged": d.converged, "seconds": ref_s, "ess_bulk_min": d.ess_bulk_min,
             "rhat_max": d.rhat_max}]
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
            row.update(bias_against(summaries(res.chains.flat, bounds, (0.9,)), s_ref))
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
        h = s["histogram"]
        thins = s["thin_values"]
        out.append(f"- {s['model']}: {s['sampler']}, {s['replicates']} replicates, S = "
                   f"{s['ranks']} draws thinned by {s['thin']} (thin {min(thins)}-{max(thins)}"
                   f"; worst-unknown tau of the kept chains median {s['tau_max_median']:.1f}, "
                   f"range {s['tau_max_min']:.1f}-{s['tau_max_max']:.1f}; thin / tau median "
                   f"{s['thin_over_tau_median']:.2f}, min {s['thin_over_tau_min']:.2f}), "
                   f"{s['seconds']:.0f} s of sampling")
        if s.get("from_checkpoint"):
            out.append(f"  ({s['from_checkpoint']} of the replicates read from "
                       f"`{s['checkpoint']}`, sampled by earlier runs of this script; each "
                       f"line there is one replicate with its thin, chain length, tau, time)")
        out.append(f"  rank histogram ({h['bins']} bins of the {s['ranks'] + 1} ranks, "
                   f"{sum(h['counts'])} pairs): chi2 {h['chi2']:.1f} on {h['dof']} dof "
                   f"(p = {h['p_value']:.3g}, pairs taken as independent); counts "
                   + " ".join(str(c) for c in h["counts"]))
    out += ["", markdown_table(table, list(table[0]) if table else [],
                               {k: "{:.4f}" for k in ("coverage", "band_binomial",
                                                      "band_replicates")})]
    if not rows:
        return "\n".join(out + ["Part 2 (unadjusted samplers' bias) not run (--no-bias)."])
    out += ["## 2. Unadjusted samplers against the exact one (replicate 0's posterior)", "",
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
    ap.add_argument("--linear-ranks", type=int, default=39,
                    help="S of the linear SBC (S + 1 a multiple of 40: exact 50/90/95%%)")
    ap.add_argument("--linear-thin", type=int, default=300,
                    help="the linear chain is S x this long; the largest thinning")
    ap.add_argument("--thin-factor", type=float, default=3.0,
                    help="linear: draws ceil(this x the chain's own tau) apart; 0: fixed "
                         "--linear-thin")
    ap.add_argument("--sbc-budget", type=float, default=None,
                    help="seconds: no new linear replicate starts past this (with --checkpoint "
                         "a later run resumes)")
    ap.add_argument("--checkpoint", default=None,
                    help="JSON-lines file of finished linear replicates (appended; reused)")
    ap.add_argument("--no-bias", action="store_true", help="skip part 2 (the bias runs)")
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
        args.replicates, args.linear_replicates, args.ref_draws = 3, 2, 500
        args.ranks, args.thin, args.linear_thin, args.warmup = 39, 4, 40, 100
        args.linear_ref_draws = 500
    scene = at_grid(forward.load_scene("glossy-close"), rows_n, patches)
    sbcs, rows = [], []
    models = args.models.split(",")
    for model, reps, S, thin, ref in (
            ("intensity", args.replicates, args.ranks, args.thin, args.ref_draws),
            ("linear", args.linear_replicates, args.linear_ranks, args.linear_thin,
             args.linear_ref_draws)):
        if reps <= 0 or model not in models:
            continue
        base = posterior_spec(scene=scene, model=model, weight=args.lam, noise=0.01,
                              seed=args.seed, data="model").build()
        if model == "linear":
            out, first = sbc(model, base, reps, S, thin, args.warmup, args.seed,
                             thin_factor=args.thin_factor or None,
                             budget=args.sbc_budget, checkpoint=Path(args.checkpoint)
                             if args.checkpoint else None)
        else:
            out, first = sbc(model, base, reps, S, thin, args.warmup, args.seed)
        sbcs.append(out)
        if not args.no_bias:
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
