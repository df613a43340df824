"""Finding 3: Tikhonov regularisation as specified underestimates pixel intensities (fig. 4.4).

The thesis: with Gamma penalising s0 only, reconstructions come out much darker than the truth,
polarised ones less so than intensity ones (s1, s2 "counteract" the penalty through the
constraints). Measured: brightness ratio sum(s0_hat) / sum(s0_true) (1 = unbiased), over all
pixels and over the lit ones, and the relative image error, against lambda, for Gamma = s0-only
(thesis eq 3.13) and identity, polarised (linear) vs intensity (M00-only) vs intensity with the
monitor's polarisation known (:func:`finding2_colour.pipelines`), on honest data
(full Mueller physics through the camera), thesis and glossy-close scenes, five seeds each.
Writes results/finding3_tikhonov.{csv,md,png}.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

import forward
from polnlos_opt.problem.spec import ProblemSpec

from common import (at_grid, finding_parser, markdown_table, parse, save_figure, solve,
                    write_table, write_text)
from finding2_colour import pipeline_model, pipelines

#: the Tikhonov operator Gamma of eq 3.13 -> its regulariser
REGULARISER = {"s0": "tikhonov", "identity": "tikhonov-all"}


def main(argv=None) -> int:
    ap = finding_parser(__doc__.splitlines()[0], [1e-8, 1e-6, 1e-4, 1e-3, 1e-2],
                        lams=[1e-6, 1e-3])
    ap.add_argument("--image", default="smiley")
    args = parse(ap, argv)
    out = Path(args.out)
    rows = []
    for sname in args.scenes:
        scene = at_grid(forward.load_scene(sname), args.rows, args.patches)
        for label in pipelines(scene):
            model, seen = pipeline_model(scene, label)
            ltm = forward.build_ltm(seen, model)
            for gamma in ("s0", "identity"):
                if model != "linear" and gamma == "identity":
                    continue  # identical to s0-only for one component
                for lam in args.lams:
                    vals = {"brightness_ratio": [], "lit_brightness_ratio": [],
                            "relative_error": []}
                    statuses = []
                    for seed in range(args.seeds):
                        p = ProblemSpec(seen, model=model, image=args.image,
                                        noise=args.noise, seed=seed, weight=lam,
                                        regulariser=REGULARISER[gamma]).build(ltm=ltm)
                        res, ev = solve(p, args.backend, args.time_limit)
                        statuses.append(res.status)
                        if res.status != "optimal":
                            continue
                        s0, t0 = p.image(res.x).ravel(), p.image(p.x_true).ravel()
                        lit = t0 > t0.min()
                        vals["brightness_ratio"].append(float(s0.sum() / t0.sum()))
                        vals["lit_brightness_ratio"].append(float(s0[lit].sum() / t0[lit].sum()))
                        vals["relative_error"].append(ev["relative_error"])
                    row = {"scene": sname, "model": label, "gamma": gamma, "lam": lam,
                           "n_ok": len(vals["relative_error"]),
                           "statuses": ",".join(sorted(set(statuses)))}
                    for k, v in vals.items():
                        row[k] = float(np.mean(v)) if v else float("nan")
                        row[k + "_min"] = float(np.min(v)) if v else float("nan")
                        row[k + "_max"] = float(np.max(v)) if v else float("nan")
                    rows.append(row)
                    print(f"{sname:14s} {label:21s} gamma {gamma:8s} lam {lam:7.0e}: brightness "
                          f"{row['brightness_ratio']:.3f} lit {row['lit_brightness_ratio']:.3f} "
                          f"[{row['lit_brightness_ratio_min']:.3f}, "
                          f"{row['lit_brightness_ratio_max']:.3f}] err {row['relative_error']:.3f}"
                          f" ({row['statuses']})", flush=True)
    write_table(rows, out / "finding3_tikhonov.csv")
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.5))
    for sname, model, gamma in dict.fromkeys((r["scene"], r["model"], r["gamma"]) for r in rows):
        sel = [r for r in rows if (r["scene"], r["model"], r["gamma"]) == (sname, model, gamma)]
        lams = [r["lam"] for r in sel]
        label = f"{sname}: {model}, Gamma={gamma}"
        ls = "-" if sname == args.scenes[0] else "--"
        ax[0].errorbar(lams, [r["lit_brightness_ratio"] for r in sel], fmt="o" + ls,
                       yerr=[[r["lit_brightness_ratio"] - r["lit_brightness_ratio_min"] for r in sel],
                             [r["lit_brightness_ratio_max"] - r["lit_brightness_ratio"] for r in sel]],
                       label=label, capsize=2)
        ax[1].semilogx(lams, [r["relative_error"] for r in sel], "o" + ls, label=label)
    ax[0].set_xscale("log")
    ax[0].axhline(1.0, color="k", lw=0.8)
    ax[0].set(xlabel="lambda (relative to ||A||^2)", ylabel="lit pixels: sum s0_hat / sum s0_true")
    ax[1].set(xlabel="lambda (relative to ||A||^2)", ylabel="relative image error")
    ax[0].legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, out / "finding3_tikhonov.png")
    plt.close(fig)
    fmt = {k: "{:.3f}" for k in ("brightness_ratio", "lit_brightness_ratio",
                                 "lit_brightness_ratio_min", "lit_brightness_ratio_max",
                                 "relative_error", "relative_error_min", "relative_error_max")}
    fmt["lam"] = "{:.0e}"
    md = ["# Finding 3: Tikhonov underestimates intensities (thesis fig. 4.4)", "",
          f"Scenes {', '.join(args.scenes)}, image {args.image}; honest data (full Mueller "
          f"physics, finer grid, camera noise) plus Gaussian noise {args.noise:g} x peak s0; "
          f"backend {args.backend} (exact cone); {args.seeds} seeds (mean, min, max).",
          "", markdown_table(rows, ["scene", "model", "gamma", "lam", "brightness_ratio",
                                    "lit_brightness_ratio", "lit_brightness_ratio_min",
                                    "lit_brightness_ratio_max", "relative_error",
                                    "relative_error_min", "relative_error_max", "n_ok",
                                    "statuses"], fmt),
          "![brightness](finding3_tikhonov.png)", ""]
    write_text("\n".join(md), out / "finding3_tikhonov.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
