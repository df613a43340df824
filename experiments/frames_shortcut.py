"""How much the thesis's single-angle frame shortcut changes the LTM and the reconstruction.

Builds the LTM with the physically faithful frame chain (frames="exact": two rotation angles,
s-first Fresnel with the 1/2) and with the thesis's shortcut (frames="thesis": one angle, eq
3.8 as printed), reports their relative difference per Stokes block entry, and reconstructs
data simulated with the exact model using each LTM (the shortcut as a model mismatch).
Writes results/frames_shortcut.{csv,md}.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

import forward
from polnlos_opt.problem import Problem
from polnlos_opt.problem.assemble import make_problem

from common import markdown_table, parser, scene_of, solve, write_table, write_text


def main(argv=None) -> int:
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--noise", type=float, default=1e-3)
    ap.add_argument("--lam", type=float, default=1e-6)
    args = ap.parse_args(argv)
    scene = scene_of(args)
    out = Path(args.out)
    ex = forward.build_ltm(scene, "linear", frames="exact")
    th = forward.build_ltm(scene, "linear", frames="thesis")
    E, T = ex.dense(), th.dense()
    V, L = ex.n_patches, ex.n_pixels
    Eb, Tb = E.reshape(V, 3, L, 3), T.reshape(V, 3, L, 3)
    rows = []
    for i in range(3):
        for j in range(3):
            rows.append({"entry": f"M[{i},{j}]",
                         "relative_difference": float(np.linalg.norm(Tb[:, i, :, j] - Eb[:, i, :, j])
                                                      / max(np.linalg.norm(Eb[:, i, :, j]), 1e-300))})
    total = float(np.linalg.norm(T - E) / np.linalg.norm(E))
    p_ex = make_problem(scene, "linear", noise=args.noise, seed=4, lam=args.lam, ltm=ex)
    p_mis = Problem(A=T, y=p_ex.y, n_components=3, I_max=p_ex.I_max, rho_max=p_ex.rho_max,
                    lam=args.lam * float(np.linalg.norm(T, 2)) ** 2,
                    tikhonov_diag=p_ex.tikhonov_diag, constraints="exact",
                    image_shape=p_ex.image_shape, x_true=p_ex.x_true)
    recon = []
    for label, p in (("exact LTM (matched)", p_ex), ("thesis-shortcut LTM (mismatched)", p_mis)):
        res, ev = solve(p, args.backend, args.time_limit)
        recon.append({"inverted_with": label, "status": res.status,
                      "relative_error": ev.get("relative_error"), "psnr": ev.get("psnr")})
        print(label, recon[-1], flush=True)
    write_table(rows + [{"entry": "whole LTM", "relative_difference": total}],
                out / "frames_shortcut.csv")
    fmt = {"relative_difference": "{:.4g}", "relative_error": "{:.4g}", "psnr": "{:.4g}"}
    md = ["# The thesis's frame shortcut vs the exact frame chain", "",
          f"Scene `{scene.name}`, linear model. Relative Frobenius difference of the shortcut LTM "
          f"from the exact one: **{total:.3g}** overall.", "",
          markdown_table(rows, ["entry", "relative_difference"], fmt),
          f"Data simulated with the exact model (noise {args.noise:g}, relative lam {args.lam:g}):", "",
          markdown_table(recon, ["inverted_with", "status", "relative_error", "psnr"], fmt)]
    write_text("\n".join(md), out / "frames_shortcut.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
