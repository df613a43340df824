"""Issue 29 item 8: a second wall, simulated from the real one.

The honest simulator (:func:`forward.periscopy.simulate_capture`: forward.simulate_data's
full model on a finer grid, every monitor block split 2 x 2 with the model's sample points in
each part; the occluder at the tape-measured position; the photo's fitted scale and plane
background per channel; Gaussian noise of the photo's own camera noise, Immerkaer's estimate
from the photo alone) shows the photo's truth and images of the scene library through this
capture's geometry. Each simulated photo is reconstructed by the pipeline of
``polnlos periscopy`` (:func:`polnlos_opt.cli.periscopy.reconstruct_channel`: the inversion
grid, the rule's weight, no truth; the occluder tape-measured, and with ``--localise`` also
estimated from the first simulated photo), so the real geometry carries known-truth tests.

How far the simulation is from the real photo: the residual of the true image
(y - s A t - B c, s and c fitted) of each photo, real and simulated, under the inversion's
LTM: its relative norm, its rms over the camera noise, its half-correlation length (samples)
and the low-frequency share of its radially averaged power spectrum.

Writes results/periscopy-simulated.md and results/periscopy-simulated.png.
Run: ``flock /tmp/polnlos-heavy.lock .venv/bin/python experiments/periscopy_simulated.py``
(``--capture PATH``; ``--quick``: a small simulated capture of the same geometry, seconds).
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import RESULTS, save_figure, write_text  # noqa: E402

from forward.fit import truth_fit  # noqa: E402
from forward.images import make_image  # noqa: E402
from forward.periscopy import (CHANNELS, CaptureModel, default_capture_path,  # noqa: E402
                               read_capture, simulate_capture)
from polnlos_opt.cli.periscopy import reconstruct_channel  # noqa: E402
from polnlos_opt.problem.capture import camera_noise_sigma, capture_system  # noqa: E402

#: the scene library's images shown on the simulated monitor (beside the photo's truth)
IMAGES = ("smiley", "coin", "pumpkin")
#: BIC's model of the photograph (results/periscopy.md section 1), the inversion's model
MODEL = CaptureModel(layout="authors", samples=3, background="plane")
SPECTRUM_BINS = 10  #: radial frequency bins of width 0.05 cycles / sample up to Nyquist


def log(text: str) -> None:
    print(text, flush=True)


def wall_parameters(cap, system) -> dict:
    """The photo's scale, plane background (the true image's fit) and camera noise std per
    channel, camera units."""
    out = {"scale": [], "background": [], "sigma": []}
    side = cap.scene.camera.patches[::-1]
    for c in range(cap.n_channels):
        tf = truth_fit(system.A, cap.measurements[c], cap.truth_unknowns(c), system.B)
        out["scale"].append(tf["scale"])
        out["background"].append(tf["background"])
        out["sigma"].append(camera_noise_sigma(cap.measurements[c].reshape(side)))
    return out


def residual_structure(label: str, cap, system) -> dict:
    """The true image's residual of ``cap`` under ``system``'s LTM, per channel: relative
    norm, rms / camera noise, half-correlation length (samples), radial power spectrum
    (:data:`SPECTRUM_BINS` bins, shares of the total) and its share below 0.1 cycles/sample."""
    n = cap.scene.camera.patches[0]
    k = np.hypot(*np.meshgrid(np.fft.fftfreq(n), np.fft.fftfreq(n)))
    row = {"data": label, "relative_residual": [], "noise_ratio": [], "correlation_length": [],
           "spectrum": [], "low_share": []}
    for c in range(cap.n_channels):
        tf = truth_fit(system.A, cap.measurements[c], cap.truth_unknowns(c), system.B)
        r = tf["residual"].reshape(n, n)
        sigma = camera_noise_sigma(cap.measurements[c].reshape(n, n))
        P = np.abs(np.fft.fft2(r - r.mean())) ** 2
        ac = np.fft.fftshift(np.real(np.fft.ifft2(P)) / max(P.sum() / P.size, 1e-300))
        prof = ac[n // 2, n // 2:]
        radial = np.array([P[(k >= lo) & (k < lo + 0.05)].mean()
                           for lo in 0.05 * np.arange(SPECTRUM_BINS)])
        radial = radial / radial.sum()
        row["relative_residual"].append(tf["relative_residual"])
        row["noise_ratio"].append(float(np.sqrt(np.mean(r ** 2)) / sigma))
        row["correlation_length"].append(float(np.argmax(prof < 0.5)))
        row["spectrum"].append(radial.tolist())
        row["low_share"].append(float(radial[:2].sum()))
    return row


def simulated_walls(cap, model, images, channels, regs, *, localise=False, time_limit=None):
    """Simulate each of ``images`` (name -> (rows, cols, 3)) through ``cap``'s geometry at
    the tape-measured occluder and reconstruct ``channels`` with ``regs``; the structure rows
    (real first), the reconstruction rows and with ``localise`` the first image's occluder
    estimate."""
    t0 = time.perf_counter()
    ll = np.asarray(cap.occluder_ll, float)
    system = capture_system(cap, model, ll)
    params = wall_parameters(cap, system)
    label = "photo (real)" if "simulated" not in cap.provenance else "photo (--quick: simulated)"
    out = {"parameters": params, "structure": [residual_structure(label, cap, system)],
           "reconstructions": [], "system_seconds": time.perf_counter() - t0, "images": {}}
    log(f"  real photo: noise ratio {np.round(out['structure'][0]['noise_ratio'], 2).tolist()}")
    for i, (name, img) in enumerate(images.items()):
        t1 = time.perf_counter()
        sim = simulate_capture(cap, img, model=model, ll=ll, scale=params["scale"],
                               background=params["background"], sigma=params["sigma"],
                               subdivide=(2, 1), rng=1 + i)
        t_sim = time.perf_counter() - t1
        sys_sim = capture_system(sim, model, ll, ltm=system.A)
        out["structure"].append(residual_structure(f"simulated: {name}", sim, sys_sim))
        out["structure"][-1]["simulate_seconds"] = t_sim
        log(f"  {name}: simulated in {t_sim:.0f} s, noise ratio "
            f"{np.round(out['structure'][-1]['noise_ratio'], 2).tolist()}")
        recon = np.zeros(img.shape)
        for reg in regs:
            for c in channels:
                r = reconstruct_channel(sys_sim, c, reg, "quasi-optimality", reference=False,
                                        tier="low", say=lambda t: None, time_limit=time_limit)
                if reg == regs[0]:
                    recon[:, :, c] = r["x"].reshape(img.shape[:2])
                out["reconstructions"].append({
                    "image": name, "occluder": "measured (the simulation's own)",
                    "regulariser": reg, "channel": CHANNELS[c], "weight": r["weight"],
                    "status": r["status"], "verified": r["verified"],
                    "correlation": r["correlation"], "error_after_scale": r["error_after_scale"],
                    "seconds": r["seconds"]["rule"] + r["seconds"]["solve"]})
                log(f"    {reg} {CHANNELS[c]}: weight {r['weight']:.3g}, {r['verdict']}, "
                    f"correlation {r['correlation']:.3f}, error {r['error_after_scale']:.3f}")
        out["images"][name] = (img, recon)
        if localise and i == 0:
            out["localisation"] = _localise(sim, model, ll)
    out["seconds"] = time.perf_counter() - t0
    return out


def _localise(sim, model, truth_ll) -> dict:
    """The occluder estimated from a simulated photo whose occluder is at ``truth_ll``:
    does the estimator carry the real photo's 3.35 cm bias without model error?"""
    from forward.localise import localise_occluder

    model2 = dataclasses.replace(model, samples=2)  # the localisation's model in the report
    est = localise_occluder(sim, model2, log=None)
    d = est.as_dict(truth_ll)
    log(f"  occluder from the simulated photo: {np.round(est.ll, 4).tolist()}, "
        f"{100 * d['distance']:.2f} cm from its true position")
    return {"model": model2.label(), **{k: v for k, v in d.items()
                                        if not isinstance(v, np.ndarray)}}


