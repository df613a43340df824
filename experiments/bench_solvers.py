"""Benchmark: every registered solver backend on one reconstruction problem, side by side.

Problem: the thesis scene (30 x 30 monitor, 40 x 40 wall patches), linear model, exact
constraints, smiley image, honest data (make_problem's default: full Mueller physics on a 2x2
finer grid through the scene's camera) plus seeded Gaussian noise 0.01, make_problem's default
lambda. Clarabel
runs first and gives the reference optimum f* (if it fails, the best objective found is used and
the table says so). Every registered backend (``BACKENDS``; ``available_backends()`` would drop
an unimportable one silently, here it gets a row with its import error) then runs on the
problem read from a file that holds ||A||_2 but no A^T A (each backend pays for its own,
reported as build time), in its own worker process of the benchmark harness
(:func:`polnlos_opt.bench.isolation.execute_task`), killed at 2 x time limit + 60 s; a backend
that cannot be imported, raises, crashes or hangs gets a row with its status and message, and
the run goes on.

Per backend: status, solve and build seconds (the backend's own split), time to reach relative
gaps 1e-4 and 1e-6 read from its trace (first sample with gap <= level and max violation <=
1e-8, seconds from the start of its solve; "-" = not reached; traces are sampled at ~12 points
per decade of iterations, so these are upper bounds), final gap, max violation (relative to
I_max), relative s0-image error and PSNR against the truth. Target ratios:
admm t(1e-6) / clarabel solve (target <= 0.1) and ipopt solve / clarabel solve (target <= 1).
Writes results/bench_solvers.csv and .md. BLAS threads are limited to ``--blas-threads`` in every
backend's process (default 1: on 2 shared cores multi-threaded OpenBLAS was measured up to 20x
slower than single-threaded; 0 = library default).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

import forward
from polnlos_opt.backends import BACKENDS, SolverOptions
from polnlos_opt.bench.cache import save_cached_problem
from polnlos_opt.bench.isolation import execute_task
from polnlos_opt.bench.worker import solve as solve_in_process
from polnlos_opt.problem.spec import ProblemSpec
from polnlos_opt.problem.verdict import relative_gap_value

LEVELS = (1e-4, 1e-6)
VIOLATION_TOL = 1e-8
TARGETS = {"admm_t1e-6_over_clarabel": 0.1, "ipopt_over_clarabel": 1.0}
COLUMNS = ["backend", "formulation", "status", "solve_s", "build_s", "t_gap_1e-4", "t_gap_1e-6", "final_gap",
           "max_violation", "rel_image_error", "psnr_db", "iterations", "objective", "message"]


def solve_task(problem_path: Path, work: Path, backend: str, options: SolverOptions,
               blas_threads: int, hard_timeout: float) -> dict:
    """The harness's run task of one backend (see :mod:`polnlos_opt.bench.isolation`)."""
    return {"kind": "run", "id": backend, "problem_path": str(problem_path),
            "backend_name": backend, "module": None, "options": dataclasses.asdict(options),
            "f_ref": None, "time_limit": options.time_limit, "hard_limit": hard_timeout,
            "x_path": None, "log_path": str(work / f"{backend}.log"), "threads": blas_threads}


def run_backend(task: dict, isolate: bool = True) -> dict:
    """The outcome of ``task``: in a harness worker process with a hard timeout (status
    time_limit, crashed or failed instead of an exception), or in this process."""
    if isolate:
        return execute_task(task)
    try:
        return solve_in_process(task, lambda msg: None)
    except Exception as e:
        return {"status": "failed", "message": f"{type(e).__name__}: {e}"}


def time_to_gap(trace: list[dict], f_ref, yty: float, level: float) -> float:
    """First trace time with relative gap <= level and max violation <= VIOLATION_TOL (or NaN)."""
    for t in trace:
        if t["max_violation"] <= VIOLATION_TOL and \
                relative_gap_value(t["objective"], f_ref, yty) <= level:
            return float(t["seconds"])
    return float("nan")


def _num(v) -> float:
    return float("nan") if v is None else float(v)


