"""Issue 29: the real photograph of Saunders, Murray-Bruce and Goyal (Nature 2019), inverted.

Writes results/periscopy.md and results/periscopy/ (tables, figures, summary.json):

1. the forward model against the photo: the relative residual ||y - s A x_true - B c|| /
   ||y - mean y|| with the true image, fitted scale s and background c, per channel, for the
   authors' model as their code writes it (an independent numpy re-implementation of
   ``simulate_A.m`` / ``simulate_block.m``: mirrored vertical view-angle factor, their block
   spacing and sample points, shadows by projected polygons) and for ours;
2. the occluder's position from the photograph (forward/localise.py, no truth, no tape
   measure), its spread over model variants, against the tape-measured one;
3. the model the photograph needs (forward/select.py: BIC per candidate, no truth);
4. reconstructions of every channel, TV and Tikhonov, weight by quasi-optimality, each
   verified like ``polnlos solve`` (certified reference), scored scale-free against the truth,
   at the estimated and at the measured occluder; the time per channel;
5. the TV posterior of each channel (SK-ROCK): uncertainty maps, the truth's coverage;
6. a second wall: the honest simulator with this geometry shows other images (the scene
   library's) with the photo's scale, background and noise; its residual structure against
   the real photo's, and its reconstructions.

Run: ``flock /tmp/polnlos-heavy.lock .venv/bin/python experiments/periscopy.py``
(``--capture PATH``, default $POLNLOS_PERISCOPY or /work/shared/data/periscopy/chair_test.mat;
``--quick``: a small simulated capture of the same geometry, seconds; ``--skip uq,wall``).
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import RESULTS, dump_json, write_table, write_text  # noqa: E402

import forward  # noqa: E402
from forward.fit import background_basis, truth_fit  # noqa: E402
from forward.images import make_image  # noqa: E402
from forward.localise import localise_occluder  # noqa: E402
from forward.periscopy import (CHANNELS, CaptureModel, default_capture_path,  # noqa: E402
                               read_capture, simulate_capture)
from forward.select import select_capture_model  # noqa: E402
from polnlos_opt.cli.periscopy import reconstruct_channel  # noqa: E402
from polnlos_opt.problem.capture import (capture_problem,  # noqa: E402
                                         capture_system)
from polnlos_opt.reconstruct.periscopy import plot_capture  # noqa: E402
from polnlos_opt.reconstruct.periscopy_uq import plot_posteriors, posterior_fields  # noqa: E402
from periscopy_authors import authors_ltm  # noqa: E402

DEFAULT_CAPTURE = str(default_capture_path())
START = CaptureModel()  #: the authors' choices where they made one: chair, view 1/18, N = 2
SECOND_WALL_IMAGES = ("smiley", "coin", "pumpkin")


def log(text: str) -> None:
    print(text, flush=True)


# --- the sections --------------------------------------------------------------------------
def forward_check(cap, rows_of) -> list[dict]:
    """Section 1: the true image's explanation of the photo under each (label, A, basis)."""
    out = []
    for label, A, B in rows_of:
        row = {"model": label}
        for c in range(cap.n_channels):
            tf = truth_fit(A, cap.measurements[c], cap.truth_unknowns(c), B)
            row[f"residual_{CHANNELS[c]}"] = tf["relative_residual"]
        out.append(row)
        log(f"  {label}: " + ", ".join(f"{CHANNELS[c]} {row[f'residual_{CHANNELS[c]}']:.3f}"
                                       for c in range(cap.n_channels)))
    return out


def localise(cap, model, quick: bool) -> dict:
    """Section 2: the estimate under ``model`` and, on the real capture, under variants."""
    box = tuple((c - 0.05, c + 0.05) for c in cap.occluder_ll) if quick else None
    kw = {"box": box, "stages": ((0.025, None, 1, 1),), "wall_bin": 1} if quick else {}
    est = localise_occluder(cap, model, log=log, **kw)
    out = {"estimate": est.as_dict(cap.occluder_ll), "variants": []}
    if not quick:
        for variant in (dataclasses.replace(model, samples=4),
                        dataclasses.replace(model, layout="authors"),
                        dataclasses.replace(model, background="constant")):
            v = localise_occluder(cap, variant, log=log)
            out["variants"].append({"model": variant.label(), "ll": v.ll.tolist(),
                                    "distance": float(np.linalg.norm(v.ll - cap.occluder_ll))})
        lls = np.array([out["estimate"]["ll"]] + [v["ll"] for v in out["variants"]])
        out["model_spread"] = lls.std(axis=0, ddof=1).tolist()
    return out