def plot(path, walls, quick: bool) -> None:
    """Truth beside the first regulariser's colour reconstruction per image of the scene
    library (the photo's own truth is left out: the capture carries no licence)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from polnlos_opt.reconstruct.periscopy import colour_image

    items = [(k, v) for k, v in walls["images"].items() if k in IMAGES or quick]
    if not items:
        return
    fig, axes = plt.subplots(2, len(items), figsize=(2.4 * len(items), 4.0), squeeze=False)
    for j, (name, (img, rec)) in enumerate(items):
        axes[0, j].imshow(img, interpolation="nearest")
        axes[0, j].set_title(f"truth: {name}", fontsize=7)
        axes[1, j].imshow(colour_image(rec), interpolation="nearest")
        axes[1, j].set_title("reconstruction", fontsize=7)
    for ax in axes.ravel():
        ax.axis("off")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def quick_capture(out: Path):
    """experiments/periscopy.py's small simulated capture of the real geometry."""
    from periscopy import quick_capture as small

    return small(out)


def report(w: dict, cmd: str, quick: bool, figure: str) -> str:
    """results/periscopy-simulated.md from :func:`simulated_walls`'s answer."""
    p = w["parameters"]
    L = ["# A second wall, simulated from the real one (issue 29, item 8)", "",
         f"Made by `{cmd}` in {w['seconds']:.0f} s (every number below is from that run)"
         + (" on the small simulated capture (--quick), not the photograph." if quick else "."),
         "", "The honest simulator (`forward.periscopy.simulate_capture`: the full model on a "
         "grid finer than the inversion's, each monitor block split 2 x 2 with the model's "
         "sample points in each part) with the photo's geometry, occluder at the tape-measured "
         "position, the photo's fitted scale "
         f"({' / '.join(f'{v:.4g}' for v in p['scale'])}) and plane background per channel, "
         "and Gaussian noise of the photo's own camera noise (Immerkaer's estimate: "
         f"{' / '.join(f'{v:.0f}' for v in p['sigma'])} camera units, r / g / b). The "
         f"inversion: {MODEL.label()}, the rule quasi-optimality, no truth used. The simulator "
         "shares the inversion's model family (the chair's shape, the LCD's view profile), so "
         "the simulated walls carry discretisation error and noise but none of the real photo's "
         "model error: they are the no-model-error limit of this geometry.", "",
         "## Residual structure, real against simulated", "",
         "The true image's residual y - s A t - B c (s, c fitted) under the inversion's LTM, "
         "per channel r / g / b: its norm relative to ||y - mean y||, its rms over the camera "
         "noise, its half-correlation length (wall samples of 3.2 mm), and the share of its "
         "power below 0.1 cycles / sample.", "",
         "| data | relative residual | rms / camera noise | half-correlation length | "
         "low-frequency share |", "|---|---|---|---|---|"]
    for r in w["structure"]:
        L.append(f"| {r['data']} | {' / '.join(f'{v:.3f}' for v in r['relative_residual'])} | "
                 f"{' / '.join(f'{v:.2f}' for v in r['noise_ratio'])} | "
                 f"{' / '.join(f'{v:.0f}' for v in r['correlation_length'])} | "
                 f"{' / '.join(f'{v:.2f}' for v in r['low_share'])} |")
    real = np.array(w["structure"][0]["noise_ratio"])
    sim = np.array([r["noise_ratio"] for r in w["structure"][1:]])
    if sim.size:
        L += ["", f"The real photo's residual is {np.min(real / sim.max(0)):.1f}-"
              f"{np.max(real / sim.min(0)):.1f} x the simulated walls' (rms / noise, per "
              f"channel): the part of the photo the model does not explain is model error "
              f"the simulation does not have."]
    L += ["", "## Reconstructions of the simulated walls (known truth)", "",
          f"![simulated walls]({figure})", "",
          "| image | occluder | regulariser | channel | weight | status | verified (low, own "
          "certificate) | correlation | error after the best scale | rule + solve s |",
          "|---|---|---|---|---|---|---|---|---|---|"]
    for r in w["reconstructions"]:
        L.append(f"| {r['image']} | {r['occluder']} | {r['regulariser']} | {r['channel']} | "
                 f"{r['weight']:.3g} | {r['status']} | {r['verified']} | {r['correlation']:.3f} | "
                 f"{r['error_after_scale']:.3f} | {r['seconds']:.1f} |")
    rows = w["reconstructions"]
    if rows:
        met = sum(r["correlation"] >= 0.75 and r["error_after_scale"] <= 0.55 for r in rows)
        L += ["", f"The issue's reconstruction goals (correlation >= 0.75, error after the best "
              f"scale <= 0.55) on the simulated walls: met by {met} of {len(rows)} "
              f"(correlation {min(r['correlation'] for r in rows):.3f} to "
              f"{max(r['correlation'] for r in rows):.3f}, error "
              f"{min(r['error_after_scale'] for r in rows):.3f} to "
              f"{max(r['error_after_scale'] for r in rows):.3f})."]
    if "localisation" in w:
        loc = w["localisation"]
        L += ["", "## The occluder estimated from a simulated photo", "",
              f"{loc['model']}, the first simulated image: estimate "
              f"{np.round(loc['ll'], 4).tolist()} m, true {np.round(loc['measured'], 4).tolist()}"
              f" m: **{100 * loc['distance']:.2f} cm** off (x {100 * loc['error'][0]:+.2f}, "
              f"y {100 * loc['error'][1]:+.2f}, z {100 * loc['error'][2]:+.2f} cm)."]
    return "\n".join(L) + "\n"


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--capture", default=str(default_capture_path()))
    ap.add_argument("--quick", action="store_true", help="a small simulated capture (seconds)")
    ap.add_argument("--images", default="mushroom," + ",".join(IMAGES),
                    help="comma list: 'mushroom' (the photo's truth) and scene-library images")
    ap.add_argument("--channels", default="r,g,b")
    ap.add_argument("--regularisers", default="tikhonov,tv")
    ap.add_argument("--localise", action="store_true",
                    help="estimate the occluder from the first simulated photo too")
    ap.add_argument("--name", default="periscopy-simulated",
                    help="the report's file name stem in --out (.md, .png)")
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.quick:
        cap, model = quick_capture(out), dataclasses.replace(MODEL, samples=2)
    elif not Path(args.capture).is_file():
        from periscopy import capture_absent

        print(capture_absent("periscopy_simulated", args.capture))
        return 0
    else:
        cap, model = read_capture(args.capture, MODEL), MODEL
    rc = cap.truth.shape[:2]
    images = {n: cap.truth if n == "mushroom" else make_image(n, rc[0], rc[1], rgb=True)
              for n in filter(None, args.images.split(","))}
    channels = [CHANNELS.index(c) for c in args.channels.split(",")]
    regs = args.regularisers.split(",")
    walls = simulated_walls(cap, model, images, channels, regs, localise=args.localise,
                            time_limit=60.0 if args.quick else None)
    stem = args.name + ("-quick" if args.quick else "")
    plot(out / f"{stem}.png", walls, args.quick)
    cmd = ("flock /tmp/polnlos-heavy.lock .venv/bin/python experiments/periscopy_simulated.py "
           + " ".join(argv if argv is not None else sys.argv[1:]))
    write_text(report(walls, cmd.strip(), args.quick, f"{stem}.png"), out / f"{stem}.md")
    log(f"done in {walls['seconds']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
