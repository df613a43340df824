"""Benchmark: the benchopt benchmark (benchmarks/benchopt) against ``polnlos bench`` on the
same problems, and the issue-32 goals measured in one run.

1. The documented command ``benchopt run benchmarks/benchopt -d tiny -s admm -s clarabel``,
   exactly as a user types it, with empty caches (problem build, certified reference, runs,
   plots): its wall time (goal: under a minute).
2. Per dataset (tiny, glossy-close): ``polnlos bench`` of the same grid point
   (:func:`benchmark_utils.problems.harness_benchmark`, the wrappers' time limit,
   ``--timing-mode``) and ``benchopt run -d D -s admm -s clarabel --no-cache`` (BLAS at one thread, as the harness's workers). Per solver: the final
   objective of each (goal: equal to 1e-6 relative); the time to the mid tier (first point
   with relative gap and violation <= 1e-6; the harness's: build seconds + the first such
   trace sample, or the run's seconds; goal: benchopt's within 20% of the harness's); the
   last point's time against the harness run's ``seconds`` (the same iterations, in two
   processes); and the wrapper's overhead inside one benchopt run: the last point's time
   less the wall time of ``backends.run`` in it (less the trace sink's time, as the harness
   counts it). R pairs, the harness and benchopt alternating (A B, B A, ...) so both see the
   same load; ratios are medians of the pairs' ratios (default R: 10 on tiny, whose runs
   take tens of ms, 3 on glossy-close).
3. The outside solver ``fista-cone`` (numpy only) on glossy-close: the tier it reaches and
   when (goal: the mid tier).

4. The first solve in a fresh process against the next ones (what a harness worker, one
   process per run, pays and a warm benchopt process does not).

Writes results/benchopt.csv, results/benchopt.json and results/benchopt.md. ``--quick``: tiny
only, R = 1, no outside-solver row (a smoke run). ``--fresh-clone``: only clone HEAD, ``make
install`` and time the documented command there (results/benchopt_fresh_clone.json; the md is
rewritten from both).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from common import RESULTS, dump_json, markdown_table, write_table, write_text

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


def harness_benchmark_for(label: str):
    """The harness's benchmark of one dataset with admm and clarabel at the wrappers' time
    limit (DEFAULT_TIME_LIMIT)."""
    from benchmark_utils.problems import harness_benchmark
    from benchmark_utils.wrappers import DEFAULT_TIME_LIMIT

    bench = harness_benchmark(label, backends=SOLVERS, time_limit=DEFAULT_TIME_LIMIT)
    # Clarabel caps its iterations at 500 anyway; below the reference's 20,000 a run is its
    # own solve, not the reused reference solve, so every repetition is timed
    bench.backends = [dataclasses.replace(b, max_iter=500) if b.name == "clarabel" else b
                      for b in bench.backends]
    return bench


def harness_side(bench, out: Path, force: bool) -> dict:
    """solver -> {objective, time_to_mid, seconds (one-element lists), key} of one
    ``polnlos bench`` sweep (timing mode; ``force``: a new attempt of every run)."""
    from polnlos_opt.bench import load_results, run_benchmark

    run_benchmark(bench, out, jobs=1, timing_mode=True, quiet=True, report=False, force=force)
    res, traces, _ = load_results(out)
    side = {}
    for backend in SOLVERS:
        r = res[res["backend"] == backend].iloc[-1]
        t = traces[(traces["run_id"] == r["run_id"]) & (traces["attempt"] == r["attempt"])]
        t = t.sort_values("k")
        ttm = first_mid(r["build_seconds"] + t["seconds"], t["relative_gap"], t["max_violation"])
        if not np.isfinite(ttm):
            ttm = first_mid([r["seconds"]], [r["relative_gap"]], [r["max_violation"]])
        side[backend] = {"objective": [float(r["objective"])], "time_to_mid": [ttm],
                         "seconds": [float(r["seconds"])], "key": {r["problem_key"]}}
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


COLD_SNIPPET = """
import sys, time
sys.path.insert(0, {bench!r})
from threadpoolctl import threadpool_limits
threadpool_limits(1)
from benchmark_utils.problems import load_problem, fresh_copy
from polnlos_opt import backends
problem, _ = load_problem({label!r})
for _ in range(4):
    p = fresh_copy(problem)
    t = time.perf_counter()
    backends.run(p, {backend!r}, backends.SolverOptions(tol=1e-7, time_limit=600, max_iter=500))
    print(time.perf_counter() - t)
