"""``polnlos periscopy CAPTURE.mat``: a real photograph inverted like every scene.

The capture of Saunders, Murray-Bruce and Goyal (Nature 2019; ``forward/periscopy.py``), in
four steps that use no ground truth (it enters only the scores):

1. the occluder's position from the photograph (:func:`forward.localise.localise_occluder`;
   ``--occluder measured`` takes the tape-measured one, ``--occluder X,Y,Z`` a given one);
2. the model the photograph needs (:func:`forward.select.select_capture_model`: background,
   LCD view-angle profile, occluder shape, block layout, sample points, by BIC; ``--no-select``
   keeps the flags' model), then the occluder again if the model changed;
3. per colour channel and regulariser (TV and Tikhonov; ``--regulariser`` one of them): the
   problem (:func:`polnlos_opt.problem.capture.capture_problem`: background eliminated,
   rows reduced exactly, non-negative), the weight by ``--weight`` (default the rule
   quasi-optimality), the solve by ``--backend``, I_max raised while a pixel sits at it, and
   the verdict of ``polnlos solve`` (:func:`polnlos_opt.problem.check.answer_verdict`:
   certified reference, gap and violation at ``--tier``);
4. scores against the truth (scale-free: error after the best scale, correlation), the
   figure beside the truth, and with ``--out DIR``: ``reconstruction.npy`` (29 x 36 x 3, the
   first regulariser; ``reconstruction_<name>.npy`` each), ``reconstruction.png``,
   ``summary.json`` and ``scene.toml`` (the chosen model).

With ``--uq``, the first regulariser's problem of each channel is also sampled
(:mod:`polnlos_opt.reconstruct.periscopy_uq`: SK-ROCK, R-hat / ESS / tau checks, the posterior
std per block, the truth's 90% coverage after the photo's and the posterior mean's scale);
``--out`` adds ``posterior.npz`` (mean, std, lower, upper: 29 x 36 x 3, camera units, NaN in
a channel not sampled) and ``posterior.png``.

Exit status 0 when every solve is verified at the tier (and with ``--uq`` every posterior
converged), 1 otherwise, 2 on bad input.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from functools import partial
from pathlib import Path

import numpy as np

from ..outputs import atomic_write, save_arrays
from .common import COUNT, SECONDS, CLIError, add_tier_arg, command, number, writable_dir
from .jsonio import dumps, print_json
from .problem_args import add_regulariser_args, regulariser_of_args

REGULARISERS = ("tv", "tikhonov")  #: the default: both, TV first
DESCRIPTION = ("Reconstruct the hidden monitor of the real capture of Saunders, Murray-Bruce and "
               "Goyal (Nature 2019): the occluder's position estimated from the photograph, the "
               "model chosen by BIC on it (background, LCD view-angle profile, occluder shape, "
               "block layout, sample points), then per colour channel TV and Tikhonov "
               "reconstructions, non-negative, the weight by a rule, each verified like "
               "'polnlos solve'. The ground truth in the file enters only the scores (error "
               "after the best scale, correlation).")
#: at most this many raises of I_max (x 4 each) while a pixel sits at the upper bound
MAX_RAISES = 4

EPILOG = """examples:
  polnlos periscopy chair_test.mat --out periscopy/          # the whole pipeline (minutes)
  polnlos periscopy chair_test.mat --occluder measured --no-select --out p/   # seconds per channel
  polnlos periscopy chair_test.mat --regulariser tv --weight l-curve --json
  polnlos periscopy chair_test.mat --occluder measured --no-select --uq --out p/  # + posteriors

