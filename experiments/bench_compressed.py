"""Benchmark: the compressed light-transport operator against the dense path, end to end.

For glossy-close scaled to N x N monitor pixels (same 0.3 m screen, ceil(40 N / 30)^2 wall
patches, linear model, camera noise, lam 1e-5 relative), one child process per path and size,
so each peak memory (ru_maxrss of the child) is the path's own:

* compressed: honest data (forward.simulate, chunked; ``--subdivide`` s x s, or the lower
  ``--large-subdivide`` above ``--large-from`` pixels), compression (forward.compress: one
  single-pass sketch over A's blocks, rank from the noise level), the certified admm solve on
  the rank-k problem (Woodbury: no n x n matrix), the full objective at the answer by one
  streaming pass over A (exact, A never stored), the a-posteriori bound;
* dense: the dense LTM, the same data and noise (same seed), the dense admm solve; then the
  dense objective at the compressed answer, the relative objective difference and the image
  errors of both (where the dense path fits: ``--dense-max``).

Prints the measured times, peaks and ratios side by side and writes
``results/compressed.csv`` and ``results/compressed.md``. ``--quick`` runs 12 and 16 pixels.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OVERSAMPLING = 1.5  #: the study's ranks are kept to those a sketch of 1.5 k can hold


def scaled_scene(N: int):
    """glossy-close with an N x N monitor on the same 0.3 m screen, the patches scaled alike."""
    import forward
    from forward.regrid import regridded_scene

    return regridded_scene(forward.load_scene("glossy-close"), N)


def peak_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6  # kB on Linux


def child(args) -> dict:
    from polnlos_opt.problem.assemble import full_objective
    from polnlos_opt.problem.spec import ProblemSpec
    from polnlos_opt.problem.certificate import full_problem_bound
    from polnlos_opt.problem.check import own_certified_gap
    from polnlos_opt.problem.full_certificate import certify_full
    from polnlos_opt.solvers import run
    from polnlos_opt.solvers.base import SolverOptions

    N = args.size
    scene = scaled_scene(N)
    sub = args.large_subdivide if N >= args.large_from else args.subdivide
    sub = tuple(sub) if len(sub) == 2 else sub[0]
    spec = ProblemSpec(scene, model="linear", weight=args.lam, seed=args.seed, subdivide=sub)
    opts = SolverOptions(tol=args.tol, max_iter=20000, time_limit=args.time_limit, trace=False)
    out = {"size": N, "path": args.path, "subdivide": str(sub)}
    t0 = time.perf_counter()
    if args.path == "compressed":
        comp = {"rank_tol": args.rank_tol} if args.rank_tol else {}
        if args.sketch_size:
            comp["sketch_size"] = args.sketch_size
        comp["blas_threads"] = args.blas_threads
        p = spec.replace(operator="compressed", compression=comp).build()
        c = p.meta["compression"]
        out.update(data_s=c["seconds"]["data"], compression_s=c["seconds"]["compression"],
                   rank=c["rank"], sketch_size=c["sketch_size"], rank_tol=c["rank_tol"],
                   error_bound_rel=c["error_bound_relative"], rank_resolved=c["rank_resolved"],
                   compression_parts={k: round(v, 2) for k, v in c["seconds"].items()})
    else:
        import forward

        t = time.perf_counter()
        ltm = forward.build_ltm(scene, "linear")
        out["build_s"] = time.perf_counter() - t
        t = time.perf_counter()
        p = spec.build(ltm=ltm)
        out["data_s"] = time.perf_counter() - t
        del ltm
    out["problem_s"] = time.perf_counter() - t0
    if args.path == "dense" and args.lam_stored:
        # the compressed problem's stored weight: its ||A||_2 is the sketch's sigma_1, a few
        # 1e-7 off Lanczos; the agreement compares the same objective
        out["lam_stored_dense"] = p.lam
        p = dataclasses.replace(p, lam=args.lam_stored)
    out.update(m=int(p.m), n=int(p.n), mismatch=p.meta["model_mismatch"], lam_stored=p.lam,
               a_norm=p.a_norm)
    t = time.perf_counter()
    r = run(p, "admm", opts)
    out["solve_s"] = time.perf_counter() - t
    out.update(status=r.status, iterations=r.iterations,
               admm_own_gap=r.info.get("certified_gap"),  # the backend's claim, kept apart
               # the independent one (problem.check; the polish's n x n only where it is cheap)
               certified_gap=own_certified_gap(p, r.x, dual_point=r.info.get("dual_point"),
                                               polish_it=p.n <= 6000),
               factor=r.info.get("factor"), objective=p.objective(r.x),
               relative_error=p.relative_error(r.x))
    out["end_to_end_s"] = time.perf_counter() - t0
    # without admm's dual point: the Frank-Wolfe and partial-dual bounds only (first order)
    out["certified_gap_no_hint"] = own_certified_gap(p, r.x, polish_it=False)
    np.save(args.x_out, r.x)
    if args.path == "compressed":
        t = time.perf_counter()
        out["full_objective"] = full_objective(scene, p, r.x)
        out["full_check_s"] = time.perf_counter() - t
        b = full_problem_bound(p, r.x, out["certified_gap"])
        out["full_gap_bound"] = b["full_gap_bound"]
        fc = certify_full(p, r.x, scene)  # the full problem's certificate, one pass
        out["full_certified_gap"], out["full_certificate_s"] = fc.certified_gap, fc.seconds
    elif args.x_other:
        x_c = np.load(args.x_other)
        out["objective_at_compressed"] = p.objective(x_c)
        out["relative_error_compressed"] = p.relative_error(x_c)
        others = sorted(Path(args.x_other).parent.glob(f"x-rank-*-{N}.npy"))
        out["objective_at_rank"] = {f.stem.split("-")[2]: p.objective(np.load(f))
                                    for f in others}
    out["peak_gb"] = peak_gb()
    if args.path == "compressed" and args.ranks:
        # after the timed path: one more sketch at the largest rank, its truncations solved
        # (same data, same stored weight as the main problem)
        t = time.perf_counter()
        ranks = [k for k in args.ranks if OVERSAMPLING * k <= min(p.n, c["m"])]
        args.ranks = ranks or [min(p.n, c["m"]) // 2]
        study = spec.replace(operator="compressed", compression={
            "rank": max(args.ranks), "sketch_size": "auto", "keep": True,
            "blas_threads": args.blas_threads}).build()
        same_lam = dataclasses.replace(study, lam=p.lam)
        same_lam.full_data, same_lam.compression = study.full_data, study.compression
        study = same_lam
        out["rank_study_compression_s"] = time.perf_counter() - t
        out["rank_study"] = rank_study(study, args, opts)
        del study
    if args.path == "compressed":
        sv = np.asarray(p.meta["compression"]["singular_values"])
        out["rank_counts"] = {f"{t:g}": int(np.count_nonzero(sv > t * sv[0]))
                              for t in (1e-2, 1e-3, 1e-4)}
        for name in (args.backends.split(",") if N <= args.backends_max and args.backends else []):
            if name == "admm":
                continue
            t = time.perf_counter()
            rb = run(p, name, dataclasses.replace(opts, time_limit=args.backend_time_limit))
            out[f"{name}_s"] = time.perf_counter() - t
            out[f"{name}_status"] = rb.status
            out[f"{name}_relative_gap"] = (p.relative_gap(rb.x, out["objective"])
                                           if np.all(np.isfinite(rb.x)) else None)
    out["admm_s"] = out["solve_s"]
    return out


def rank_study(p, args, opts) -> list[dict]:
    """admm on the truncations of one sketch to each rank of ``--ranks`` (answers saved
    beside ``--x-out`` for the dense child to evaluate on the full problem)."""
    from polnlos_opt.problem.assemble import truncate_problem
    from polnlos_opt.problem.check import own_certified_gap
    from polnlos_opt.solvers import run

    rows = []
    sv = np.asarray(p.meta["compression"]["singular_values"])
    for k in sorted(args.ranks):
        pk = truncate_problem(p, k)
        t = time.perf_counter()
        r = run(pk, "admm", opts)
        np.save(Path(args.x_out).parent / f"x-rank-{k}-{args.size}.npy", r.x)
        rows.append({"rank": k, "sigma_k_rel": float(sv[k - 1] / sv[0]),
                     "error_bound_rel": pk.meta["compression"]["error_bound_relative"],
                     "status": r.status, "iterations": r.iterations,
                     "admm_own_gap": r.info.get("certified_gap"),
                     "certified_gap": own_certified_gap(
                         pk, r.x, dual_point=r.info.get("dual_point"), polish_it=pk.n <= 6000),
                     "solve_s": time.perf_counter() - t,
                     "objective": pk.objective(r.x), "relative_error": pk.relative_error(r.x)})
        del pk
    return rows


def subdivision_study(N: int, splits, out_dir: Path) -> list[str]:
    """Time and model mismatch of the fine-grid data at N x N for each (monitor, wall) split,
    and each split's distance from the finest one: what a lower subdivision gives up."""
    import forward
    from forward.compress import stream_products
    from forward.images import make_image

    scene = scaled_scene(N)
    mo = scene.monitor
    img = make_image("smiley", mo.rows, mo.cols, black_level=mo.black_level)
    x_true = forward.true_unknowns(scene, img, "linear")
    y_model = stream_products(scene, "linear", x_true)["AX"][:, 0]
    rows = []
    for split in splits:
        t = time.perf_counter()
        d = forward.simulate_data(scene, img, subdivide=split, camera_noise=False)
        rows.append((split, time.perf_counter() - t, d.y_clean - d.ambient))
    finest = rows[0][2]
    lines = ["", f"Fine-grid data at N = {N} (glossy-close, smiley, no noise): time and what a "
             f"lower subdivision leaves (split = (monitor, wall) sub-divisions):", "",
             "| split | seconds | model mismatch ||A x_true - y|| / ||y|| | distance to "
             f"{tuple(splits[0])} data |", "|---|---|---|---|"]
    for split, secs, y in rows:
        mis = np.linalg.norm(y_model - y) / np.linalg.norm(y)
        dist = np.linalg.norm(y - finest) / np.linalg.norm(finest)
        lines.append(f"| {tuple(split)} | {secs:.1f} | {mis:.4f} | {dist:.4f} |")
    return lines


