"""Command-line interface ``polnlos`` (machine-readable with ``--json``).

Every command turns bad input into one ``error: ...`` line on stderr and exit status 2,
never a traceback: a malformed flag (:class:`Parser`, the checked types :func:`number` and
:func:`writable_dir`) as well as a malformed file (a ValueError subclass raised by the layers
below). With ``--json`` stdout carries exactly one line of standard JSON (no NaN: null, with
the record's status saying why); anything a library prints goes to stderr
(:mod:`.jsonio`).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

import numpy as np

import forward
from forward.images import IMAGE_NAMES
from forward.models import FRAMES, MODELS

from .. import __version__
from .jsonio import library_output_to_stderr, print_json
from .regularise import (add_regulariser_args, compression_summary, print_rule,  # noqa: F401
                         problem_and_rule, resolve_weight, rule_fields, weight_grid_type,
                         weight_type, write_rule)


class CLIError(Exception):
    """A user-facing error: printed as one line, exit status 2."""


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Help with every option's default (unless its text already says it, or it has none)
    and epilogs (examples) kept as written."""

    def _get_help_string(self, action):
        text = action.help or ""
        if ("default" in text or action.default is None or action.default is False
                or action.default == argparse.SUPPRESS or not action.option_strings):
            return text
        return text + " (default: %(default)s)"


class Parser(argparse.ArgumentParser):
    """An argparse parser whose usage errors are one ``error: ...`` line naming the flag,
    exit status 2 (argparse's own form prints the whole usage first)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message):
        self.exit(2, f"error: {message} (see: {self.prog} --help)\n")


def number(kind=float, *, min=None, max=None, min_open=False, max_open=False, unit=""):
    """An argparse type: a finite ``kind`` (float or int) in [min, max] (``min_open``: > min,
    ``max_open``: < max); the error names the accepted range (argparse adds the flag)."""
    lo = "" if min is None else (f"> {min:g}" if min_open else f">= {min:g}")
    hi = "" if max is None else (f"< {max:g}" if max_open else f"<= {max:g}")
    if max == 2**63 - 1:
        hi = "< 2**63"
    want = " and ".join(x for x in (lo, hi) if x)
    what = "an integer" if kind is int else "a finite number"
    msg = f"must be {what}{' ' + want if want else ''}{' (' + unit + ')' if unit else ''}"

    def parse(text: str):
        try:
            v = int(text) if kind is int else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{msg}, got {text!r}") from None
        bad = (not math.isfinite(v) or (min is not None and (v <= min if min_open else v < min))
               or (max is not None and (v >= max if max_open else v > max)))
        if bad:
            raise argparse.ArgumentTypeError(f"{msg}, got {text!r}")
        return v

    parse.__name__ = kind.__name__  # argparse names the type in its messages
    return parse


def writable_dir(flag: str, path) -> Path:
    """``path`` as a folder that exists (created here) and can be written; CLIError naming
    ``flag`` otherwise. Called before any work, so a bad ``--out`` fails in the first second."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise CLIError(f"{flag} {out}: exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CLIError(f"{flag} {out}: cannot create the folder ({e.strerror or e})") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise CLIError(f"{flag} {out}: the folder is not writable")
    return out


def writable_file(flag: str, path) -> Path:
    """``path`` as a file whose folder exists (created here) and can be written; CLIError
    naming ``flag`` otherwise (a folder given for a file, an unwritable parent)."""
    out = Path(path)
    if out.is_dir():
        raise CLIError(f"{flag} {out}: is a folder, expected a file name")
    writable_dir(flag, out.parent if str(out.parent) else ".")
    if out.exists() and not os.access(out, os.W_OK):
        raise CLIError(f"{flag} {out}: the file exists and is not writable")
    return out


#: checked argument types shared by the commands (each error names the flag)
SEED = number(int, min=0, max=2**63 - 1)
NONNEG = number(float, min=0)
POSITIVE = number(float, min=0, min_open=True)
SECONDS = number(float, min=0, min_open=True, max=1e7, unit="s")
FRACTION = number(float, min=0, max=1)
BLACK_LEVEL = number(float, min=0, max=1, max_open=True)
COUNT = number(int, min=1)


def scene_of_args(args):
    """The scene of --scene, with --black-level and --grid applied."""
    scene = forward.load_scene(args.scene)
    if getattr(args, "black_level", None) is not None:
        scene = scene.with_changes(monitor={"black_level": args.black_level})
    if getattr(args, "grid", None) is not None:
        scene = regrid(scene, args.grid)
    return scene


