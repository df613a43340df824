"""Memory estimates against measured peak RSS, per path and grid; admm's factor before/after.

Each path runs in its own fresh process (``python -m polnlos_opt.bench.memory_probe``) on the
glossy-close scene resized to an N x N monitor and round(4 N / 3) wall patches per side (the
scene's own 30 : 40), linear model, noise 1e-3:

    solve-admm      build, admm, reference        (what ``polnlos solve --backend admm`` does)
    solve-clarabel  build, clarabel, reference
    export          build, export                 (``polnlos export-problem``)
    load            load                          (reading the exported file)

For every step the table gives the estimate (:mod:`polnlos_opt.problem.memory`), the measured
increment (peak RSS minus the resident set before the step) and the process's peak RSS beside
the estimated one (RSS before the step + estimate); ``ok`` = within 25% of the measured peak.
``--admm-grids`` runs admm's factor of A^T A alone (Tikhonov diagonal by Woodbury; formed and
factorised in place, ``factor="lowrank"``, or from panels of A, ``"lowrank-panels"``) beside
the former one (``"lowrank-q"``: Q with its diagonal folded in) and prints ranks, times and
their ratio. ``--refuse`` prints, for grids too large for this machine, the
estimate of ``polnlos solve`` and whether it is refused. Writes results/memory.csv and
results/memory.md (``--out``). Heavy grids: run under ``flock /tmp/polnlos-heavy.lock``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from common import bench_parser, markdown_table, write_table  # noqa: E402

PATHS = {"solve-admm": "build,admm,reference", "solve-clarabel": "build,clarabel,reference",
         "export": "build,export", "load": "load"}
TOLERANCE = 0.25


def patches_for(rows: int) -> int:
    return round(4 * rows / 3)


def probe(rows: int, steps: str, file: str, time_limit: float, threads: int | None) -> dict:
    """One fresh process measuring ``steps`` (memory_probe's JSON)."""
    env = dict(os.environ)
    if threads:
        env["OPENBLAS_NUM_THREADS"] = env["OMP_NUM_THREADS"] = str(threads)
    cmd = [sys.executable, "-m", "polnlos_opt.bench.memory_probe", "--rows", str(rows),
           "--patches", str(patches_for(rows)), "--steps", steps, "--file", file,
           "--time-limit", str(time_limit)]
    out = subprocess.run(cmd, capture_output=True, text=True, env=env,
                         cwd=Path(__file__).resolve().parent.parent)
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def memory_rows(grids, paths, time_limit, threads, tmp: Path) -> list[dict]:
    rows = []
    for g in grids:
        file = str(tmp / f"problem-{g}.npz")
        for path in paths:
            if path == "load" and not Path(file).exists():
                probe(g, "build,export", file, time_limit, threads)
            d = probe(g, PATHS[path], file, time_limit, threads)
            for s in d["steps"]:
                est_peak = s["rss_before"] + s["estimate_bytes"]
                rows.append({"grid": f"{g}x{g}", "patches": patches_for(g), "m": d["m"],
                             "n": d["n"], "path": path, "step": s["step"],
                             "estimate_MB": s["estimate_bytes"] / 1e6,
                             "increment_MB": s["increment_bytes"] / 1e6,
                             "estimated_peak_MB": est_peak / 1e6, "peak_MB": s["peak_rss"] / 1e6,
                             "peak_error": est_peak / s["peak_rss"] - 1.0,
                             "increment_error": s["estimate_bytes"] / max(s["increment_bytes"], 1) - 1,
                             "ok": abs(est_peak / s["peak_rss"] - 1.0) <= TOLERANCE,
                             "seconds": s["seconds"], "status": s.get("status", ""),
                             "certified_gap": s.get("certified_gap", "")})
                r = rows[-1]
                print(f"{r['grid']:>7} {path:15s} {r['step']:10s} est {r['estimate_MB']:9.1f} MB"
                      f"  measured +{r['increment_MB']:9.1f} MB  peak est {r['estimated_peak_MB']:9.1f}"
                      f" / measured {r['peak_MB']:9.1f} MB ({r['peak_error']:+.0%})"
                      f"  {r['seconds']:7.1f} s", flush=True)
    return rows


def admm_rows(grids, time_limit, threads, tmp: Path) -> list[dict]:
    rows = []
    for g in grids:
        for factor in ("lowrank-q", "lowrank", "lowrank-panels"):
            t0 = time.perf_counter()
            d = probe(g, f"build,admm:{factor}", str(tmp / f"problem-{g}.npz"), time_limit,
                      threads)
            s = d["steps"][1]
            rows.append({"grid": f"{g}x{g}", "n": d["n"], "m": d["m"], "factor": factor,
                         "rank": s["rank"], "build_seconds": s["build_seconds"],
                         "factor_seconds": s["factor_seconds"],
                         "solve_seconds": s["solve_seconds"], "admm_seconds": s["seconds"],
                         "iterations": s["iterations"], "status": s["status"],
                         "certified_gap": s["certified_gap"],
                         "increment_MB": s["increment_bytes"] / 1e6,
                         "estimate_MB": s["estimate_bytes"] / 1e6,
                         "process_seconds": time.perf_counter() - t0})
            r = rows[-1]
            print(f"admm {r['grid']} {factor:10s} rank {r['rank']:6d}  build {r['build_seconds']:7.1f} s"
                  f"  factor {r['factor_seconds']:7.1f} s  solve {r['solve_seconds']:7.1f} s"
                  f"  total {r['admm_seconds']:7.1f} s  {r['iterations']} it  {r['status']}"
                  f"  gap {r['certified_gap']:.1e}  +{r['increment_MB']:.0f} MB", flush=True)
        old = rows[-3]
        for new in rows[-2:]:
            print(f"admm {g}x{g}: {new['factor']} / {old['factor']} total time "
                  f"{new['admm_seconds'] / old['admm_seconds']:.3f}, rank {new['rank']} / "
                  f"{old['rank']}", flush=True)
    return rows


def refusal_rows(grids, backend: str) -> list[dict]:
    """The up-front check of ``polnlos solve --backend backend`` and of ``export-problem`` on
    grids beyond the machine (nothing is built)."""
    from forward.memory import InsufficientMemoryError, available_bytes

    import forward
    from forward.regrid import regridded_scene
    from polnlos_opt.problem.memory import check_problem_memory, problem_memory

    rows = []
    for g in grids:
        scene = regridded_scene(forward.load_scene("glossy-close"), g, patches=patches_for(g))
        for command, b in (("solve --backend " + backend, backend), ("export-problem", None)):
            est = problem_memory(scene, "linear", b, reference=b is not None)
            try:
                check_problem_memory(scene, "linear", b, reference=b is not None)
                verdict = "accepted"
            except InsufficientMemoryError:
                verdict = "refused"
            rows.append({"grid": f"{g}x{g}", "m": est["m"], "n": est["n"], "command": command,
                         "estimate_GB": est["total_bytes"] / 1e9,
                         "available_GB": (available_bytes() or 0) / 1e9, "verdict": verdict})
            print(f"{g}x{g} {command}: estimate {est['total_bytes'] / 1e9:.2f} GB, available "
                  f"{rows[-1]['available_GB']:.2f} GB: {verdict}", flush=True)
    return rows


def main(argv=None) -> int:
    ap = bench_parser(__doc__, quick="16 x 16 export and load only, no admm comparison",
                      time_limit=1200.0)
    ap.add_argument("--grids", default="16,30", help="monitor sides, comma-separated")
    ap.add_argument("--paths", default=",".join(PATHS))
    ap.add_argument("--admm-grids", default="30", help="grids of the admm before/after runs ('' = none)")
    ap.add_argument("--refuse", default="88,96", help="grids whose solve estimate is checked")
    ap.add_argument("--threads", type=int, default=None, help="BLAS threads of the probes")
    ap.add_argument("--tag", default="", help="suffix of the output files")
    args = ap.parse_args(argv)
    grids = [16] if args.quick else [int(g) for g in args.grids.split(",") if g]
    paths = ["export", "load"] if args.quick else [p for p in args.paths.split(",") if p]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    print(f"load average {os.getloadavg()}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        mem = memory_rows(grids, paths, args.time_limit, args.threads, Path(tmp))
        admm = [] if args.quick or not args.admm_grids else admm_rows(
            [int(g) for g in args.admm_grids.split(",")], args.time_limit, args.threads, Path(tmp))
    refuse = [] if args.quick else refusal_rows([int(g) for g in args.refuse.split(",") if g],
                                                "admm")
    tag = args.tag
    write_table(mem, out / f"memory{tag}.csv")
    if admm:
        write_table(admm, out / f"memory_admm{tag}.csv")
    fmt = {k: "{:.1f}" for k in ("estimate_MB", "increment_MB", "estimated_peak_MB", "peak_MB",
                                 "seconds", "build_seconds", "factor_seconds", "solve_seconds",
                                 "admm_seconds")}
    fmt.update(peak_error="{:+.0%}", increment_error="{:+.0%}", certified_gap="{:.1e}",
               estimate_GB="{:.2f}", available_GB="{:.2f}")
    lines = [f"# Memory estimates against measured peak RSS{(' (' + tag + ')') if tag else ''}",
             "", f"`python experiments/bench_memory.py {' '.join(argv or sys.argv[1:])}`, "
             f"load average at start {os.getloadavg()[0]:.1f}, {time.perf_counter() - t0:.0f} s.",
             "", "## Per path and step", "",
             markdown_table(mem, ["grid", "m", "n", "path", "step", "estimate_MB",
                                  "increment_MB", "estimated_peak_MB", "peak_MB", "peak_error",
                                  "ok", "seconds"], fmt)]
    if admm:
        lines += ["", "## admm: factor of A^T A alone (lowrank) against Q with its diagonal "
                  "(lowrank-q)", "",
                  markdown_table(admm, ["grid", "n", "factor", "rank", "build_seconds",
                                        "factor_seconds", "solve_seconds", "admm_seconds",
                                        "iterations", "status", "certified_gap",
                                        "increment_MB"], fmt)]
    if refuse:
        lines += ["", "## Grids beyond this machine", "",
                  markdown_table(refuse, ["grid", "m", "n", "command", "estimate_GB",
                                          "available_GB", "verdict"], fmt)]
    (out / f"memory{tag}.md").write_text("\n".join(lines) + "\n")
    bad = [r for r in mem if not r["ok"]]
    print(f"{len(mem) - len(bad)} of {len(mem)} steps within {TOLERANCE:.0%} of the measured peak")
    return 0


if __name__ == "__main__":
    sys.exit(main())