The file is not shipped: download Data/TestPosChair/chair_test.mat from the GitHub repository
Computational-Periscopy/Ordinary-Camera.
exit status: 0 every solve verified at the tier (--uq: and every posterior converged); 1 some
not; 2 bad input."""


def _occluder_type(text: str):
    if text in ("measured", "estimate"):
        return text
    try:
        v = [float(t) for t in text.split(",")]
    except ValueError:
        v = []
    if len(v) != 3 or not all(np.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected 'measured', 'estimate' or X,Y,Z in metres "
                                         f"(their frame), got {text!r}")
    return v


def _pair(text: str):
    try:
        v = tuple(float(t) for t in text.split(","))
    except ValueError:
        v = ()
    if len(v) != 2 or min(v) < 0 or not all(np.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected two numbers >= 0 'H,V', got {text!r}")
    return v


def add_parsers(sub) -> None:
    """Register ``periscopy`` on an argparse ``add_subparsers()`` object."""
    from forward.periscopy import CaptureModel, MONITOR_LAYOUTS, OCCLUDER_MODELS

    from ..backends import BACKENDS

    d = CaptureModel()
    s = command(sub, "periscopy", "reconstruct the hidden monitor from a real periscopy "
                                  "photograph (Saunders et al. 2019, chair_test.mat)",
                DESCRIPTION, EPILOG, cmd_periscopy)
    s.add_argument("capture", metavar="CAPTURE.mat", help="the capture file (MATLAB v5)")
    s.add_argument("--occluder", type=_occluder_type, default="estimate",
                   metavar="estimate|measured|X,Y,Z",
                   help="the occluder's seat corner: estimated from the photograph, the file's "
                        "tape-measured one, or given (their frame, m)")
    s.add_argument("--select", action=argparse.BooleanOptionalAction, default=True,
                   help="choose the model by BIC on the photograph (else the flags' model)")
    s.add_argument("--occluder-model", choices=OCCLUDER_MODELS, default=d.occluder,
                   help="occluder shape (the start of the selection)")
    s.add_argument("--layout", choices=MONITOR_LAYOUTS, default=d.layout,
                   help="monitor block layout (the start of the selection)")
    s.add_argument("--view-exponents", type=_pair, default=d.view_exponents, metavar="H,V",
                   help="LCD view-angle exponents, horizontal and vertical (0,0: Lambertian)")
    s.add_argument("--block-samples", type=number(int, min=1, max=8), default=d.samples,
                   metavar="N", help="the LTM's N x N sample points per monitor block, 1 to 8")
    s.add_argument("--background", choices=("none", "constant", "plane"), default=d.background,
                   help="background fitted per channel")
    s.add_argument("--channels", default="r,g,b", help="colour channels to reconstruct, of r,g,b")
    add_regulariser_args(s, "periscopy")
    s.add_argument("--backend", default="admm", choices=list(BACKENDS),
                   help="the backend of the final solve (the weight rule's searches use admm)")
    add_tier_arg(s, "mid")
    s.add_argument("--time-limit", type=SECONDS, default=None, metavar="SECONDS",
                   help="wall-clock limit of each solve, s (default: scaled by the problem)")
    s.add_argument("--reference-time-limit", type=SECONDS, default=None, metavar="SECONDS",
                   help="budget of each certified reference, s")
    s.add_argument("--no-reference", dest="reference", action="store_false",
                   help="skip the certified reference (the verdict then uses the answer's own "
                        "certified gap)")
    s.add_argument("--max-iter", type=COUNT, default=20000, help="iteration cap of the backend, >= 1")
    s.add_argument("--uq", action="store_true",
                   help="also sample the posterior of the first regulariser's problem per "
                        "channel (its prior at the rule's weight) and report the uncertainty "
                        "map and the truth's coverage (polnlos_opt/reconstruct/periscopy_uq.py); "
                        "with --out: posterior.npz and posterior.png")
    s.add_argument("--uq-sampler", choices=("skrock", "myula", "mala"), default="skrock",
                   help="the Langevin sampler of --uq")
    s.add_argument("--uq-time-limit", type=SECONDS, default=None, metavar="SECONDS",
                   help="--uq: sampling budget per channel, s (default 300)")
    s.add_argument("--out", default=None, metavar="DIR",
                   help="the folder to write reconstruction.npy (29 x 36 x 3), "
                        "reconstruction.png, summary.json and scene.toml into")


def _channels(text: str) -> list[int]:
    from forward.periscopy import CHANNELS

    names = [t.strip() for t in text.split(",") if t.strip()]
    bad = [t for t in names if t not in CHANNELS]
    if bad or not names or len(set(names)) != len(names):
        raise CLIError(f"--channels {text!r}: give distinct names of {', '.join(CHANNELS)}")
    return [CHANNELS.index(t) for t in names]


def _occluder(args, cap, model, say) -> tuple[np.ndarray, dict]:
    if isinstance(args.occluder, list):
        return np.asarray(args.occluder, float), {"source": "given"}
    if args.occluder == "measured":
        return np.asarray(cap.occluder_ll, float), {"source": "tape-measured (the file)"}
    from forward.localise import localise_occluder

    say(f"occluder: estimating from the photograph ({model.label()})")
    est = localise_occluder(cap, model, log=say)
    info = {"source": "estimated from the photograph", **est.as_dict(cap.occluder_ll)}
    say(f"occluder: {np.round(est.ll, 4).tolist()} +- {np.round(est.std, 4).tolist()} m, "
        f"{100 * info['distance']:.2f} cm from the tape-measured {cap.occluder_ll.tolist()}")
    return est.ll, info


def reconstruct_channel(system, ch: int, reg: str, weight, *, lam=None, weight_grid=None,
                        backend: str = "admm", tier: str = "mid", reference: bool = True,
                        time_limit=None, reference_time_limit=None, max_iter: int = 20000,
                        say=print) -> dict:
    """Channel ``ch`` of a :class:`~polnlos_opt.problem.capture.CaptureSystem` with
    regulariser ``reg`` at ``weight`` (a number or a rule): the rule, the solve by
    ``backend`` (I_max raised x 4 while a pixel sits at it, at most :data:`MAX_RAISES`
    times), the certified reference and the verdict of ``polnlos solve`` at ``tier``, the
    scale-free scores and the fitted background; ``x`` is the answer."""
    args = argparse.Namespace(weight_grid=weight_grid, backend=backend, tier=tier,
                              reference=reference, time_limit=time_limit,
                              reference_time_limit=reference_time_limit, max_iter=max_iter)
    r = _solve_channel(args, system, ch, reg, weight, lam, say)
    r.pop("problem")
    return r


def _solve_channel(args, system, ch, reg, weight, lam, say) -> dict:
    """Rule, solve (I_max raised while clipped), verdict and scores of one channel."""
    from .. import backends
    from ..bench.reference import reference_time_limit
    from ..problem.capture import background_fit, capture_problem, image_scores
    from ..problem.regularisation import build_weight, problem_arguments, settle_weight
    from ..solvers.weight_search import SEARCH_WALL_GUARD, WeightSearch
    from .output import rule_fields
    from .solve import reference_of, solve_verdict

    t0 = time.perf_counter()
    i_max = [None]

    def build(**kw):
        return capture_problem(system, ch, i_max=i_max[0], **kw)

    searches = []

    def search(kind):
        searches.append(WeightSearch(kind, time_limit=args.time_limit or SEARCH_WALL_GUARD))
        return searches[-1]

    base = build(**problem_arguments(reg, build_weight(reg, weight, args.weight_grid), lam=lam))
    p = settle_weight(base, reg, weight, args.weight_grid, search=search)
    t_rule = time.perf_counter() - t0
    limit = args.time_limit or reference_time_limit(p.m, p.n)
    # start where the rule's search ended, with its shared factors (as polnlos solve does)
    extra = searches[-1].start_of(p, args.backend) if searches else {}
    opts = backends.SolverOptions(tol=1e-8, max_iter=args.max_iter, time_limit=limit,
                                  extra=extra)
    raises = 0
    while True:
        t1 = time.perf_counter()
        res = backends.run(p, args.backend, opts)
        t_solve = time.perf_counter() - t1
        finite = bool(np.all(np.isfinite(res.x)))
        at_upper = image_scores(res.x, p.x_true, p.I_max)["at_upper"] if finite else 0
        if not at_upper or raises >= MAX_RAISES:
            break
        raises += 1
        i_max[0] = 4.0 * p.I_max
        say(f"    {at_upper} pixel(s) at I_max: raised to {i_max[0]:.4g}, solving again")
        rule_meta = {k: p.meta[k] for k in ("regulariser", "weight_rule", "weight_relative",
                                            "weight_rule_seconds", "weight_rule_curve")
                     if k in p.meta}
        p = build(**problem_arguments(reg, float(p.meta["weight_relative"]), lam=lam))
        p.meta.update(rule_meta)
        if args.backend in ("admm", "pdhg"):  # the last answer lies inside the larger box
            opts = dataclasses.replace(opts, extra={"x0": res.x})
    reference = None
    if args.reference and finite:
        reference = reference_of(p, res, args.backend, args.tier,
                                 time_limit=args.reference_time_limit)
    verdict = solve_verdict(p, res, args.tier, reference=reference)
    truth = system.capture.truth_unknowns(ch)
    scores = image_scores(res.x, truth, p.I_max) if finite else {}
    return {"channel": p.meta["channel"], "regulariser": reg, **rule_fields(p),
            "backend": args.backend, "status": res.status, "iterations": res.iterations,
            "verified": verdict["verified"], "verdict": verdict["result"],
            "verdict_reason": verdict["reason"], "relative_gap": verdict["relative_gap"],
            "certified_gap": verdict["certified_gap"], "max_violation": verdict["max_violation"],
            "reference_status": None if reference is None else reference["status"],
            "I_max": p.I_max, "I_max_raises": raises, **scores,
            "background": background_fit(system, ch, res.x) if finite else None,
            "model_mismatch": p.meta["model_mismatch"], "noise_sigma": p.meta["noise_sigma"],
            "camera_noise_sigma": p.meta["camera_noise_sigma"],
            "seconds": {"rule": t_rule, "solve": t_solve,
                        "reference": None if reference is None else reference["seconds"]},
            "x": res.x, "problem": p}


def cmd_periscopy(args) -> int:
    from forward.periscopy import CaptureModel, read_capture

    if args.out is not None:
        writable_dir("--out", args.out)
    regs = [args.regulariser] if args.regulariser else list(REGULARISERS)
    if any(r not in REGULARISERS for r in regs):
        raise CLIError(f"--regulariser {args.regulariser}: one colour channel has one unknown "
                       f"per block; choose tv or tikhonov")
    channels = _channels(args.channels)
    say = partial(print, file=sys.stderr if args.json else sys.stdout, flush=True)
    t0 = time.perf_counter()
    model = CaptureModel(occluder=args.occluder_model, layout=args.layout,
                         view_exponents=tuple(args.view_exponents), samples=args.block_samples,
                         background=args.background)
    cap = read_capture(args.capture, model)
    summary = {"capture": cap.provenance, "start_model": model.label()}
    ll, summary["occluder"] = _occluder(args, cap, model, say)
    if args.select:
        from forward.select import select_capture_model

        say(f"model selection (BIC, no ground truth) at the occluder {np.round(ll, 4).tolist()}")
        sel = select_capture_model(cap, model, ll=ll, log=say)
        summary["selection"] = sel.as_dict()
        if sel.model != model:
            model = sel.model
            if args.occluder == "estimate":
                ll, summary["occluder"] = _occluder(args, cap, model, say)
    say(f"model: {model.label()}")
    summary["model"] = model.label()
    summary["model_fields"] = dataclasses.asdict(model)
    from ..problem.capture import capture_system

    system = capture_system(cap, model, ll)
    summary["system_seconds"] = system.seconds
    results, images, posts = [], {}, {}
    for reg in regs:
        args.regulariser = reg
        _, weight, lam = regulariser_of_args(args, "periscopy")
        images[reg] = np.zeros(cap.truth.shape)
        for ch in channels:
            r = _solve_channel(args, system, ch, reg, weight, lam, say)
            images[reg][:, :, ch] = r.pop("x").reshape(cap.truth.shape[:2])
            problem = r.pop("problem")
            if args.uq and reg == regs[0]:
                posts[ch] = _posterior(args, problem, cap, ch, say)
            results.append(r)
            say(f"  {reg} {r['channel']}: weight {r['weight']:.3g} ({r['weight_rule']}), "
                f"{r['status']}, {r['verdict']}; correlation {r.get('correlation', np.nan):.3f}, "
                f"error after the best scale {r.get('error_after_scale', np.nan):.3f}")
    summary["results"] = results
    if args.uq:
        from ..reconstruct.periscopy_uq import posterior_fields

        summary["posterior"] = [{"channel": r["channel"], "regulariser": regs[0],
                                 "weight": r["weight"], **posterior_fields(posts[ch])}
                                for r, ch in zip(results, channels)]
    summary["seconds"] = time.perf_counter() - t0
    summary["verified"] = all(r["verified"] for r in results)
    if args.out is not None:
        summary["files"] = _write(Path(args.out), cap, system, images, regs, channels, summary,
                                  posts)
    if args.json:
        print_json(summary)
    else:
        for r in results:
            print(f"{r['regulariser']:9s} {r['channel']}: {r['verdict_reason']}")
        if args.out is not None:
            print(f"wrote {', '.join(summary['files'])}")
    converged = all(p["converged"] for p in posts.values())
    return 0 if summary["verified"] and converged else 1


def _posterior(args, problem, cap, ch, say) -> dict:
    """``--uq``: the posterior of channel ``ch``'s solved ``problem`` (module
    :mod:`polnlos_opt.reconstruct.periscopy_uq`), one line said."""
    from ..reconstruct.periscopy_uq import channel_posterior

    post = channel_posterior(problem, cap.truth_unknowns(ch), sampler=args.uq_sampler,
                             time_limit=args.uq_time_limit, seed=ch)
    cov = post["coverage"] or {}
    say(f"    posterior ({args.uq_sampler}, {post['seconds']:.0f} s): converged "
        f"{post['converged']} (R-hat {post['rhat_max']:.4f}, bulk ESS "
        f"{post['ess_bulk_min']:.0f}, tail ESS {post['ess_tail_min']:.0f}); truth inside "
        f"90%: " + ", ".join(f"{v['coverage']:.3f} ({k} scale)" for k, v in cov.items()))
    return post


def _write(out: Path, cap, system, images, regs, channels, summary, posts) -> list[str]:
    """The arrays, the figure, the scene and the summary (each written atomically)."""
    from forward.scene_toml import write_scene_toml

    from ..reconstruct.periscopy import plot_capture

    files = []
    for i, reg in enumerate(regs):
        for name in ([f"reconstruction_{reg}.npy"] + (["reconstruction.npy"] if i == 0 else [])):
            files.append(str(save_arrays(out / name, images[reg])))
    plot_capture(out / "reconstruction.png", cap.truth, images, channels,
                 title=f"{summary['model']}")
    files.append(str(out / "reconstruction.png"))
    if posts:
        from ..reconstruct.periscopy_uq import plot_posteriors

        arrays = {k: np.full(cap.truth.shape, np.nan) for k in ("mean", "std", "lower", "upper")}
        for ch, post in posts.items():
            for k, a in arrays.items():
                a[:, :, ch] = np.asarray(post[k]).reshape(cap.truth.shape[:2])
        save_arrays(out / "posterior.npz", arrays)
        plot_posteriors(out / "posterior.png", cap.truth, posts)
        files += [str(out / "posterior.npz"), str(out / "posterior.png")]
    files.append(str(write_scene_toml(system.scene, out / "scene.toml")))
    files.append(str(out / "summary.json"))
    atomic_write(out / "summary.json", dumps({**summary, "files": files}, indent=1))
    return files
