"""Benchmark: exact HMC vs emcee on the reconstruction posterior, and where emcee breaks.

1. Side by side: ESS per second of each sampler on the 8 x 8 known-angle problem (scene
   'tiny', 64 unknowns) and on the thesis scene's reduced model (known-angle, 900 unknowns).
2. Dimension sweep: the 'tiny' scene with coarser/finer monitor grids (2x2 ... 16x16 pixels
   over the same 0.24 m screen: d = 4, 16, 64, 256), known-angle model; emcee is forced past
   its dimension limit and judged against a long exact-HMC reference (error of its posterior
   means in reference standard deviations, ratio of its standard deviations).

ESS is arviz's minimum bulk ESS over the unknowns; seconds are sampling wall time only
(posterior building and the HMC set-up excluded). Writes results/bench_uq.csv and .md.

    python experiments/bench_uq.py [--quick] [--emcee-time S] [--skip-thesis]
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

import numpy as np

import forward
from polnlos_opt.uq import build_posterior, run_uq, uq_problem
from polnlos_opt.uq import emcee_sampler as es

RESULTS = Path(__file__).resolve().parents[1] / "results"
FORCE_DIM = 256
FIELDS = ["case", "dim", "sampler", "param", "walkers", "reliable", "reason", "seconds",
          "ess_bulk_min", "ess_tail_min", "ess_per_second", "acceptance", "tau", "n_over_tau",
          "rhat_max", "coverage_50", "coverage_90", "coverage_95", "mean_err_max_sd",
          "sd_ratio_min", "sd_ratio_max", "bounces_per_iteration"]


def grid_scene(k: int):
    base = forward.load_scene("tiny")
    return base.with_changes(monitor={"rows": k, "cols": k, "pixel_pitch": 0.24 / k})


def row_from(case, res, reference=None, param="", walkers=""):
    d = res.diagnostics
    cov = d.coverage or {}
    row = {"case": case, "dim": d.dim, "sampler": d.sampler, "param": param, "walkers": walkers,
           "reliable": d.reliable, "reason": d.reason, "seconds": d.seconds,
           "ess_bulk_min": d.ess_bulk_min, "ess_tail_min": d.ess_tail_min,
           "ess_per_second": d.ess_per_second, "acceptance": d.acceptance, "tau": d.tau,
           "n_over_tau": d.n_over_tau, "rhat_max": d.rhat_max, "coverage_50": cov.get(0.5),
           "coverage_90": cov.get(0.9), "coverage_95": cov.get(0.95),
           "bounces_per_iteration": res.chains.info.get("bounces_per_iteration", "")}
    flat = res.chains.flat
    if reference is not None and flat.shape[0] > 0:
        ref_mean, ref_sd = reference.mean(0), reference.std(0)
        row["mean_err_max_sd"] = float(np.max(np.abs(flat.mean(0) - ref_mean) / ref_sd))
        ratio = flat.std(0) / ref_sd
        row["sd_ratio_min"], row["sd_ratio_max"] = float(ratio.min()), float(ratio.max())
    return row


def run_case(case, problem, hmc_samples, emcee_time, seed, rows, log):
    post = build_posterior(problem)
    t0 = time.perf_counter()
    hmc = run_uq(post, "exact-hmc", n_samples=hmc_samples, n_chains=4, seed=seed,
                 time_limit=1800.0)
    rows.append(row_from(case, hmc, hmc.chains.flat))
    log(rows[-1], time.perf_counter() - t0)
    # forced past its limit up to FORCE_DIM to show how it fails; beyond, the refusal is recorded
    settings = es.EmceeSettings(seed=seed, time_limit=emcee_time, force=problem.n <= FORCE_DIM)
    t0 = time.perf_counter()
    em = run_uq(post, "emcee", emcee_settings=settings)
    rows.append(row_from(case, em, hmc.chains.flat, param=em.diagnostics.info.get("param", ""),
                         walkers=em.diagnostics.info.get("walkers", "")))
    log(rows[-1], time.perf_counter() - t0)


def fmt(v):
    if isinstance(v, float):
        return "n/a" if not np.isfinite(v) else f"{v:.3g}"
    return "" if v is None else str(v)


def write(rows, header):
    RESULTS.mkdir(exist_ok=True)
    with open(RESULTS / "bench_uq.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in FIELDS})
    cols = ["case", "dim", "sampler", "reliable", "ess_per_second", "ess_bulk_min", "seconds",
            "acceptance", "tau", "n_over_tau", "rhat_max", "coverage_90", "mean_err_max_sd",
            "sd_ratio_min", "sd_ratio_max"]
    lines = [header, "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        lines.append("| " + " | ".join(fmt(r.get(c)) for c in cols) + " |")
    lines += ["", "Reasons for every unreliable run:", ""]
    lines += [f"- {r['case']} / {r['sampler']}: {r['reason']}" for r in rows if not r["reliable"]]
    lines += ["", "mean_err_max_sd: largest |emcee mean - HMC mean| / HMC sd over the unknowns; "
              "sd_ratio: emcee sd / HMC sd (1 is right). coverage_90: fraction of the true "
              "unknowns (a test image, not a prior draw) inside their 90% intervals.", ""]
    (RESULTS / "bench_uq.md").write_text("\n".join(lines))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small budgets (smoke run)")
    ap.add_argument("--emcee-time", type=float, default=240.0, help="emcee budget per case, s")
    ap.add_argument("--skip-thesis", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    emcee_time = 20.0 if args.quick else args.emcee_time
    rows = []

    def log(r, wall):
        print(f"{r['case']:>22s} {r['sampler']:9s} d={r['dim']:4d} reliable={r['reliable']!s:5s} "
              f"ess/s={fmt(r['ess_per_second']):>8s} tau={fmt(r['tau']):>7s} "
              f"acc={fmt(r['acceptance']):>5s} wall={wall:.0f}s  {r['reason'][:90]}", flush=True)

    # 1. side by side
    tiny = uq_problem(forward.load_scene("tiny"), "known-angle", noise=0.01, seed=args.seed)
    run_case("tiny 8x8 known-angle", tiny, 200 if args.quick else 1000, emcee_time, args.seed,
             rows, log)
    if not args.skip_thesis:
        t0 = time.perf_counter()
        thesis = uq_problem(forward.load_scene("thesis"), "known-angle", noise=0.01,
                            seed=args.seed)
        print(f"thesis problem built in {time.perf_counter() - t0:.0f} s", flush=True)
        run_case("thesis 30x30 known-angle", thesis, 50 if args.quick else 1000, emcee_time,
                 args.seed, rows, log)
    # 2. dimension sweep
    for k in (2, 4, 16) if not args.quick else (2, 4):
        p = uq_problem(grid_scene(k), "known-angle", noise=0.01, seed=args.seed)
        run_case(f"sweep {k}x{k} known-angle", p, 200 if args.quick else 1000, emcee_time,
                 args.seed, rows, log)
    header = (f"# Exact HMC vs emcee on the reconstruction posterior\n\n"
              f"Known-angle model, noise 1% of max s0, lam 1e-4 (relative), image smiley, seed "
              f"{args.seed}; 4 chains / 4 ensembles; emcee budget {emcee_time:g} s per case, "
              f"forced past its dimension limit ({es.MAX_DIM}) up to {FORCE_DIM} unknowns. "
              f"The 8x8 case of the sweep is the 'tiny 8x8' row. Machine: 2 shared cores.")
    write(rows, header)
    print(f"wrote {RESULTS / 'bench_uq.csv'} and {RESULTS / 'bench_uq.md'}")


if __name__ == "__main__":
    main()
