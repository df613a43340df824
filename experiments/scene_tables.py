"""Per-scene tables on honest data: pipeline x regulariser x noise -> s0 error (mean, min, max
over seeds) and time; the accuracy of recovered s1, s2; Tanaka et al.'s occluder claim (issue 13).

For every built-in scene, plus ``glossy-close+card`` (the informative glossy-close scene with
the thesis's 8 x 8 cm matt-black card halfway between monitor and wall, parallel to the
screen: constructed here, stated as such), every pipeline the scene supports
(:func:`scene_library.pipelines_for`: polarised = linear model from four polariser images;
known-angle; intensity = M00-only model from one unpolarised image; intensity with the angle
known) is inverted with

* ``tikhonov``: Tikhonov on s0, exact Stokes cone, weight over ``--lams``;
* ``tv``: isotropic TV on s0 (relative lam 1e-7 beside it), exact cone, weight over ``--tvs``;

at each noise level (Gaussian x peak s0 on top of the scene's camera noise), by ``admm`` to a
certified gap of ``--tol`` (:func:`common.seed_statistics`: oracle weight on seed 0, stated as
such, then ``--seeds`` seeds at that weight; a run that is not ``optimal`` is never averaged).

s1, s2 accuracy (polarised pipeline, scenes with a polarised monitor): the relative error of
the (s1, s2) field ||s12_hat - s12_true|| / ||s12_true||, and on the lit pixels the recovered
degree of polarisation (median; truth: the scene's), the fraction of lit pixels whose recovered
degree sits on the cone's bound rho_max (then the constraint, not the data, sets it) and the
median angle-of-polarisation error (deg).

Tanaka et al. (CVPR 2020) claim polarisation improves recovery with and without occluders:
answered by the pairs (thesis, occluder) and (glossy-close, glossy-close+card), polarised vs
intensity vs intensity with the angle known. Writes results/scene_tables.{csv,md}.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

import forward
from forward.scene import Occluder
from polnlos_opt.problem.spec import ProblemSpec

from common import (add_grid_args, at_grid, markdown_table, parser, read_table,
                    seed_statistics, spread, write_table, write_text)
from scene_library import camera_scene, pipelines_for

SCENES = ["thesis", "occluder", "glossy", "lcd", "unpolarised", "close", "glossy-close",
          "glossy-close+card"]
QUICK_SCENES = ["glossy-close-tiny", "glossy-close-tiny+card"]
TANAKA_PAIRS = [("thesis", "occluder")]  #: plus every (name, name+card) run
TV_LAM = 1e-7


def load(name: str) -> forward.Scene:
    """A built-in scene, or ``<name>+card``: that scene with an 8 x 8 cm card halfway from the
    monitor centre to the wall ROI centre, parallel to the screen."""
    if not name.endswith("+card"):
        return forward.load_scene(name)
    base = forward.load_scene(name[:-len("+card")])
    mo = base.monitor
    roi = np.array([*base.camera.roi_center, 0.0])
    centre = 0.5 * (np.asarray(mo.center, float) + roi)
    card = Occluder(center=tuple(float(c) for c in centre), normal=tuple(mo.normal),
                    up=tuple(mo.up), width=0.08, height=0.08)
    return dataclasses.replace(base, name=name, occluder=card,
                               description=base.description + " With an 8 x 8 cm card halfway.")


def polarisation_accuracy(p, x) -> dict:
    """s1, s2 accuracy of a linear-model answer x against the truth (module docstring)."""
    t = p.x_true.reshape(-1, 3)
    u = np.asarray(x).reshape(-1, 3)
    s12_err = float(np.linalg.norm(u[:, 1:] - t[:, 1:]) / max(np.linalg.norm(t[:, 1:]), 1e-300))
    lit = t[:, 0] > t[:, 0].min() + 1e-12
    if not np.any(lit):
        lit = np.ones(len(t), bool)
    dop = np.hypot(u[lit, 1], u[lit, 2]) / np.maximum(u[lit, 0], 1e-12)
    aop = 0.5 * np.arctan2(u[lit, 2], u[lit, 1])
    aop_t = 0.5 * np.arctan2(t[lit, 2], t[lit, 1])
    d = np.abs((aop - aop_t + np.pi / 2) % np.pi - np.pi / 2)
    rho = p.rho_max
    return {"s12_error": s12_err, "dop_lit": float(np.median(dop)),
            "on_cone_fraction": float(np.mean(dop >= rho * (1 - 1e-3))),
            "aop_error_deg": float(np.degrees(np.median(d)))}


def main(argv=None) -> int:
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=None, help=f"default: {SCENES}")
    ap.add_argument("--noise", type=float, nargs="+", default=[1e-3, 1e-2])
    ap.add_argument("--lams", type=float, nargs="+", default=[1e-8, 1e-7, 1e-6, 1e-5, 1e-4])
    ap.add_argument("--tvs", type=float, nargs="+", default=[1e-6, 1e-5, 1e-4])
    ap.add_argument("--regularisers", nargs="+", default=["tikhonov", "tv"])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--tol", type=float, default=1e-6)
    ap.add_argument("--render-only", action="store_true",
                    help="rewrite scene_tables.md from --out's scene_tables.csv, no solving")
    add_grid_args(ap, 16, 24)
    args = ap.parse_args(argv)
    if args.quick:
        args.rows = args.patches = None
    names = args.scenes or (QUICK_SCENES if args.quick else SCENES)
    if args.quick:
        args.noise, args.lams, args.tvs, args.seeds = [1e-2], [1e-5], [1e-5], 2
    out = Path(args.out)
    if args.render_only:
        rows = read_table(out / "scene_tables.csv",
                          ("scene", "pipeline", "model", "regulariser", "statuses"))
        names = list(dict.fromkeys(r["scene"] for r in rows))
        write_text(_markdown(rows, names, args), out / "scene_tables.md")
        return 0
    rows = []
    for name in names:
        base = at_grid(load(name), args.rows, args.patches)
        for pipe, model in pipelines_for(base).items():
            scene = camera_scene(base, pipe)
            ltm = forward.build_ltm(scene, model)
            keep = polarisation_accuracy if (model == "linear"
                                             and scene.monitor.polarisation_degree > 0) else None
            for reg in args.regularisers:
                for noise in args.noise:
                    if reg == "tv":
                        def build(seed, w, scene=scene, model=model, ltm=ltm, noise=noise):
                            return ProblemSpec(scene=scene, model=model, regulariser="tv",
                                               weight=w, lam=TV_LAM, noise=noise,
                                               seed=seed).build(ltm=ltm)
                        grid = args.tvs
                    else:
                        def build(seed, w, scene=scene, model=model, ltm=ltm, noise=noise):
                            return ProblemSpec(scene=scene, model=model, weight=w, noise=noise,
                                               seed=seed).build(ltm=ltm)
                        grid = args.lams
                    st = seed_statistics(build, lams=grid, seeds=args.seeds, tol=args.tol,
                                         time_limit=args.time_limit, keep=keep)
                    st.pop("first")
                    row = {"scene": name, "pipeline": pipe, "model": model,
                           "n_unknowns": ltm.shape[1], "regulariser": reg, "noise": noise,
                           "weight_oracle": st.pop("lam_oracle"), **{
                               k: v for k, v in st.items() if not isinstance(v, list)}}
                    for k in ("s12_error", "dop_lit", "on_cone_fraction", "aop_error_deg"):
                        if k in st:
                            row[k] = float(np.mean(st[k]))
                            row[k + "_spread"] = f"{np.min(st[k]):.3g}-{np.max(st[k]):.3g}"
                    rows.append(row)
                    print(f"{name:20s} {pipe:22s} {reg:8s} noise {noise:g}: {spread(st)} "
                          f"w {row['weight_oracle']:g} {row['seconds']:.2f} s ({st['statuses']})"
                          + (f" s12 err {row['s12_error']:.3f} dop {row['dop_lit']:.2f} "
                             f"aop {row['aop_error_deg']:.1f} deg" if "s12_error" in row else ""),
                          flush=True)
            write_table(rows, out / "scene_tables.csv")
    write_table(rows, out / "scene_tables.csv")
    write_text(_markdown(rows, names, args), out / "scene_tables.md")
    return 0


def _markdown(rows, names, args) -> str:
    fmt = {k: "{:.3f}" for k in ("err_mean", "err_min", "err_max", "s12_error", "dop_lit",
                                 "on_cone_fraction")}
    fmt.update(weight_oracle="{:.0e}", seconds="{:.2f}", aop_error_deg="{:.1f}", psnr_mean="{:.1f}")
    md = ["# Per-scene tables on honest data", "",
          f"Camera noise plus Gaussian noise x peak s0 ({', '.join(f'{n:g}' for n in args.noise)});"
          f" admm to certified gap {args.tol:g}; weight: oracle on seed 0 (Tikhonov over "
          f"{args.lams}, TV over {args.tvs} with lam {TV_LAM:g}); {args.seeds} seeds; seconds: "
          "median solve time on a shared 2-core machine.", ""]
    for name in names:
        mine = [r for r in rows if r["scene"] == name]
        md += [f"## {name}", "", _sentence(mine), "",
               markdown_table(mine, ["pipeline", "regulariser", "noise", "weight_oracle",
                                     "err_mean", "err_min", "err_max", "psnr_mean", "seconds",
                                     "n_ok", "statuses"], fmt)]
        pol = [r for r in mine if "s12_error" in r]
        if pol:
            md += ["s1, s2 of the polarised pipeline:", "",
                   markdown_table(pol, ["regulariser", "noise", "s12_error", "s12_error_spread",
                                        "dop_lit", "on_cone_fraction", "aop_error_deg"], fmt)]
    md += ["## Tanaka et al.: does polarisation help with and without an occluder?", "",
           markdown_table(_tanaka(rows), ["pair", "scene", "regulariser", "noise", "polarised",
                                          "intensity", "intensity-known-angle"])]
    return "\n".join(md)


def _best(rows, scene, pipe, reg, noise):
    return next((r for r in rows if (r["scene"], r["pipeline"], r["regulariser"], r["noise"])
                 == (scene, pipe, reg, noise)), None)


def _compare(a, b) -> str:
    """helps / hurts / ties of pipeline a against b from their seed spreads."""
    if a["err_max"] < b["err_min"]:
        return "helps"
    if b["err_max"] < a["err_min"]:
        return "hurts"
    return "ties"


def _sentence(mine) -> str:
    """One sentence on when polarisation helps on this scene, from its own numbers: the
    polarised pipeline against the M00-only intensity model and against the same unpolarised
    image inverted with the monitor's polarisation known (helps / ties / hurts = seed spreads
    apart / overlapping / apart the other way)."""
    scene = mine[0]["scene"]
    vs_m00, vs_known, gains = [], [], []
    for reg in dict.fromkeys(r["regulariser"] for r in mine):
        for noise in dict.fromkeys(r["noise"] for r in mine):
            pol = _best(mine, scene, "polarised", reg, noise)
            inten = _best(mine, scene, "intensity", reg, noise)
            known = _best(mine, scene, "intensity-known-angle", reg, noise)
            if not (pol and inten and pol["n_ok"] and inten["n_ok"]):
                continue
            vs_m00.append(_compare(pol, inten))
            gains.append(inten["err_mean"] - pol["err_mean"])
            if known and known["n_ok"]:
                vs_known.append(_compare(pol, known))
    if not vs_m00:
        return "No polarised pipeline on this scene (unpolarised camera or no result)."

    def count(v):
        return ", ".join(f"{k} {v.count(k)}" for k in ("helps", "ties", "hurts") if v.count(k))

    text = (f"Against the M00-only intensity model the polarised pipeline {count(vs_m00)} of "
            f"{len(vs_m00)} settings (error lower by {min(gains):+.3f} to {max(gains):+.3f})")
    if vs_known:
        text += (f"; against the same unpolarised image inverted with the angle known it "
                 f"{count(vs_known)}: ")
        text += ("its gain is information" if vs_known.count("helps") > len(vs_known) / 2 else
                 "its gain is mostly the intensity model's mismatch, not information")
    else:
        text += " (unpolarised monitor: no angle to know)"
    return text + "."


def _tanaka(rows) -> list[dict]:
    out = []
    names = list(dict.fromkeys(r["scene"] for r in rows))
    pairs = TANAKA_PAIRS + [(n[:-len("+card")], n) for n in names if n.endswith("+card")]
    for a, b in pairs:
        for name in (a, b):
            for reg in dict.fromkeys(r["regulariser"] for r in rows):
                for noise in dict.fromkeys(r["noise"] for r in rows):
                    cells = {}
                    for pipe in ("polarised", "intensity", "intensity-known-angle"):
                        r = _best(rows, name, pipe, reg, noise)
                        if r is not None:
                            cells[pipe] = (f"{r['err_mean']:.3f} [{r['err_min']:.3f}, "
                                           f"{r['err_max']:.3f}]" if r["n_ok"] else r["statuses"])
                    if cells:
                        out.append({"pair": f"{a} / {b}", "scene": name, "regulariser": reg,
                                    "noise": noise, **cells})
    return out


if __name__ == "__main__":
    raise SystemExit(main())