def regrid(scene, rows: int):
    """``scene`` with ``rows`` monitor rows over the same screen (columns in proportion) and
    its wall patches scaled alike (:func:`forward.report.regridded_scene`)."""
    from forward.report import regridded_scene

    mo = scene.monitor
    cols = rows * mo.cols / mo.rows
    if abs(cols - round(cols)) > 1e-9:
        raise CLIError(f"--grid {rows}: the {mo.rows} x {mo.cols} monitor would get "
                       f"{cols:g} columns; give a multiple of {mo.rows // math.gcd(mo.rows, mo.cols)}")
    return regridded_scene(scene, rows, int(round(cols)))


def add_grid_arg(s) -> None:
    """--grid ROWS: the same scene discretised finer or coarser."""
    s.add_argument("--grid", type=COUNT, default=None, metavar="ROWS",
                   help="split the monitor into ROWS rows of pixels (columns in proportion) "
                        "over the same screen, the wall patches scaled alike; default: the "
                        "scene's own grid (large grids take the compressed operator: "
                        "--operator auto)")


def cmd_scenes(args) -> int:
    names = forward.builtin_scenes()
    if args.json:
        print_json([{"name": n, "description": forward.load_scene(n).description} for n in names])
    else:
        for n in names:
            print(f"{n:10s} {forward.load_scene(n).description}")
    return 0


def cmd_ltm(args) -> int:
    from forward.images import make_image
    from forward.report import format_report, structure_report
    from forward.select import select_model

    scene = scene_of_args(args)
    choice = select_model(scene, args.model)
    ltm = forward.build_ltm(scene, choice.model, frames=args.frames,
                            dtype=np.float32 if args.float32 else np.float64)
    mo = scene.monitor
    image = make_image(args.image, mo.rows, mo.cols, black_level=mo.black_level)
    rep = structure_report(ltm, forward.true_unknowns(scene, image, choice.model),
                           zero_tol=args.zero_tol, spectrum=not args.no_spectrum)
    rep["model_choice"] = choice.as_dict()
    if args.rank_vs_grid:
        from forward.report import format_rank_against_grid, rank_against_grid

        rep["rank_against_grid"] = rank_against_grid(scene, choice.model, args.rank_vs_grid,
                                                     frames=args.frames)
    rep["scene"] = scene.name
    rep["scene_hash"] = scene.content_hash()
    rep["black_level"] = mo.black_level
    from forward.radiometry import max_albedo

    rep["wall_albedo"] = {**max_albedo(scene.wall, scene.convention), "convention": scene.convention}
    if args.json:
        rep.pop("singular_values", None)
        print_json(rep)
    else:
        print(f"scene {scene.name} ({scene.content_hash()}), black level {mo.black_level:g}, "
              f"image {args.image}")
        for r in choice.reasons:
            print(f"  model: {r}")
        for w in choice.warnings:
            print(f"  warning: {w}")
        alb = rep["wall_albedo"]
        print(f"  wall albedo: up to {alb['albedo']:.3g} ({scene.convention} radiometry"
              + (", above 1: the thesis's printed terms" if alb["albedo"] > 1 else "") + ")")
        print(format_report(rep))
        if rep.get("rank_against_grid"):
            print(format_rank_against_grid(rep["rank_against_grid"]))
    return 0


def _problem_from_args(args):
    """The problem of the command's flags (:func:`problem_and_rule`, without the rule)."""
    return problem_and_rule(args)[0]


def cmd_export_problem(args) -> int:
    from ..problem.io import save_problem

    writable_file("--out", args.out)
    if Path(args.out).suffix.lower() not in (".npz", ".mat"):
        raise CLIError(f"--out {args.out}: the problem file must end in .npz or .mat")
    p, outcome = problem_and_rule(args)
    path = save_problem(p, args.out)
    info = {"out": str(path), "m": p.m, "n": p.n, "n_components": p.n_components, "lam": p.lam,
            "tv_weight": p.tv_weight, "constraints": p.constraints, "model": p.meta.get("model"),
            "data": p.meta.get("data"), "model_mismatch": p.meta.get("model_mismatch"),
            **rule_fields(p, outcome)}
    if outcome is not None:
        rule_dir = Path(args.out).with_suffix("")
        rule_dir = rule_dir.parent / (rule_dir.name + "_weight_rule")
        rule_dir.mkdir(parents=True, exist_ok=True)
        info["rule_files"] = write_rule(rule_dir, rule_fields(p, outcome))
    if args.json:
        print_json(info)
    else:
        print_rule(info)
        print(f"wrote {path}: A {p.m} x {p.n}, {p.n_components} component(s) per pixel, "
              f"lam {p.lam:.4g}, constraints {p.constraints}")
        if p.meta.get("model_mismatch") is not None:
            print(f"data: {p.meta.get('data')}; model mismatch ||A x_true - y_clean|| / "
                  f"||y_clean|| = {p.meta['model_mismatch']:.3g}")
    return 0