def reconstructions(cap, model, ll, label: str, quick: bool, rule="quasi-optimality") -> dict:
    """Section 4: every channel, TV and Tikhonov, verified and scored."""
    t0 = time.perf_counter()
    system = capture_system(cap, model, ll)
    build = time.perf_counter() - t0
    rows, images = [], {}
    for reg in ("tv", "tikhonov"):
        images[reg] = np.zeros(cap.truth.shape)
        for c in range(cap.n_channels):
            r = reconstruct_channel(system, c, reg, rule, reference=True, say=log,
                                    time_limit=60.0 if quick else None)
            images[reg][:, :, c] = r.pop("x").reshape(cap.truth.shape[:2])
            r.update(occluder=label, build_seconds_shared=build,
                     per_channel_seconds=build / cap.n_channels + r["seconds"]["rule"]
                     + r["seconds"]["solve"])
            rows.append(r)
            log(f"  {label} {reg} {r['channel']}: weight {r['weight']:.3g}, {r['status']}, "
                f"{r['verdict']}; correlation {r['correlation']:.3f}, error "
                f"{r['error_after_scale']:.3f}; {r['per_channel_seconds']:.1f} s")
    return {"rows": rows, "images": images, "system": system, "build_seconds": build}


def posterior(system, quick: bool) -> dict:
    """Section 5: the TV posterior per channel (:func:`polnlos_opt.reconstruct.periscopy_uq.
    channel_posterior`, SK-ROCK) of the TV problem at the rule's weight, rebuilt here: the
    uncertainty maps and the truth's coverage under both scales."""
    from polnlos_opt.problem.regularisation import build_weight, problem_arguments, settle_weight
    from polnlos_opt.reconstruct.periscopy_uq import channel_posterior
    from polnlos_opt.solvers.weight_search import WeightSearch

    out = {}
    for c in range(system.capture.n_channels):
        base = capture_problem(system, c, **problem_arguments(
            "tv", build_weight("tv", "quasi-optimality"), lam=1e-4))
        p = settle_weight(base, "tv", "quasi-optimality", search=WeightSearch)
        out[c] = channel_posterior(p, system.capture.truth_unknowns(c), seed=c,
                                   time_limit=60.0 if quick else 300.0)
        out[c]["weight"] = p.meta["weight_relative"]
        log(f"  posterior {CHANNELS[c]}: converged {out[c]['converged']} ({out[c]['reason']}), "
            f"R-hat {out[c]['rhat_max']:.3f}")
    return out


def capture_absent(script: str, path) -> str:
    """The line a periscopy experiment prints when the capture file is not there."""
    return (f"{script}: the capture {path} is absent (download Data/TestPosChair/chair_test.mat "
            f"of github.com/Computational-Periscopy/Ordinary-Camera; --capture PATH or "
            f"$POLNLOS_PERISCOPY)")