def row_of(name: str, res: dict, f_ref, yty: float) -> dict:
    """The table row of one backend's outcome (gaps against ``f_ref``)."""
    objective = _num(res.get("objective"))
    row = {"backend": name, "formulation": res.get("formulation", ""),
           "status": res.get("status", "failed"),
           "solve_s": _num(res.get("solve_seconds", res.get("seconds"))),
           "build_s": _num(res.get("build_seconds")), "iterations": res.get("iterations"),
           "objective": objective, "message": " ".join(str(res.get("message", "")).split())[:300]}
    for level in LEVELS:
        row[f"t_gap_{level:.0e}".replace("e-0", "e-")] = time_to_gap(res.get("trace", []), f_ref,
                                                                     yty, level)
    row["final_gap"] = relative_gap_value(objective, f_ref, yty)
    row["max_violation"] = _num(res.get("max_violation"))
    row["rel_image_error"] = _num(res.get("relative_error"))
    row["psnr_db"] = _num(res.get("psnr"))
    return row


def fmt(v, kind="g") -> str:
    if isinstance(v, str):
        return v
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    if kind == "s":
        return f"{v:.2f}"
    if kind == "e":
        return f"{v:.1e}"
    if kind == "f":
        return f"{v:.1f}"
    return f"{v}"


def table_lines(rows) -> list[str]:
    head = ["backend", "formulation", "status", "solve s", "build s", "t(1e-4)", "t(1e-6)", "final gap",
            "max viol", "rel img err", "PSNR dB", "iters"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["backend"], r.get("formulation") or "-", r["status"], fmt(r["solve_s"], "s"), fmt(r["build_s"], "s"),
                 fmt(r["t_gap_1e-4"], "s"), fmt(r["t_gap_1e-6"], "s"), fmt(r["final_gap"], "e"),
                 fmt(r["max_violation"], "e"), fmt(r["rel_image_error"], "e"),
                 fmt(r["psnr_db"], "f"), fmt(r["iterations"])]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def ratios_of(rows) -> dict:
    """Target ratios: name -> (value, note); NaN when an ingredient is missing."""
    by = {r["backend"]: r for r in rows}
    clar = by.get("clarabel")
    base = clar["solve_s"] if clar and clar["status"] == "optimal" and clar["solve_s"] > 0 \
        else float("nan")
    out = {}
    admm_row = by.get("admm")
    t6 = admm_row["t_gap_1e-6"] if admm_row else float("nan")
    out["admm_t1e-6_over_clarabel"] = (t6 / base, "" if np.isfinite(t6) else
                                       "admm did not reach 1e-6")
    ip = by.get("ipopt")
    if ip is None or not np.isfinite(ip["solve_s"]) or ip["status"] in ("failed", "unsupported",
                                                                         "crashed"):
        out["ipopt_over_clarabel"] = (float("nan"), f"ipopt {ip['status'] if ip else 'not run'}")
    else:
        note = "" if ip["status"] == "optimal" else \
            f"lower bound: ipopt stopped with status {ip['status']}; its t(1e-6) / clarabel = " \
            f"{ip['t_gap_1e-6'] / base:.2f}"
        out["ipopt_over_clarabel"] = (ip["solve_s"] / base, note)
    return out


def ratio_line(name, value, note) -> str:
    v = f"{value:.3g}" if np.isfinite(value) else "n/a"
    return f"{name} = {v} (target <= {TARGETS[name]})" + (f"; {note}" if note else "")


