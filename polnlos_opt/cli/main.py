"""Command-line interface ``polnlos`` (machine-readable with ``--json``).

Every command turns bad input into one ``error: ...`` line on stderr and exit status 2,
never a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

import forward
from forward.models import FRAMES, MODELS

from .jsonio import json_default


class CLIError(Exception):
    """A user-facing error: printed as one line, exit status 2."""


def _scene(args):
    scene = forward.load_scene(args.scene)
    if getattr(args, "black_level", None) is not None:
        scene = scene.with_changes(monitor={"black_level": args.black_level})
    return scene


def _print_json(obj) -> None:
    print(json.dumps(obj, default=json_default, allow_nan=True))


def cmd_scenes(args) -> int:
    names = forward.builtin_scenes()
    if args.json:
        _print_json([{"name": n, "description": forward.load_scene(n).description} for n in names])
    else:
        for n in names:
            print(f"{n:10s} {forward.load_scene(n).description}")
    return 0


def cmd_ltm(args) -> int:
    from forward.images import make_image
    from forward.report import format_report, structure_report
    from forward.select import select_model

    scene = _scene(args)
    choice = select_model(scene, args.model)
    ltm = forward.build_ltm(scene, choice.model, frames=args.frames,
                            dtype=np.float32 if args.float32 else np.float64)
    mo = scene.monitor
    image = make_image(args.image, mo.rows, mo.cols, black_level=mo.black_level)
    rep = structure_report(ltm, forward.true_unknowns(scene, image, choice.model),
                           zero_tol=args.zero_tol, spectrum=not args.no_spectrum)
    rep["model_choice"] = choice.as_dict()
    rep["scene"] = scene.name
    rep["scene_hash"] = scene.content_hash()
    rep["black_level"] = mo.black_level
    if args.json:
        rep.pop("singular_values", None)
        _print_json(rep)
    else:
        print(f"scene {scene.name} ({scene.content_hash()}), black level {mo.black_level:g}, "
              f"image {args.image}")
        for r in choice.reasons:
            print(f"  model: {r}")
        for w in choice.warnings:
            print(f"  warning: {w}")
        print(format_report(rep))
    return 0


def _problem_from_args(args):
    from ..problem.io import load_problem
    from ..problem.assemble import make_problem

    if getattr(args, "problem", None):
        return load_problem(args.problem)
    return make_problem(_scene(args), args.model, image=args.image, noise=args.noise,
                        camera_noise=args.camera_noise, seed=args.seed, lam=args.lam,
                        constraints=args.constraints, tikhonov=args.tikhonov, frames=args.frames,
                        data=args.data, subdivide=args.subdivide)


def cmd_export_problem(args) -> int:
    from ..problem.io import save_problem

    p = _problem_from_args(args)
    path = save_problem(p, args.out)
    info = {"out": str(path), "m": p.m, "n": p.n, "n_components": p.n_components, "lam": p.lam,
            "constraints": p.constraints, "model": p.meta.get("model")}
    if args.json:
        _print_json(info)
    else:
        print(f"wrote {path}: A {p.m} x {p.n}, {p.n_components} component(s) per pixel, "
              f"lam {p.lam:.4g}, constraints {p.constraints}")
    return 0


def _write_solution(out_dir, p, res) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from pathlib import Path

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / "x.npy.tmp"
    with open(tmp, "wb") as f:
        np.save(f, res.x)
    tmp.replace(out / "x.npy")
    shape = p.image_shape or (p.n_pixels, 1)
    panels = [("reconstruction (s0)", res.x[0::p.n_components].reshape(shape))]
    if p.x_true is not None:
        panels.insert(0, ("truth (s0)", p.x_true[0::p.n_components].reshape(shape)))
    fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 3.2), squeeze=False)
    for ax, (title, img) in zip(axes[0], panels):
        ax.imshow(np.nan_to_num(img), cmap="gray", vmin=0, vmax=p.I_max)
        ax.set_title(title)
        ax.axis("off")
    fig.suptitle(f"{res.backend}: {res.status}")
    fig.tight_layout()
    fig.savefig(out / "reconstruction.png.tmp.png", dpi=100)
    plt.close(fig)
    (out / "reconstruction.png.tmp.png").replace(out / "reconstruction.png")


def cmd_solve(args) -> int:
    from .. import backends as solvers

    p = _problem_from_args(args)
    opts = solvers.SolverOptions(tol=args.tol, max_iter=args.max_iter, time_limit=args.time_limit)
    ref = None
    if args.reference and args.backend != "clarabel":
        ref = solvers.run(p, "clarabel", solvers.SolverOptions(time_limit=args.time_limit))
    res = solvers.run(p, args.backend, opts)
    if res.status == "optimal" and args.backend == "clarabel":
        f_ref = res.objective
    else:
        f_ref = ref.objective if ref is not None and ref.status == "optimal" else None
    finite = np.all(np.isfinite(res.x))
    ev = p.evaluate(res.x, f_ref) if finite else {}
    out = {"backend": args.backend, "status": res.status, "objective": res.objective,
           "relative_gap": ev.get("relative_gap"), "max_violation": ev.get("max_violation"),
           "optimality": ev.get("optimality"), "relative_error": ev.get("relative_error"),
           "psnr": ev.get("psnr"), "iterations": res.iterations,
           "build_seconds": res.build_seconds, "solve_seconds": res.solve_seconds,
           "message": res.message, "model": p.meta.get("model"), "n_unknowns": p.n,
           "constraints": p.constraints, "reference_status": ref.status if ref else None}
    if args.out and finite:
        _write_solution(args.out, p, res)
        out["out"] = args.out
    if args.json:
        _print_json(out)
    else:
        for k, v in out.items():
            print(f"{k:16s} {v}")
    return 0 if res.status in ("optimal", "max_iter", "time_limit") else 1


def _add_problem_args(s) -> None:
    s.add_argument("--scene", default="thesis", help="built-in scene name or TOML file")
    s.add_argument("--problem", default=None, help="solve a problem file (.npz/.mat) instead")
    s.add_argument("--model", choices=MODELS, default=None,
                   help="model (default: the smallest adequate one for the scene)")
    s.add_argument("--image", default="smiley")
    s.add_argument("--black-level", type=float, default=None)
    s.add_argument("--noise", type=float, default=0.0,
                   help="extra Gaussian noise, std as a fraction of max s0 of y (default 0)")
    s.add_argument("--camera-noise", action=argparse.BooleanOptionalAction, default=True,
                   help="simulate the scene's camera: polariser images, shot and read noise, "
                        "quantisation (default on)")
    s.add_argument("--data", choices=("physics", "model"), default="physics",
                   help="physics: y from the full Mueller model on a finer grid (default); "
                        "model: y = A x_true with the inverting LTM (the inverse crime, for "
                        "comparison only)")
    s.add_argument("--subdivide", type=int, default=2,
                   help="physics data: monitor pixels and wall patches split N x N (default 2)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--lam", type=float, default=1e-4, help="Tikhonov weight relative to ||A||_2^2")
    s.add_argument("--tikhonov", choices=("s0", "identity"), default="s0")
    s.add_argument("--constraints", choices=FRAMES, default="exact")
    s.add_argument("--frames", choices=FRAMES, default="exact")
    s.add_argument("--json", action="store_true")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="polnlos", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("scenes", help="list built-in scenes")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_scenes)

    s = sub.add_parser("ltm", help="build a scene's LTM and print its structure report")
    s.add_argument("--scene", default="thesis", help="built-in scene name or TOML file")
    s.add_argument("--model", choices=MODELS, default=None,
                   help="model (default: the smallest adequate one for the scene)")
    s.add_argument("--black-level", type=float, default=None)
    s.add_argument("--image", default="smiley")
    s.add_argument("--frames", choices=FRAMES, default="exact")
    s.add_argument("--zero-tol", type=float, default=1e-12)
    s.add_argument("--float32", action="store_true")
    s.add_argument("--no-spectrum", action="store_true")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_ltm)

    s = sub.add_parser("export-problem", help="write a problem file (.npz or .mat)")
    _add_problem_args(s)
    s.add_argument("--out", required=True, help="P.npz or P.mat")
    s.set_defaults(func=cmd_export_problem)

    s = sub.add_parser("solve", help="solve a scene's problem (or a problem file) with a backend")
    _add_problem_args(s)
    s.add_argument("--backend", default="clarabel")
    s.add_argument("--tol", type=float, default=1e-8)
    s.add_argument("--max-iter", type=int, default=20000)
    s.add_argument("--time-limit", type=float, default=120.0)
    s.add_argument("--no-reference", dest="reference", action="store_false",
                   help="skip the Clarabel reference (no relative_gap)")
    s.add_argument("--out", default=None, help="write x.npy and reconstruction.png here")
    s.set_defaults(func=cmd_solve)
    _add_plugin_parsers(sub)
    return p


def _add_plugin_parsers(sub) -> None:
    """Commands of the harness layers: bench, report, uq, calibrate, reconstruct."""
    from . import bench, reconstruct, uq

    for m in (bench, uq, reconstruct):
        m.add_parsers(sub)


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, CLIError, OSError) as e:  # SceneError and ProblemError are ValueErrors
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted (rerunning a bench command resumes it)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
