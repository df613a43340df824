"""Benchmark: the samplers of the benchopt benchmark (``run_once`` solvers judged against the
reference posterior) on the default benchmark's sampler scene, beside the harness's runs.

Runs ``benchopt run benchmarks/benchopt -d tiny-3x3 -s emcee -s cone-gibbs -s exact-hmc -s skrock
-s myula -s mala`` once (empty caches, one BLAS thread, as the harness's workers; the samplers
skip the models the default benchmark does not schedule them on) and tabulates per model and
sampler: its claim, the recheck of its draws (converged), its mean and 90%-width errors
against the reference posterior (posterior stds; relative), the reference's MC error, the tier
reached and its time. With ``--harness DIR`` (a ``polnlos bench default`` output folder) the
harness's run of the same problem key and sampler sits beside each row: its verdict and
errors, and the relative difference of the two posterior means' objective values (the draws
are seeded, so a sampler that is not time-limited returns the same x in both).

Writes results/benchopt_samplers.{csv,md}.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import RESULTS, markdown_table, write_table, write_text

ROOT = Path(__file__).resolve().parents[1]
BENCHOPT = str(Path(sys.executable).with_name("benchopt"))
SAMPLERS = ("emcee", "cone-gibbs", "exact-hmc", "skrock", "myula", "mala")
ONE_THREAD = {k: "1" for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                               "NUMBA_NUM_THREADS", "RAYON_NUM_THREADS")}


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def run_benchopt(tmp: Path) -> tuple[object, float]:
    import pandas as pd

    out = tmp / "samplers.parquet"
    env = {**os.environ, **ONE_THREAD, "BENCHOPT_CACHE": str(tmp / "cache"),
           "POLNLOS_BENCHOPT_CACHE": str(tmp / "polnlos")}
    cmd = [BENCHOPT, "run", "benchmarks/benchopt", "-d", "tiny-3x3",
           *[a for s in SAMPLERS for a in ("-s", s)], "--no-plot", "--no-display",
           "--output", str(out)]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=1200)
    seconds = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(f"benchopt failed:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}")
    return pd.read_parquet(out), seconds


def harness_runs(folder: Path) -> dict:
    """(problem_key, backend_name) -> the last run row of a polnlos bench folder."""
    from polnlos_opt.bench import load_results

    res, _, _ = load_results(folder)
    return {(r["problem_key"], r["backend_name"]): r for _, r in res.iterrows()}


def tightest(run) -> str:
    from polnlos_opt.bench.benchopt_table import tightest_tier

    return tightest_tier({t: run.get(f"verdict_{t}") for t in ("low", "mid", "high")})


def rows_of(df, harness: dict) -> list[dict]:
    rows = []
    for _, r in df.iterrows():
        row = {"model": r["p_dataset_model"], "sampler": r["solver_name"],
               "claim": r["objective_claimed_status"], "converged": r["objective_converged"],
               "mean_error": r["objective_mean_error"], "width_error": r["objective_width_error"],
               "ref_mc_error": r["objective_reference_mc_error"], "tier": r["objective_tier"],
               "seconds": r["time"]}
        h = harness.get((r["objective_problem_key"], r["solver_name"]))
        if harness:
            row.update(h_status=h["status"] if h is not None else "-",
                       h_tier=tightest(h) if h is not None else "-",
                       h_mean_error=h["mean_error"] if h is not None else float("nan"),
                       h_width_error=h["width_error"] if h is not None else float("nan"),
                       h_seconds=h["seconds"] if h is not None else float("nan"),
                       f_rel_diff=abs(r["objective_value"] - h["objective"]) / abs(h["objective"])
                       if h is not None else float("nan"))
        rows.append(row)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--harness", default=None, metavar="DIR",
                    help="a polnlos bench default output folder to compare with")
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--keep", default=None, metavar="FILE.parquet",
                    help="also save benchopt's table here (with a .json of its time and load)")
    ap.add_argument("--from", dest="source", default=None, metavar="FILE.parquet",
                    help="tabulate a table --keep saved instead of running benchopt")
    args = ap.parse_args(argv)
    if args.source:
        import pandas as pd

        df = pd.read_parquet(args.source)
        saved = json.loads(Path(args.source).with_suffix(".json").read_text())
        seconds, before, after = saved["seconds"], saved["load_before"], saved["load_after"]
    else:
        before = load()
        with tempfile.TemporaryDirectory(prefix="bench-benchopt-samplers-") as tmp:
            df, seconds = run_benchopt(Path(tmp))
        after = load()
        if args.keep:
            df.to_parquet(args.keep, index=False)
            Path(args.keep).with_suffix(".json").write_text(json.dumps(
                {"seconds": seconds, "load_before": before, "load_after": after}))
    harness = harness_runs(Path(args.harness)) if args.harness else {}
    rows = rows_of(df, harness)
    out = Path(args.out)
    write_table(rows, out / "benchopt_samplers.csv")
    fmt = {k: "{:.3g}" for k in rows[0] if k not in ("model", "sampler", "claim", "tier",
                                                     "h_status", "h_tier")}
    text = ("# benchopt samplers against the reference posterior (issue 32)\n\n"
            f"Measured by `python experiments/bench_benchopt_samplers.py"
            f"{' --harness ' + args.harness if args.harness else ''}` ({os.cpu_count()} CPUs "
            f"shared; load average {before} -> {after}; one BLAS thread). `benchopt run "
            f"benchmarks/benchopt -d tiny-3x3 -s " + " -s ".join(SAMPLERS) + f"`: "
            f"{seconds:.0f} s with empty caches (reference posteriors included). Each sampler "
            "runs once with the default benchmark's options on the models it schedules it "
            "on; `converged`: R-hat and ESS recomputed from its draws; errors against the "
            "reference posterior (mean: posterior stds, RMS; width: relative, RMS); `tier`: "
            "the tightest sampler tier (0.3 / 0.1 / 0.03) whose verdict is a success (the "
            "harness's rule: claim, recheck, both errors, the tier verifiable at 2 x the "
            "reference's MC error)."
            + (" `h_*`: the harness's run of the same problem key and sampler (its own "
               "folder, its own load). The seconds are not comparable: benchopt's are of one "
               "process that has already run the samplers before it (numba kernels compiled "
               "and loaded), the harness's of a fresh worker per run, which pays that first "
               "call (exact-hmc on this problem: 3.6 s cold, 0.6 s warm in one process, "
               "measured by hand)." if harness else "")
            + "\n\n" + markdown_table(rows, list(rows[0]), fmt))
    write_text(text, out / "benchopt_samplers.md")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