def run_child(path: str, N: int, args, tmp: Path, x_other: str | None,
              lam_stored: float | None = None) -> dict:
    cmd = [sys.executable, __file__, "--child", path, "--size", str(N), "--x-out",
           str(tmp / f"x-{path}-{N}.npy"), "--lam", str(args.lam), "--seed", str(args.seed),
           "--tol", str(args.tol), "--time-limit", str(args.time_limit),
           "--large-from", str(args.large_from),
           "--blas-threads", str(args.blas_threads),
           "--backends", args.backends, "--backends-max", str(args.backends_max),
           "--backend-time-limit", str(args.backend_time_limit),
           "--subdivide", *map(str, args.subdivide), "--large-subdivide",
           *map(str, args.large_subdivide)]
    if args.rank_tol:
        cmd += ["--rank-tol", str(args.rank_tol)]
    if args.sketch_size:
        cmd += ["--sketch-size", str(args.sketch_size)]
    if args.ranks and path == "compressed":
        cmd += ["--ranks", *map(str, args.ranks)]
    if x_other:
        cmd += ["--x-other", x_other]
    if lam_stored:
        cmd += ["--lam-stored", repr(lam_stored)]
    t = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if proc.returncode != 0:
        return {"size": N, "path": path, "status": "crashed",
                "message": proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else "",
                "wall_s": time.perf_counter() - t}
    return json.loads(proc.stdout.strip().splitlines()[-1])


