"""A second renderer nobody here wrote: Mitsuba 3's data beside the project's own (issue 24).

Part 1, cross-renderer agreement on tiny (physical radiometry, monitor.falloff = 0, the sheet
polariser frame): walls pure specular (pplastic, gamma_s = 1), Lambertian (thesis wall,
gamma_s = delta_d = 0) and pplastic; monitor light unpolarised (p = 0: Mitsuba's next-event
estimation) and fully polarised (p = 1: through Mitsuba's polariser sheet, BSDF sampling
only). Per Stokes component: rel = ||mitsuba - ours|| / ||ours||, mc = Mitsuba's Monte Carlo
relative error (two independent halves), excess = sqrt(max(rel^2 - mc^2, 0)) the part of the
difference Monte Carlo does not explain.

Part 2, reconstructions on glossy-close and glossy (smiley, the scene's camera noise plus
Gaussian noise ``--noise`` x peak s0, the linear model, Tikhonov on s0 at the oracle weight of
seed 0 over ``--lams``, ``--seeds`` seeds, admm to a certified gap 1e-6:
``common.seed_statistics``). Mitsuba's area emitters are Lambertian, so every row uses the
scene with ``monitor.falloff = 0`` (both data sources and both inversions); the built-in
scene (falloff 1, the project's own data, thesis wall) is the reference row. Rows: data
source x wall that rendered the data x wall model of the inverting LTM:

* own / thesis / thesis: the project's data and LTM as today (falloff 0);
* mitsuba / thesis-counterpart / thesis: Mitsuba's pplastic specular lobe + Lambertian diffuse;
* mitsuba / pplastic / thesis: Mitsuba's pplastic (the issue's 0.301 case);
* own / pplastic / pplastic: the project's data and LTM with the physical wall (physical);
* mitsuba / pplastic / pplastic: the goal row (physical);
* mitsuba / pplastic / pplastic+sheet: the inversion in the sheet polariser's frame too;
* own + Mitsuba-level noise / pplastic / pplastic: the project's data with Gaussian noise of
  the Monte Carlo error Mitsuba's pplastic data carried (a control: what Monte Carlo noise
  alone costs the inversion).

Part 0: the monitor polarisation frame's effect on the project's own data (projected rows
against a tilted sheet polariser's frame). Writes results/mitsuba.{csv,md} (and
mitsuba_agreement.csv, mitsuba_frames.csv). Usage::

    flock /tmp/polnlos-heavy.lock .venv/bin/python experiments/mitsuba_table.py
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import numpy as np

import forward
from forward.images import make_image
from forward.mitsuba import render_stokes
from polnlos_opt.problem.spec import ProblemSpec

from common import markdown_table, parser, read_table, seed_statistics, write_table, write_text


def physical(scene: forward.Scene, **changes) -> forward.Scene:
    return dataclasses.replace(scene.with_changes(**changes), convention="physical")


def agreement(spp_unpolarised: int, spp_polarised: int) -> list[dict]:
    base = forward.load_scene("tiny")
    forward.build_ltm(base, "linear")  # compile the kernel before timing anything
    walls = {"specular": {"model": "pplastic", "gamma_s": 1.0, "delta_d": 0.0},
             "lambertian": {"model": "thesis", "gamma_s": 0.0, "delta_d": 0.0},
             "pplastic": {"model": "pplastic", "delta_d": 0.0}}
    rows = []
    for wall_name, wall in walls.items():
        for p, spp in ((0.0, spp_unpolarised), (1.0, spp_polarised)):
            sc = physical(base, wall=wall, monitor={"falloff": 0.0, "polarisation_frame": "sheet",
                                                    "polarisation_degree": p})
            img = make_image("smiley", sc.monitor.rows, sc.monitor.cols)
            ours = forward.simulate_data(sc, img, n_out=4, subdivide=2,
                                         camera_noise=False).y_clean.reshape(-1, 4)
            t0 = time.perf_counter()
            theirs, info = render_stokes(sc, img, spp=spp, subdivide=2)
            sec = time.perf_counter() - t0
            for i in range(3):
                norm = np.linalg.norm(ours[:, i])
                if norm == 0:
                    rows.append({"wall": wall_name, "monitor_p": p, "component": f"s{i}",
                                 "spp": info["spp"], "rel": np.nan, "mc": np.nan, "excess": np.nan,
                                 "max_abs_mitsuba": float(np.abs(theirs[:, i]).max()),
                                 "seconds": sec})
                    continue
                rel = float(np.linalg.norm(theirs[:, i] - ours[:, i]) / norm)
                mc = float(info["mc_relative_error"][i])
                rows.append({"wall": wall_name, "monitor_p": p, "component": f"s{i}",
                             "spp": info["spp"], "rel": rel, "mc": mc,
                             "excess": math.sqrt(max(rel ** 2 - mc ** 2, 0.0)),
                             "max_abs_mitsuba": float(np.abs(theirs[:, i]).max()), "seconds": sec})
            print(rows[-1], flush=True)
    return rows


def frame_effect(names) -> list[dict]:
    """How much the monitor's polarisation frame matters: the project's data (thesis
    radiometry and wall, as built in) with the projected frame against the sheet frame."""
    rows = []
    for name in names:
        sc = forward.load_scene(name)
        img = make_image("smiley", sc.monitor.rows, sc.monitor.cols)
        y = {f: forward.simulate_data(sc.with_changes(monitor={"polarisation_frame": f}), img,
                                      n_out=3, subdivide=2, camera_noise=False).y_clean.reshape(-1, 3)
             for f in ("projected", "sheet")}
        rows.append({"scene": name, **{f"s{i}_rel_diff": float(
            np.linalg.norm(y["sheet"][:, i] - y["projected"][:, i]) / np.linalg.norm(y["projected"][:, i]))
            for i in range(3)}})
        print(rows[-1], flush=True)
    return rows


def reconstructions(name: str, args) -> list[dict]:
    builtin = forward.load_scene(name)
    flat = builtin.with_changes(monitor={"falloff": 0.0})
    pp_wall = {"model": "pplastic", "delta_d": 0.0}
    thesis_pp = flat.with_changes(wall=pp_wall)  # pplastic wall, thesis radiometry
    phys_pp = physical(flat, wall=pp_wall)
    phys_pp_sheet = phys_pp.with_changes(monitor={"polarisation_frame": "sheet"})
    configs = [  # label, data, data scene, inverting scene
        ("built-in (falloff 1): own / thesis / thesis", "physics", builtin, builtin),
        ("own / thesis / thesis", "physics", flat, flat),
        ("mitsuba / thesis-counterpart / thesis", "mitsuba", flat, flat),
        ("mitsuba / pplastic / thesis", "mitsuba", thesis_pp, flat),
        ("own / pplastic / pplastic", "physics", phys_pp, phys_pp),
        ("mitsuba / pplastic / pplastic", "mitsuba", phys_pp, phys_pp),
        ("mitsuba / pplastic / pplastic+sheet", "mitsuba", phys_pp, phys_pp_sheet),
    ]
    configs.append(("own + Mitsuba-level noise / pplastic / pplastic", "physics", phys_pp, phys_pp))
    if args.configs:
        configs = [c for c in configs if any(c[0] == want for want in args.configs)]
    rows, ltms, mc_noise = [], {}, None
    for label, data, src, inv in configs:
        noise = args.noise
        if label.startswith("own + Mitsuba-level noise"):
            # Gaussian noise of the Monte Carlo error Mitsuba's pplastic data carried (its s0
            # rms per patch, as a fraction of the peak s0) on top of --noise: what the
            # inversion would lose to Monte Carlo noise alone
            if mc_noise is None:
                continue
            noise = float(np.hypot(args.noise, mc_noise))
        key = inv.ltm_hash()
        if key not in ltms:
            ltms[key] = forward.build_ltm(inv, "linear")
        ltm = ltms[key]
        t0 = time.perf_counter()
        sub = args.mitsuba_subdivide if data == "mitsuba" else 2
        first = ProblemSpec(scene=inv, model="linear", weight=args.lams[0], noise=noise, seed=0,
                            data=data, data_scene=src, mitsuba_spp=args.spp,
                            subdivide=sub).build(ltm=ltm)
        data_seconds = time.perf_counter() - t0
        if label == "mitsuba / pplastic / pplastic":
            y = first.meta["simulation"]
            s0 = (first.y[0::3] if first.n_components == 3 else first.y[0::first.n_components])
            mc_noise = (y["mc_relative_error"][0] * float(np.linalg.norm(s0)) / np.sqrt(s0.size)
                        / float(np.max(s0)))
        stats = seed_statistics(
            lambda seed, lam: ProblemSpec(scene=inv, model="linear", weight=lam, noise=noise,
                                          seed=seed, data=data, data_scene=src,
                                          mitsuba_spp=args.spp, subdivide=sub).build(ltm=ltm),
            lams=args.lams, seeds=args.seeds)
        sim = first.meta.get("simulation", {})
        row = {"scene": name, "config": label, "data": data, "data_wall": src.wall.model,
               "data_convention": src.convention, "inversion_wall": inv.wall.model,
               "inversion_convention": inv.convention,
               "inversion_frame": inv.monitor.polarisation_frame, "falloff": inv.monitor.falloff,
               "noise": noise,
               "model_mismatch": first.meta["model_mismatch"],
               "mc_s0": (sim.get("mc_relative_error") or [np.nan])[0],
               "spp": sim.get("spp", np.nan), "points_per_patch": sim.get("subdivide", 2) ** 2,
               "lam_oracle": stats["lam_oracle"],
               "err_mean": stats["err_mean"], "err_min": stats["err_min"],
               "err_max": stats["err_max"], "n_ok": stats["n_ok"], "statuses": stats["statuses"],
               "data_seconds": data_seconds}
        print(row, flush=True)
        rows.append(row)
    return rows


def main(argv=None) -> int:
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="*", default=["glossy-close", "glossy"])
    ap.add_argument("--spp", type=int, default=1024, help="Mitsuba samples per point (part 2)")
    ap.add_argument("--agreement-spp", type=int, nargs=2, default=[4096, 16384],
                    metavar=("UNPOLARISED", "POLARISED"), help="part 1 samples per point")
    ap.add_argument("--noise", type=float, default=1e-3)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--lams", type=float, nargs="+", default=[1e-6, 1e-5, 1e-4])
    ap.add_argument("--skip-agreement", action="store_true")
    ap.add_argument("--skip-frames", action="store_true")
    ap.add_argument("--mitsuba-subdivide", type=int, default=2,
                    help="Mitsuba's points per patch side (the project's own data: 2)")
    ap.add_argument("--configs", nargs="*", default=None,
                    help="only these rows (their config labels, see the docstring)")
    args = ap.parse_args(argv)
    if args.quick:  # smoke run: the tiny glossy-close, few samples, one seed
        args.scenes, args.spp, args.agreement_spp = ["glossy-close-tiny"], 16, [16, 16]
        args.seeds, args.lams = 1, [1e-6, 1e-5]
    out = Path(args.out)
    frames = []
    if not args.skip_frames:
        frames = frame_effect(["tiny", "glossy-close-tiny"] if args.quick else ["tiny", "glossy", "glossy-close"])
        write_table(frames, out / "mitsuba_frames.csv")
    # the agreement on tiny first (minutes), then glossy-close (the goal scene), then the rest;
    # the report is rewritten after every stage, so a stopped run keeps what it measured
    agree, recon = [], []
    order = ["<agreement>"] + list(args.scenes)
    for stage in order:
        if stage == "<agreement>":
            if args.skip_agreement:  # keep the agreement measured by an earlier run
                path = out / "mitsuba_agreement.csv"
                agree = read_table(path, text_columns=("wall", "component")) if path.exists() else []
                continue
            agree = agreement(*args.agreement_spp)
            write_table(agree, out / "mitsuba_agreement.csv")
        else:
            recon += reconstructions(stage, args)
            write_table(recon, out / "mitsuba.csv")
        write_report(agree, recon, frames, args, out)
    return 0


def write_report(agree: list[dict], recon: list[dict], frames: list[dict], args, out: Path) -> None:
    path = out / "mitsuba_agreement.csv"
    if args.skip_agreement and path.exists():  # an earlier (or concurrent) run's agreement
        agree = read_table(path, text_columns=("wall", "component"))
    md = ["# Mitsuba 3's data beside the project's own (issue 24)", "",
          "Generated by `experiments/mitsuba_table.py` (see its docstring for the method).", ""]
    if agree:
        md += ["## Cross-renderer agreement on tiny (physical radiometry, falloff 0, sheet frame)",
               "", "rel = ||mitsuba - ours|| / ||ours|| per component; mc = Mitsuba's Monte Carlo "
               "relative error (two halves); excess = sqrt(max(rel^2 - mc^2, 0)). Lambertian "
               "s1, s2: zero on both sides (max |mitsuba| shown).", "",
               markdown_table(agree, ["wall", "monitor_p", "component", "spp", "rel", "mc",
                                      "excess", "max_abs_mitsuba", "seconds"],
                              {"rel": "{:.4f}", "mc": "{:.4f}", "excess": "{:.4f}",
                               "max_abs_mitsuba": "{:.2g}", "seconds": "{:.0f}"}), ""]
    md += [f"## Reconstructions (smiley, camera noise + {args.noise:g} x peak s0, linear model, "
           f"Tikhonov on s0, oracle weight of seed 0, {args.seeds} seeds, admm certified gap "
           f"1e-6; Mitsuba: spp samples per point, points_per_patch points per patch)", "",
           "config = data source / wall that rendered the data / wall of the inverting LTM; "
           "every row but the first uses monitor.falloff = 0 (Mitsuba's emitters are "
           "Lambertian).", "",
           markdown_table(recon, ["scene", "config", "data_convention", "inversion_convention",
                                  "noise", "model_mismatch", "mc_s0", "spp", "points_per_patch",
                                  "lam_oracle", "err_mean", "err_min",
                                  "err_max", "n_ok"],
                          {"noise": "{:.2g}", "model_mismatch": "{:.3f}", "mc_s0": "{:.3f}",
                           "lam_oracle": "{:.0e}",
                           "err_mean": "{:.3f}", "err_min": "{:.3f}", "err_max": "{:.3f}"}), ""]
    if not frames and (out / "mitsuba_frames.csv").exists():
        frames = read_table(out / "mitsuba_frames.csv", text_columns=("scene",))
    md += ["## The monitor's polarisation frame", "",
           "The project's data (built-in scenes: thesis wall and radiometry) with the sheet "
           "polariser's frame against the projected rows: ||y_sheet - y_projected|| / "
           "||y_projected|| per component.", "",
           markdown_table(frames, ["scene", "s0_rel_diff", "s1_rel_diff", "s2_rel_diff"],
                          {k: "{:.4f}" for k in ("s0_rel_diff", "s1_rel_diff", "s2_rel_diff")}), ""]
    write_text("\n".join(md), out / "mitsuba.md")


if __name__ == "__main__":
    raise SystemExit(main())