"""


def cold_start(label: str, backend: str, processes: int = 5) -> dict:
    """The first solve in a fresh process against the next three in it (medians over
    ``processes`` processes), s: what a harness worker (one process per run) pays and a
    warm benchopt process does not."""
    first, later = [], []
    for _ in range(processes):
        code = COLD_SNIPPET.format(bench=str(BENCH), label=label, backend=backend)
        done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                              text=True, env={**os.environ, **ONE_THREAD}, timeout=600)
        times = [float(v) for v in done.stdout.split()]
        first.append(times[0])
        later.extend(times[1:])
    return {"dataset": label, "solver": backend, "first_s": med(first), "later_s": med(later)}


def fresh_clone(tmp: Path) -> dict:
    """A clone of this checkout's HEAD: ``make install`` then the documented command, each
    timed (the first run in a clone also compiles the numba kernels)."""
    clone = tmp / "clone"
    subprocess.run(["git", "clone", "--quiet", str(ROOT), str(clone)], check=True)
    commit = subprocess.run(["git", "-C", str(clone), "rev-parse", "--short", "HEAD"],
                            capture_output=True, text=True, check=True).stdout.strip()
    t0 = time.perf_counter()
    subprocess.run(["make", "install"], cwd=clone, check=True, capture_output=True)
    install = time.perf_counter() - t0
    cmd = ["run", "benchmarks/benchopt", "-d", "tiny", "-s", "admm", "-s", "clarabel"]
    t0 = time.perf_counter()
    done = subprocess.run([str(clone / ".venv" / "bin" / "benchopt"), *cmd], cwd=clone,
                          capture_output=True, text=True, timeout=3600)
    seconds = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(f"fresh clone: benchopt failed:\n{done.stdout[-3000:]}{done.stderr[-3000:]}")
    return {"commit": commit, "install_seconds": install, "command": "benchopt " + " ".join(cmd),
            "seconds": seconds, "load": load()}


def measure(quick: bool, repeat: int | None) -> dict:
    """Every measurement of the module docstring in one run (a dict for benchopt.json)."""
    datasets = ["tiny"] if quick else ["tiny", "glossy-close"]
    repeats = {d: repeat or (1 if quick else {"tiny": 10}.get(d, 3)) for d in datasets}
    loads, rows = [load()], []
    with tempfile.TemporaryDirectory(prefix="bench-benchopt-") as tmp:
        tmp = Path(tmp)
        cmd = documented_command(tmp)
        loads.append(load())
        for label in datasets:
            rep, bench = repeats[label], harness_benchmark_for(label)
            pairs = []  # A/B pairs, the order alternating, so both see the same load
            for i in range(rep):
                first_harness = i % 2 == 0
                if first_harness:
                    ours = harness_side(bench, tmp / f"harness-{label}", force=i > 0)
                theirs = benchopt_side(label, SOLVERS, 1, tmp / f"{label}-{i}.parquet")
                if not first_harness:
                    ours = harness_side(bench, tmp / f"harness-{label}", force=True)
                pairs.append((ours, theirs))
            loads.append(load())
            for s in SOLVERS:
                rows.append(pair_row(label, s, pairs))
        outside = None
        if not quick:
            o = benchopt_side("glossy-close", ["fista-cone"], 1, tmp / "fista.parquet")
            outside = {"tier": o["fista-cone"]["tier"][-1],
                       "time_to_mid_s": o["fista-cone"]["time_to_mid"][-1],
                       "last_s": o["fista-cone"]["seconds"][-1]}
            loads.append(load())
        cold = [cold_start("tiny", s, 2 if quick else 5) for s in SOLVERS]
        loads.append(load())
    return {"quick": quick, "rows": rows, "command": cmd, "outside": outside, "cold": cold,
            "loads": loads, "host": platform.node(), "cpus": os.cpu_count()}


def pair_row(label: str, s: str, pairs: list) -> dict:
    """One table row of solver ``s`` on ``label`` from its (harness, benchopt) pairs."""
    a = {k: [v for o, _ in pairs for v in o[s][k]] for k in ("objective", "time_to_mid",
                                                             "seconds")}
    b = {k: [v for _, t in pairs for v in t[s][k]] for k in ("objective", "time_to_mid",
                                                             "seconds", "backend_seconds",
                                                             "tier")}
    return {
        "dataset": label, "solver": s,
        "same_problem": all(o[s]["key"] == t[s]["key"] for o, t in pairs),
        "f_harness": a["objective"][-1], "f_benchopt": b["objective"][-1],
        "f_rel_diff": max(abs(x - y) / abs(y) for x, y in zip(b["objective"], a["objective"])),
        "ttm_harness_s": med(a["time_to_mid"]), "ttm_benchopt_s": med(b["time_to_mid"]),
        "ttm_ratio": med(np.divide(b["time_to_mid"], a["time_to_mid"])),
        "last_harness_s": med(a["seconds"]), "last_benchopt_s": med(b["seconds"]),
        "last_ratio": med(np.divide(b["seconds"], a["seconds"])),
        "overhead_s": med(np.subtract(b["seconds"], b["backend_seconds"])),
        "overhead_rel": med(np.subtract(b["seconds"], b["backend_seconds"])
                            / np.asarray(b["backend_seconds"])),
        "benchopt_tier": b["tier"][-1], "pairs": len(pairs)}


def repeat_flag(rows: list[dict]) -> str:
    """`` --repeat N`` when the rows' pairs are not the default counts (tiny 10, else 3)."""
    pairs = {r["pairs"] for r in rows}
    default = all(r["pairs"] == (10 if r["dataset"] == "tiny" else 3) for r in rows)
    return f" --repeat {pairs.pop()}" if len(pairs) == 1 and not default else ""


