"""Failure maps: every backend over noise x black level x model mismatch, on an informative
scene, each failure named with its evidence (issue 13).

Scene: ``glossy-close`` at a 16 x 16 monitor and 24 x 24 wall patches (the sweep's size: the
smiley is recognisable there, relative s0 error about 0.22). Data: the honest physics path
(:func:`polnlos_opt.problem.assemble.make_problem`: full Mueller model, true polarisation, a
2 x 2 finer grid, the scene's camera noise) plus Gaussian noise of ``noise`` x peak s0.
Inversion: the linear model (s0, s1, s2) with the exact Stokes cone and Tikhonov on s0 at one
fixed relative weight ``--lam`` (a user calibrates it once, then the noise changes), built
either from the true scene or from a scene "a little off the truth, as a real calibration
would": roughness m 20% high, refractive index 1.5 -> 1.6, or the monitor 5 mm off along its
up axis. The data always come from the true scene.

Per cell and backend the independent checks, never the solver's claim: the relative gap of the
answer's objective to the cell's certified reference (:func:`polnlos_opt.bench.reference.
certified_reference`: Clarabel, exact admm and the reduced-Newton polish, the best certified
candidate; its own certified gap is recorded and is far below the 1e-6 tolerance), the maximum
constraint violation (relative to I_max) and the s0 error. The failure mode, first match:

* ``refused``: the backend declines the problem up front (status ``unsupported``);
* ``reports failure``: status ``failed``/``crashed`` or a non-finite answer (the evidence shows
  whether the answer it returned was good anyway);
* ``diverges``: error above 2, or objective above 10 x the certified reference's while moving
  away from the best the backend's own trace reached (final / trace minimum above 2); an
  objective far above the reference that is still falling or flat is ``times out`` / ``stalls``;
* ``violates``: max violation above 1e-6;
* ``times out``: status ``time_limit`` and gap above 1e-6;
* ``stalls``: gap above 1e-6 otherwise (hit max_iter, or claimed optimal at a
  non-optimal point: the evidence says which);
* ``amplifies noise``: solved (gap and violation within 1e-6) but the s0 error is above 0.5
  and at least 1.5 x the certified reference's error at the lowest noise of its row: the
  problem, not the solver, turns noise into error;
* ``model error``: solved, and at the lowest noise the row's certified reference error is at
  least 1.5 x the true LTM's: the calibration error, not the solver or the noise, sets it;
* ``ok`` otherwise.

The certified reference's error over ``--ref-seeds`` seeds gives each cell's spread. Writes
results/failure_maps.{csv,md,png}.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

import forward
from forward.select import select_model
from polnlos_opt import backends
from polnlos_opt.bench.reference import certified_reference
from polnlos_opt.problem.assemble import assemble_problem, clean_physics_data
from polnlos_opt.problem.spec import ProblemSpec

from common import markdown_table, parser, read_table, save_figure, write_table, write_text
from scene_sweep import base_scene

BACKENDS = ["admm", "admm-thesis", "clarabel", "ipopt", "nlopt-mma", "nlopt-ccsaq", "scipy",
            "emcee"]
MISMATCHES = {"none": {}, "roughness +20%": {"wall": "m"}, "index 1.6": {"wall": "n"},
              "monitor +5 mm": {"monitor": "center"}}
MODES = ["ok", "amplifies noise", "model error", "stalls", "times out", "violates",
         "diverges", "reports failure", "refused"]
MODE_COLOURS = {"ok": "#4daf4a", "amplifies noise": "#ffff33", "model error": "#a6cee3",
                "stalls": "#ff7f00", "times out": "#984ea3", "violates": "#e41a1c",
                "diverges": "#000000", "reports failure": "#999999", "refused": "#ffffff"}
TOL = 1e-6
TEXT = ("backend", "mismatch", "mode", "evidence", "status", "message", "ref_source")


def perturbed(scene: forward.Scene, mismatch: str) -> forward.Scene:
    """The scene the inversion assumes: the truth with one calibration error."""
    if mismatch == "none":
        return scene
    if mismatch.startswith("roughness"):
        return scene.with_changes(wall={"m": scene.wall.m * 1.2})
    if mismatch.startswith("index"):
        return scene.with_changes(wall={"n": 1.6})
    if mismatch.startswith("monitor"):
        c = np.asarray(scene.monitor.center, float) + 0.005 * np.asarray(scene.monitor.up, float)
        return scene.with_changes(monitor={"center": tuple(float(v) for v in c)})
    raise ValueError(f"mismatch: unknown {mismatch!r}")


def cell_problem(truth, assumed, ltm_true, ltm_assumed, *, noise, seed, lam, image="smiley"):
    """Data from the true scene, inverted with the assumed scene's LTM; the mismatch
    ||A_assumed x_true - y_clean|| / ||y_clean|| is recorded in meta."""
    p = ProblemSpec(scene=truth, model="linear", weight=lam, image=image, noise=noise,
                    seed=seed).build(ltm=ltm_true)
    if assumed is truth:
        return p
    sim = clean_physics_data(truth, image, ltm_true.n_out, 2, "exact")
    y_clean = sim.y_clean - sim.ambient
    A = ltm_assumed.dense()
    mismatch = float(np.linalg.norm(A @ p.x_true - y_clean) / np.linalg.norm(y_clean))
    meta = dict(p.meta, model_mismatch=mismatch, inversion_scene=assumed.content_hash())
    return assemble_problem(assumed, select_model(assumed, "linear"), ltm_assumed, p.y,
                            lam=lam, x_true=p.x_true, noise_std=p.noise_std, meta=meta)


def checks(p, res, f_ref: float) -> dict:
    """The independent checks of one answer (NaN where the answer is not finite), and the
    trace's lowest objective relative to the reference's (``trace_min_ratio``)."""
    x = res.x
    fs = [t[1] for t in (res.trace or []) if math.isfinite(t[1])]
    trace_min = min(fs) / f_ref if fs else math.nan
    if x is None or not np.all(np.isfinite(x)):
        return {"gap": math.nan, "max_violation": math.nan, "error": math.nan,
                "objective_ratio": math.nan, "trace_min_ratio": trace_min}
    return {"gap": p.relative_gap(x, f_ref), "max_violation": p.max_violation(x),
            "error": p.relative_error(x), "objective_ratio": p.objective(x) / f_ref,
            "trace_min_ratio": trace_min}


def failure_mode(status: str, c: dict, *, ref_low_err: float, true_low_err: float) -> tuple[str, str]:
    """(mode, evidence) of one run from its status and independent checks (module docstring)."""
    gap, viol, err, ratio = (c["gap"], c["max_violation"], c["error"],
                             c["objective_ratio"])
    ev = (f"status {status}, gap to reference {gap:.1e}, violation {viol:.1e}, error {err:.3f}, "
          f"f/f_ref {ratio:.3g}")
    if status == "unsupported":
        return "refused", f"status unsupported"
    if status in ("failed", "crashed") or not math.isfinite(err):
        return "reports failure", ev
    trace_min = c.get("trace_min_ratio", math.nan)
    if err > 2 or (ratio > 10 and math.isfinite(trace_min) and ratio > 2 * trace_min):
        return "diverges", ev + f"; trace minimum f/f_ref {trace_min:.3g}"
    if viol > TOL:
        return "violates", ev
    if not (gap <= TOL):
        return ("times out" if status == "time_limit" else "stalls"), ev
    if err > 0.5 and err >= 1.5 * ref_low_err:
        return "amplifies noise", ev + f"; row's lowest-noise reference error {ref_low_err:.3f}"
    if ref_low_err >= 1.5 * true_low_err:
        return "model error", ev + f"; true-LTM lowest-noise error {true_low_err:.3f}"
    return "ok", ev


def main(argv=None) -> int:
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--base", default="glossy-close")
    ap.add_argument("--noise", type=float, nargs="+", default=[1e-3, 1e-2, 1e-1])
    ap.add_argument("--black-levels", type=float, nargs="+", default=[0.0, 0.07])
    ap.add_argument("--mismatches", nargs="+", default=list(MISMATCHES))
    ap.add_argument("--backends", nargs="+", default=BACKENDS)
    ap.add_argument("--lam", type=float, default=1e-5)
    ap.add_argument("--ref-seeds", type=int, default=5)
    ap.add_argument("--resume", action="store_true",
                    help="keep the cells already in --out's failure_maps.csv (written after "
                         "every cell) and run only the missing ones")
    ap.set_defaults(time_limit=20.0)
    args = ap.parse_args(argv)
    base = base_scene(args.base, args.quick)
    if args.quick:
        args.noise, args.black_levels, args.ref_seeds = [1e-3, 1e-1], [0.0], 1
        args.mismatches = ["none", "roughness +20%"]
        args.time_limit = min(args.time_limit, 2.0)
    out = Path(args.out)
    rows, refs = [], []
    if args.resume and (out / "failure_maps_reference.csv").exists():
        rows = read_table(out / "failure_maps.csv", TEXT)
        refs = read_table(out / "failure_maps_reference.csv", TEXT)
    done = {(r["black_level"], r["mismatch"], r["noise"]) for r in refs}
    for bl in args.black_levels:
        truth = base.with_changes(monitor={"black_level": bl})
        ltm_true = forward.build_ltm(truth, "linear")
        low_true_err = None
        for mm in args.mismatches:
            assumed = perturbed(truth, mm)
            ltm_assumed = ltm_true if assumed is truth else forward.build_ltm(assumed, "linear")
            ref_low = None
            for noise in args.noise:
                if (bl, mm, noise) in done:
                    old = next(r for r in refs if (r["black_level"], r["mismatch"], r["noise"])
                               == (bl, mm, noise))
                    ref_low = old["ref_err_mean"] if ref_low is None else ref_low
                    low_true_err = ref_low if low_true_err is None else low_true_err
                    continue
                errs, ref = [], None
                for seed in range(args.ref_seeds):
                    p = cell_problem(truth, assumed, ltm_true, ltm_assumed, noise=noise,
                                     seed=seed, lam=args.lam)
                    r = certified_reference(p, time_limit=120.0)
                    if r["x"] is not None and r["certified_gap"] <= TOL:
                        errs.append(p.relative_error(r["x"]))
                    if seed == 0:
                        ref = (p, r)
                p, r = ref
                if r["x"] is None:
                    raise RuntimeError(f"no certified reference for {bl}, {mm}, {noise}")
                f_ref = r["objective"]
                refs.append({"black_level": bl, "mismatch": mm, "noise": noise,
                             "model_mismatch": p.meta["model_mismatch"],
                             "ref_certified_gap": r["certified_gap"], "ref_source": r["source"],
                             "ref_err_mean": float(np.mean(errs)) if errs else math.nan,
                             "ref_err_min": float(np.min(errs)) if errs else math.nan,
                             "ref_err_max": float(np.max(errs)) if errs else math.nan,
                             "ref_seeds_certified": len(errs)})
                if ref_low is None:
                    ref_low = refs[-1]["ref_err_mean"]
                if low_true_err is None:
                    low_true_err = ref_low
                print(f"black {bl:g} {mm:15s} noise {noise:g}: reference error "
                      f"{refs[-1]['ref_err_mean']:.3f} [{refs[-1]['ref_err_min']:.3f}, "
                      f"{refs[-1]['ref_err_max']:.3f}], mismatch {p.meta['model_mismatch']:.2e}",
                      flush=True)
                for name in args.backends:
                    t0 = time.perf_counter()
                    res = backends.run(p, name, backends.SolverOptions(
                        tol=1e-8, time_limit=args.time_limit))
                    sec = time.perf_counter() - t0
                    c = checks(p, res, f_ref)
                    mode, evidence = failure_mode(res.status, c, ref_low_err=ref_low,
                                                  true_low_err=low_true_err)
                    rows.append({"backend": name, "black_level": bl, "mismatch": mm,
                                 "noise": noise, "status": res.status,
                                 "iterations": res.iterations, "seconds": sec, **c,
                                 "mode": mode, "evidence": evidence,
                                 "message": getattr(res, "message", "")})
                    print(f"   {name:12s} {mode:16s} {evidence} ({sec:.1f} s)", flush=True)
                write_table(rows, out / "failure_maps.csv")  # every finished cell is kept
                write_table(refs, out / "failure_maps_reference.csv")
    relabel(rows, refs)
    write_table(rows, out / "failure_maps.csv")
    write_table(refs, out / "failure_maps_reference.csv")
    _figure(rows, args, out / "failure_maps.png")
    _markdown(rows, refs, args, base, out / "failure_maps.md")
    return 0


def relabel(rows: list[dict], refs: list[dict]) -> None:
    """Recompute every row's mode and evidence from its recorded checks (so a resumed run's
    earlier cells follow the same rule as its new ones)."""
    low = {}
    for r in refs:  # refs are in (black level, mismatch, ascending noise) order
        low.setdefault((r["black_level"], r["mismatch"]), r["ref_err_mean"])
    for r in rows:
        ref_low = low[(r["black_level"], r["mismatch"])]
        true_low = low.get((r["black_level"], "none"), ref_low)
        c = {k: float(r.get(k, math.nan)) for k in ("gap", "max_violation", "error",
                                                    "objective_ratio", "trace_min_ratio")}
        r["mode"], r["evidence"] = failure_mode(r["status"], c, ref_low_err=ref_low,
                                                true_low_err=true_low)


def _figure(rows, args, path: Path) -> None:
    names = list(dict.fromkeys(r["backend"] for r in rows))
    ylabels = [(bl, mm) for bl in args.black_levels for mm in args.mismatches]
    cols = 4
    nrow = math.ceil(len(names) / cols)
    fig, axes = plt.subplots(nrow, cols, figsize=(3.4 * cols, 0.45 * len(ylabels) * nrow + 1.5),
                             squeeze=False)
    for k, name in enumerate(names):
        ax = axes[k // cols, k % cols]
        for i, (bl, mm) in enumerate(ylabels):
            for j, noise in enumerate(args.noise):
                r = next((r for r in rows if r["backend"] == name and r["black_level"] == bl
                          and r["mismatch"] == mm and r["noise"] == noise), None)
                if r is None:
                    continue
                ax.add_patch(plt.Rectangle((j, i), 1, 1, color=MODE_COLOURS[r["mode"]],
                                           ec="0.6"))
                txt = "" if not math.isfinite(r["error"]) else f"{r['error']:.2f}"
                ax.text(j + 0.5, i + 0.5, txt, ha="center", va="center", fontsize=7,
                        color="white" if r["mode"] in ("diverges", "times out") else "black")
        ax.set_xlim(0, len(args.noise))
        ax.set_ylim(len(ylabels), 0)
        ax.set_xticks(np.arange(len(args.noise)) + 0.5, [f"{n:g}" for n in args.noise],
                      fontsize=7)
        ax.set_yticks(np.arange(len(ylabels)) + 0.5,
                      [f"bl {bl:g}, {mm}" for bl, mm in ylabels] if k % cols == 0 else [],
                      fontsize=7)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("noise (x peak s0)", fontsize=7)
    for k in range(len(names), nrow * cols):
        axes[k // cols, k % cols].axis("off")
    handles = [plt.Rectangle((0, 0), 1, 1, color=MODE_COLOURS[m], ec="0.6") for m in MODES]
    fig.legend(handles, MODES, loc="lower center", ncol=len(MODES), fontsize=7, frameon=False)
    fig.suptitle("Failure modes (cell text: s0 error of the answer)", fontsize=10)
    fig.tight_layout(rect=(0, 0.05, 1, 0.96))
    save_figure(fig, path)
    plt.close(fig)


def _markdown(rows, refs, args, base, path: Path) -> None:
    names = list(dict.fromkeys(r["backend"] for r in rows))
    counts = []
    for name in names:
        mine = [r for r in rows if r["backend"] == name]
        c = {"backend": name, "cells": len(mine)}
        for m in MODES:
            c[m] = sum(r["mode"] == m for r in mine)
        counts.append(c)
    fmt = {k: "{:.3g}" for k in ("model_mismatch", "ref_certified_gap", "ref_err_mean",
                                  "ref_err_min", "ref_err_max", "gap",
                                  "max_violation", "error", "seconds")}
    md = [f"# Failure maps ({base.name}, {base.monitor.rows} x {base.monitor.cols} monitor)", "",
          f"Linear model, exact cone, Tikhonov on s0 at relative weight {args.lam:g} (fixed), "
          f"time limit {args.time_limit:g} s per run, seed 0 per cell; gap: relative to the "
          f"cell's certified reference; reference errors over {args.ref_seeds} seeds. Modes: see `experiments/failure_maps.py`.", "",
          "## Modes per backend (count of cells)", "",
          markdown_table(counts, ["backend", "cells", *MODES]),
          "## Certified references per cell", "",
          markdown_table(refs, ["black_level", "mismatch", "noise", "model_mismatch",
                                "ref_certified_gap", "ref_err_mean", "ref_err_min",
                                "ref_err_max", "ref_seeds_certified"], fmt),
          "## Every run", "",
          markdown_table(rows, ["backend", "black_level", "mismatch", "noise", "status",
                                "iterations", "seconds", "gap", "max_violation",
                                "error", "mode"], fmt),
          "![failure maps](failure_maps.png)", ""]
    write_text("\n".join(md), path)


if __name__ == "__main__":
    raise SystemExit(main())
