"""Benchmark: every solver family in each of its named formulations, side by side with Clarabel.

Problems: the default benchmark's polarised problems (``polnlos bench default``: the thesis
scene at 32 x 32 wall patches and glossy-close, linear model, exact cone, smiley, black level
0, noise 1e-3 on the scene's camera, lam 1e-5; 2,700 unknowns). Per problem, Clarabel (the
project backend, tol 1e-10) runs first: its objective is f_ref and its wall time the unit of
the ratios. Every (backend, formulation) of :data:`ROWS` then runs in its own harness worker
(:func:`polnlos_opt.bench.isolation.execute_task`, a cold process: model builds are paid
every run), with ``--time-limit`` and tol 1e-7 (the default benchmark's mid tier / 10).

Per run: status, time to the mid tier (build seconds plus the first trace sample with relative
gap <= 1e-6 and max violation <= 1e-6; '-' = never), final gap, and the ratio of the time to
the mid tier to Clarabel's wall time in the same run (the goals: ipopt <= 1, an nlopt
formulation <= 2). Writes results/formulations.csv and results/formulations.md.
``--quick``: the tiny scene at 4 x 4 pixels, every formulation, in this process (seconds).
"""

from __future__ import annotations

import dataclasses
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from common import bench_parser, markdown_table, write_table, write_text
from polnlos_opt import backends
from polnlos_opt.bench.cache import save_cached_problem
from polnlos_opt.bench.isolation import execute_task
from polnlos_opt.bench.worker import solve as solve_in_process
from polnlos_opt.problem.verdict import TIERS, relative_gap_value

MID = TIERS["mid"]
#: (backend, formulation) rows; every formulation of the optimisation families
ROWS = ([("ipopt", f) for f in backends.formulations("ipopt")]
        + [("nlopt", f) for f in backends.formulations("nlopt")]
        + [("cvxpy", f) for f in backends.formulations("cvxpy")])


def problems(quick: bool) -> dict:
    """label -> Problem: the default benchmark's polarised scenes (or a tiny one)."""
    from polnlos_opt.bench.spec import SceneSpec, load_benchmark
    from polnlos_opt.problem.spec import ProblemSpec

    if quick:
        spec = SceneSpec("tiny-4x4", "tiny", {"monitor": {"rows": 4, "cols": 4,
                                                          "pixel_pitch": 0.06},
                                              "camera": {"patches": [8, 8]}})
        scenes = [spec]
    else:
        scenes = [s for s in load_benchmark("default").scenes if s.label != "tiny-3x3"]
    out = {}
    for s in scenes:
        out[s.label] = ProblemSpec(scene=s.resolve(0.0), model="linear", weight=1e-05,
                                   image="smiley", noise=0.001, camera_noise=True, seed=0,
                                   constraints="exact").build()
    return out


def run_task(path: Path, work: Path, backend: str, formulation: str, time_limit: float,
             threads: int, isolate: bool = True) -> dict:
    """One harness run of backend:formulation (a fresh worker process, hard limit 2x + 30 s;
    ``isolate`` False: in this process, as the quick variant does)."""
    options = dataclasses.asdict(backends.SolverOptions(tol=MID / 10, time_limit=time_limit,
                                                        formulation=formulation))
    tag = f"{backend}-{formulation or 'default'}"
    task = {"kind": "run", "id": tag, "problem_path": str(path),
                         "backend_name": backend, "module": None, "options": options,
                         "f_ref": None, "time_limit": time_limit,
                         "hard_limit": 2 * time_limit + 30, "x_path": None,
                         "log_path": str(work / f"{tag}.log"), "threads": threads}
    if not isolate:
        return solve_in_process(task, lambda msg: None)
    return execute_task(task)


def time_to_tier(res: dict, f_ref: float, yty: float, level: float = MID) -> float:
    """Build seconds + first trace time with gap <= level and violation <= level (NaN: never)."""
    for t in res.get("trace", []):
        if t["max_violation"] <= level and relative_gap_value(t["objective"], f_ref, yty) <= level:
            return float(res.get("build_seconds") or 0.0) + float(t["seconds"])
    return float("nan")


