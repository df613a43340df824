"""Scene library on honest data: image error and time of the polarised, known-angle and
intensity pipelines for every built-in scene (issue 10).

Data: :func:`polnlos_opt.problem.assemble.make_problem` with the default physics path (full
4 x 4 Mueller model, the monitor's true polarisation, monitor pixels and wall patches split
2 x 2, the scene's camera with shot / read noise and quantisation) plus Gaussian noise of
``--noise`` times the peak s0. Each pipeline sees what its camera records:

* polarised: the linear model (s0, s1, s2 per pixel) from four polariser images;
* known-angle: one unknown per pixel (the monitor's angle and degree assumed known) from the
  same four polariser images;
* intensity: the intensity model (M00 only) from one image without polariser, which still
  contains the monitor's polarised light through M01 s1 + M02 s2 (the mismatch column);
* intensity, known angle: the same single unpolarised image inverted with the monitor's
  polarisation assumed known (one unknown per pixel, M00 k0 + M01 k1 + M02 k2 per pair), so
  the intensity pipeline is not handicapped by the mismatch: what is left of the polarised
  pipeline's advantage is information, not modelling.

Inversion: Tikhonov on s0 with the exact Stokes cone, solved by ``admm`` to a certified gap
of ``--tol``. The weight is the oracle (best error on seed 0 over ``--lams``), stated as
such; every seed then runs at that weight. Reported per scene and pipeline: mean, min and max
relative s0 error over ``--seeds`` seeds, PSNR, the model mismatch ||A x_true - y_clean|| /
||y_clean||, solve time and every solver status (a failed solve is never averaged in).
Writes results/scene_library.{csv,md,png}.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

import forward
from polnlos_opt import backends
from polnlos_opt.problem.spec import ProblemSpec

from common import image_grid, markdown_table, write_table, write_text, parser

SCENES = ["thesis", "occluder", "glossy", "lcd", "unpolarised", "close", "glossy-close"]
QUICK_SCENES = ["tiny", "glossy-close-tiny", "occluder-tiny"]
PIPELINES = {"polarised": "linear", "known-angle": "known-angle", "intensity": "intensity",
             "intensity-known-angle": "known-angle"}


def pipelines_for(scene: forward.Scene) -> dict:
    """The pipelines a scene can run: known-angle needs a polarised monitor (its angle is
    then assumed known), the polarised and known-angle ones a polariser camera."""
    out = {}
    for name, model in PIPELINES.items():
        if not name.startswith("intensity") and scene.camera.polariser == "none":
            continue
        if "known-angle" in name and scene.monitor.polarisation_degree == 0:
            continue
        out[name] = model
    return out


def camera_scene(scene: forward.Scene, pipeline: str) -> forward.Scene:
    """The scene as the pipeline's camera sees it: the intensity-known-angle pipeline takes
    its one image without polariser (the intensity model's data are one image already)."""
    if pipeline == "intensity-known-angle":
        return scene.with_changes(camera={"polariser": "none"})
    return scene


def solve_one(scene, model, ltm, *, noise, seed, lam, tol, time_limit):
    """(problem, result, seconds) of one honest-data Tikhonov reconstruction."""
    p = ProblemSpec(scene=scene, model=model, weight=lam, noise=noise, seed=seed).build(ltm=ltm)
    t0 = time.perf_counter()
    res = backends.run(p, "admm", backends.SolverOptions(tol=tol, time_limit=time_limit))
    return p, res, time.perf_counter() - t0


def main(argv=None) -> int:
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=None, help=f"default: {SCENES}")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--noise", type=float, default=1e-3)
    ap.add_argument("--lams", type=float, nargs="+", default=[1e-7, 1e-6, 1e-5, 1e-4, 1e-3])
    ap.add_argument("--tol", type=float, default=1e-6)
    args = ap.parse_args(argv)
    names = args.scenes or (QUICK_SCENES if args.quick else SCENES)
    if args.quick:
        args.seeds, args.lams = 2, [1e-5, 1e-3]
    out = Path(args.out)
    rows, images = [], {}
    for name in names:
        base = forward.load_scene(name)
        for pipe, model in pipelines_for(base).items():
            scene = camera_scene(base, pipe)
            ltm = forward.build_ltm(scene, model)
            best = None
            for lam in args.lams:
                p, res, _ = solve_one(scene, model, ltm, noise=args.noise, seed=0, lam=lam,
                                      tol=args.tol, time_limit=args.time_limit)
                if res.status == "optimal":
                    err = p.relative_error(res.x)
                    if best is None or err < best[0]:
                        best = (err, lam)
            if best is None:
                rows.append({"scene": name, "pipeline": pipe, "model": model,
                             "statuses": "no weight solved", "n_ok": 0})
                continue
            lam = best[1]
            errs, psnrs, secs, statuses, mism = [], [], [], [], []
            for seed in range(args.seeds):
                p, res, sec = solve_one(scene, model, ltm, noise=args.noise, seed=seed, lam=lam,
                                        tol=args.tol, time_limit=args.time_limit)
                statuses.append(res.status)
                mism.append(p.meta["model_mismatch"])
                if res.status != "optimal":
                    continue
                errs.append(p.relative_error(res.x))
                psnrs.append(p.psnr(res.x))
                secs.append(sec)
                if seed == 0:
                    images[(name, pipe)] = (p.image(res.x), p.image(p.x_true), errs[-1])
            rows.append({
                "scene": name, "pipeline": pipe, "model": model, "n_unknowns": ltm.shape[1],
                "lam_oracle": lam, "err_mean": float(np.mean(errs)) if errs else np.nan,
                "err_min": float(np.min(errs)) if errs else np.nan,
                "err_max": float(np.max(errs)) if errs else np.nan,
                "psnr_mean": float(np.mean(psnrs)) if psnrs else np.nan,
                "model_mismatch": float(np.mean(mism)),
                "solve_seconds": float(np.median(secs)) if secs else np.nan,
                "n_ok": len(errs), "statuses": ",".join(sorted(set(statuses)))})
            print(f"{name:18s} {pipe:21s} lam {lam:g}: error {rows[-1]['err_mean']:.3f} "
                  f"[{rows[-1]['err_min']:.3f}, {rows[-1]['err_max']:.3f}] over {len(errs)} "
                  f"seeds, mismatch {rows[-1]['model_mismatch']:.2e}, "
                  f"{rows[-1]['solve_seconds']:.2f} s", flush=True)
    write_table(rows, out / "scene_library.csv")
    keys = ["scene", "pipeline", "n_unknowns", "lam_oracle", "err_mean", "err_min", "err_max",
            "psnr_mean", "model_mismatch", "solve_seconds", "n_ok", "statuses"]
    fmt = {"lam_oracle": "{:.0e}", "err_mean": "{:.3f}", "err_min": "{:.3f}",
           "err_max": "{:.3f}", "psnr_mean": "{:.1f}", "model_mismatch": "{:.2e}",
           "solve_seconds": "{:.2f}"}
    head = (f"# Scene library on honest data\n\nNoise: camera model plus Gaussian "
            f"{args.noise:g} x peak s0; {args.seeds} seeds; Tikhonov on s0, exact cone, admm to "
            f"certified gap {args.tol:g}; weight: oracle on seed 0 over {args.lams}.\n\n")
    write_text(head + markdown_table(rows, keys, fmt), out / "scene_library.md")
    if images:
        _figure(images, names, out / "scene_library.png")
    return 0


def _figure(images: dict, names: list, path: Path) -> None:
    grid, tops = [], []
    for name in names:
        truth = next((v[1] for k, v in images.items() if k[0] == name), None)
        row = [("truth", truth)]
        for title in PIPELINES:
            got = images.get((name, title))
            row.append((f"{title}: n/a", None) if got is None or got[0] is None else
                       (f"{title}\nerror {got[2]:.3f}", got[0]))
        grid.append(row)
        tops.append(None if truth is None else max(float(np.max(truth)), 1e-12))
    image_grid(grid, path, panel=(2.2, 2.3), vmax=tops, row_labels=names)


if __name__ == "__main__":
    raise SystemExit(main())
