"""How much the thesis's single-angle frame shortcut changes the LTM and the reconstruction,
split into its two parts.

The exact chain (frames="exact": two rotation angles, s-first Fresnel with the textbook 1/2,
the diffuse depolariser inside the chain) against the thesis's shortcut (frames="thesis": eq
3.8 as printed, p-first without the 1/2, one angle, unrotated diffuse term). The shortcut's
specular term equals 2 Rot(-theta_in) R_f Rot(theta_in) (forward/ltm.py), so it differs from
the exact chain in two ways, measured apart here:

* the frame part: one rotation angle (and an unrotated diffuse term) instead of two, with the
  correct specular weight: the shortcut LTM of the scene with gamma_s halved and eps_d raised
  so that the diffuse weights gamma_d eps_d and gamma_d eps_d delta_d are unchanged;
* the factor-2 part: the rest, shortcut minus frame part (the printed R_f lacks the 1/2).

Reported: the relative Frobenius difference of each from the exact LTM (per Stokes entry and
overall), and reconstructions of honest data (full Mueller physics with the exact frames on a
2x2 finer grid, camera noise plus Gaussian ``--noise``) inverted with the exact, the
frame-part and the full shortcut LTM, over ``--seeds`` seeds (mean, min, max; a failed solve
is never averaged). Writes results/frames_shortcut.{csv,md}.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

import forward
from forward.select import select_model
from polnlos_opt.problem.assemble import assemble_problem
from polnlos_opt.problem.spec import ProblemSpec

from common import markdown_table, parser, scene_of, solve, write_table, write_text


def frame_part_scene(scene: forward.Scene) -> forward.Scene:
    """The scene whose shortcut LTM has the exact specular weight: gamma_s halved (undoing the
    printed R_f's missing 1/2), eps_d raised so the diffuse weights stay the same."""
    w = scene.wall
    gs = w.gamma_s / 2
    return scene.with_changes(wall={"gamma_s": gs, "eps_d": (1 - w.gamma_s) * w.eps_d / (1 - gs)})


def main(argv=None) -> int:
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--noise", type=float, default=1e-3)
    ap.add_argument("--lam", type=float, default=1e-6)
    ap.add_argument("--seeds", type=int, default=5)
    args = ap.parse_args(argv)
    scene = scene_of(args)
    if args.quick:
        args.seeds = 2
    out = Path(args.out)
    ex = forward.build_ltm(scene, "linear", frames="exact")
    fr = forward.build_ltm(frame_part_scene(scene), "linear", frames="thesis")
    th = forward.build_ltm(scene, "linear", frames="thesis")
    E, F, T = ex.dense(), fr.dense(), th.dense()
    V, L = ex.n_patches, ex.n_pixels
    blocks = {k: M.reshape(V, 3, L, 3) for k, M in (("E", E), ("F", F), ("T", T))}
    rows = []
    for i in range(3):
        for j in range(3):
            e = blocks["E"][:, i, :, j]
            norm = max(np.linalg.norm(e), 1e-300)
            rows.append({"entry": f"M[{i},{j}]",
                         "shortcut": float(np.linalg.norm(blocks["T"][:, i, :, j] - e) / norm),
                         "frame_part": float(np.linalg.norm(blocks["F"][:, i, :, j] - e) / norm),
                         "factor2_part": float(np.linalg.norm(blocks["T"][:, i, :, j]
                                                              - blocks["F"][:, i, :, j]) / norm)})
    rows.append({"entry": "whole LTM", "shortcut": float(np.linalg.norm(T - E) / np.linalg.norm(E)),
                 "frame_part": float(np.linalg.norm(F - E) / np.linalg.norm(E)),
                 "factor2_part": float(np.linalg.norm(T - F) / np.linalg.norm(E))})
    choice = select_model(scene, "linear")
    models = {"exact LTM (matched)": ex, "frame part only (one angle, correct 1/2)": fr,
              "thesis shortcut (one angle, no 1/2)": th}
    runs = {k: [] for k in models}
    for seed in range(args.seeds):
        p_ex = ProblemSpec(scene=scene, model="linear", weight=args.lam, noise=args.noise,
                           seed=seed).build(ltm=ex)
        for label, ltm in models.items():
            p = p_ex if ltm is ex else assemble_problem(
                scene, choice, ltm, p_ex.y, lam=args.lam, x_true=p_ex.x_true,
                noise_std=p_ex.noise_std, meta={"inverted_with": label})
            res, ev = solve(p, args.backend, args.time_limit)
            runs[label].append((res.status, ev.get("relative_error")))
    recon = []
    for label, rs in runs.items():
        errs = [e for s, e in rs if s == "optimal" and e is not None]
        recon.append({"inverted_with": label, "statuses": ",".join(sorted({s for s, _ in rs})),
                      "n_ok": len(errs), "err_mean": float(np.mean(errs)) if errs else np.nan,
                      "err_min": float(np.min(errs)) if errs else np.nan,
                      "err_max": float(np.max(errs)) if errs else np.nan})
        print(recon[-1], flush=True)
    write_table(rows, out / "frames_shortcut.csv")
    write_table(recon, out / "frames_shortcut_recon.csv")
    fmt = {k: "{:.4g}" for k in ("shortcut", "frame_part", "factor2_part", "err_mean", "err_min",
                                 "err_max")}
    md = ["# The thesis's frame shortcut vs the exact frame chain", "",
          f"Scene `{scene.name}`, linear model. Relative Frobenius difference from the exact LTM "
          f"of the full shortcut ({rows[-1]['shortcut']:.3g}), of its frame part alone "
          f"({rows[-1]['frame_part']:.3g}) and of its factor-2 part ({rows[-1]['factor2_part']:.3g})"
          f".", "", markdown_table(rows, ["entry", "shortcut", "frame_part", "factor2_part"], fmt),
          f"Honest data (exact frames, 2x2 finer grid, camera noise plus Gaussian {args.noise:g}; "
          f"relative lam {args.lam:g}; {args.backend}; {args.seeds} seeds), inverted with:", "",
          markdown_table(recon, ["inverted_with", "err_mean", "err_min", "err_max", "n_ok",
                                 "statuses"], fmt)]
    write_text("\n".join(md), out / "frames_shortcut.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
