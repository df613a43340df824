"""Finding 3: Tikhonov regularisation as specified underestimates pixel intensities (fig. 4.4).

The thesis: with Gamma penalising s0 only, reconstructions come out much darker than the truth,
polarised ones less so than intensity ones (s1, s2 "counteract" the penalty through the
constraints). Measured: brightness ratio sum(s0_hat) / sum(s0_true) (1 = unbiased), over all
pixels and over the lit ones, and the relative image error, against lambda, for Gamma = s0-only
(thesis eq 3.13) and identity, polarised (linear) vs intensity model.
Writes results/finding3_tikhonov.{csv,md,png}.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

import forward
from polnlos_opt.problem.assemble import make_problem

from common import markdown_table, parser, save_figure, scene_of, solve, write_table, write_text


def main(argv=None) -> int:
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--lams", type=float, nargs="+", default=[1e-8, 1e-6, 1e-4, 1e-3, 1e-2])
    ap.add_argument("--noise", type=float, default=1e-3)
    ap.add_argument("--image", default="smiley")
    args = ap.parse_args(argv)
    scene = scene_of(args)
    if args.quick:
        args.lams = [1e-6, 1e-3]
    out = Path(args.out)
    ltms = {m: forward.build_ltm(scene, m) for m in ("linear", "intensity")}
    rows = []
    for model, ltm in ltms.items():
        for gamma in ("s0", "identity"):
            if model == "intensity" and gamma == "identity":
                continue  # identical to s0-only for one component
            for lam in args.lams:
                p = make_problem(scene, model, image=args.image, noise=args.noise, seed=2, lam=lam,
                                 tikhonov=gamma, ltm=ltm)
                res, ev = solve(p, args.backend, args.time_limit)
                s0, t0 = p.image(res.x).ravel(), p.image(p.x_true).ravel()
                lit = t0 > t0.min()
                rows.append({"model": model, "gamma": gamma, "lam": lam, "status": res.status,
                             "brightness_ratio": float(s0.sum() / t0.sum()),
                             "lit_brightness_ratio": float(s0[lit].sum() / t0[lit].sum()),
                             "relative_error": ev.get("relative_error"), "psnr": ev.get("psnr")})
                print(f"{model:9s} gamma {gamma:8s} lam {lam:7.0e}: brightness "
                      f"{rows[-1]['brightness_ratio']:.3f} lit {rows[-1]['lit_brightness_ratio']:.3f} "
                      f"err {rows[-1]['relative_error']:.3f}", flush=True)
    write_table(rows, out / "finding3_tikhonov.csv")
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.5))
    for model, gamma in {(r["model"], r["gamma"]) for r in rows}:
        sel = [r for r in rows if r["model"] == model and r["gamma"] == gamma]
        lams = [r["lam"] for r in sel]
        ax[0].semilogx(lams, [r["brightness_ratio"] for r in sel], "o-", label=f"{model}, Gamma={gamma}")
        ax[1].semilogx(lams, [r["relative_error"] for r in sel], "o-", label=f"{model}, Gamma={gamma}")
    ax[0].axhline(1.0, color="k", lw=0.8)
    ax[0].set(xlabel="lambda (relative to ||A||^2)", ylabel="sum s0_hat / sum s0_true")
    ax[1].set(xlabel="lambda (relative to ||A||^2)", ylabel="relative image error")
    ax[0].legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, out / "finding3_tikhonov.png")
    plt.close(fig)
    fmt = {k: "{:.4g}" for k in ("lam", "brightness_ratio", "lit_brightness_ratio",
                                 "relative_error", "psnr")}
    md = ["# Finding 3: Tikhonov underestimates intensities (thesis fig. 4.4)", "",
          f"Scene `{scene.name}`, image {args.image}, noise {args.noise:g}, backend {args.backend}.",
          "", markdown_table(rows, ["model", "gamma", "lam", "status", "brightness_ratio",
                                    "lit_brightness_ratio", "relative_error", "psnr"], fmt),
          "![brightness](finding3_tikhonov.png)", ""]
    write_text("\n".join(md), out / "finding3_tikhonov.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
