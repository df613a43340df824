"""Bias of the unadjusted Langevin samplers against a converged exact reference (issue 23).

Scenes (``--scene``):

* ``glossy16``: the 16 x 16 glossy-close of :mod:`sbc_glossy16` (24 x 24 wall patches, data
  from the inverting LTM, noise 0.01, relative Tikhonov 1e-4), linear model (768 unknowns),
  replicate 0's posterior (the same truth and data as that script's bias part);
* ``tiny``: the tiny scene's linear model (192 unknowns, noise 0.01; as bench_samplers.py).

Stages (``--stage``):

1. ``reference``: cone-gibbs (exact) from dispersed starts, ``--ref-chains`` chains of
   ``--ref-draws`` kept draws, the chains split over ``--workers`` processes; ``--extend``
   extends a saved reference from its chains' last states. Saved as an npz (chains thinned by
   ``--ref-thin`` and the diagnostics) to ``--ref`` (default /tmp/polnlos-bias/ref_<scene>.npz;
   ``compare`` saves its summaries, mean, std and 90% interval per unknown for all chains and
   for each half, as results/uq/bias_ref_<scene>.npz and falls back to that file).
2. ``compare``: loads the reference and runs, side by side in one run, SK-ROCK and MYULA at
   their defaults (step, MY width), SK-ROCK at the ``--my-widths`` given, and the
   Richardson-Romberg extrapolation over two MY widths (:mod:`polnlos_opt.uq.extrapolate`),
   each against the reference: medians over unknowns of |mean - mean_ref| / width_ref,
   |std / std_ref - 1| and |width / width_ref - 1| (90% highest-density intervals, as
   bench_samplers.bias). The floor of the comparison is the reference's own two halves
   (chains 1..C/2 against C/2+1..C). Writes bias_<scene>.md/.csv/.json into ``--out``.

    python experiments/sampler_bias.py --scene glossy16 --stage reference --ref-draws 4500
    python experiments/sampler_bias.py --scene glossy16 --stage reference --ref-draws 3000 \
        --extend --segment 1
    python experiments/sampler_bias.py --scene glossy16 --stage compare
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import forward  # noqa: E402
from common import at_grid, dump_json, markdown_table, write_table, write_text  # noqa: E402
from polnlos_opt.uq import build_posterior, posterior_spec  # noqa: E402
from polnlos_opt.uq.diagnostics import bias_against as bias, summaries  # noqa: E402

RESULTS = Path(__file__).resolve().parents[1] / "results" / "uq"
TMP = Path("/tmp/polnlos-bias")


def scene_problem(scene: str):
    """The linear-model problem of ``scene`` (module docstring)."""
    if scene == "tiny":
        return posterior_spec(scene="tiny", noise=0.01).build()
    if scene != "glossy16":
        raise SystemExit(f"--scene: tiny or glossy16, got {scene!r}")
    from sbc_glossy16 import replicate_problem

    from polnlos_opt.uq.sbc import prior_draw

    sc = at_grid(forward.load_scene("glossy-close"), 16, 24)
    base = posterior_spec(scene=sc, model="linear", weight=1e-4, noise=0.01, seed=0,
                          data="model").build()
    post0 = build_posterior(base)
    A = base.A.toarray() if hasattr(base.A, "toarray") else np.asarray(base.A)
    rng = np.random.default_rng([0, 23, 16])  # sbc_glossy16's replicate 0 (seed 0)
    x = prior_draw(rng, post0)
    y = A @ x + post0.sigma * rng.standard_normal(A.shape[0])
    return replicate_problem(base, x, y, post0.sigma)


def summary(flat: np.ndarray, problem) -> dict:
    """Mean, std and 90% interval per unknown (:func:`polnlos_opt.uq.diagnostics.summaries`)."""
    return summaries(flat, problem.constraint_set.entry_bounds(problem.n), (0.9,))


# --- stage 1: the exact reference --------------------------------------------------------------

def _ref_worker(args):
    scene, n_draws, n_chains, seed, warmup, x0 = args
    from polnlos_opt.uq.cone_gibbs import ConeGibbs

    p = scene_problem(scene)
    post = build_posterior(p)
    if x0 is None:
        x0 = post.initial_points(np.random.default_rng([seed, 1]), n_chains)
    cs = ConeGibbs(post).sample(n_draws, n_chains=n_chains, warmup=warmup, seed=seed, x0=x0)
    return cs.chains, cs.seconds, cs.info


def reference(args) -> int:
    from polnlos_opt.uq.cone_gibbs import diagnose
    from polnlos_opt.uq.exact_hmc import ChainSet

    path = Path(args.ref or TMP / f"ref_{args.scene}.npz")
    path.parent.mkdir(parents=True, exist_ok=True)
    old = None
    if args.extend:
        old = np.load(path)
        starts = old["last"]
        C = starts.shape[0]
    else:
        C, starts = args.ref_chains, None
    W = max(1, min(args.workers, C))
    groups = np.array_split(np.arange(C), W)
    jobs = [(args.scene, args.ref_draws, len(g), 1000 * (args.segment + 1) + i,
             0 if starts is not None else args.ref_warmup,
             None if starts is None else starts[g]) for i, g in enumerate(groups)]
    t0 = time.perf_counter()
    with mp.get_context("fork").Pool(W) as pool:
        out = pool.map(_ref_worker, jobs)
    wall = time.perf_counter() - t0
    chains = np.concatenate([o[0] for o in out], axis=0)
    thin = args.ref_thin
    kept = chains[:, thin - 1::thin]
    if old is not None:
        kept = np.concatenate([old["chains"], kept], axis=1)
    p = scene_problem(args.scene)
    seconds = float(sum(o[1] for o in out))
    seconds += float(old["cpu_seconds"]) if old is not None else 0.0
    # diagnostics on the kept (thinned) chains: R-hat and ESS per kept draw x thin
    cs = ChainSet(chains=kept, seconds=seconds, sampler="cone-gibbs", acceptance=1.0,
                  info={})
    d = diagnose(cs, p.x_true)
    draws = kept.shape[1] * thin
    print(f"reference {args.scene}: {C} chains x {draws} draws (kept every {thin}), "
          f"wall {wall:.0f} s this segment, R-hat {d.rhat_max:.4f}, bulk ESS "
          f"{d.ess_bulk_min:.0f}, tail ESS {d.ess_tail_min:.0f}, tau(kept) {d.tau:.1f}, "
          f"converged {d.reliable}: {d.reason}", flush=True)
    np.savez(path, chains=kept, last=chains[:, -1], thin=thin, cpu_seconds=seconds,
             rhat_max=d.rhat_max, ess_bulk_min=d.ess_bulk_min, ess_tail_min=d.ess_tail_min,
             tau_iterations=d.tau * thin, draws_per_chain=draws, converged=d.reliable,
             reason=d.reason, scene=args.scene)
    print(f"saved {path}", flush=True)
    return 0


# --- stage 2: the samplers against it -----------------------------------------------------------

META = ("rhat_max", "ess_bulk_min", "ess_tail_min", "tau_iterations", "draws_per_chain",
        "converged", "cpu_seconds")
#: summary key -> its name in the saved reference files (results/uq/bias_ref_<scene>.npz)
PARTS = {"mean": "mean", "std": "std", (0.9, "lower"): "lo", (0.9, "upper"): "hi"}


def load_reference(path: Path, problem, scene: str) -> tuple[dict, dict, dict]:
    """(summary of all chains, meta, floor row: the reference's two halves against each
    other). From the chains at ``path`` when present (then also saved, summaries only, as
    results/uq/bias_ref_<scene>.npz for later comparisons), else from that summary file."""
    small = RESULTS / f"bias_ref_{scene}.npz"
    if path.exists():
        z = np.load(path)
        chains = z["chains"]
        C = chains.shape[0]
        ref = summary(chains.reshape(-1, problem.n), problem)
        a = summary(chains[:C // 2].reshape(-1, problem.n), problem)
        b = summary(chains[C // 2:].reshape(-1, problem.n), problem)
        meta = {k: (z[k].item() if z[k].ndim == 0 else z[k]) for k in META}
        meta["chains"] = C
        np.savez(small, **{f"{pre}{name}": s[k] for pre, s in (("", ref), ("a_", a), ("b_", b))
                           for k, name in PARTS.items()}, **meta)
    elif small.exists():
        z = np.load(small)
        ref, a, b = ({k: z[f"{pre}{name}"] for k, name in PARTS.items()}
                     for pre in ("", "a_", "b_"))
        meta = {k: z[k].item() for k in META + ("chains",)}
        C = meta["chains"]
    else:
        raise SystemExit(f"{path}: no reference; run --stage reference first")
    floor = {"sampler": "cone-gibbs", "method": f"exact: chains 1-{C // 2} against "
             f"{C // 2 + 1}-{C} (the floor)", **bias(a, b)}
    return ref, meta, floor


def _run_row(label, method, run, ref, problem, width, seconds, stages=None):
    d = run.diagnostics
    row = {"sampler": label, "method": method, "my_width": width, "converged": d.converged,
           "seconds": seconds, "stages": stages or run.chains.info.get("stages"),
           "draws": d.n_draws, "ess_bulk_min": d.ess_bulk_min, "rhat_max": d.rhat_max,
           "reason": d.reason}
    if run.chains.flat.shape[0]:
        row.update(bias(summary(run.chains.flat, problem), ref))
    return row


def compare(args) -> int:
    from polnlos_opt.uq import UQRun
    from polnlos_opt.uq.extrapolate import extrapolated_run
    from polnlos_opt.uq.langevin import diagnose, sample
    from polnlos_opt.uq.langevin_target import MY_WIDTH, LangevinTarget

    p = scene_problem(args.scene)
    ref, meta, floor = load_reference(Path(args.ref or TMP / f"ref_{args.scene}.npz"), p,
                                      args.scene)
    print(f"reference: {meta}", flush=True)
    rows = [floor]
    print(floor, flush=True)
    budget = args.budget
    runs = [("skrock", w, budget) for w in args.rr_widths]
    if args.myula_budget > 0 and args.myula_rr:
        runs.append(("myula", MY_WIDTH, args.myula_budget))
    for sampler, w, limit in runs:  # each: the coupled fine (w) and coarse (2 w) runs and RR
        t0 = time.perf_counter()
        ex = extrapolated_run(p, sampler, my_width=w, seed=3, time_limit=limit)
        secs = time.perf_counter() - t0
        tag = " (default)" if w == MY_WIDTH else ""
        rows.append(_run_row(sampler, f"MY width {w:g}{tag}", ex.runs[0], ref, p, w,
                             ex.runs[0].chains.seconds))
        if len(ex.runs) > 1:
            rows.append(_run_row(sampler, f"MY width {2 * w:g} (coupled to {w:g})",
                                 ex.runs[1], ref, p, 2 * w, ex.runs[1].chains.seconds))
        rr = {"mean": ex.mean, "std": ex.std, (0.9, "lower"): ex.intervals[0.9][0],
              (0.9, "upper"): ex.intervals[0.9][1]}
        row = {"sampler": sampler, "method": f"Richardson-Romberg over MY widths {w:g}, "
               f"{2 * w:g}", "my_width": w, "converged": ex.converged,
               "seconds": sum(r.chains.seconds for r in ex.runs), "wall_s": secs,
               "stages": ex.runs[0].chains.info.get("stages"), "reason": ex.reason}
        if ex.info.get("combined"):
            row.update(bias(rr, ref))
        rows.append(row)
        for r in rows[-3:]:
            print(r, flush=True)
    for w in args.my_widths:
        t0 = time.perf_counter()
        tg = LangevinTarget(p, my_width=w)
        cs = sample(tg, "skrock", seed=3, time_limit=budget)
        run = UQRun(tg, cs, diagnose(cs, tg, p.x_true, budget))
        rows.append(_run_row("skrock", f"MY width {w:g}", run, ref, p, w, cs.seconds))
        rows[-1]["wall_s"] = time.perf_counter() - t0
        print(rows[-1], flush=True)
    if args.myula_budget > 0 and not args.myula_rr:
        t0 = time.perf_counter()
        tg = LangevinTarget(p)
        cs = sample(tg, "myula", seed=3, time_limit=args.myula_budget)
        run = UQRun(tg, cs, diagnose(cs, tg, p.x_true, args.myula_budget))
        rows.append(_run_row("myula", f"MY width {MY_WIDTH:g} (default)", run, ref, p,
                             MY_WIDTH, cs.seconds))
        rows[-1]["wall_s"] = time.perf_counter() - t0
        print(rows[-1], flush=True)
    default = next((r for r in rows if r["sampler"] == "skrock"
                    and r["method"].endswith("(default)")), None)
    for r in rows:
        if "bias_mean" in r and r["sampler"] != "cone-gibbs":
            r["goal_met"] = bool(r["bias_mean"] <= 0.05 and r["bias_width"] <= 0.05)
        if default and r.get("seconds"):
            r["cost_vs_default"] = r["seconds"] / default["seconds"]
    out = Path(args.out)
    stem = f"bias_{args.scene}{args.tag}"
    write_table(rows, out / f"{stem}.csv")
    load = os.getloadavg()
    dump_json({"scene": args.scene, "unknowns": p.n, "reference": meta, "rows": rows,
               "load_average": load, "argv": sys.argv[1:]}, out / f"{stem}.json")
    cols = ["sampler", "method", "converged", "seconds", "wall_s", "cost_vs_default", "stages",
            "draws", "ess_bulk_min", "rhat_max", "bias_mean", "bias_std", "bias_width",
            "width_ratio_median", "goal_met"]
    text = [f"# Unadjusted samplers' bias against the exact sampler: {args.scene} "
            f"({p.n} unknowns, linear model)", "",
            f"`python experiments/sampler_bias.py {' '.join(sys.argv[1:])}` (load average "
            + ", ".join(f"{v:.1f}" for v in load) + " at the end, 2 cores)", "",
            f"Reference: cone-gibbs, {meta['chains']} chains x {meta['draws_per_chain']} draws "
            f"(R-hat {meta['rhat_max']:.4f}, bulk ESS {meta['ess_bulk_min']:.0f}, tail ESS "
            f"{meta['ess_tail_min']:.0f}, tau {meta['tau_iterations']:.0f} iterations, "
            f"converged {meta['converged']}). Bias = medians over unknowns of |mean - mean_ref| "
            f"/ width_ref, |std / std_ref - 1|, |width / width_ref - 1| (90% highest-density "
            f"intervals); goal <= 0.05 for mean and width.", "",
            markdown_table(rows, cols, {k: "{:.3g}" for k in (
                "seconds", "wall_s", "cost_vs_default", "ess_bulk_min", "rhat_max", "bias_mean",
                "bias_std", "bias_width", "width_ratio_median", "my_width")}),
            "Reasons:", ""] + [f"- {r['sampler']} {r['method']}: {r.get('reason', '')}"
                               for r in rows if r.get("reason")]
    write_text("\n".join(text), out / f"{stem}.md")
    print("\n".join(text))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default="glossy16", help="glossy16 or tiny")
    ap.add_argument("--stage", default="compare", help="reference or compare")
    ap.add_argument("--ref", default=None, help="reference npz path")
    ap.add_argument("--ref-draws", type=int, default=6000, help="per chain (this segment)")
    ap.add_argument("--ref-chains", type=int, default=8)
    ap.add_argument("--ref-warmup", type=int, default=500)
    ap.add_argument("--ref-thin", type=int, default=5)
    ap.add_argument("--extend", action="store_true", help="continue a saved reference")
    ap.add_argument("--segment", type=int, default=0, help="seed offset of an extension")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--budget", type=float, default=300.0, help="per SK-ROCK run, s")
    ap.add_argument("--rr-widths", type=float, nargs="*", default=[0.03],
                    help="MY widths w of the Richardson-Romberg runs (w and 2 w, coupled)")
    ap.add_argument("--my-widths", type=float, nargs="*", default=[0.015],
                    help="further plain SK-ROCK runs at these MY widths")
    ap.add_argument("--myula-budget", type=float, default=0.0, help="MYULA's budget, s; 0: skip")
    ap.add_argument("--myula-rr", action="store_true",
                    help="MYULA as two coupled runs and their Richardson-Romberg summaries "
                         "(the coarse run costs as much as the fine one: same step)")
    ap.add_argument("--tag", default="", help="suffix of the output files' names")
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args(argv)
    if args.stage == "reference":
        return reference(args)
    return compare(args)


if __name__ == "__main__":
    raise SystemExit(main())
