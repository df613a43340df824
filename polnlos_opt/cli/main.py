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
import os
import sys
from pathlib import Path

import numpy as np

import forward

from .. import __version__
from .common import (NONNEG, CLIError, Parser, add_output_arg, command, grid_sizes, output_of,
                     writable_file)
from .jsonio import library_output_to_stderr, print_json
from .output import print_rule, rule_fields, write_rule
from .problem_args import add_problem_args, add_scene_args, problem_of_args, spec_of_args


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

    spec = spec_of_args(args, "ltm")
    scene = spec.resolved_scene
    choice = select_model(scene, spec.model)
    ltm = forward.build_ltm(scene, choice.model, frames=spec.frames,
                            dtype=np.float32 if args.float32 else np.float64)
    mo = scene.monitor
    image = make_image(spec.image, mo.rows, mo.cols, black_level=mo.black_level)
    rep = structure_report(ltm, forward.true_unknowns(scene, image, choice.model),
                           zero_tol=args.zero_tol, spectrum=not args.no_spectrum)
    rep["model_choice"] = choice.as_dict()
    if args.rank_vs_grid:
        from forward.report import format_rank_against_grid, rank_against_grid

        rep["rank_against_grid"] = rank_against_grid(scene, choice.model, args.rank_vs_grid,
                                                     frames=spec.frames)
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
              f"image {spec.image}")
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


def cmd_export_problem(args) -> int:
    from ..problem.io import save_problem

    writable_file("--output", output_of(args))
    if Path(args.output).suffix.lower() not in (".npz", ".mat"):
        raise CLIError(f"--output {args.output}: the problem file must end in .npz or .mat")
    p = problem_of_args(args, "export-problem")
    path = save_problem(p, args.output)
    info = {"out": str(path), "m": p.m, "n": p.n, "n_components": p.n_components, "lam": p.lam,
            "tv_weight": p.tv_weight, "constraints": p.constraints, "model": p.meta.get("model"),
            "data": p.meta.get("data"), "model_mismatch": p.meta.get("model_mismatch"),
            **rule_fields(p)}
    if info["rule"] is not None:
        rule_dir = Path(args.output).with_name(Path(args.output).stem + "_weight_rule")
        info["rule_files"] = write_rule(rule_dir, rule_fields(p))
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


LTM_EPILOG = """example:
  polnlos ltm --scene thesis --model linear --json
  polnlos ltm --scene glossy-close --no-spectrum
  polnlos ltm --scene glossy-close --no-spectrum --rank-vs-grid 16,32,64"""


EXPORT_EPILOG = """examples:
  polnlos export-problem --scene thesis --model linear --output P.npz
  polnlos export-problem --scene tiny --noise 0.01 --output P.mat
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

    s = command(sub, "scenes",
                "list the built-in scenes",
                "List the built-in scenes (forward/scenes/*.toml) with their descriptions.",
                "example:\n  polnlos scenes --json",
                cmd_scenes, json_help="a JSON list of {name, description}")

    s = command(sub, "ltm",
                "build a scene's LTM and print its structure report",
                "Build a scene's light-transport matrix and print its structure and conditioning "
                "report.",
                LTM_EPILOG,
                cmd_ltm)
    add_scene_args(s, "ltm")
    s.add_argument("--zero-tol", type=NONNEG, default=1e-12,
                   help="entries with |a| <= zero_tol * max|A| count as zero (sparsity), >= 0")
    s.add_argument("--float32", action="store_true", help="build the LTM in float32")
    s.add_argument("--no-spectrum", action="store_true",
                   help="skip the singular values (faster on large scenes)")
    s.add_argument("--rank-vs-grid", type=grid_sizes(512), default=None, metavar="N1,N2,...",
                   help="also the effective rank of the scene at monitor grids N x N (same "
                        "screen, wall patches scaled alike) from compressed LTMs, never dense: "
                        "how many pixels the scene can resolve (a 64 takes about a minute, "
                        "128 about five)")

    s = command(sub, "export-problem",
                "write a scene's reconstruction problem to a file (.npz or .mat)",
                "Build a scene's reconstruction problem (honest simulated data, see README) and "
                "write it as a problem file for any tool.",
                EXPORT_EPILOG,
                cmd_export_problem)
    add_problem_args(s, "export-problem")
    s.add_argument("--problem", default=None, metavar="FILE",
                   help="re-export an existing problem file (.npz/.mat) instead of building "
                        "one from --scene (e.g. .mat to .npz)")
    add_output_arg(s, "problem file to write: P.npz or P.mat")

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
