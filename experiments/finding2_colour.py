"""Finding 2: on colourful 8-bit art, intensity recovers colour and shading better (fig. 4.3).

Each RGB channel of the coin, candy and pumpkin images is its own problem (same LTM, the monitor
shows the channel; honest data: full Mueller physics on a finer grid, not the inverting LTM);
polarised (linear model) vs intensity (M00-only) vs intensity with the monitor's polarisation
known (one unpolarised image, no model mismatch) reconstructions are compared per
channel (relative error) and by "flatness": the std of the reconstructed s0 image over the std
of the truth (1 = as much shading as the truth, < 1 = flatter), on the thesis scene and the
informative glossy-close scene, five seeds per channel (mean, min, max). Writes
results/finding2_colour.{csv,md,png}.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

import forward
from forward.images import make_image
from polnlos_opt.problem import Problem

from common import (at_grid, finding_parser, image_grid, markdown_table, parse, solve,
                    write_table, write_text)


def channel_problem(template: Problem, scene, ltm, channel_img, noise, seed, lam):
    """The template's problem with the monitor showing one colour channel: honest data (full
    Mueller physics on a 2x2 finer grid through the scene's camera with its shot / read noise,
    :func:`forward.simulate_data`) plus seeded Gaussian noise of ``noise`` x peak s0, never the
    inverting LTM's own prediction. ``lam`` is relative to ||A||_2^2."""
    rng = np.random.default_rng(seed)
    x_true = forward.true_unknowns(scene, channel_img, ltm.model)
    sim = forward.simulate_data(scene, channel_img, n_out=ltm.n_out, camera_noise=True, rng=rng)
    y_clean = sim.y_clean - sim.ambient
    sigma = noise * float(np.max(y_clean[0::ltm.n_out]))
    y = sim.y - sim.ambient + rng.normal(0.0, sigma, sim.y.shape)
    return dataclasses.replace(template, y=y, x_true=x_true, lam=lam * template.a_norm ** 2,
                               noise_std=np.sqrt(sim.std ** 2 + sigma ** 2),
                               meta={**template.meta, "image": "channel", "seed": seed})