def quick_capture(out: Path):
    """A small simulated capture of the real geometry (12 x 16 blocks over the same screen,
    24 x 24 wall samples) showing a random colour image, as a .mat file of the real format."""
    import scipy.io

    rows, cols, n = 12, 16, 24
    bs = np.array([0.011156 * 36 / cols, 0.010544 * 29 / rows])
    d = {"test_image1": np.ones((n, n, 3)), "ground_truth1": np.zeros((rows, cols, 3), np.uint8),
         "D": 1.03, "FOV_LLCorner": [0.543, 0.064], "FOV_size": [0.401, 0.401],
         "NumBlocks_sim": np.array([rows, cols], np.uint8), "IlluminationBlock_Size": bs,
         "Mon_xdiscr": 0.429 - bs[0] * np.arange(cols)[::-1],
         "Mon_zdiscr": 0.4445 - bs[1] * np.arange(rows), "Occ_LLcorner": [0.506, 0.594, 0.242]}
    path = out / "quick_capture.mat"
    scipy.io.savemat(path, d)
    base = read_capture(path, CaptureModel(samples=2, background="plane"))
    img = make_image("candy", rows, cols, rgb=True)
    sim = simulate_capture(base, img, scale=[2e6, 1.5e6, 1e6], background=[[3e4, 2e3, 0.0]] * 3,
                           sigma=[50.0] * 3, subdivide=2, rng=0)
    sim.provenance.update(file=str(path), sha256="simulated")
    return dataclasses.replace(sim, scene=base.scene)


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--capture", default=DEFAULT_CAPTURE)
    ap.add_argument("--quick", action="store_true", help="a small simulated capture (seconds)")
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--skip", default="", help="comma list of sections to skip: uq, wall, authors")
    args = ap.parse_args(argv)
    skip = set(filter(None, args.skip.split(",")))
    out_root = Path(args.out)
    out = out_root / "periscopy"
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    if args.quick:
        cap = quick_capture(out)
        skip |= {"authors"}
    elif not Path(args.capture).is_file():
        print(capture_absent("periscopy", args.capture))
        return 0
    else:
        cap = read_capture(args.capture, START)
    summary = {"capture": cap.provenance, "geometry": cap.geometry, "start_model": START.label(),
               "quick": args.quick}
    log("1. occluder from the photograph (start model)")
    loc0 = localise(cap, cap.model, args.quick)
    ll0 = np.asarray(loc0["estimate"]["ll"])
    log("2. model selection (BIC) at the estimated occluder")
    sel = select_capture_model(cap, cap.model, ll=ll0, log=log,
                               factors=None if not args.quick else
                               {"background": ("none", "constant", "plane"),
                                "occluder": ("square", "chair")})
    summary["selection"] = sel.as_dict()
    model = sel.model
    loc = localise(cap, model, args.quick) if model != cap.model else loc0
    ll = np.asarray(loc["estimate"]["ll"])
    summary["localisation_start_model"] = loc0
    summary["localisation"] = loc
    summary["model"] = model.label()
    log(f"   model: {model.label()}; occluder {np.round(ll, 4).tolist()}")
    log("3. the forward model against the photo (the true image, fitted scale and background)")
    rows_of = []
    if "authors" not in skip:
        A_auth = authors_ltm(dataclasses.replace(cap, model=START), cap.occluder_ll)
        rows_of.append(("authors' code as written (view factor mirrored), measured occluder",
                        A_auth, background_basis(cap.scene, "constant")))
        A_fix = authors_ltm(dataclasses.replace(cap, model=START), cap.occluder_ll, mirrored=False)
        rows_of.append(("authors' code, view factor not mirrored, measured occluder", A_fix,
                        background_basis(cap.scene, "constant")))
    for label, m, where in ((f"ours, {START.label()}, measured occluder", START, cap.occluder_ll),
                            (f"ours, selected: {model.label()}, measured occluder", model,
                             cap.occluder_ll),
                            (f"ours, selected: {model.label()}, estimated occluder", model, ll)):
        sc = cap.scene_for(m, where)
        rows_of.append((label, forward.build_ltm(sc, "intensity").dense(), background_basis(sc)))
    summary["forward_check"] = forward_check(cap, rows_of)
    del rows_of
    log("4. reconstructions")
    rec_est = reconstructions(cap, model, ll, "estimated", args.quick)
    rec_meas = reconstructions(cap, model, cap.occluder_ll, "measured", args.quick)
    summary["reconstructions"] = rec_est["rows"] + rec_meas["rows"]
    for tag, rec in (("estimated", rec_est), ("measured", rec_meas)):
        for reg, img in rec["images"].items():
            np.save(out / f"reconstruction_{tag}_{reg}.npy", img)
        plot_capture(out / f"reconstruction_{tag}.png", cap.truth, rec["images"], [0, 1, 2],
                     title=f"{model.label()}, occluder {tag}")
    if "uq" not in skip:
        log("5. TV posterior (SK-ROCK)")
        post = posterior(rec_est["system"], args.quick)
        plot_posteriors(out / "posterior.png", cap.truth, post)
        summary["posterior"] = [{"channel": CHANNELS[c], **posterior_fields(p)}
                                for c, p in post.items()]
    if "wall" not in skip:
        log("6. a second wall: the honest simulator with this geometry")
        from periscopy_simulated import simulated_walls

        rc = cap.truth.shape[:2]
        images = {"mushroom (the photo's truth)": cap.truth,
                  **{n: make_image(n, rc[0], rc[1], rgb=True)
                     for n in (SECOND_WALL_IMAGES[:1] if args.quick else SECOND_WALL_IMAGES)}}
        walls = simulated_walls(cap, model, images, [0, 1, 2], ["tv"],
                                time_limit=60.0 if args.quick else None)
        walls.pop("images")
        summary["second_wall"] = walls
    summary["seconds"] = time.perf_counter() - t_start
    dump_json(summary, out / "summary.json")
    write_table(summary["reconstructions"] and [
        {k: v for k, v in r.items() if not isinstance(v, (dict, list))}
        for r in summary["reconstructions"]], out / "reconstructions.csv")
    write_text(report(summary), out_root / ("periscopy-quick.md" if args.quick else "periscopy.md"))
    log(f"done in {summary['seconds']:.0f} s")
    return 0