def write_outputs(rows, ratios, header: list[str], out_csv: Path) -> None:
    out_csv.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_csv.with_suffix(".tmp")
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k) for k in COLUMNS})
    tmp.replace(out_csv)
    md = out_csv.with_suffix(".md")
    lines = ["# Solver benchmark", ""] + [f"- {h}" for h in header] + [""] + table_lines(rows)
    lines += ["", "Target ratios:", ""]
    lines += [f"- {ratio_line(k, *v)}" for k, v in ratios.items()]
    lines += ["", "The backends' own messages (their claims, never the check: the gaps above are "
              "computed from each x against the reference):", ""] + [
        f"- {r['backend']}: {r['message']}" for r in rows]
    tmp = md.with_suffix(".mdtmp")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(md)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="thesis", help="built-in scene name or TOML file")
    ap.add_argument("--time-limit", type=float, default=120.0, help="per backend, seconds")
    ap.add_argument("--backends", nargs="+", default=None,
                    help="subset (default: every registered backend; clarabel always first)")
    ap.add_argument("--noise", type=float, default=0.01)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--blas-threads", type=int, default=1, help="0 = library default")
    ap.add_argument("--no-isolate", action="store_true", help="run backends in this process")
    ap.add_argument("--out", default="results/bench_solvers.csv")
    args = ap.parse_args(argv)
    names = list(args.backends) if args.backends else list(BACKENDS)
    unknown = [b for b in names if b not in BACKENDS]
    if unknown:
        ap.error(f"--backends: unknown {unknown}; registered: {sorted(BACKENDS)}")
    names = ["clarabel"] + [b for b in names if b != "clarabel"]

    t0 = time.perf_counter()
    scene = forward.load_scene(args.scene)
    problem = ProblemSpec(scene=scene, model="linear", image="smiley", noise=args.noise,
                          seed=args.seed, constraints="exact").build()
    setup_s = time.perf_counter() - t0
    header = [f"scene {scene.name}: monitor {scene.monitor.rows}x{scene.monitor.cols}, "
              f"patches {scene.camera.patches[0]}x{scene.camera.patches[1]}, model linear, "
              f"constraints exact, image smiley, noise {args.noise}, seed {args.seed}, "
              f"lam {problem.lam:.3e} (relative {problem.meta['lam_relative']})",
              f"A {problem.m} x {problem.n}; problem built in {setup_s:.1f} s",
              f"time limit {args.time_limit:.0f} s per backend; BLAS threads "
              f"{args.blas_threads or 'library default'}; {os.cpu_count()} CPUs, load average at "
              f"start {os.getloadavg()[0]:.1f}; {platform.platform()}",
              f"gaps relative to clarabel's objective; t(level): first trace sample with gap <= "
              f"level and max violation <= {VIOLATION_TOL:g}, seconds from the start of the "
              f"backend's solve (upper bounds: traces are sampled)"]
    for h in header:
        print(h)
    hard = 2 * args.time_limit + 60
    options = SolverOptions(time_limit=args.time_limit)
    yty = float(problem.y @ problem.y)
    outcomes = {}
    with tempfile.TemporaryDirectory(prefix="bench_solvers-") as tmp:
        work = Path(tmp)
        # ||A||_2 is problem data (its scaling); A^T A is not stored: each backend pays for it
        problem_path = work / "problem.npz"
        save_cached_problem(problem, problem_path, quadratic_form=False)
        for name in names:
            print(f"running {name} ...", flush=True)
            res = run_backend(solve_task(problem_path, work, name, options, args.blas_threads,
                                         hard), isolate=not args.no_isolate)
            outcomes[name] = res
            print(f"  {res.get('status')} solve {fmt(res.get('solve_seconds'), 's')} s build "
                  f"{fmt(res.get('build_seconds'), 's')} s: "
                  f"{' '.join(str(res.get('message', '')).split())[:200]}", flush=True)
    ref = outcomes["clarabel"]
    if ref.get("status") == "optimal" and np.isfinite(_num(ref.get("objective"))):
        f_ref = float(ref["objective"])
    else:
        finite = [_num(r.get("objective")) for r in outcomes.values()
                  if np.isfinite(_num(r.get("objective")))
                  and _num(r.get("max_violation")) <= VIOLATION_TOL]
        f_ref = min(finite) if finite else float("nan")
        header.append("WARNING: clarabel did not solve; f* = best feasible objective found")
    header.append(f"f* = {f_ref:.12e}")
    rows = [row_of(name, res, f_ref, yty) for name, res in outcomes.items()]
    ratios = ratios_of(rows)
    print()
    for line in table_lines(rows):
        print(line)
    print("\ntarget ratios:")
    for k, v in ratios.items():
        print(f"  {ratio_line(k, *v)}")
    out = Path(args.out)
    write_outputs(rows, ratios, header, out)
    print(f"written {out} and {out.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