def _add_scene_args(s, scene: str) -> None:
    """--scene, --model, --image, --black-level, --frames: the scene a problem is built from."""
    s.add_argument("--scene", default=scene, metavar="NAME|FILE.toml",
                   help="built-in scene (polnlos scenes) or a scene TOML file")
    s.add_argument("--model", choices=MODELS, default=None,
                   help="inversion model; default: the smallest adequate one for the scene, "
                        "with the reasons printed")
    s.add_argument("--image", choices=IMAGE_NAMES, default="smiley",
                   help="test image shown on the hidden monitor")
    s.add_argument("--black-level", type=BLACK_LEVEL, default=None, metavar="FRACTION",
                   help="monitor black level as a fraction of I_max, in [0, 1); default: the "
                        "scene's")
    s.add_argument("--frames", choices=FRAMES, default="exact",
                   help="Stokes frame chain of the LTM: exact, or the thesis's shortcut")
    add_grid_arg(s)


def _add_problem_args(s, scene: str = "thesis", noise: float = 0.0) -> None:
    _add_scene_args(s, scene)
    s.add_argument("--noise", type=FRACTION, default=noise, metavar="FRACTION",
                   help="extra Gaussian noise on y: std as a fraction of the peak s0 of y, "
                        "in [0, 1]")
    s.add_argument("--camera-noise", action=argparse.BooleanOptionalAction, default=True,
                   help="simulate the scene's camera: polariser images, shot and read noise, "
                        "quantisation")
    s.add_argument("--data", choices=("physics", "model", "mitsuba"), default="physics",
                   help="physics: y from the full Mueller model on a finer grid; model: "
                        "y = A x_true with the inverting LTM (the inverse crime, for "
                        "comparison only); mitsuba: rendered by Mitsuba 3 (optional extra "
                        "'mitsuba'; monitor.falloff must be 0)")
    s.add_argument("--spp", type=number(int, min=4, max=65536), default=512, metavar="N",
                   help="mitsuba data: samples per wall point (rounded down to 2 x a power of 4), 4 to 65536")
    s.add_argument("--subdivide", type=number(int, min=1, max=8), default=2, metavar="N",
                   help="physics data: monitor pixels and wall patches split N x N, 1 to 8")
    s.add_argument("--ltm-subdivide", type=number(int, min=1, max=4), default=1, metavar="N",
                   help="invert with the LTM integrated over N x N sub-pixels and sub-patches "
                        "(forward/fine_ltm.py; costs N**4 x the LTM's memory while built), 1 "
                        "to 4; keep it below --subdivide, or the model is the data's own")
    s.add_argument("--seed", type=SEED, default=0, help="seed of the camera and Gaussian noise, >= 0")
    s.add_argument("--operator", choices=("dense", "compressed", "auto"), default="auto",
                   help="the inversion LTM: dense, compressed (A ~ U_k S_k V_k^T by a randomised "
                        "range finder, never stored: forward/compress.py), or auto (compressed "
                        "above 1.5e8 LTM entries, about a 45 x 45 glossy-close monitor)")
    s.add_argument("--rank", type=number(int, min=1, max=100000), default=None,
                   help="compressed: the rank k; default from --rank-tol")
    s.add_argument("--rank-tol", type=number(float, min=1e-7, max=0.5), default=None,
                   help="compressed: keep singular values above this fraction of sigma_1; "
                        "default 4.1e-5, where the compressed answer's full objective is "
                        "measured within 1e-7 of the full optimum")
    s.add_argument("--sketch-size", type=number(int, min=2, max=100000), default=None,
                   help="compressed: range-sketch columns l > k (default auto: 2000, and a "
                        "second pass of 1.65 x the extrapolated rank when 2000 < 1.5 k)")
    s.add_argument("--lam", type=number(float, min=0, max=1e6), default=None,
                   help="Tikhonov weight relative to ||A||_2^2 (stored: lam * ||A||_2^2), 0 to "
                        "1e6 (beyond, the regulariser alone decides and the scaling overflows); "
                        "with a Tikhonov --regulariser the same as --weight; beside TV the small "
                        "Tikhonov term (default 1e-7)")
    s.add_argument("--tikhonov", choices=("s0", "identity"), default="s0",
                   help="Tikhonov operator: s0 only, or every component")
    add_regulariser_args(s)
    s.add_argument("--constraints", choices=FRAMES, default="exact",
                   help="exact Stokes cone, or the thesis's clipped form")
    s.add_argument("--json", action="store_true", help="one line of JSON on stdout")


LTM_EPILOG = """example:
  polnlos ltm --scene thesis --model linear --json
  polnlos ltm --scene glossy-close --no-spectrum
  polnlos ltm --scene glossy-close --no-spectrum --rank-vs-grid 16,32,64"""


