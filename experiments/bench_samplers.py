"""Benchmark: the proximal Langevin samplers (SK-ROCK, MYULA, MALA) beside cone-gibbs (issue 23).

In one run, on this machine (BLAS threads as the samplers use them):

1. **bias against an exact sampler** on the tiny scene's linear model (192 unknowns): a long
   cone-gibbs run (exact) is the reference; each Langevin sampler at its defaults is compared
   on the posterior mean, the per-unknown standard deviation and the 90% highest-density
   interval width, as medians over unknowns of |difference| / the reference's interval width
   (mean) or / the reference's own value (std, width), for the projected draws the samplers
   report and for the raw chain states (the MY-regularised posterior itself). A sweep of the
   MY width shows how the bias scales.
2. **glossy-close** (linear model, 2,700 unknowns, ``polnlos uq --scene glossy-close``
   defaults): SK-ROCK with the pilot's projection, wall time including the problem and the
   Gram's eigendecomposition, ESS/s of the worst unknown, coverage of the truth; cone-gibbs
   beside it under the same budget; MALA (the adjusted sampler) with ``--mala-time``, and the
   bias of SK-ROCK against it when it converges. Uncertainty maps are written as PNGs.
3. **TV posterior** on glossy-close (TV on s0, relative weight ``--tv-weight``): SK-ROCK.
4. **large** (``--parts large``): glossy-close with a ``--large-size`` (64) monitor, 12,288
   unknowns, on the compressed operator; SK-ROCK on the factor's Gram, wall time end to end.

``--quick``: the tiny scene only with short budgets (the test suite runs it). Writes
samplers_<parts>.csv, .json, .md and maps_*.png into ``--out`` (default results/uq).

    python experiments/bench_samplers.py [--quick] [--parts tiny,glossy,tv] [--mala-time S]
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import time
from pathlib import Path

import numpy as np

from polnlos_opt.uq import build_posterior, posterior_spec, run_uq
from polnlos_opt.uq.cone_gibbs import diagnose as cg_diagnose
from polnlos_opt.uq.cone_gibbs import sample_posterior
from polnlos_opt.uq.diagnostics import bias_against, summaries
from polnlos_opt.uq.langevin_target import LangevinTarget

RESULTS = Path(__file__).resolve().parents[1] / "results" / "uq"
FIELDS = ["case", "sampler", "unknowns", "converged", "reason", "chains", "draws", "stages",
          "rank", "gram_rank", "build_s", "compression_s",
          "step", "my_width", "pilot_tau", "projected_s", "setup_s", "seconds", "wall_s",
          "ess_bulk_min", "ess_tail_min", "ess_per_second", "rhat_max", "coverage_50",
          "coverage_90", "coverage_95", "reference", "bias_mean", "bias_std", "bias_width",
          "bias_mean_raw", "bias_std_raw", "bias_width_raw"]


def summary_of(flat, problem) -> dict:
    """Mean, std and 90% interval per unknown (:func:`polnlos_opt.uq.diagnostics.summaries`)."""
    return summaries(flat, problem.constraint_set.entry_bounds(problem.n), (0.9,))


def bias(flat, ref, problem) -> tuple[float, float, float]:
    """(mean, std, width) bias of ``flat``'s summary against ``ref``'s
    (:func:`polnlos_opt.uq.diagnostics.bias_against`)."""
    b = bias_against(summary_of(flat, problem), ref)
    return b["bias_mean"], b["bias_std"], b["bias_width"]


def row_of(case, res, wall, setup, ref=None, raw=None, target=None):
    d, info = res.diagnostics, res.chains.info
    cov = d.coverage or {}
    row = {"case": case, "sampler": d.sampler, "unknowns": d.dim, "converged": d.reliable,
           "reason": d.reason, "chains": d.n_chains, "draws": d.n_draws,
           "stages": info.get("stages"), "step": info.get("step"),
           "my_width": None if target is None else float(np.sqrt(target.lam) / target.I),
           "pilot_tau": info.get("pilot_tau"), "projected_s": info.get("projected_seconds"),
           "setup_s": setup, "seconds": d.seconds, "wall_s": wall,
           "ess_bulk_min": d.ess_bulk_min, "ess_tail_min": d.ess_tail_min,
           "ess_per_second": d.ess_per_second, "rhat_max": d.rhat_max,
           "coverage_50": cov.get(0.5), "coverage_90": cov.get(0.9), "coverage_95": cov.get(0.95)}
    flat = res.chains.flat
    if ref is not None and flat.shape[0]:
        p = res.posterior.problem
        row["reference"] = ref[0]
        row["bias_mean"], row["bias_std"], row["bias_width"] = bias(flat, ref[1], p)
        if raw is not None and raw.shape[0]:
            row["bias_mean_raw"], row["bias_std_raw"], row["bias_width_raw"] = bias(raw, ref[1], p)
    print(f"  {case:28s} {d.sampler:10s} conv={d.reliable!s:5s} draws={d.n_draws:5d} "
          f"{d.seconds:7.1f}s ESS/s={d.ess_per_second:8.2f} R-hat={d.rhat_max:.4f} "
          f"bias(mean,std,width)=({row.get('bias_mean', float('nan')):.3f}, "
          f"{row.get('bias_std', float('nan')):.3f}, {row.get('bias_width', float('nan')):.3f})"
          f" | {d.reason[:110]}", flush=True)
    return row


def run_langevin(case, problem, sampler, time_limit, *, ref=None, my_width=None, seed=0):
    """One Langevin run at its defaults (as ``run_uq`` runs it), keeping the raw states too."""
    from polnlos_opt.uq import UQRun
    from polnlos_opt.uq.langevin import DEFAULT_CHAINS, diagnose, sample

    t0 = time.perf_counter()
    kw = {} if my_width is None else {"my_width": my_width}
    target = LangevinTarget(problem, **kw)
    setup = time.perf_counter() - t0
    cs = sample(target, sampler, n_chains=DEFAULT_CHAINS, seed=seed, time_limit=time_limit)
    res = UQRun(target, cs, diagnose(cs, target, problem.x_true, time_limit))
    wall = time.perf_counter() - t0
    raw = cs.info.pop("raw_chains", None) if ref is not None else None
    raw = None if raw is None else raw.reshape(-1, problem.n)
    return row_of(case, res, wall, setup, ref, raw, target), res


def maps(res, path, title):
    import matplotlib.pyplot as plt

    from polnlos_opt.uq import plots

    if res.chains.flat.shape[0] == 0:
        return None
    fig = plots.posterior_maps(res.chains.flat, res.posterior.problem, title=title)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return str(path)


def part_tiny(args, rows, figures):
    print("1. tiny scene (linear, 192 unknowns): bias against the exact cone-gibbs", flush=True)
    p = posterior_spec(scene="tiny", noise=0.01).build()
    post = build_posterior(p)
    t0 = time.perf_counter()
    cs = sample_posterior(post, args.ref_draws, n_chains=4, seed=11)
    d = cg_diagnose(cs, p.x_true)
    ref = summary_of(cs.flat, p)
    print(f"  reference cone-gibbs: {cs.chains.shape[1]} draws x 4 chains, "
          f"{time.perf_counter() - t0:.1f} s, converged={d.reliable}, ESS {d.ess_bulk_min:.0f}",
          flush=True)
    label = f"cone-gibbs ({args.ref_draws} draws x 4, ESS {d.ess_bulk_min:.0f})"
    t0 = time.perf_counter()
    res = run_uq(post, "cone-gibbs", time_limit=args.budget, seed=3)
    rows.append(row_of("tiny", res, time.perf_counter() - t0, 0.0, (label, ref)))
    for sampler in ("skrock", "myula", "mala"):
        row, res = run_langevin("tiny", p, sampler, args.budget, ref=(label, ref))
        rows.append(row)
        if sampler == "skrock":
            figures.append(maps(res, Path(args.out) / "maps_tiny_skrock.png",
                                "tiny, skrock (projected draws)"))
    for width in args.my_widths:
        row, _ = run_langevin(f"tiny, MY width {width:g}", p, "skrock", args.budget,
                              ref=(label, ref), my_width=width)
        rows.append(row)


def part_glossy(args, rows, figures):
    print("2. glossy-close (linear, 2700 unknowns): polnlos uq defaults, cone-gibbs, MALA",
          flush=True)
    t0 = time.perf_counter()
    p = posterior_spec(scene="glossy-close", noise=0.01).build()
    build = time.perf_counter() - t0
    row, sk = run_langevin("glossy-close", p, "skrock", args.glossy_time)
    row["wall_s"] += build
    row["setup_s"] += build
    rows.append(row)
    figures.append(maps(sk, Path(args.out) / "maps_glossy-close_skrock.png",
                        "glossy-close, skrock (defaults)"))
    if args.cone_gibbs_time > 0:
        t0 = time.perf_counter()
        post = build_posterior(p)
        setup = time.perf_counter() - t0
        res = run_uq(post, "cone-gibbs", time_limit=args.cone_gibbs_time)
        rows.append(row_of("glossy-close", res, time.perf_counter() - t0, setup))
    if args.mala_time > 0:
        row, ma = run_langevin("glossy-close", p, "mala", args.mala_time)
        rows.append(row)
        if ma.diagnostics.reliable and sk.chains.flat.shape[0]:
            ref = summary_of(ma.chains.flat, p)
            b = bias(sk.chains.flat, ref, p)
            rows[-2 - (args.cone_gibbs_time > 0)].update(
                reference="mala (converged)", bias_mean=b[0], bias_std=b[1], bias_width=b[2])


def part_tv(args, rows, figures):
    print(f"3. glossy-close TV posterior (TV on s0, relative weight {args.tv_weight:g})",
          flush=True)
    t0 = time.perf_counter()
    p = posterior_spec(scene="glossy-close", operator="dense", regulariser="tv",
                       weight=args.tv_weight, lam=1e-4).build()
    build = time.perf_counter() - t0
    row, res = run_langevin("glossy-close TV", p, "skrock", args.tv_time)
    row["wall_s"] += build
    rows.append(row)
    figures.append(maps(res, Path(args.out) / "maps_glossy-close_tv_skrock.png",
                        "glossy-close TV prior, skrock"))


def part_large(args, rows, figures):
    """glossy-close with an N x N monitor (N = --large-size, 64: 12,288 unknowns) on the
    compressed operator, as ``polnlos uq --operator auto`` builds it: SK-ROCK at its defaults
    on the compressed factor's Gram; wall time end to end (data, compression, Gram, sampling,
    diagnostics)."""
    from bench_compressed import scaled_scene

    N = args.large_size
    print(f"4. glossy-close {N} x {N} (linear, {3 * N * N} unknowns), compressed operator",
          flush=True)
    t0 = time.perf_counter()
    p = posterior_spec(scene=scaled_scene(N), noise=0.01).build()
    build = time.perf_counter() - t0
    c = p.meta.get("compression") or {}
    print(f"  problem: {build:.0f} s, operator {p.meta.get('operator')}, rank {c.get('rank')} "
          f"(sketch {c.get('sketch_size')}), seconds {c.get('seconds')}", flush=True)
    row, res = run_langevin(f"glossy-close {N}x{N}", p, "skrock",
                            max(args.large_time - build, 60.0))
    row["wall_s"] += build
    row["setup_s"] += build
    row.update(rank=c.get("rank"), build_s=build, compression_s=(c.get("seconds") or {}).get(
        "compression"), gram_rank=res.posterior.k)
    rows.append(row)
    figures.append(maps(res, Path(args.out) / f"maps_glossy-close{N}_skrock.png",
                        f"glossy-close {N} x {N}, skrock (defaults, compressed operator)"))


def write(out: Path, rows, figures, args):
    out.mkdir(parents=True, exist_ok=True)
    stem = "samplers_" + "_".join(x.strip() for x in args.parts.split(","))
    with open(out / f"{stem}.csv", "w", newline="") as f:
        w = csv.DictWriter(f, FIELDS, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    load = os.getloadavg()
    meta = {"quick": args.quick, "load_average": load, "figures": [f for f in figures if f]}
    (out / f"{stem}.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1,
                                                  default=float))
    cols = ["case", "sampler", "unknowns", "converged", "draws", "stages", "seconds", "wall_s",
            "ess_per_second", "rhat_max", "coverage_90", "bias_mean", "bias_std", "bias_width",
            "bias_width_raw"]

    def fmt(v):
        if v is None or (isinstance(v, float) and not np.isfinite(v)):
            return "-"
        return f"{v:.3g}" if isinstance(v, float) else str(v)
    lines = [f"Load average during the run: {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} "
             f"(2 cores).", "", "| " + " | ".join(cols) + " |",
             "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(fmt(r.get(c)) for c in cols) + " |" for r in rows]
    lines += ["", "Reasons:", ""] + [f"- {r['case']} / {r['sampler']}: {r['reason']}"
                                     for r in rows]
    (out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines[:len(rows) + 4]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--parts", default="tiny,glossy,tv")
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--budget", type=float, default=200.0, help="tiny-scene budget per run, s")
    ap.add_argument("--ref-draws", type=int, default=20000)
    ap.add_argument("--my-widths", type=float, nargs="*", default=[0.01])
    ap.add_argument("--glossy-time", type=float, default=300.0)
    ap.add_argument("--cone-gibbs-time", type=float, default=300.0)
    ap.add_argument("--mala-time", type=float, default=0.0)
    ap.add_argument("--tv-weight", type=float, default=1e-3)
    ap.add_argument("--tv-time", type=float, default=600.0)
    ap.add_argument("--large-size", type=int, default=64, help="monitor side of --parts large")
    ap.add_argument("--large-time", type=float, default=900.0,
                    help="--parts large: budget of problem build + sampling, s")
    args = ap.parse_args(argv)
    if args.quick:
        args.parts, args.budget, args.ref_draws, args.my_widths = "tiny", 10.0, 800, []
    Path(args.out).mkdir(parents=True, exist_ok=True)
    rows, figures = [], []
    parts = {"tiny": part_tiny, "glossy": part_glossy, "tv": part_tv, "large": part_large}
    for name in args.parts.split(","):
        parts[name.strip()](args, rows, figures)
    write(Path(args.out), rows, figures, args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