def _fmt(v, spec=".3f"):
    return "" if v is None else (format(v, spec) if isinstance(v, (int, float)) else str(v))


def report(s: dict) -> str:
    """results/periscopy.md from the summary (every number from this run)."""
    cmd = ("flock /tmp/polnlos-heavy.lock .venv/bin/python experiments/periscopy.py"
           + (" --quick" if s["quick"] else ""))
    loc = s["localisation"]["estimate"]
    rec = s["reconstructions"]
    est = {(r["regulariser"], r["channel"]): r for r in rec if r["occluder"] == "estimated"}
    meas = {(r["regulariser"], r["channel"]): r for r in rec if r["occluder"] == "measured"}
    fwd = {r["model"]: r for r in s["forward_check"]}
    selected = [r for k, r in fwd.items() if "estimated occluder" in k][0]
    L = ["# A real photograph: computational periscopy (issue 29)", "",
         f"Capture: `{Path(s['capture'].get('file', '?')).name}` (sha256 "
         f"`{str(s['capture'].get('sha256', ''))[:16]}...`), {s['capture'].get('source', '')}; "
         f"the file is not in this repository. Made by `{cmd}` in {s['seconds'] / 60:.1f} min "
         f"(every number below is from that run; the machine's load is in the run's log).", "",
         "## Goals", "",
         "| goal | target | measured | met |", "|---|---|---|---|"]
    res = [selected[f"residual_{c}"] for c in CHANNELS]
    L.append(f"| forward model explains the photo (true image, fitted scale and background), "
             f"relative residual per channel | <= 0.20 | {' / '.join(f'{v:.3f}' for v in res)} "
             f"| {'yes' if max(res) <= 0.20 else 'no'} |")
    for reg in ("tv", "tikhonov"):
        cor = [est[(reg, c)]["correlation"] for c in CHANNELS]
        err = [est[(reg, c)]["error_after_scale"] for c in CHANNELS]
        ok = min(cor) >= 0.75 and max(err) <= 0.55
        L.append(f"| {reg}: correlation / error after the best scale, rule weight, estimated "
                 f"occluder (r, g, b) | >= 0.75 / <= 0.55 | "
                 f"{' / '.join(f'{v:.2f}' for v in cor)}; {' / '.join(f'{v:.2f}' for v in err)}"
                 f" | {'yes' if ok else 'no'} |")
    for reg in ("tv",):
        cor = [meas[(reg, c)]["correlation"] for c in CHANNELS]
        err = [meas[(reg, c)]["error_after_scale"] for c in CHANNELS]
        L.append(f"| (for comparison: {reg} at the tape-measured occluder) | | "
                 f"{' / '.join(f'{v:.2f}' for v in cor)}; {' / '.join(f'{v:.2f}' for v in err)}"
                 f" | |")
    d = loc["distance"]
    L.append(f"| occluder estimate from the measured position | <= 1 cm | {100 * d:.2f} cm "
             f"(x {100 * loc['error'][0]:+.2f}, y {100 * loc['error'][1]:+.2f}, z "
             f"{100 * loc['error'][2]:+.2f} cm) | {'yes' if d <= 0.01 else 'no'} |")
    verified = all(r["verified"] for r in rec)
    L.append(f"| every reconstruction verified (certified reference, mid tier) | all | "
             f"{sum(r['verified'] for r in rec)} of {len(rec)} | {'yes' if verified else 'no'} |")
    t = [est[("tv", c)]["per_channel_seconds"] for c in CHANNELS]
    L.append(f"| per-channel problem (build share, rule, solve), TV | <= 30 s | "
             f"{' / '.join(f'{v:.0f}' for v in t)} s | {'yes' if max(t) <= 30 else 'no'} |")
    L += ["", "## 1. The forward model against the photo", "",
          "Relative residual ||y - s A x_true - B c|| / ||y - mean y|| with the true image, the "
          "scale s and the background coefficients c fitted by least squares (B: the model's "
          "background basis; a constant for the authors' model):", "",
          "| model | r | g | b |", "|---|---|---|---|"]
    for r in s["forward_check"]:
        L.append(f"| {r['model']} | " + " | ".join(_fmt(r[f'residual_{c}']) for c in CHANNELS) + " |")
    L += ["", "## 2. Model selection on the photograph (no ground truth)", "",
          f"Criterion {s['selection']['criterion'].upper()}; parameter count: "
          f"{s['selection']['parameter_count']}. Candidates in the order tried (start: "
          f"{s['start_model']}):", "",
          "| candidate | BIC | AIC | parameters | fit residual r / g / b |", "|---|---|---|---|---|"]
    for c in s["selection"]["tried"]:
        fr = " / ".join(f"{ch['relative_residual']:.3f}" for ch in c["channels"])
        L.append(f"| {c['model']} | {c['bic']:.0f} | {c['aic']:.0f} | {c['parameters']:.0f} | {fr} |")
    L += ["", f"Chosen: **{s['model']}**.", "", "## 3. The occluder from the photograph", "",
          f"Seat corner (their frame, m): estimated {np.round(loc['ll'], 4).tolist()}, "
          f"tape-measured {loc['measured']}; profile-likelihood std "
          f"{np.round(loc['std_profile_likelihood'], 4).tolist()} m; per-channel estimates "
          f"{np.round(loc['per_channel'], 4).tolist()}; {loc['evaluations']} evaluations in "
          f"{loc['seconds']:.0f} s. The authors' own estimates in the file (their square "
          f"occluder): {s['capture'].get('authors_estimates', {}).get('best_pos_4')}.", ""]
    if s["localisation"].get("variants"):
        L += ["| model variant | estimate | distance to measured |", "|---|---|---|"]
        L.append(f"| {s['model']} | {np.round(loc['ll'], 4).tolist()} | {100 * d:.2f} cm |")
        for v in s["localisation"]["variants"]:
            L.append(f"| {v['model']} | {np.round(v['ll'], 4).tolist()} | "
                     f"{100 * v['distance']:.2f} cm |")
        L.append(f"\nSpread over the variants (std): "
                 f"{np.round(s['localisation']['model_spread'], 4).tolist()} m.")
    L += ["", "## 4. Reconstructions", "",
          "![estimated occluder](periscopy/reconstruction_estimated.png)", "",
          "| occluder | regulariser | channel | weight (rule) | status | verdict | correlation | "
          "error after best scale | I_max raises | background mean | rule s | solve s |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rec:
        L.append(f"| {r['occluder']} | {r['regulariser']} | {r['channel']} | {r['weight']:.3g} "
                 f"({r['weight_rule']}) | {r['status']} | {r['verdict']} | "
                 f"{r['correlation']:.3f} | {r['error_after_scale']:.3f} | {r['I_max_raises']} | "
                 f"{r['background']['mean']:.4g} | {r['seconds']['rule']:.1f} | "
                 f"{r['seconds']['solve']:.1f} |")
    if "posterior" in s:
        L += ["", "## 5. The TV posterior (SK-ROCK)", "", "![posterior](periscopy/posterior.png)",
              "", "| channel | sigma (residual) | converged | R-hat max | coverage of the truth "
              "(90%; photo / posterior-mean scale) | mean std / mean | s |",
              "|---|---|---|---|---|---|---|"]
        for p in s["posterior"]:
            cov = p["coverage_90"] or {}
            L.append(f"| {p['channel']} | {p['sigma']:.4g} | {p['converged']} | "
                     f"{p['rhat_max']:.3f} | " + " / ".join(
                         f"{v['coverage']:.2f}" for v in cov.values()) + " | "
                     f"{p['std_relative']:.3f} | {p['seconds']:.0f} |")
    if "second_wall" in s:
        w = s["second_wall"]
        L += ["", "## 6. A second wall, simulated from the real one", "",
              "| data | residual r / g / b | half-correlation length (samples) | low-frequency "
              "share of the residual power |", "|---|---|---|---|"]
        for r in w["structure"]:
            L.append(f"| {r['data']} | {' / '.join(f'{v:.3f}' for v in r['relative_residual'])}"
                     f" | {' / '.join(f'{v:.0f}' for v in r['correlation_length'])} | "
                     f"{' / '.join(f'{v:.2f}' for v in r['low_share'])} |")
        L += ["", "| simulated image | channel | weight | status | correlation | error |",
              "|---|---|---|---|---|---|"]
        for r in w["reconstructions"]:
            L.append(f"| {r['image']} | {r['channel']} | {r['weight']:.3g} | {r['status']} | "
                     f"{r['correlation']:.3f} | {r['error_after_scale']:.3f} |")
    return "\n".join(L) + "\n"


if __name__ == "__main__":
    sys.exit(main())