def GRID_LIST(text: str) -> list[int]:
    """A comma-separated list of monitor grid sizes N (2 to 512)."""
    try:
        grids = [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not grids or any(g < 2 or g > 512 for g in grids):
        raise argparse.ArgumentTypeError(f"grid sizes must be integers in [2, 512], got {text!r}")
    return grids

EXPORT_EPILOG = """examples:
  polnlos export-problem --scene thesis --model linear --out P.npz
  polnlos export-problem --scene tiny --noise 0.01 --out P.mat
The file's schema: polnlos_opt/problem/io.py (version 2)."""

def build_parser() -> argparse.ArgumentParser:
    """The ``polnlos`` parser with every command (no solver library is imported)."""
    p = Parser(prog="polnlos",
               description="Polarised non-line-of-sight imaging: scenes, light-transport "
                           "matrices, reconstruction problems, solver backends, benchmarks.",
               epilog="Run 'polnlos COMMAND --help' for a command's options and examples. "
                      "Bad input: one 'error:' line, exit status 2.")
    p.add_argument("--version", action="version", version=f"polnlos {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND",
                           parser_class=Parser)

    s = sub.add_parser("scenes", help="list the built-in scenes",
                       description="List the built-in scenes (forward/scenes/*.toml) with their "
                                   "descriptions.",
                       epilog="example:\n  polnlos scenes --json")
    s.add_argument("--json", action="store_true", help="a JSON list of {name, description}")
    s.set_defaults(func=cmd_scenes, json_stdout=True)

    s = sub.add_parser("ltm", help="build a scene's LTM and print its structure report",
                       description="Build a scene's light-transport matrix and print its "
                                   "structure and conditioning report.",
                       epilog=LTM_EPILOG)
    _add_scene_args(s, "thesis")
    s.add_argument("--zero-tol", type=NONNEG, default=1e-12,
                   help="entries with |a| <= zero_tol * max|A| count as zero (sparsity), >= 0")
    s.add_argument("--float32", action="store_true", help="build the LTM in float32")
    s.add_argument("--no-spectrum", action="store_true",
                   help="skip the singular values (faster on large scenes)")
    s.add_argument("--rank-vs-grid", type=GRID_LIST, default=None, metavar="N1,N2,...",
                   help="also the effective rank of the scene at monitor grids N x N (same "
                        "screen, wall patches scaled alike) from compressed LTMs, never dense: "
                        "how many pixels the scene can resolve (a 64 takes about a minute, "
                        "128 about five)")
    s.add_argument("--json", action="store_true", help="one line of JSON on stdout")
    s.set_defaults(func=cmd_ltm, json_stdout=True)

    s = sub.add_parser("export-problem", help="write a scene's reconstruction problem to a file "
                                              "(.npz or .mat)",
                       description="Build a scene's reconstruction problem (honest simulated "
                                   "data, see README) and write it as a problem file for any "
                                   "tool.",
                       epilog=EXPORT_EPILOG)
    _add_problem_args(s)
    s.add_argument("--problem", default=None, metavar="FILE",
                   help="re-export an existing problem file (.npz/.mat) instead of building "
                        "one from --scene (e.g. .mat to .npz)")
    s.add_argument("--out", required=True, metavar="FILE",
                   help="problem file to write: P.npz or P.mat")
    s.set_defaults(func=cmd_export_problem, json_stdout=True)

    from .solve import add_parser as add_solve_parser

    add_solve_parser(sub)
    _add_plugin_parsers(sub)
    return p


def _add_plugin_parsers(sub) -> None:
    """Commands of the harness layers: bench, report, uq, calibrate, reconstruct,
    synth-capture, periscopy."""
    from . import bench, capture, periscopy, reconstruct, uq

    for m in (bench, uq, reconstruct, capture, periscopy):
        m.add_parsers(sub)


def main(argv=None) -> int:
    """Run ``polnlos`` with ``argv`` (default sys.argv[1:]); returns the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help, --version (0) or a usage error (2, already printed)
        return e.code if isinstance(e.code, int) else 2
    try:
        if getattr(args, "json", False) and getattr(args, "json_stdout", False):
            with library_output_to_stderr():
                return args.func(args)
        return args.func(args)
    except BrokenPipeError:  # stdout closed early (polnlos ... | head): not an error
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    except (ValueError, CLIError, OSError) as e:  # SceneError and ProblemError are ValueErrors
        print(f"error: {e}", file=sys.stderr)
        return 2
    except MemoryError:
        print("error: out of memory (try a smaller scene, or --subdivide 1)", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted (rerunning a bench command resumes it)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
