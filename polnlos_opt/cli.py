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
from forward.report import format_report, structure_report
from forward.select import select_model


class CLIError(Exception):
    """A user-facing error: printed as one line, exit status 2."""


def _scene(args):
    scene = forward.load_scene(args.scene)
    if getattr(args, "black_level", None) is not None:
        scene = scene.with_changes(monitor={"black_level": args.black_level})
    return scene


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _print_json(obj) -> None:
    print(json.dumps(obj, default=_json_default, allow_nan=True))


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


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="polnlos", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("scenes", help="list built-in scenes")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_scenes)

    s = sub.add_parser("ltm", help="build a scene's LTM and print its structure report")
    s.add_argument("--scene", default="thesis", help="built-in scene name or TOML file")
    s.add_argument("--model", choices=forward.MODELS, default=None,
                   help="model (default: the smallest adequate one for the scene)")
    s.add_argument("--black-level", type=float, default=None)
    s.add_argument("--image", default="smiley")
    s.add_argument("--frames", choices=("exact", "thesis"), default="exact")
    s.add_argument("--zero-tol", type=float, default=1e-12)
    s.add_argument("--float32", action="store_true")
    s.add_argument("--no-spectrum", action="store_true")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_ltm)
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (forward.SceneError, ValueError, CLIError, FileNotFoundError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