def main(argv=None) -> int:
    from polnlos_opt.problem.spec import ProblemSpec

    ap = finding_parser(__doc__.splitlines()[0], [1e-7, 1e-6, 1e-5, 1e-4], images=["coin"],
                        lams=[1e-5])
    ap.add_argument("--images", nargs="+", default=["coin", "candy", "pumpkin"])
    args = parse(ap, argv)
    out = Path(args.out)
    rows, recon = [], {}
    for sname in args.scenes:
        scene = at_grid(forward.load_scene(sname), args.rows, args.patches)
        mo = scene.monitor
        for label in pipelines(scene):
            model, seen = pipeline_model(scene, label)
            ltm = forward.build_ltm(seen, model)
            template = ProblemSpec(scene=seen, model=model, weight=args.lams[0]).build(ltm=ltm)
            rgbs = {n: make_image(n, mo.rows, mo.cols, black_level=mo.black_level, rgb=True)
                    for n in args.images}
            first = rgbs[args.images[0]][..., 0]
            lam = min(args.lams, key=lambda lm: _error(
                channel_problem(template, seen, ltm, first, args.noise, 0, lm), args))
            for name, rgb in rgbs.items():
                chans = []
                for c, cname in enumerate("RGB"):
                    errs, flats, statuses = [], [], []
                    for seed in range(args.seeds):
                        p = channel_problem(template, seen, ltm, rgb[..., c], args.noise,
                                            seed, lam)
                        res, ev = solve(p, args.backend, args.time_limit)
                        statuses.append(res.status)
                        if res.status != "optimal":
                            continue
                        img, truth = p.image(res.x), p.image(p.x_true)
                        errs.append(ev["relative_error"])
                        flats.append(float(img.std() / max(truth.std(), 1e-12)))
                        if len(errs) == 1:
                            chans.append(img)
                    rows.append({"scene": sname, "image": name, "model": label, "channel": cname,
                                 "lam": lam, "n_ok": len(errs),
                                 "statuses": ",".join(sorted(set(statuses))),
                                 "err_mean": _stat(np.mean, errs), "err_min": _stat(np.min, errs),
                                 "err_max": _stat(np.max, errs),
                                 "flatness_mean": _stat(np.mean, flats),
                                 "flatness_min": _stat(np.min, flats),
                                 "flatness_max": _stat(np.max, flats)})
                    print(f"{sname:14s} {name:8s} {label:21s} {cname}: err "
                          f"{rows[-1]['err_mean']:.3f} flatness {rows[-1]['flatness_mean']:.3f} "
                          f"({rows[-1]['statuses']})", flush=True)
                if len(chans) == 3:
                    recon[(sname, name, label)] = np.clip(np.stack(chans, -1) / mo.I_max, 0, 1)
                recon[(sname, name, "truth")] = rgb
    write_table(rows, out / "finding2_colour.csv")
    keys = [(sn, n) for sn in args.scenes for n in args.images]
    labels = list(dict.fromkeys(r["model"] for r in rows))
    image_grid([[(f"{sn} {name}: {key}", recon.get((sn, name, key)))
                 for key in ["truth", *labels]] for sn, name in keys],
               out / "finding2_colour.png")
    summary = []
    for sn, name in keys:
        for model in labels:
            sel = [r for r in rows if (r["scene"], r["image"], r["model"]) == (sn, name, model)]
            if not sel:
                continue
            summary.append({"scene": sn, "image": name, "model": model,
                            "mean_relative_error": float(np.mean([r["err_mean"] for r in sel])),
                            "mean_flatness": float(np.mean([r["flatness_mean"] for r in sel])),
                            "flatness_range": f"{min(r['flatness_min'] for r in sel):.3f}-"
                                              f"{max(r['flatness_max'] for r in sel):.3f}"})
    fmt = {k: "{:.3f}" for k in ("err_mean", "err_min", "err_max", "flatness_mean",
                                 "flatness_min", "flatness_max", "mean_relative_error",
                                 "mean_flatness")}
    fmt["lam"] = "{:.0e}"
    md = ["# Finding 2: colour and shading on 8-bit art (thesis fig. 4.3), honest data", "",
          f"Scenes {', '.join(args.scenes)}; data: full Mueller physics on a 2 x 2 finer grid "
          f"through the scene's camera plus Gaussian noise {args.noise:g} x peak s0; Tikhonov on "
          f"s0, exact cone, backend {args.backend}; weight: oracle on the first image's R channel "
          f"(seed 0) over {args.lams}; {args.seeds} seeds per channel. Flatness = "
          "std(reconstruction) / std(truth).", "",
          markdown_table(summary, ["scene", "image", "model", "mean_relative_error",
                                   "mean_flatness", "flatness_range"], fmt),
          "## Per channel (mean, min, max over seeds)", "",
          markdown_table(rows, ["scene", "image", "model", "channel", "lam", "err_mean",
                                "err_min", "err_max", "flatness_mean", "flatness_min",
                                "flatness_max", "n_ok", "statuses"], fmt),
          "![colour](finding2_colour.png)", ""]
    write_text("\n".join(md), out / "finding2_colour.md")
    return 0


def pipelines(scene) -> list[str]:
    """linear (four polariser images), intensity (M00-only model, one unpolarised image) and,
    for a polarised monitor, intensity-known-angle (the same one image inverted with the
    monitor's polarisation assumed known: no model mismatch)."""
    return ["linear", "intensity"] + (["intensity-known-angle"]
                                      if scene.monitor.polarisation_degree > 0 else [])


def pipeline_model(scene, label: str):
    """(inversion model, scene as that pipeline's camera sees it)."""
    if label == "intensity-known-angle":
        return "known-angle", scene.with_changes(camera={"polariser": "none"})
    return label, scene


def _error(problem, args) -> float:
    res, ev = solve(problem, args.backend, args.time_limit)
    return ev.get("relative_error", np.inf) if res.status == "optimal" else np.inf


def _stat(f, values) -> float:
    return float(f(values)) if values else float("nan")


if __name__ == "__main__":
    raise SystemExit(main())