STAGES = {"compressed": ("data_s", "compression_s", "admm_s", "clarabel_s", "ipopt_s",
                          "nlopt-mma_s", "end_to_end_s", "peak_gb"),
          "dense": ("build_s", "data_s", "admm_s", "end_to_end_s", "peak_gb")}


def growth_exponents(rows: list[dict]) -> dict:
    """:func:`~polnlos_opt.bench.stages.loglog_slope` per (path, stage), >= 2 sizes."""
    from polnlos_opt.bench.stages import loglog_slope

    out = {}
    for path, stages in STAGES.items():
        for st in stages:
            e = loglog_slope((r.get("n"), r.get(st)) for r in rows if r.get("path") == path)
            if e is not None:
                out[(path, st)] = e
    return out


def scaling_section(rows: list[dict], out_dir: Path, stem: str) -> list[str]:
    """Markdown lines: fitted growth exponents per stage and a log-log chart of them."""
    exps = growth_exponents(rows)
    if not exps:
        return []
    from polnlos_opt.bench.stages import scaling_chart

    panels = {"seconds": [], "peak memory, GB": []}
    for (path, st), e in exps.items():
        pts = [(r["n"], r[st]) for r in rows if r.get("path") == path and r.get(st)]
        panels["peak memory, GB" if st == "peak_gb" else "seconds"].append(
            (f"{path} {st.removesuffix('_s')} (n^{e:.2f})", pts,
             "o-" if path == "compressed" else "s--"))
    scaling_chart(list(panels.items()), "glossy-close, linear model: cost against n (one run, "
                  "2 shared cores)", [out_dir / f"{stem}-scaling.png"])
    lines = ["", f"Fitted growth exponents (value ~ n^e over the sizes run; chart "
             f"`{stem}-scaling.png`):", "", "| path | stage | e |", "|---|---|---|"]
    lines += [f"| {p} | {s} | {e:.2f} |" for (p, s), e in exps.items()]
    return lines


