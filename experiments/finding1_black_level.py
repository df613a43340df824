"""Finding 1: black level 0 vs 0.07 - sparsity, conditioning and robustness (thesis fig. 4.2).

The thesis: with black level 0.07 the intensity LTM becomes "100% dense" and intensity-only
reconstruction fails, while the polarised LTM "maintains 63% sparsity" and polarised
reconstruction stays robust; the polarised LTM is said to be more ill-conditioned.

Measured here, for each black level: the structure report (forward.report definitions) of the
full (4x4), linear (3x3) and intensity LTMs with the true image, and Clarabel reconstructions
(linear vs intensity model) at several noise levels. Writes
results/finding1_black_level.{csv,md,png}.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from pathlib import Path

import numpy as np

import forward
from forward.images import make_image
from forward.report import structure_report
from polnlos_opt.problem.assemble import make_problem

from common import markdown_table, parser, save_figure, scene_of, solve, write_table, write_text


def main(argv=None) -> int:
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--black-levels", type=float, nargs="+", default=[0.0, 0.02, 0.07, 0.15])
    ap.add_argument("--noise", type=float, nargs="+", default=[0.0, 1e-3, 1e-2])
    ap.add_argument("--lams", type=float, nargs="+", default=[1e-8, 1e-6, 1e-4],
                    help="relative Tikhonov weights; each row reports the best (oracle) one")
    args = ap.parse_args(argv)
    base = scene_of(args)
    if args.quick:
        args.black_levels, args.noise, args.lams = [0.0, 0.07], [0.0, 1e-2], [1e-6, 1e-4]
    out = Path(args.out)
    struct_rows, solve_rows, recon = [], [], {}
    ltms = {m: forward.build_ltm(base, m) for m in ("full", "linear", "intensity")}
    for bl in args.black_levels:
        scene = base.with_changes(monitor={"black_level": bl})
        mo = scene.monitor
        img = make_image("smiley", mo.rows, mo.cols, black_level=bl)
        for model, ltm in ltms.items():
            rep = structure_report(ltm, forward.true_unknowns(scene, img, model),
                                   spectrum=model != "full")
            struct_rows.append({
                "black_level": bl, "model": model, "shape": f"{ltm.shape[0]}x{ltm.shape[1]}",
                "nonzero_fraction": rep["nonzero_fraction"],
                "active_nonzero_fraction": rep["active_nonzero_fraction"],
                "active_column_fraction": rep["active_column_fraction"],
                "condition_number": rep["condition_number"],
                "rank_1e-3": (rep["effective_rank"] or {}).get("0.001"),
                "rank_1e-6": (rep["effective_rank"] or {}).get("1e-06"),
                "n_unknowns": ltm.shape[1]})
        for model in ("linear", "intensity"):
            for noise in args.noise:
                best = None
                for lam in args.lams:
                    p = make_problem(scene, model, noise=noise, seed=1, lam=lam, ltm=ltms[model])
                    res, ev = solve(p, args.backend, args.time_limit)
                    err = ev.get("relative_error", np.inf)
                    if best is None or err < best[3].get("relative_error", np.inf):
                        best = (lam, p, res, ev)
                lam, p, res, ev = best
                solve_rows.append({"black_level": bl, "model": model, "noise": noise, "lam": lam,
                                   "status": res.status, "solve_seconds": res.solve_seconds,
                                   "relative_error": ev.get("relative_error"),
                                   "psnr": ev.get("psnr"), "max_violation": ev.get("max_violation")})
                recon[(bl, model, noise)] = (p.image(p.x_true), p.image(res.x) if ev else None)
                print(f"black {bl:4.2f} {model:9s} noise {noise:6.0e}: {res.status:8s} "
                      f"err {ev.get('relative_error', float('nan')):.3f} "
                      f"psnr {ev.get('psnr', float('nan')):.1f} dB ({res.solve_seconds:.1f} s)",
                      flush=True)
    write_table(struct_rows, out / "finding1_structure.csv")
    write_table(solve_rows, out / "finding1_black_level.csv")
    fig, axes = plt.subplots(len(args.black_levels), 1 + 2 * len(args.noise),
                             figsize=(2.0 * (1 + 2 * len(args.noise)), 2.1 * len(args.black_levels)),
                             squeeze=False)
    for i, bl in enumerate(args.black_levels):
        truth = recon[(bl, "linear", args.noise[0])][0]
        axes[i, 0].imshow(truth, cmap="gray", vmin=0, vmax=1)
        axes[i, 0].set_title(f"truth, black {bl:g}", fontsize=8)
        for j, (model, noise) in enumerate((m, n) for m in ("linear", "intensity") for n in args.noise):
            rec = recon[(bl, model, noise)][1]
            ax = axes[i, 1 + j]
            if rec is not None:
                ax.imshow(rec, cmap="gray", vmin=0, vmax=1)
            ax.set_title(f"{model} noise {noise:g}", fontsize=8)
        for ax in axes[i]:
            ax.axis("off")
    fig.tight_layout()
    save_figure(fig, out / "finding1_black_level.png")
    plt.close(fig)
    fmt = {k: "{:.4g}" for k in ("nonzero_fraction", "active_nonzero_fraction", "condition_number",
                                 "relative_error", "psnr", "solve_seconds", "active_column_fraction")}
    md = ["# Finding 1: black level 0 vs 0.07 (thesis fig. 4.2)", "",
          f"Scene `{base.name}`, image smiley, backend {args.backend}; each reconstruction row "
          f"uses the best relative lam of {args.lams} (oracle choice against the truth). "
          "Zero tolerance 1e-12 x max|A|; 'active' = columns of pixels the true image lights.", "",
          "## LTM structure", "",
          markdown_table(struct_rows, ["black_level", "model", "shape", "nonzero_fraction",
                                       "active_nonzero_fraction", "condition_number", "rank_1e-3",
                                       "rank_1e-6"], fmt),
          "## Reconstructions", "",
          markdown_table(solve_rows, ["black_level", "model", "noise", "lam", "status", "relative_error",
                                      "psnr", "solve_seconds"], fmt),
          "![reconstructions](finding1_black_level.png)", ""]
    write_text("\n".join(md), out / "finding1_black_level.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
