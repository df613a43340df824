"""Benchmark: cone-gibbs vs exact HMC vs emcee on the reconstruction posterior (issue 14).

Side by side, in one run:

1. ESS per second of every sampler on the same posteriors: the tiny scene's linear model
   (192 unknowns, ``polnlos uq --scene tiny`` defaults), its known-angle and intensity
   models (64 unknowns: the one-component models must not regress). exact-hmc gets a
   budget (``--hmc-time``); emcee is refused above its dimension limit, or forced
   (``--force-emcee``) to show how it fails.
2. Simulation-based calibration on the tiny linear model (:mod:`polnlos_opt.uq.sbc`): truths
   drawn from the posterior's own prior including its truncation (Tikhonov Gaussian on s0,
   the weak Gaussian on s1, s2, restricted to the Stokes set), y = A x + sigma e with the
   inverting LTM and the posterior's sigma (no model mismatch), one cone-gibbs chain per
   replicate thinned by ``--sbc-thin`` (well above its tau) to ``--sbc-ranks`` draws. Rank
   coverage of the 50/90/95% order-statistic intervals (exactly nominal for an exact sampler)
   and coverage of highest-density intervals from all the chain's draws, pooled over unknowns
   and replicates, against nominal with binomial 2-sigma bands (n = unknowns x replicates,
   and the replicate-level band from the spread of per-replicate coverage, which allows for
   correlated pixels); a chi-square test of the pooled rank histogram.
3. The thesis scene's linear model (2700 unknowns): cone-gibbs is timed on a warm-up chunk
   and a second chunk from a dispersed start; the full run goes ahead when the projection
   fits ``--thesis-budget``, else it is refused with the measured projection.

ESS is arviz's minimum bulk (and tail) ESS over the unknowns; seconds are sampling wall time
(posterior building and sampler set-up excluded). Writes results/uq/bench_uq.{csv,md,json}.

    python experiments/bench_uq.py [--quick] [--hmc-time S] [--sbc N] [--skip-thesis]
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import time
from pathlib import Path

import numpy as np

import forward
from polnlos_opt.problem import Problem
from polnlos_opt.uq import build_posterior, posterior_spec, run_uq
from polnlos_opt.uq import emcee_sampler as es
from polnlos_opt.uq.cone_gibbs import CHUNK, ConeGibbs, sample_posterior
from polnlos_opt.uq.diagnostics import LEVELS, coverage, integrated_time
from polnlos_opt.uq.sbc import prior_draw, rank_coverage, ranks
from scipy.stats import chi2 as chi2_dist

RESULTS = Path(__file__).resolve().parents[1] / "results" / "uq"
FIELDS = ["case", "model", "dim", "sampler", "converged", "reason", "draws", "seconds",
          "ess_bulk_min", "ess_tail_min", "ess_per_second", "rhat_max", "tau",
          "bounces_per_iteration", "coverage_50", "coverage_90", "coverage_95"]


def row_from(case, model, res):
    d = res.diagnostics
    cov = d.coverage or {}
    return {"case": case, "model": model, "dim": d.dim, "sampler": d.sampler,
            "converged": d.reliable, "reason": d.reason, "draws": d.n_draws,
            "seconds": d.seconds, "ess_bulk_min": d.ess_bulk_min,
            "ess_tail_min": d.ess_tail_min, "ess_per_second": d.ess_per_second,
            "rhat_max": d.rhat_max, "tau": d.tau,
            "bounces_per_iteration": res.chains.info.get("bounces_per_iteration", ""),
            "coverage_50": cov.get(0.5), "coverage_90": cov.get(0.9),
            "coverage_95": cov.get(0.95)}


def compare(case, problem, args, rows, log):
    """Every sampler on one posterior."""
    post = build_posterior(problem)
    model = problem.meta["model"]
    for sampler in ("cone-gibbs", "exact-hmc", "emcee"):
        t0 = time.perf_counter()
        if sampler == "emcee":
            settings = es.EmceeSettings(seed=args.seed, time_limit=args.emcee_time,
                                        force=args.force_emcee)
            res = run_uq(post, "emcee", emcee_settings=settings, progress=True)
        else:
            budget = args.hmc_time if sampler == "exact-hmc" else args.gibbs_time
            res = run_uq(post, sampler, seed=args.seed, time_limit=budget, progress=True)
        rows.append(row_from(case, model, res))
        log(rows[-1], time.perf_counter() - t0)


def sbc(args, log_line):
    """Simulation-based calibration (module docstring, part 2); returns the summary dict."""
    base = posterior_spec(scene="tiny", model="linear", noise=0.01, seed=args.seed,
                          data="model").build()
    post0 = build_posterior(base)
    sigma = post0.sigma
    A = base.A.toarray() if hasattr(base.A, "toarray") else np.asarray(base.A)
    rng = np.random.default_rng([args.seed, 14])
    S, thin = args.sbc_ranks, args.sbc_thin
    per_rep, per_rep_hpd, taus, all_ranks = [], [], [], []
    t0 = time.perf_counter()
    for r in range(args.sbc):
        x = prior_draw(rng, post0)
        y = A @ x + sigma * rng.standard_normal(A.shape[0])
        p = Problem(A=A, y=y, n_components=base.n_components, I_max=base.I_max,
                    rho_max=base.rho_max, lam=base.lam, tikhonov_diag=base.tikhonov_diag,
                    constraints=base.constraints, image_shape=base.image_shape, x_true=x,
                    meta={"noise_sigma": sigma})
        post = build_posterior(p)
        cs = sample_posterior(post, S * thin, n_chains=1, seed=1000 + r, warmup=args.sbc_warmup)
        chain = cs.chains[0]
        taus.append(float(np.nanmax(integrated_time(cs.chains))))
        thinned = chain[thin - 1::thin]
        per_rep.append([v for v in rank_coverage(thinned, x, LEVELS).values()])
        all_ranks.append(ranks(thinned, x))
        lower, upper = p.constraint_set.entry_bounds(p.n)
        cov = coverage(chain, x, LEVELS, lower=lower, upper=upper)
        per_rep_hpd.append([cov[lv] for lv in LEVELS])
        log_line(f"SBC replicate {r + 1}/{args.sbc}: rank coverage "
                 + " ".join(f"{v:.3f}" for v in per_rep[-1]) + ", HPD coverage "
                 + " ".join(f"{v:.3f}" for v in per_rep_hpd[-1]) + f", tau {taus[-1]:.1f}")
    per_rep, per_rep_hpd = np.array(per_rep), np.array(per_rep_hpd)
    n_pairs = per_rep.shape[0] * base.n
    counts = np.bincount(np.concatenate(all_ranks) * 8 // (S + 1), minlength=8)
    chi2 = float(np.sum((counts - n_pairs / 8) ** 2 / (n_pairs / 8)))
    out = {"replicates": int(per_rep.shape[0]), "unknowns": base.n, "ranks": S, "thin": thin,
           "warmup": args.sbc_warmup, "draws_per_replicate": S * thin,
           "tau_max_median": float(np.median(taus)), "tau_max_max": float(np.max(taus)),
           "rank_histogram_8_bins": counts.tolist(), "rank_chi2_7dof": chi2,
           "rank_chi2_pvalue": float(chi2_dist.sf(chi2, 7)),
           "seconds": time.perf_counter() - t0, "levels": {}}
    for j, lv in enumerate(LEVELS):
        band_pairs = 2 * np.sqrt(lv * (1 - lv) / n_pairs)
        row = {"nominal": lv, "band_2sigma_binomial": float(band_pairs)}
        for name, arr in (("rank", per_rep), ("hpd", per_rep_hpd)):
            cov = float(arr[:, j].mean())
            band_reps = 2 * arr[:, j].std(ddof=1) / np.sqrt(len(arr)) if len(arr) > 1 \
                else float("nan")
            row[name] = {"coverage": cov, "within_binomial": bool(abs(cov - lv) <= band_pairs),
                         "band_2sigma_replicates": float(band_reps),
                         "within_replicates": bool(abs(cov - lv) <= band_reps)}
        out["levels"][str(lv)] = row
    return out


def thesis(args, log_line):
    """Part 3: time one chunk per chain, run or refuse against the budget."""
    t0 = time.perf_counter()
    problem = posterior_spec(scene="thesis", model="linear", noise=0.01, seed=args.seed).build()
    post = build_posterior(problem)
    built = time.perf_counter() - t0
    sampler = ConeGibbs(post)
    x = post.initial_points(np.random.default_rng([args.seed, 1]), 1)[0]
    t1 = time.perf_counter()
    _, first = sampler._run_chunk(x, CHUNK, 0)
    first_per_iter = (time.perf_counter() - t1) / CHUNK
    t1, c1 = time.perf_counter(), time.process_time()
    _, second = sampler._run_chunk(x, CHUNK, 1)
    per_iter = (time.perf_counter() - t1) / CHUNK
    cpu_per_iter = (time.process_time() - c1) / CHUNK
    n_samples = 3000
    iters = 4 * (n_samples + n_samples // 10)
    projected = per_iter * iters
    out = {"unknowns": problem.n, "build_seconds": built, "setup_seconds": sampler.setup_seconds,
           "block_pixels": sampler.block_pixels,
           "scale_blocks_per_iteration": float(second[5] / CHUNK),
           "first_chunk_seconds_per_iteration": first_per_iter,
           "first_chunk_bounces_per_iteration": float(first[0] / CHUNK),
           "seconds_per_iteration": per_iter, "cpu_seconds_per_iteration": cpu_per_iter,
           "bounces_per_iteration": float(second[0] / CHUNK),
           "projected_seconds": projected, "budget": args.thesis_budget,
           "load_average": os.getloadavg()[0],
           "projection_assumes": f"4 chains x {n_samples + n_samples // 10} iterations "
                                 f"(the tiny scene's tau; the thesis scene's is not measured)"}
    log_line(f"thesis linear: built in {built:.0f} s, {per_iter * 1e3:.0f} ms per iteration "
             f"(cpu {cpu_per_iter * 1e3:.0f} ms; first chunk {first_per_iter * 1e3:.0f} ms), "
             f"projected {projected:.0f} s for 4 x {n_samples} draws")
    if projected > args.thesis_budget:
        out["refused"] = (f"refused: projected {projected:.0f} s (measured {per_iter:.3f} s per "
                          f"iteration, {cpu_per_iter:.3f} s of it CPU, x {iters} iterations) "
                          f"exceeds the {args.thesis_budget:g} s budget")
        return out, None
    res = run_uq(post, "cone-gibbs", n_samples=n_samples, seed=args.seed,
                 time_limit=args.thesis_budget, progress=True)
    return out, row_from("thesis 30x30", "linear", res)


def fmt(v):
    if isinstance(v, float):
        return "n/a" if not np.isfinite(v) else f"{v:.3g}"
    return "" if v is None else str(v)


def write(out_dir, rows, sbc_out, thesis_out, header):
    out_dir.mkdir(parents=True, exist_ok=True)
    with open(out_dir / "bench_uq.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in FIELDS})
    (out_dir / "bench_uq.json").write_text(json.dumps(
        {"rows": rows, "sbc": sbc_out, "thesis": thesis_out}, indent=1, default=str))
    cols = ["case", "model", "dim", "sampler", "converged", "ess_per_second", "ess_bulk_min",
            "ess_tail_min", "seconds", "draws", "rhat_max", "tau", "bounces_per_iteration",
            "coverage_90"]
    lines = [header, "", "## ESS per second, same posteriors", "",
             "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(fmt(r.get(c)) for c in cols) + " |" for r in rows]
    lines += ["", "Reasons for every run that did not converge:", ""]
    lines += [f"- {r['case']} / {r['sampler']}: {r['reason']}" for r in rows if not r["converged"]]
    if sbc_out:
        lines += ["", f"## SBC, tiny linear model ({sbc_out['replicates']} replicates x "
                  f"{sbc_out['unknowns']} unknowns; one chain per replicate, "
                  f"{sbc_out['warmup']} warm-up + {sbc_out['draws_per_replicate']} draws thinned "
                  f"by {sbc_out['thin']} to {sbc_out['ranks']}; worst-unknown tau median "
                  f"{sbc_out['tau_max_median']:.1f}, max {sbc_out['tau_max_max']:.1f}; "
                  f"{sbc_out['seconds']:.0f} s)", "",
                  "Rank coverage: truth between the j-th and (S+1-j)-th of the S thinned draws "
                  "(exactly nominal for an exact sampler). HPD coverage: shortest-window "
                  "intervals from all draws of the chain (biased low by the finite sample).", "",
                  "| level | rank coverage | within binomial | within replicate-level | "
                  "HPD coverage | within binomial | binomial 2 sigma (n = pairs) | "
                  "replicate-level 2 sigma (rank) |", "|---|---|---|---|---|---|---|---|"]
        for lv, v in sbc_out["levels"].items():
            rk, hp = v["rank"], v["hpd"]
            lines.append(f"| {lv} | {rk['coverage']:.4f} | {rk['within_binomial']} | "
                         f"{rk['within_replicates']} | {hp['coverage']:.4f} | "
                         f"{hp['within_binomial']} | ±{v['band_2sigma_binomial']:.4f} | "
                         f"±{rk['band_2sigma_replicates']:.4f} |")
        lines += ["", f"Rank histogram (8 bins, all pairs): {sbc_out['rank_histogram_8_bins']}, "
                  f"chi2 {sbc_out['rank_chi2_7dof']:.1f} on 7 dof, p = "
                  f"{sbc_out['rank_chi2_pvalue']:.3g}."]
    if thesis_out:
        lines += ["", "## Thesis scene, linear model", "",
                  "```", json.dumps(thesis_out, indent=1, default=str), "```"]
    (out_dir / "bench_uq.md").write_text("\n".join(lines) + "\n")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small budgets (smoke run)")
    ap.add_argument("--hmc-time", type=float, default=120.0, help="exact-hmc budget per case, s")
    ap.add_argument("--gibbs-time", type=float, default=300.0, help="cone-gibbs budget, s")
    ap.add_argument("--emcee-time", type=float, default=60.0, help="emcee budget per case, s")
    ap.add_argument("--force-emcee", action="store_true",
                    help="run emcee past its dimension limit (flagged unreliable)")
    ap.add_argument("--sbc", type=int, default=60, help="SBC replicates (0: skip)")
    ap.add_argument("--sbc-ranks", type=int, default=79,
                    help="SBC: thinned draws per replicate (S + 1 a multiple of 40)")
    ap.add_argument("--sbc-thin", type=int, default=30,
                    help="SBC: keep every k-th draw (well above the chain's tau)")
    ap.add_argument("--sbc-warmup", type=int, default=300)
    ap.add_argument("--skip-thesis", action="store_true")
    ap.add_argument("--thesis-budget", type=float, default=600.0)
    ap.add_argument("--models", default="linear,known-angle,intensity")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    if args.quick:
        args.hmc_time, args.emcee_time, args.sbc, args.sbc_thin = 10.0, 10.0, 3, 5
        args.skip_thesis = True
    rows = []

    def log_line(text):
        print(text, flush=True)

    def log(r, wall):
        log_line(f"{r['case']:>18s} {r['sampler']:10s} d={r['dim']:4d} "
                 f"converged={r['converged']!s:5s} ess/s={fmt(r['ess_per_second']):>8s} "
                 f"tau={fmt(r['tau']):>7s} wall={wall:.0f}s  {r['reason'][:90]}")

    tiny = forward.load_scene("tiny")
    for model in args.models.split(","):
        compare(f"tiny 8x8 {model}", posterior_spec(scene=tiny, model=model, noise=0.01,
                                                    seed=args.seed).build(),
                args, rows, log)
    sbc_out = sbc(args, log_line) if args.sbc > 0 else None
    thesis_out = None
    if not args.skip_thesis:
        thesis_out, row = thesis(args, log_line)
        if row is not None:
            rows.append(row)
            log(row, row["seconds"])
    header = (f"# cone-gibbs vs exact HMC vs emcee on the reconstruction posterior\n\n"
              f"Scene tiny (8x8 monitor), noise 1% of max s0, lam 1e-4 (relative), image "
              f"smiley, seed {args.seed}; 4 chains / ensembles; each sampler at its defaults "
              f"(cone-gibbs 3000 draws per chain, exact-hmc 1000 within {args.hmc_time:g} s, "
              f"emcee {args.emcee_time:g} s{', forced' if args.force_emcee else ''}). "
              f"Machine: 2 cores shared with other jobs (load varies: compare within a run). "
              f"`python experiments/bench_uq.py` reproduces it.")
    write(args.out, rows, sbc_out, thesis_out, header)
    print(f"wrote {args.out / 'bench_uq.md'}, .csv, .json")
    return rows, sbc_out, thesis_out


if __name__ == "__main__":
    main()
