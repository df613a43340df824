"""Where reconstruction is possible: image error of the polarised and intensity pipelines over
the scene parameters the thesis does not state (issue 10).

The thesis gives none of the roughness m, the specular weight gamma_s, the diffuse
depolarisation delta_d, the monitor's degree of polarisation or its distance. Around a base
scene (default ``glossy-close`` at a 16 x 16 monitor and 24 x 24 wall patches, so the sweep
runs in minutes) each parameter is varied alone. Every point: honest data (full Mueller
model on a 2 x 2 finer grid, camera noise plus Gaussian ``--noise`` x peak s0), Tikhonov on
s0 with the exact cone solved by ``admm``, the oracle weight of seed 0 over ``--lams``, the
mean and spread of the relative s0 error over ``--seeds`` seeds. Polarised = linear model from
four polariser images; intensity = intensity model (M00 only) from one unpolarised image;
intensity-known-angle = the same unpolarised image inverted with the monitor's polarisation
assumed known (M00 k0 + M01 k1 + M02 k2: no model mismatch), which separates the information
polarisation adds from the intensity model's mismatch. Writes
results/scene_sweep.{csv,md,png}.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

import forward
from polnlos_opt.problem.spec import ProblemSpec

from common import (at_grid, markdown_table, parser, save_figure, seed_statistics, write_table,
                    write_text)

#: parameter -> (values, how to apply a value to a scene)
SWEEPS = {
    "wall.m": [0.02, 0.05, 0.1, 0.2, 0.3],
    "wall.gamma_s": [0.1, 0.3, 0.5, 0.7, 0.9],
    "wall.delta_d": [0.0, 0.1, 0.3, 0.6, 1.0],
    "monitor.polarisation_degree": [0.0, 0.3, 0.6, 0.9, 1.0],
    "monitor.distance_scale": [0.6, 0.8, 1.0, 1.5, 2.0],
}
PIPELINES = {"polarised": "linear", "intensity": "intensity",
             "intensity-known-angle": "known-angle"}


def base_scene(name: str, quick: bool) -> forward.Scene:
    """The base scene at the sweep's grid size (screen size and ROI kept)."""
    return at_grid(forward.load_scene(name), *((6, 10) if quick else (16, 24)))


def vary(scene: forward.Scene, param: str, value: float) -> forward.Scene:
    """``scene`` with one parameter set; the distance scale moves the monitor along the line
    from the wall ROI centre, keeping its orientation."""
    section, key = param.split(".")
    if key == "distance_scale":
        roi = np.array([*scene.camera.roi_center, 0.0])
        centre = roi + value * (np.asarray(scene.monitor.center) - roi)
        return scene.with_changes(monitor={"center": tuple(float(c) for c in centre)})
    if key == "polarisation_degree":  # the Stokes set must admit the emitted light
        moved = scene.with_changes(monitor={key: value})
        return dataclasses.replace(moved, rho_max=max(moved.rho_max, value))
    return scene.with_changes(**{section: {key: value}})


def point(scene, model, *, noise, seeds, lams, tol, time_limit) -> dict:
    """Oracle-weight error statistics of one pipeline on one scene
    (:func:`common.seed_statistics`, with the model mismatch of every solved seed)."""
    ltm = forward.build_ltm(scene, model)
    st = seed_statistics(
        lambda seed, lam: ProblemSpec(scene=scene, model=model, weight=lam, noise=noise,
                                      seed=seed).build(ltm=ltm),
        lams=lams, seeds=seeds, tol=tol, time_limit=time_limit,
        keep=lambda p, x: {"model_mismatch": p.meta["model_mismatch"]})
    out = {k: st[k] for k in ("lam_oracle", "err_mean", "err_min", "err_max", "n_ok")}
    if st.get("model_mismatch"):
        out["model_mismatch"] = float(np.mean(st["model_mismatch"]))
    return out


def main(argv=None) -> int:
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--base", default="glossy-close", help="base scene (built-in or TOML)")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--noise", type=float, default=1e-3)
    ap.add_argument("--lams", type=float, nargs="+", default=[1e-6, 1e-5, 1e-4])
    ap.add_argument("--tol", type=float, default=1e-6)
    ap.add_argument("--params", nargs="+", default=list(SWEEPS), choices=list(SWEEPS))
    args = ap.parse_args(argv)
    base = base_scene(args.base, args.quick)
    sweeps = {k: SWEEPS[k] for k in args.params}
    if args.quick:
        args.seeds, args.lams = 1, [1e-5]
        sweeps = {k: v[::2] for k, v in list(sweeps.items())[:2]}
    rows = []
    for param, values in sweeps.items():
        for value in values:
            scene = vary(base, param, value)
            for pipe, model in PIPELINES.items():
                if pipe == "intensity-known-angle":
                    scene_seen = scene.with_changes(camera={"polariser": "none"})
                else:
                    scene_seen = scene
                st = point(scene_seen, model, noise=args.noise, seeds=args.seeds, lams=args.lams,
                           tol=args.tol, time_limit=args.time_limit)
                rows.append({"parameter": param, "value": value, "pipeline": pipe, **st})
                print(f"{param:28s} {value:6g} {pipe:21s} error {st['err_mean']:.3f} "
                      f"(lam {st['lam_oracle']:g})", flush=True)
    out = Path(args.out)
    write_table(rows, out / "scene_sweep.csv")
    fmt = {"value": "{:g}", "lam_oracle": "{:.0e}", "err_mean": "{:.3f}", "err_min": "{:.3f}",
           "err_max": "{:.3f}", "model_mismatch": "{:.2e}"}
    head = (f"# Scene parameter sweep around {args.base} ({base.monitor.rows}x{base.monitor.cols} "
            f"monitor, {base.camera.patches[0]}x{base.camera.patches[1]} patches)\n\nHonest "
            f"data, camera noise plus Gaussian {args.noise:g}; Tikhonov on s0, exact cone, "
            f"admm; oracle weight over {args.lams}; {args.seeds} seeds.\n\n")
    write_text(head + markdown_table(rows, ["parameter", "value", "pipeline", "lam_oracle",
                                            "err_mean", "err_min", "err_max", "model_mismatch",
                                            "n_ok"], fmt), out / "scene_sweep.md")
    fig, axes = plt.subplots(1, len(sweeps), figsize=(3.4 * len(sweeps), 3.2), squeeze=False)
    for ax, param in zip(axes[0], sweeps):
        for pipe, marker in zip(PIPELINES, ("o-", "s--", "^:")):
            pts = [r for r in rows if r["parameter"] == param and r["pipeline"] == pipe]
            x = [r["value"] for r in pts]
            y = np.array([r["err_mean"] for r in pts])
            lo = y - np.array([r["err_min"] for r in pts])
            hi = np.array([r["err_max"] for r in pts]) - y
            ax.errorbar(x, y, yerr=[lo, hi], fmt=marker, capsize=3, label=pipe)
        ax.set_xlabel(param)
        ax.set_ylabel("relative s0 error")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"base scene {args.base}: one parameter varied at a time", fontsize=10)
    fig.tight_layout()
    save_figure(fig, out / "scene_sweep.png")
    plt.close(fig)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