def render(out: Path) -> str:
    """results/benchopt.md from benchopt.json (and benchopt_fresh_clone.json if present)."""
    m = json.loads((out / "benchopt.json").read_text())
    fresh_path = out / "benchopt_fresh_clone.json"
    fresh = json.loads(fresh_path.read_text()) if fresh_path.exists() else None
    rows, cmd, outside = m["rows"], m["command"], m["outside"]
    worst_f = max(r["f_rel_diff"] for r in rows)
    goals = [{"goal": "benchopt's final objective equals ours (1e-6 relative)",
              "measured": f"worst {worst_f:.1e} (same problem key: "
                          f"{all(r['same_problem'] for r in rows)})", "met": worst_f <= 1e-6}]
    goals.append({"goal": "time to the mid tier within 20% of the harness's",
                  "measured": ", ".join(f"{r['dataset']}/{r['solver']} {r['ttm_ratio']:.2f}"
                                        for r in rows),
                  "met": all(0.8 <= r["ttm_ratio"] <= 1.2 for r in rows)})
    worst_o = max(r["overhead_rel"] for r in rows)
    goals.append({"goal": "the wrapper's overhead (stated)",
                  "measured": f"at most {worst_o:.2%} of a run ("
                              + ", ".join(f"{r['dataset']}/{r['solver']} "
                                          f"{r['overhead_s'] * 1e3:.2f} ms" for r in rows) + ")",
                  "met": "-"})
    goals.append({"goal": f"`{cmd['command']}` under a minute",
                  "measured": f"{cmd['fresh_seconds']:.1f} s with empty caches in this "
                              f"checkout (cached rerun {cmd['cached_seconds']:.1f} s)"
                              + (f"; {fresh['seconds']:.1f} s in a fresh clone after `make "
                                 f"install` ({fresh['install_seconds']:.0f} s; numba kernels "
                                 f"compiled on the way; load {fresh['load']})" if fresh else ""),
                  "met": cmd["fresh_seconds"] < 60 and (fresh is None or fresh["seconds"] < 60)})
    if outside is not None:
        goals.append({"goal": "fista-cone (numpy only) reaches the mid tier on glossy-close",
                      "measured": f"mid at {outside['time_to_mid_s']:.1f} s; tier "
                                  f"{outside['tier']} at the end ({outside['last_s']:.1f} s)",
                      "met": outside["tier"] in ("mid", "high")})
    missed = [r for r in rows if not 0.8 <= r["ttm_ratio"] <= 1.2]
    note = "" if not missed else (
        "\n**Missed** (time to the mid tier outside 20%): " + "; ".join(
            f"{r['dataset']}/{r['solver']} {r['ttm_ratio']:.2f} (the wrapper's overhead there "
            f"{r['overhead_s'] * 1e3:.2f} ms; last point {r['last_benchopt_s']:.3g} s against "
            f"the harness's {r['last_harness_s']:.3g} s)" for r in missed) +
        ". The wrapper accounts for none of it: the difference is inside the backend's own "
        "solve, run in two different processes (benchopt's has done the earlier points of "
        "the curve first; each harness run is a fresh worker process), at a shared machine's "
        "load; below 1 benchopt is the faster. Medians of the pairs, not separated further "
        "here.\n")
    fmt = {k: "{:.3g}" for k in rows[0] if k not in ("dataset", "solver", "same_problem",
                                                     "benchopt_tier", "pairs")}
    fmt["f_harness"] = fmt["f_benchopt"] = "{:.10g}"
    fmt["overhead_rel"] = "{:.2e}"
    cold_fmt = {"first_s": "{:.4f}", "later_s": "{:.4f}"}
    return (
        "# benchopt benchmark against `polnlos bench` (issue 32)\n\n"
        f"Measured by `python experiments/bench_benchopt.py{' --quick' if m['quick'] else ''}"
        f"{repeat_flag(rows)}`"
        + (" and `--fresh-clone`" if fresh else "") +
        f" ({m['host']}, {m['cpus']} CPUs shared with other work; load average at the stages: "
        f"{' -> '.join(m['loads'])}; benchopt at one BLAS thread, as the harness's workers)."
        "\n\n## Goals\n\n" + markdown_table(goals, ["goal", "measured", "met"]) +
        note + "\n## Same problem, same solver\n\n"
        "`ttm`: time to the mid tier (first point with relative gap and violation <= 1e-6; "
        "the harness's: build seconds + its first such trace sample). `last`: the last point "
        "(benchopt) against the run's `seconds` (harness): the same iterations, in two "
        "processes. `overhead`: inside one benchopt run, the last point's time less the wall "
        "time of `backends.run` (less the trace sink's time, as the harness counts it). "
        "`pairs`: harness and benchopt runs alternating (A B, B A, ...); ratios are medians "
        "of the pairs' ratios, times medians over the pairs.\n\n"
        + markdown_table(rows, list(rows[0]), fmt) +
        "\nThe wrapper itself costs a fraction of a millisecond per run (`overhead`); where "
        "benchopt's time differs from the harness's, the difference is outside it. The "
        "harness starts a process per run; the first solve in a fresh process costs more "
        "than the next ones (the tiny problem, medians over fresh processes, s):\n\n"
        + markdown_table(m["cold"], ["dataset", "solver", "first_s", "later_s"], cold_fmt))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny only, one repetition")
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--repeat", type=int, default=None,
                    help="pairs per dataset (default: tiny 10, glossy-close 3)")
    ap.add_argument("--fresh-clone", action="store_true",
                    help="only: clone HEAD, make install, time the documented command there "
                         "(benchopt_fresh_clone.json), then rewrite benchopt.md")
    args = ap.parse_args(argv)
    out = Path(args.out)
    if args.fresh_clone:
        with tempfile.TemporaryDirectory(prefix="bench-benchopt-clone-") as tmp:
            dump_json(fresh_clone(Path(tmp)), out / "benchopt_fresh_clone.json")
    else:
        m = measure(args.quick, args.repeat)
        write_table(m["rows"], out / "benchopt.csv")
        dump_json(m, out / "benchopt.json")
    if (out / "benchopt.json").exists():
        text = render(out)
        write_text(text, out / "benchopt.md")
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