def measure(label: str, problem, work: Path, rows, time_limit: float, threads: int,
            isolate: bool = True) -> list[dict]:
    path = work / f"{label}.npz"
    save_cached_problem(problem, path)
    yty = float(problem.y @ problem.y)
    clar = run_task(path, work, "clarabel", "", max(time_limit, 300.0), threads, isolate)
    f_ref = clar.get("objective", float("nan"))
    t_clar = float(clar.get("seconds", float("nan")))
    out = [{"problem": label, "backend": "clarabel", "formulation": "quadratic-soc",
            "status": clar.get("status"), "seconds": t_clar, "t_mid_s": t_clar,
            "ratio_to_clarabel": 1.0, "final_gap": 0.0, "message": clar.get("message", "")}]
    for backend, formulation in rows:
        res = run_task(path, work, backend, formulation, time_limit, threads, isolate)
        gap = relative_gap_value(res.get("objective", float("nan")), f_ref, yty) \
            if res.get("objective") is not None else float("nan")
        t_mid = time_to_tier(res, f_ref, yty)
        if not np.isfinite(t_mid) and res.get("status") == "optimal" and gap <= MID and \
                (res.get("max_violation") or 0.0) <= MID:
            t_mid = float(res.get("seconds"))  # a one-point trace (the answer)
        out.append({"problem": label, "backend": backend, "formulation": formulation,
                    "status": res.get("status"), "seconds": float(res.get("seconds", np.nan)),
                    "t_mid_s": t_mid, "ratio_to_clarabel": t_mid / t_clar,
                    "final_gap": gap, "killed": bool(res.get("killed", False)),
                    "message": " ".join(str(res.get("message", "")).split())[:200]})
        print(f"{label:14s} {backend}:{formulation:20s} {out[-1]['status']:10s} "
              f"t_mid {t_mid:7.2f} s  ratio {t_mid / t_clar:6.2f}  gap {gap:.1e}", flush=True)
    return out


def main(argv=None) -> int:
    ap = bench_parser(__doc__, quick="tiny 4 x 4 scene (smoke run)", time_limit=60.0)
    ap.add_argument("--only", default="", help="comma-separated backend[:formulation] rows")
    ap.add_argument("--blas-threads", type=int, default=1)
    args = ap.parse_args(argv)
    rows = ROWS
    if args.only:
        want = [tuple(w.split(":", 1)) + ("",) for w in args.only.split(",")]
        rows = [r for r in rows if any(r[0] == w[0] and (not w[1] or r[1] == w[1])
                                       for w in want)]
    load = os.getloadavg()[0]
    t0 = time.time()
    table = []
    with tempfile.TemporaryDirectory() as tmp:
        for label, p in problems(args.quick).items():
            table += measure(label, p, Path(tmp), rows, 2.0 if args.quick else args.time_limit,
                             args.blas_threads, isolate=not args.quick)
    out = Path(args.out)
    write_table(table, out / "formulations.csv")
    lines = [f"# Formulations: each family at each of its named formulations",
             "",
             f"Measured by `experiments/bench_formulations.py{' --quick' if args.quick else ''}` "
             f"({time.strftime('%Y-%m-%d %H:%M')}, {platform.machine()}, "
             f"{os.cpu_count()} CPUs, load average {load:.1f} at the start, "
             f"{time.time() - t0:.0f} s in all; BLAS threads {args.blas_threads}; time limit "
             f"{2.0 if args.quick else args.time_limit:g} s per run{'' if not args.quick else ', in one process'}). Time to the mid tier = "
             "build + first trace sample with gap <= 1e-6 and violation <= 1e-6, against "
             "Clarabel's objective (tol 1e-10) in the same run; ratio = that time / Clarabel's "
             "wall time. '-' = the tier was never reached.",
             ""]
    lines.append(markdown_table(table, ["problem", "backend", "formulation", "status",
                                        "t_mid_s", "ratio_to_clarabel", "final_gap", "seconds",
                                        "message"],
                                {"t_mid_s": "{:.2f}", "ratio_to_clarabel": "{:.2f}",
                                 "final_gap": "{:.1e}", "seconds": "{:.2f}"}))
    write_text("\n".join(lines) + "\n", out / "formulations.md")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
