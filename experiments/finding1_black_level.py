"""Finding 1: black level 0 vs 0.07 - sparsity, conditioning and robustness (thesis fig. 4.2).

The thesis: with black level 0.07 the intensity LTM becomes "100% dense" and intensity-only
reconstruction fails, while the polarised LTM "maintains 63% sparsity" and polarised
reconstruction stays robust; the polarised LTM is said to be more ill-conditioned.

Measured here, for each scene and black level: the structure report (forward.report
definitions) of the full (4x4), linear (3x3) and intensity LTMs with the true image, and
reconstructions from honest data (:func:`make_problem`'s physics path) by every pipeline the
scene supports (:func:`scene_library.pipelines_for`: polarised, known-angle, intensity M00-only,
intensity with the angle known) at several noise levels, five seeds each, with the spread.
Writes results/finding1_black_level.{csv,md,png} and finding1_structure.csv.
"""

from __future__ import annotations

from pathlib import Path


import forward
from forward.images import make_image
from forward.report import structure_report
from polnlos_opt.problem.spec import ProblemSpec

from common import (image_grid, markdown_table, parser, seed_statistics, spread, write_table,
                    write_text)
from scene_library import camera_scene, pipelines_for


def main(argv=None) -> int:
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=["thesis", "glossy-close"])
    ap.add_argument("--black-levels", type=float, nargs="+", default=[0.0, 0.07])
    ap.add_argument("--noise", type=float, nargs="+", default=[1e-3, 1e-2])
    ap.add_argument("--lams", type=float, nargs="+", default=[1e-7, 1e-6, 1e-5, 1e-4],
                    help="relative Tikhonov weights; each row uses the oracle one on seed 0")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--tol", type=float, default=1e-6)
    args = ap.parse_args(argv)
    if args.quick:
        args.scenes, args.noise, args.lams, args.seeds = ["glossy-close-tiny"], [1e-2], [1e-5], 2
    out = Path(args.out)
    struct_rows, solve_rows, recon = [], [], {}
    for name in args.scenes:
        base = forward.load_scene(name)
        pipes = pipelines_for(base)
        ltms = {m: forward.build_ltm(base, m) for m in ("full", "linear", "intensity")}
        for bl in args.black_levels:
            scene = base.with_changes(monitor={"black_level": bl})
            mo = scene.monitor
            img = make_image("smiley", mo.rows, mo.cols, black_level=bl)
            for model, ltm in ltms.items():
                rep = structure_report(ltm, forward.true_unknowns(scene, img, model),
                                       spectrum=model != "full")
                struct_rows.append({
                    "scene": name, "black_level": bl, "model": model,
                    "shape": f"{ltm.shape[0]}x{ltm.shape[1]}",
                    "nonzero_fraction": rep["nonzero_fraction"],
                    "active_nonzero_fraction": rep["active_nonzero_fraction"],
                    "active_column_fraction": rep["active_column_fraction"],
                    "condition_number": rep["condition_number"],
                    "rank_1e-3": (rep["effective_rank"] or {}).get("0.001"),
                    "rank_1e-6": (rep["effective_rank"] or {}).get("1e-06"),
                    "n_unknowns": ltm.shape[1]})
            for pipe, model in pipes.items():
                seen = camera_scene(scene, pipe)
                ltm = ltms[model] if seen is scene and model in ltms else \
                    forward.build_ltm(seen, model)
                for noise in args.noise:
                    st = seed_statistics(
                        lambda seed, lam: ProblemSpec(scene=seen, model=model, weight=lam,
                                                      noise=noise, seed=seed).build(ltm=ltm),
                        lams=args.lams, seeds=args.seeds, tol=args.tol,
                        time_limit=args.time_limit)
                    first = st.pop("first")
                    solve_rows.append({"scene": name, "black_level": bl, "pipeline": pipe,
                                       "model": model, "noise": noise, **st})
                    recon[(name, bl, pipe, noise)] = (first[0].image(first[0].x_true),
                                                      first[0].image(first[1])) if first else None
                    print(f"{name:14s} black {bl:4.2f} {pipe:22s} noise {noise:6.0e}: "
                          f"{spread(st)} ({st['statuses']}, lam {st['lam_oracle']:g})",
                          flush=True)
    write_table(struct_rows, out / "finding1_structure.csv")
    write_table(solve_rows, out / "finding1_black_level.csv")
    _figure(recon, args, out / "finding1_black_level.png")
    fmt = {k: "{:.4g}" for k in ("nonzero_fraction", "active_nonzero_fraction", "condition_number",
                                 "active_column_fraction")}
    fmt.update({k: "{:.3f}" for k in ("err_mean", "err_min", "err_max")},
               psnr_mean="{:.1f}", seconds="{:.2f}", lam_oracle="{:.0e}")
    md = ["# Finding 1: black level 0 vs 0.07 (thesis fig. 4.2), honest data", "",
          f"Scenes {', '.join(args.scenes)}, image smiley. Data: full Mueller physics on a 2 x 2 "
          "finer grid through the scene's camera (shot / read noise, quantisation) plus "
          "Gaussian noise x peak s0. Inversion: Tikhonov on s0, exact cone, admm to certified gap "
          f"{args.tol:g}; weight: oracle on seed 0 over {args.lams}, then {args.seeds} seeds "
          "(mean, min, max; a run that is not optimal is never averaged). Zero tolerance "
          "1e-12 x max|A|; 'active' = columns of pixels the true image lights.", "",
          "## LTM structure", "",
          markdown_table(struct_rows, ["scene", "black_level", "model", "shape",
                                       "nonzero_fraction", "active_nonzero_fraction",
                                       "condition_number", "rank_1e-3", "rank_1e-6"], fmt),
          "## Reconstructions", "",
          markdown_table(solve_rows, ["scene", "black_level", "pipeline", "noise", "lam_oracle",
                                      "err_mean", "err_min", "err_max", "psnr_mean", "seconds",
                                      "n_ok", "statuses"], fmt),
          "![reconstructions](finding1_black_level.png)", ""]
    write_text("\n".join(md), out / "finding1_black_level.md")
    return 0


def _figure(recon: dict, args, path: Path) -> None:
    """Seed-0 reconstructions: one row per (scene, black level), truth then every pipeline
    at every noise level."""
    keys = sorted({k[2:] for k in recon}, key=lambda k: (k[0], k[1]))
    grid = []
    for name, bl in [(n, bl) for n in args.scenes for bl in args.black_levels]:
        truth = next((v[0] for k, v in recon.items() if k[:2] == (name, bl) and v), None)
        grid.append([(f"{name}\nblack {bl:g}", truth)]
                    + [(f"{pipe}\nnoise {noise:g}", (recon.get((name, bl, pipe, noise))
                                                     or (None, None))[1])
                       for pipe, noise in keys])
    image_grid(grid, path, panel=(1.9, 2.0), vmax=1.0, fontsize=7)


if __name__ == "__main__":
    raise SystemExit(main())
