"""Finding 2: on colourful 8-bit art, intensity recovers colour and shading better (fig. 4.3).

Each RGB channel of the coin, candy and pumpkin images is its own problem (same LTM, the monitor
shows the channel; honest data: full Mueller physics on a finer grid, not the inverting LTM);
polarised (linear model) vs intensity reconstructions are compared per
channel (relative error) and by "flatness": the std of the reconstructed s0 image over the std
of the truth (1 = as much shading as the truth, < 1 = flatter). Writes
results/finding2_colour.{csv,md,png}.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

import forward
from forward.images import make_image
from polnlos_opt.problem import Problem

from common import markdown_table, parser, save_figure, scene_of, solve, write_table, write_text


def channel_problem(template: Problem, scene, ltm, channel_img, noise, seed):
    """The template's problem with the monitor showing one colour channel: honest data (full
    Mueller physics on a 2x2 finer grid, :func:`forward.simulate_data`) plus seeded Gaussian
    noise of ``noise`` x peak s0, never the inverting LTM's own prediction."""
    x_true = forward.true_unknowns(scene, channel_img, ltm.model)
    sim = forward.simulate_data(scene, channel_img, n_out=ltm.n_out, camera_noise=False,
                                noise=noise, rng=seed)
    return dataclasses.replace(template, y=sim.y - sim.ambient, x_true=x_true,
                               noise_std=sim.std, meta={**template.meta, "image": "channel"})


def main(argv=None) -> int:
    from polnlos_opt.problem.assemble import make_problem

    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--images", nargs="+", default=["coin", "candy", "pumpkin"])
    ap.add_argument("--noise", type=float, default=1e-3)
    ap.add_argument("--lam", type=float, default=1e-6)
    args = ap.parse_args(argv)
    scene = scene_of(args)
    if args.quick:
        args.images = ["coin"]
    out = Path(args.out)
    mo = scene.monitor
    rows, recon = [], {}
    for model in ("linear", "intensity"):
        ltm = forward.build_ltm(scene, model)
        template = make_problem(scene, model, lam=args.lam, ltm=ltm)
        for name in args.images:
            rgb = make_image(name, mo.rows, mo.cols, black_level=mo.black_level, rgb=True)
            chans = []
            for c, cname in enumerate("RGB"):
                p = channel_problem(template, scene, ltm, rgb[..., c], args.noise, seed=10 + c)
                res, ev = solve(p, args.backend, args.time_limit)
                img, truth = p.image(res.x), p.image(p.x_true)
                chans.append(img)
                rows.append({"image": name, "model": model, "channel": cname, "status": res.status,
                             "relative_error": ev.get("relative_error"), "psnr": ev.get("psnr"),
                             "flatness": float(img.std() / max(truth.std(), 1e-12))})
                print(f"{name:8s} {model:9s} {cname}: err {rows[-1]['relative_error']:.3f} "
                      f"flatness {rows[-1]['flatness']:.3f}", flush=True)
            recon[(name, model)] = np.clip(np.stack(chans, axis=-1) / mo.I_max, 0, 1)
            recon[(name, "truth")] = rgb
    write_table(rows, out / "finding2_colour.csv")
    fig, axes = plt.subplots(len(args.images), 3, figsize=(6.5, 2.2 * len(args.images)), squeeze=False)
    for i, name in enumerate(args.images):
        for j, key in enumerate(("truth", "linear", "intensity")):
            axes[i, j].imshow(recon[(name, key)])
            axes[i, j].set_title(f"{name}: {key}", fontsize=8)
            axes[i, j].axis("off")
    fig.tight_layout()
    save_figure(fig, out / "finding2_colour.png")
    plt.close(fig)
    summary = []
    for name in args.images:
        for model in ("linear", "intensity"):
            sel = [r for r in rows if r["image"] == name and r["model"] == model]
            summary.append({"image": name, "model": model,
                            "mean_relative_error": float(np.mean([r["relative_error"] for r in sel])),
                            "mean_flatness": float(np.mean([r["flatness"] for r in sel]))})
    fmt = {k: "{:.4g}" for k in ("relative_error", "psnr", "flatness", "mean_relative_error",
                                 "mean_flatness")}
    md = ["# Finding 2: colour and shading on 8-bit art (thesis fig. 4.3)", "",
          f"Scene `{scene.name}`, noise {args.noise:g}, relative lam {args.lam:g}, backend "
          f"{args.backend}. Flatness = std(reconstruction) / std(truth).", "",
          markdown_table(summary, ["image", "model", "mean_relative_error", "mean_flatness"], fmt),
          "## Per channel", "",
          markdown_table(rows, ["image", "model", "channel", "status", "relative_error", "psnr",
                                "flatness"], fmt),
          "![colour](finding2_colour.png)", ""]
    write_text("\n".join(md), out / "finding2_colour.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
