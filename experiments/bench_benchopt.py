"""Benchmark: the benchopt benchmark (benchmarks/benchopt) against ``polnlos bench`` on the
same problems, and the issue-32 goals measured in one run.

1. The documented command ``benchopt run benchmarks/benchopt -d tiny -s admm -s clarabel``,
   exactly as a user types it, with empty caches (problem build, certified reference, runs,
   plots): its wall time (goal: under a minute).
2. Per dataset (tiny, glossy-close): ``polnlos bench`` of the same grid point
   (:func:`benchmark_utils.problems.harness_benchmark`, the wrappers' time limit,
   ``--timing-mode``, ``--repeat R``) and ``benchopt run -d D -s admm -s clarabel -r R
   --no-cache`` (BLAS at one thread, as the harness's workers). Per solver: the final
   objective of each (goal: equal to 1e-6 relative); the time to the mid tier (first point
   with relative gap and violation <= 1e-6; the harness's: build seconds + the first such
   trace sample, or the run's seconds; goal: benchopt's within 20% of the harness's); the
   last point's time against the harness run's ``seconds`` (the same iterations, in two
   processes); and the wrapper's overhead inside one benchopt run: the last point's time
   less the wall time of ``backends.run`` in it (less the trace sink's time, as the harness
   counts it). Medians over R (default 10 on tiny, whose runs take tens of ms, 3 on
   glossy-close).
3. The outside solver ``fista-cone`` (numpy only) on glossy-close: the tier it reaches and
   when (goal: the mid tier).

Writes results/benchopt.csv and results/benchopt.md. ``--quick``: tiny only, R = 1, no
outside-solver row (seconds; a smoke run).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from common import RESULTS, markdown_table, write_table, write_text

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks" / "benchopt"
sys.path.insert(0, str(BENCH))
BENCHOPT = str(Path(sys.executable).with_name("benchopt"))
MID = 1e-6
SOLVERS = ("admm", "clarabel")
ONE_THREAD = {k: "1" for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                               "NUMBA_NUM_THREADS", "RAYON_NUM_THREADS")}


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def benchopt(args: list[str], env: dict | None = None, timeout: float = 3600) -> float:
    """Run ``benchopt ARGS`` (cwd: the repository); its wall time, s."""
    t0 = time.perf_counter()
    done = subprocess.run([BENCHOPT, *args], cwd=ROOT, env={**os.environ, **(env or {})},
                          capture_output=True, text=True, timeout=timeout)
    if done.returncode != 0:
        raise RuntimeError(f"benchopt {' '.join(args)} failed:\n{done.stdout[-3000:]}\n"
                           f"{done.stderr[-3000:]}")
    return time.perf_counter() - t0


def documented_command(tmp: Path) -> dict:
    """Wall time of the documented command with empty caches, then again (cached)."""
    env = {"BENCHOPT_CACHE": str(tmp / "fresh-cache")}
    cmd = ["run", "benchmarks/benchopt", "-d", "tiny", "-s", "admm", "-s", "clarabel"]
    first = benchopt(cmd, env)
    again = benchopt(cmd, env)
    return {"command": "benchopt " + " ".join(cmd), "fresh_seconds": first,
            "cached_seconds": again}


def first_mid(times, gaps, violations) -> float:
    for t, g, v in zip(times, gaps, violations):
        if g <= MID and v <= MID:
            return float(t)
    return float("nan")


def harness_side(label: str, repeat: int, out: Path) -> dict:
    """solver -> {objective, time_to_mid (list), seconds (list)} of polnlos bench (its time
    limit the wrappers' own, DEFAULT_TIME_LIMIT)."""
    from benchmark_utils.problems import harness_benchmark
    from benchmark_utils.wrappers import DEFAULT_TIME_LIMIT
    from polnlos_opt.bench import load_results, run_benchmark

    bench = harness_benchmark(label, backends=SOLVERS, time_limit=DEFAULT_TIME_LIMIT)
    # Clarabel caps its iterations at 500 anyway; below the reference's 20,000 a run is its
    # own solve, not the reused reference solve, so every repetition is timed
    bench.backends = [dataclasses.replace(b, max_iter=500) if b.name == "clarabel" else b
                      for b in bench.backends]
    run_benchmark(bench, out, jobs=1, timing_mode=True, repeat=repeat, quiet=True,
                  report=False)
    res, traces, _ = load_results(out)
    side = {}
    for backend in SOLVERS:
        rows = res[res["backend"] == backend]
        entry = {"objective": [], "time_to_mid": [], "seconds": [], "key": set(rows["problem_key"])}
        for _, r in rows.iterrows():
            t = traces[(traces["run_id"] == r["run_id"]) & (traces["attempt"] == r["attempt"])]
            t = t.sort_values("k")
            ttm = first_mid(r["build_seconds"] + t["seconds"], t["relative_gap"],
                            t["max_violation"])
            if not np.isfinite(ttm):
                ttm = first_mid([r["seconds"]], [r["relative_gap"]], [r["max_violation"]])
            entry["objective"].append(float(r["objective"]))
            entry["time_to_mid"].append(ttm)
            entry["seconds"].append(float(r["seconds"]))
        side[backend] = entry
    return side


def benchopt_side(label: str, solvers, repeat: int, out: Path) -> dict:
    """solver -> {objective, time_to_mid, seconds (lists over repetitions), tier} of
    benchopt run."""
    import pandas as pd

    args = ["run", str(BENCH), "-d", label, "-r", str(repeat), "--no-plot", "--no-cache",
            "--timeout", "600", "--output", str(out)]
    for s in solvers:
        args += ["-s", s]
    benchopt(args, ONE_THREAD)
    df = pd.read_parquet(out)
    side = {}
    for s in solvers:
        rows = df[df["solver_name"].str.split("[").str[0] == s]
        entry = {"objective": [], "time_to_mid": [], "seconds": [], "tier": [],
                 "backend_seconds": [], "key": set(rows["objective_problem_key"])}
        for _, curve in rows.groupby("idx_rep"):
            entry["objective"].append(float(curve["objective_value"].iloc[-1]))
            entry["time_to_mid"].append(first_mid(curve["time"], curve["objective_relative_gap"],
                                                  curve["objective_max_violation"]))
            entry["seconds"].append(float(curve["time"].iloc[-1]))
            entry["tier"].append(str(curve["objective_tier"].iloc[-1]))
            entry["backend_seconds"].append(float(curve["objective_backend_seconds"].iloc[-1]))
        side[s] = entry
    return side


def med(values) -> float:
    v = np.asarray(values, float)
    return float(np.median(v)) if v.size else float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny only, one repetition")
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--repeat", type=int, default=None,
                    help="repetitions per dataset (default: tiny 10, glossy-close 3)")
    args = ap.parse_args(argv)
    datasets = ["tiny"] if args.quick else ["tiny", "glossy-close"]
    repeats = {d: 1 if args.quick else (args.repeat or {"tiny": 10}.get(d, 3)) for d in datasets}
    out = Path(args.out)
    loads = [load()]
    rows, goal_rows = [], []
    with tempfile.TemporaryDirectory(prefix="bench-benchopt-") as tmp:
        tmp = Path(tmp)
        cmd = documented_command(tmp)
        loads.append(load())
        for label in datasets:
            repeat = repeats[label]
            ours = harness_side(label, repeat, tmp / f"harness-{label}")
            theirs = benchopt_side(label, SOLVERS, repeat, tmp / f"{label}.parquet")
            loads.append(load())
            for s in SOLVERS:
                a, b = ours[s], theirs[s]
                f_ours, f_theirs = a["objective"][-1], b["objective"][-1]
                rows.append({
                    "dataset": label, "solver": s, "same_problem": a["key"] == b["key"],
                    "f_harness": f_ours, "f_benchopt": f_theirs,
                    "f_rel_diff": abs(f_theirs - f_ours) / abs(f_ours),
                    "ttm_harness_s": med(a["time_to_mid"]), "ttm_benchopt_s": med(b["time_to_mid"]),
                    "ttm_ratio": med(b["time_to_mid"]) / med(a["time_to_mid"]),
                    "last_harness_s": med(a["seconds"]), "last_benchopt_s": med(b["seconds"]),
                    "last_ratio": med(b["seconds"]) / med(a["seconds"]),
                    "overhead_s": med(np.subtract(b["seconds"], b["backend_seconds"])),
                    "overhead_rel": med(np.subtract(b["seconds"], b["backend_seconds"])
                                        / np.asarray(b["backend_seconds"])),
                    "benchopt_tier": b["tier"][-1], "repeats": repeat})
        outside = None
        if not args.quick:
            o = benchopt_side("glossy-close", ["fista-cone"], 1, tmp / "fista.parquet")
            outside = {"tier": o["fista-cone"]["tier"][-1],
                       "time_to_mid_s": o["fista-cone"]["time_to_mid"][-1],
                       "last_s": o["fista-cone"]["seconds"][-1]}
            loads.append(load())
    write_table(rows, out / "benchopt.csv")
    fmt = {k: "{:.3g}" for k in rows[0] if k not in ("dataset", "solver", "same_problem",
                                                     "benchopt_tier", "repeats")}
    fmt["f_harness"] = fmt["f_benchopt"] = "{:.10g}"
    worst_f = max(r["f_rel_diff"] for r in rows)
    ratios = [r["ttm_ratio"] for r in rows]
    goal_rows.append({"goal": "benchopt's final objective equals ours (1e-6 relative)",
                      "measured": f"worst {worst_f:.1e}", "met": worst_f <= 1e-6})
    goal_rows.append({"goal": "time to the mid tier within 20% of the harness's",
                      "measured": ", ".join(f"{r['dataset']}/{r['solver']} {r['ttm_ratio']:.2f}"
                                            for r in rows),
                      "met": all(0.8 <= q <= 1.2 for q in ratios)})
    goal_rows.append({"goal": f"`{cmd['command']}` under a minute (empty caches)",
                      "measured": f"{cmd['fresh_seconds']:.1f} s (cached rerun "
                                  f"{cmd['cached_seconds']:.1f} s)",
                      "met": cmd["fresh_seconds"] < 60})
    if outside is not None:
        goal_rows.append({"goal": "fista-cone (numpy only) reaches the mid tier on glossy-close",
                          "measured": f"tier {outside['tier']} at the end ({outside['last_s']:.1f} "
                                      f"s); mid at {outside['time_to_mid_s']:.1f} s",
                          "met": outside["tier"] in ("mid", "high")})
    text = (
        "# benchopt benchmark against `polnlos bench` (issue 32)\n\n"
        f"Measured by `python experiments/bench_benchopt.py{' --quick' if args.quick else ''}`"
        f" ({platform.node()}, {os.cpu_count()} CPUs, load average before/after the stages: "
        f"{' -> '.join(loads)}; benchopt at one BLAS thread, as the harness's workers).\n\n"
        "## Goals\n\n" + markdown_table(goal_rows, ["goal", "measured", "met"]) +
        "\n## Same problem, same solver\n\n"
        "`ttm`: time to the mid tier (first point with relative gap and violation <= 1e-6; "
        "the harness's: build seconds + its first such trace sample). `last`: the last point "
        "(benchopt) against the run's `seconds` (harness): the same iterations, in two "
        "processes. `overhead`: inside one benchopt run, the last point's time less the wall "
        "time of `backends.run` (less the trace sink's time, as the harness counts it). "
        "Medians over `repeats`.\n\n"
        + markdown_table(rows, list(rows[0]), fmt))
    write_text(text, out / "benchopt.md")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