def fmt(v, spec=".3g"):
    return "" if v is None else (format(v, spec) if isinstance(v, float) else str(v))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[32, 64])
    ap.add_argument("--dense-max", type=int, default=64, help="largest N of the dense path")
    ap.add_argument("--lam", type=float, default=1e-5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tol", type=float, default=1e-6, help="admm's certified relative gap")
    ap.add_argument("--time-limit", type=float, default=600.0)
    ap.add_argument("--rank-tol", type=float, default=None,
                    help="default: the objective-tolerance rule (polnlos_opt.problem.assemble)")
    ap.add_argument("--sketch-size", type=int, default=None, help="default: auto")
    ap.add_argument("--ranks", type=int, nargs="+", default=None,
                    help="also solve the truncations of one sketch to these ranks (the "
                         "largest is sketched) and evaluate each on the dense problem")
    ap.add_argument("--blas-threads", type=int, default=1,
                    help="BLAS threads of the compression's dense products")
    ap.add_argument("--subdivide", type=int, nargs="+", default=[2])
    ap.add_argument("--large-subdivide", type=int, nargs="+", default=[1, 2],
                    help="(monitor, wall) split from --large-from pixels on")
    ap.add_argument("--large-from", type=int, default=96)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--backends", default="admm,clarabel,ipopt,nlopt-mma",
                    help="backends on the compressed problem (admm always)")
    ap.add_argument("--backends-max", type=int, default=16,
                    help="largest N the backends other than admm run on")
    ap.add_argument("--backend-time-limit", type=float, default=120.0)
    ap.add_argument("--stem", default=None, help="output file stem (default compressed)")
    ap.add_argument("--out", type=Path, default=ROOT / "results")
    ap.add_argument("--subdivision-study", type=int, metavar="N",
                    help="only: data time and mismatch of each subdivision at N x N")
    ap.add_argument("--child", choices=["compressed", "dense"])
    ap.add_argument("--size", type=int)
    ap.add_argument("--x-out")
    ap.add_argument("--x-other")
    ap.add_argument("--lam-stored", type=float)
    args = ap.parse_args(argv)
    if args.child:
        args.path = args.child
        print(json.dumps(child(args), default=float))
        return 0
    if args.subdivision_study:
        lines = subdivision_study(args.subdivision_study, [(2, 2), (1, 2), (2, 1), (1, 1)],
                                  args.out)
        load = os.getloadavg()
        lines.append(f"\n(load average {load[0]:.1f} at the end, 2 cores)")
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / f"compressed-subdivision-{args.subdivision_study}.md").write_text(
            "\n".join(lines) + "\n")
        print("\n".join(lines))
        return 0
    if args.quick:
        args.sizes = [12, 16]
    load = os.getloadavg()
    rows = []
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        for N in args.sizes:
            c = run_child("compressed", N, args, tmp, None)
            rows.append(c)
            print(json.dumps(c), flush=True)
            if N <= args.dense_max:
                x_c = tmp / f"x-compressed-{N}.npy"
                d = run_child("dense", N, args, tmp, str(x_c) if x_c.exists() else None,
                              c.get("lam_stored"))
                rows.append(d)
                print(json.dumps(d), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    stem = args.stem or ("compressed-quick" if args.quick else "compressed")
    keys = sorted({k for r in rows for k in r
                   if k not in ("compression_parts", "rank_study", "objective_at_rank")})
    with open(args.out / f"{stem}.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k) for k in keys})
    lines = [f"# Compressed vs dense operator, glossy-close at N x N (one run; load average "
             f"{load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} at the start, 2 cores)", "",
             "| N | path | n | rank | data s | compression s | solve s | end to end s | peak GB "
             "| status | cert. gap | image error | objective |", "|" + "---|" * 13]
    for r in rows:
        lines.append("| " + " | ".join(fmt(r.get(k)) for k in (
            "size", "path", "n", "rank", "data_s", "compression_s", "solve_s", "end_to_end_s",
            "peak_gb", "status", "certified_gap", "relative_error", "objective")) + " |")
    lines += ["", "Agreement (the dense objective f at the compressed answer x_c against the "
              "dense answer x_d), time ratio compressed / dense:", ""]
    by = {(r["size"], r["path"]): r for r in rows}
    for N in args.sizes:
        c, d = by.get((N, "compressed")), by.get((N, "dense"))
        if c and d and d.get("objective_at_compressed") is not None and "end_to_end_s" in c:
            rel = (d["objective_at_compressed"] - d["objective"]) / d["objective"]
            ratio = c["end_to_end_s"] / d["end_to_end_s"]
            lines.append(f"- N = {N}: (f(x_c) - f(x_d)) / f(x_d) = {rel:.2e}; the compressed "
                         f"problem's full objective by streaming {c.get('full_objective'):.10e} vs "
                         f"dense {d['objective_at_compressed']:.10e}; time ratio {ratio:.3f} "
                         f"({c['end_to_end_s']:.1f} s / {d['end_to_end_s']:.1f} s); image error "
                         f"{c['relative_error']:.4f} vs {d['relative_error']:.4f}")
        elif c and c.get("status") == "crashed":
            lines.append(f"- N = {N}: the compressed run crashed: {c.get('message')}")
        elif c:
            lines.append(f"- N = {N}: compressed only; full objective at x_c by streaming "
                         f"{fmt(c.get('full_objective'), '.10e')} (check {fmt(c.get('full_check_s'))} s); "
                         f"a-posteriori full-gap bound {fmt(c.get('full_gap_bound'))}")
        if c and d and c.get("rank_study") and d.get("objective_at_rank"):
            lines += ["", f"  Truncations of the N = {N} sketch (admm to the certified gap on each; "
                      f"the dense objective at each answer against the dense optimum):", "",
                      "  | rank k | sigma_k / sigma_1 | bound on ||E||_2 / sigma_1 | admm s | "
                      "iterations | (f(x_k) - f(x_d)) / f(x_d) | image error |",
                      "  |---|---|---|---|---|---|---|"]
            for row in c["rank_study"]:
                f_k = d["objective_at_rank"].get(str(row["rank"]))
                rel_k = None if f_k is None else (f_k - d["objective"]) / d["objective"]
                lines.append(f"  | {row['rank']} | {row['sigma_k_rel']:.2e} | "
                             f"{row['error_bound_rel']:.2e} | {row['solve_s']:.1f} | "
                             f"{row['iterations']} | {fmt(rel_k, '.2e')} | "
                             f"{row['relative_error']:.4f} |")
        if c and c.get("compression_parts"):
            lines.append(f"  - compression stages (s): {c['compression_parts']}")
    lines += scaling_section(rows, args.out, stem)
    (args.out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
