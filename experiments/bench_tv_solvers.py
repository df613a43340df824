"""Benchmark: the first-order TV backends side by side with Clarabel, in one run.

Problems: the default benchmark's glossy-close-tv scenarios (``polnlos bench default``: a
20 x 20 monitor seen as 30 x 30 patches, both models, black levels 0 and 0.07, TV on s0 with
its weight by quasi-optimality, built by the benchmark's own prepare task, so the very
problems of ``make run``) and, unless ``--no-full``, the full 30 x 30 glossy-close linear
problem at TV weight ``--full-weight`` (default 1e-5, noise 1e-3; 2,700 unknowns). Per
problem the certified reference (:func:`polnlos_opt.bench.reference.certified_reference`)
gives f_ref; then every backend of ``--backends`` runs ``--repeat`` times, each in a fresh
harness worker (:func:`polnlos_opt.bench.isolation.execute_task`, the benchmark's own
isolation: factorisations are paid every run), tol 1e-7 (the mid tier / 10, as the benchmark
asks), one BLAS thread. Runs of one problem are interleaved (clarabel, admm, pdhg, clarabel,
...), so a change of the machine's load hits them alike.

Per run: the status, its wall time (``seconds``, the benchmark's column), the time to the mid
tier (the first trace sample within 1e-6 of f_ref) and the verdict at the mid tier (status
optimal, gap to f_ref and violation <= 1e-6: the benchmark's success rule). The table
gives the median over the repeats and the ratio of each backend's median seconds to
Clarabel's median seconds on the same problem (goal: the best first-order method at most 0.5
on the glossy-close-tv problems, at most 1 on the full problem). Writes results/tv_solvers.csv
and results/tv_solvers.md. ``--quick``: a 4 x 4 TV problem, every backend once, in this process.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from common import bench_parser, markdown_table, write_table, write_text
from polnlos_opt import backends
from polnlos_opt.bench.cache import load_cached_problem, save_cached_problem
from polnlos_opt.bench.isolation import execute_task
from polnlos_opt.bench.worker import solve as solve_in_process
from polnlos_opt.problem.verdict import TIERS, relative_gap_value

MID = TIERS["mid"]
BACKENDS = ("clarabel", "admm", "pdhg", "fista")


def benchmark_tv_problems(work: Path) -> dict:
    """label -> Problem: the default benchmark's glossy-close-tv problems, built by its own
    prepare task (weight rule included) into ``work``."""
    from polnlos_opt.bench.grid import expand
    from polnlos_opt.bench.spec import load_benchmark
    from polnlos_opt.bench.sweep import prepare_task
    from polnlos_opt.bench.worker import prepare

    bench = load_benchmark("default")
    problems, _ = expand(bench)
    groups = {}
    for ps in problems.values():
        if ps.scene.label == "glossy-close-tv":
            groups.setdefault((ps.ltm_key, ps.regulariser), []).append(ps)
    (work / "logs").mkdir(parents=True, exist_ok=True)
    out = {}
    for group in groups.values():
        task = prepare_task(group, work, threads=1, rule_time_limit=bench.time_limit)
        res = prepare(task, lambda msg: None)
        for ps in group:
            if ps.key not in res["problems"]:
                raise RuntimeError(f"{ps.scenario}: {res['errors'].get(ps.key)}")
            p = load_cached_problem(work / "cache" / "problems" / f"{ps.key}.npz")
            out[f"{ps.model} bl={ps.black_level:g} w={p.meta['weight_relative']:.3g}"] = p
    return dict(sorted(out.items()))


def full_problem(weight: float):
    import forward
    from polnlos_opt.problem.assemble import make_problem

    return make_problem(forward.load_scene("glossy-close"), "linear", noise=1e-3, lam=1e-7,
                        tv_weight=weight)


def quick_problem():
    from polnlos_opt.problem import Problem, tikhonov_weights

    rng = np.random.default_rng(3)
    n_pix, c = 16, 3
    A = rng.random((48, n_pix * c))
    x = np.zeros((n_pix, c))
    x[:, 0] = np.where(np.arange(n_pix) % 5 < 3, 0.8, 0.2)
    x[:, 1] = 0.3 * x[:, 0]
    x = x.ravel()
    return Problem(A=A, y=A @ x + 0.01 * rng.standard_normal(48), n_components=c, I_max=1.0,
                   rho_max=0.6, lam=1e-4, tikhonov_diag=tikhonov_weights(n_pix, c, "s0"),
                   image_shape=(4, 4), tv_weight=0.2, x_true=x)


def run_task(path: Path, work: Path, backend: str, time_limit: float, isolate: bool) -> dict:
    options = dataclasses.asdict(backends.SolverOptions(tol=MID / 10, time_limit=time_limit))
    task = {"kind": "run", "id": backend, "problem_path": str(path), "backend_name": backend,
            "module": None, "options": options, "f_ref": None, "time_limit": time_limit,
            "hard_limit": 2 * time_limit + 30, "x_path": None,
            "log_path": str(work / f"{backend}.log"), "threads": 1}
    return solve_in_process(task, lambda msg: None) if not isolate else execute_task(task)


def measure(label: str, problem, work: Path, names, repeat: int, time_limit: float,
            isolate: bool) -> list[dict]:
    from polnlos_opt.bench.reference import certified_reference

    path = work / "problem.npz"
    save_cached_problem(problem, path)
    ref = certified_reference(problem, time_limit=max(300.0, 3 * time_limit))
    f_ref, yty = ref["objective"], problem.yty
    rows = []
    for rep in range(repeat):
        for name in names:
            res = run_task(path, work, name, time_limit, isolate)
            gap = relative_gap_value(res.get("objective", float("nan")), f_ref, yty)
            t_mid = next((float(t["seconds"]) + float(res.get("build_seconds") or 0.0)
                          for t in res.get("trace", [])
                          if relative_gap_value(t["objective"], f_ref, yty) <= MID
                          and t["max_violation"] <= MID), float("nan"))
            viol = res.get("max_violation", float("nan"))
            verdict = (res.get("status") == "optimal" and gap <= MID and viol <= MID)
            rows.append({"problem": label, "n": problem.n, "backend": name, "repeat": rep,
                         "status": res.get("status"), "seconds": float(res.get("seconds", np.nan)),
                         "t_mid_s": t_mid, "gap_to_ref": gap, "verdict_mid": verdict,
                         "iterations": res.get("iterations"),
                         "message": " ".join(str(res.get("message", "")).split())[:160]})
            print(f"{label:24s} {name:9s} #{rep} {rows[-1]['status']:10s} "
                  f"{rows[-1]['seconds']:7.2f} s  t_mid {t_mid:7.2f}  gap {gap:9.1e} "
                  f"{'verified' if verdict else 'NOT verified'}", flush=True)
    return rows, ref


def summary(rows: list[dict]) -> list[dict]:
    out = []
    for label in dict.fromkeys(r["problem"] for r in rows):
        mine = [r for r in rows if r["problem"] == label]
        t_clar = statistics.median(r["seconds"] for r in mine if r["backend"] == "clarabel")
        for name in dict.fromkeys(r["backend"] for r in mine):
            rs = [r for r in mine if r["backend"] == name]
            med = statistics.median(r["seconds"] for r in rs)
            out.append({"problem": label, "n": rs[0]["n"], "backend": name,
                        "statuses": ",".join(sorted({r["status"] for r in rs})),
                        "verified": f"{sum(r['verdict_mid'] for r in rs)}/{len(rs)}",
                        "median_s": med, "min_s": min(r["seconds"] for r in rs),
                        "max_s": max(r["seconds"] for r in rs),
                        "median_t_mid_s": statistics.median(r["t_mid_s"] for r in rs),
                        "ratio_to_clarabel": med / t_clar,
                        "max_gap_to_ref": max(r["gap_to_ref"] for r in rs)})
    return out


def main(argv=None) -> int:
    ap = bench_parser(__doc__, quick="a 4 x 4 TV problem (smoke run)", time_limit=60.0)
    ap.add_argument("--backends", default=",".join(BACKENDS))
    ap.add_argument("--full-backends", default="clarabel,admm,pdhg",
                    help="backends on the full 30 x 30 problem (fista needs minutes there)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--full-weight", type=float, default=1e-5)
    ap.add_argument("--full-time-limit", type=float, default=300.0)
    ap.add_argument("--no-full", action="store_true", help="skip the full 30 x 30 problem")
    ap.add_argument("--no-bench", action="store_true", help="skip the benchmark's problems")
    args = ap.parse_args(argv)
    names = [b for b in args.backends.split(",") if b]
    if "clarabel" not in names:
        names.insert(0, "clarabel")
    load = os.getloadavg()
    t0 = time.time()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        if args.quick:
            r, _ = measure("quick 4x4", quick_problem(), work, names, 1, 10.0, isolate=False)
            rows += r
        else:
            if not args.no_bench:
                for label, p in benchmark_tv_problems(work / "bench").items():
                    r, _ = measure(f"glossy-close-tv {label}", p, work, names, args.repeat,
                                   args.time_limit, isolate=True)
                    rows += r
            if not args.no_full:
                full_names = [b for b in args.full_backends.split(",") if b]
                r, _ = measure(f"glossy-close 30x30 w={args.full_weight:g}",
                               full_problem(args.full_weight), work, full_names,
                               max(1, args.repeat - 1), args.full_time_limit, isolate=True)
                rows += r
    table = summary(rows)
    end = os.getloadavg()
    out = Path(args.out)
    stem = "tv_solvers" + ("_quick" if args.quick else "")
    write_table(rows, out / f"{stem}_runs.csv")
    write_table(table, out / f"{stem}.csv")
    lines = ["# First-order TV backends against Clarabel", "",
             f"Measured by `experiments/bench_tv_solvers.py{' --quick' if args.quick else ''}` "
             f"({time.strftime('%Y-%m-%d %H:%M')}, {platform.machine()}, {os.cpu_count()} CPUs, "
             f"load average {load[0]:.1f} at the start and {end[0]:.1f} at the end, "
             f"{time.time() - t0:.0f} s in all; one BLAS thread; each run in a fresh harness "
             f"worker, runs of a problem interleaved, {args.repeat} repeats). seconds = the "
             "benchmark's wall time of the run; verified = status optimal and gap to the "
             "certified reference and violation <= 1e-6 (the mid tier); ratio = the backend's "
             "median seconds / Clarabel's median seconds on the same problem.", ""]
    lines.append(markdown_table(table, ["problem", "n", "backend", "statuses", "verified",
                                        "median_s", "min_s", "max_s", "median_t_mid_s",
                                        "ratio_to_clarabel", "max_gap_to_ref"],
                                {"median_s": "{:.2f}", "min_s": "{:.2f}", "max_s": "{:.2f}",
                                 "median_t_mid_s": "{:.2f}", "ratio_to_clarabel": "{:.2f}",
                                 "max_gap_to_ref": "{:.1e}"}))
    write_text("\n".join(lines) + "\n", out / f"{stem}.md")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
