"""CLI commands ``calibrate`` and ``reconstruct`` (registered by :func:`add_parsers`).

``polnlos calibrate`` fits intrinsics, distortion and the wall pose from ChArUco photographs
and writes a calibration JSON file; ``polnlos reconstruct`` runs
:func:`polnlos_opt.reconstruct.reconstruct` on four polariser photographs of the wall. The
radiometric scale comes from ``--scale``, ``--white-images`` or the calibration file.
``reconstruct`` exits 0 when the answer is verified independently at ``--tier`` (its own
certified gap and violation: :func:`polnlos_opt.problem.check.answer_verdict`), 1 otherwise
(the report is still written); the solver's own claim never decides. Flags are checked when parsed and ``--out`` before any work (one ``error:`` line
naming the flag, exit 2); a bad file is a ValueError subclass naming it, which
:func:`polnlos_opt.cli.main.main` prints the same way. With ``--json`` stdout carries one
line of strict JSON (:func:`polnlos_opt.cli.jsonio.print_json`).
"""

from __future__ import annotations

import sys
from pathlib import Path

from ..backends import BACKENDS
from .common import (COUNT, POSITIVE, SECONDS, CLIError, add_output_arg, add_tier_arg, command,
                     number, output_of, writable_dir, writable_file)
from .jsonio import print_json
from .output import print_rule, write_rule
from .problem_args import add_regulariser_args, add_scene_args, regulariser_of_args
#: a fraction in [0, 1) (1 would accept a capture with every patch masked)
OPEN_FRACTION = number(float, min=0, max=1, max_open=True)
#: a fraction in (0, 1] (0 would accept a patch without a valid sample)
NONZERO_FRACTION = number(float, min=0, max=1, min_open=True)
#: squares along one side of a ChArUco board
SQUARES = number(int, min=2, max=1000)

CALIBRATE_EPILOG = """examples:
  polnlos calibrate --views calibration/view_*.png --wall-image calibration/wall.png \\
      --board-origin 0.2 -0.1 --output calibration.json
  polnlos synth-capture --out capture-tiny   # photographs to try, with the exact command

The board is described by --squares, --square-length, --marker-length, --dictionary and
--legacy-pattern; --board-origin and --board-rotation place it on the wall (wall frame: metres,
z = 0, normal +z). Views in which the board is not found are skipped and listed."""

RECONSTRUCT_EPILOG = """examples:
  polnlos reconstruct --scene scene.toml --calibration calibration.json \\
      --images capture/pol_0.png capture/pol_45.png capture/pol_90.png capture/pol_135.png \\
      --dark capture/pol_dark.png --white-images white/white_*.png --out reconstruction/
  polnlos reconstruct ... --backend admm --lam 1e-6 --truth truth.npy --json

Output (--out): x.npy, reconstruction.png, patches.npz, report.json and report.md.
exit status: 0 the answer is verified independently at --tier (its own certified gap and
max violation within the tier); 1 it is not, whatever the solver claims (the report is still
written); 2 bad input."""


def cmd_calibrate(args) -> int:
    out = writable_file("--output", output_of(args))
    if not args.marker_length < args.square_length:
        raise CLIError(f"--marker-length {args.marker_length:g}: must be smaller than "
                       f"--square-length {args.square_length:g} (m)")
    import cv2

    from forward.camera.calibration import BoardSpec, calibrate

    if not args.dictionary.startswith("DICT_") or not hasattr(cv2.aruco, args.dictionary):
        names = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_"))
        raise CLIError(f"--dictionary {args.dictionary!r}: not a predefined ArUco dictionary; "
                       f"one of {', '.join(names)}")
    board = BoardSpec(squares_x=args.squares[0], squares_y=args.squares[1],
                      square_length=args.square_length, marker_length=args.marker_length,
                      dictionary=args.dictionary, legacy_pattern=args.legacy_pattern)
    cal = calibrate(args.views, args.wall_image, board, board_origin=tuple(args.board_origin),
                    board_rotation_deg=args.board_rotation, fix_k3=not args.fit_k3,
                    radiometric_scale=args.scale)
    cal.save(out)
    summary = {"out": str(out), "intrinsics_rms_px": cal.rms_intrinsics,
               "wall_pose_rms_px": cal.rms_wall_pose, "n_views": cal.n_views,
               "rejected_views": cal.notes.get("rejected_views", []),
               "camera_position_m": cal.camera_position.tolist(),
               "intrinsics": list(cal.intrinsics), "dist_coeffs": cal.dist_coeffs.tolist()}
    if args.json:
        print_json(summary)
    else:
        print(f"calibration written to {out}: reprojection RMS {cal.rms_intrinsics:.3g} px "
              f"({cal.n_views} views), wall pose {cal.rms_wall_pose:.3g} px; camera at "
              f"{[round(v, 4) for v in cal.camera_position.tolist()]} m")
        for name, why in summary["rejected_views"]:
            print(f"  rejected {name}: {why}")
    return 0


def load_truth(path):
    """The ``--truth`` file: a .npy array (monitor image or unknown vector), or None."""
    if path is None:
        return None
    import numpy as np
    try:
        return np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise ValueError(f"--truth {path!r}: not a readable .npy array ({e})") from None


def _verify_with_reference(rec, tier: str) -> None:
    """When the answer's own certificate does not verify it at ``tier`` (an interior-point
    answer sits just inside its active faces, which the polish then misses), judge it
    against the certified reference instead, as ``polnlos solve`` does
    (:func:`polnlos_opt.bench.reference.certified_reference`); the report's verdict fields
    are updated."""
    import numpy as np

    sol, res = rec.report["solver"], rec.result
    if sol.get("verified") or not np.all(np.isfinite(res.x)):
        return
    from .solve import reference_of, solve_verdict

    ref = reference_of(rec.problem, res, sol["backend"], tier)
    check = solve_verdict(rec.problem, res, tier, reference=ref)
    sol.update(verified=check["verified"], verdict=check["result"],
               verdict_reason=check["reason"], relative_gap=check["relative_gap"],
               reference={k: ref.get(k) for k in ("status", "objective", "certified_gap",
                                                  "source", "seconds")})


def cmd_reconstruct(args) -> int:
    if args.out is not None:
        writable_dir("--out", args.out)
    from ..reconstruct.pipeline import format_report, reconstruct
    from ..solvers.base import SolverOptions

    options = SolverOptions(time_limit=args.time_limit)
    truth = load_truth(args.truth)
    name, weight, tv_lam = regulariser_of_args(args, "reconstruct")
    rec = reconstruct(args.scene, args.calibration, args.images, dark=args.dark,
                      backend=args.backend, out=args.out, scale=args.scale,
                      regulariser=name, weight=weight, tv_lam=tv_lam,
                      weight_grid=args.weight_grid,
                      white_images=args.white_images, model=args.model,
                      frames=args.frames or "exact", constraints=args.constraints or "exact",
                      max_code=args.max_code, gamma=args.gamma,
                      min_valid_fraction=args.min_valid_fraction,
                      max_masked_fraction=args.max_masked_fraction,
                      camera_from_calibration=args.camera_from_calibration, options=options,
                      x_true=truth, tier=args.tier)
    _verify_with_reference(rec, args.tier)
    pr = rec.report["problem"]
    fields = {"regulariser": pr["regulariser"], "weight_rule": pr["weight_rule"],
              "weight": pr["weight_relative"], "rule": pr["rule"]}
    if args.out is not None:
        rec.report.setdefault("files", {}).update(
            {Path(f).name: f for f in write_rule(args.out, fields)})
    if args.json:
        print_json(rec.report)
    else:
        print_rule(fields)
        sys.stdout.write(format_report(rec.report))
        if rec.files:
            print(f"\nwritten: {', '.join(str(p) for p in rec.files.values())}")
    # the independent check decides (problem.check), never the backend's own claim
    return 0 if rec.report["solver"]["verified"] else 1


def add_parsers(subparsers) -> None:
    """Register ``calibrate`` and ``reconstruct`` on an argparse subparsers object (no
    OpenCV or solver library is imported here: ``polnlos --help`` stays light)."""
    s = command(subparsers, "calibrate",
                "camera intrinsics and wall pose from ChArUco photographs",
                "Calibrate the camera from photographs of a ChArUco board: intrinsics and lens "
                "distortion from views at varied poses, the wall pose from one view of the board "
                "flat on the wall; writes a calibration JSON file for 'polnlos reconstruct'.",
                CALIBRATE_EPILOG,
                cmd_calibrate,
                json_help="one line of JSON on stdout: RMS errors, views used and rejected, "
                          "camera position, intrinsics")
    s.add_argument("--views", nargs="+", required=True, metavar="IMAGE",
                   help="photographs of the board at varied poses (8-bit or 16-bit PNG/TIFF; at "
                        "least 3 in which the board is found), for the intrinsics")
    s.add_argument("--wall-image", required=True, metavar="IMAGE",
                   help="photograph of the board flat on the wall, taken from the capture "
                        "position (same camera and resolution as --views)")
    s.add_argument("--board-origin", nargs=2, type=number(float), required=True,
                   metavar=("X", "Y"),
                   help="wall coordinates (x, y) of the board's top-left outer corner, m")
    s.add_argument("--board-rotation", type=number(float, min=-360, max=360), default=0.0,
                   metavar="DEGREES",
                   help="angle of the board's rows from the wall's +x axis, degrees "
                        "counter-clockwise, -360 to 360")
    s.add_argument("--squares", nargs=2, type=SQUARES, default=(7, 5), metavar=("X", "Y"),
                   help="squares along the board's columns and rows, integers >= 2 "
                        "(default: 7 5)")
    s.add_argument("--square-length", type=POSITIVE, default=0.05, metavar="METRES",
                   help="side of one chessboard square as printed, m, > 0")
    s.add_argument("--marker-length", type=POSITIVE, default=0.0375, metavar="METRES",
                   help="side of one ArUco marker as printed, m, > 0 and < --square-length")
    s.add_argument("--dictionary", default="DICT_4X4_50", metavar="NAME",
                   help="predefined OpenCV ArUco dictionary of the markers (DICT_4X4_50, "
                        "DICT_5X5_100, DICT_6X6_250, ...; an unknown name is refused with the "
                        "list); it must hold at least squares_x * squares_y / 2 markers")
    s.add_argument("--legacy-pattern", action="store_true",
                   help="the board was printed by OpenCV < 4.6 or calib.io (differs for even "
                        "row counts)")
    s.add_argument("--fit-k3", action="store_true",
                   help="also fit the k3 radial distortion term (default: k3 fixed at 0)")
    s.add_argument("--scale", type=POSITIVE, default=None, metavar="K",
                   help="radiometric scale to store in the file, linear image units per "
                        "radiance unit, > 0 (default: none stored; reconstruct then needs "
                        "--scale or --white-images)")
    add_output_arg(s, "calibration JSON file to write (its folder is created)")

    s = command(subparsers, "reconstruct",
                "reconstruct the hidden image from four polariser photographs of the wall",
                "Reconstruct the hidden monitor image from four photographs of the wall through "
                "a linear polariser: the images are linearised, the saturated pixels masked, "
                "sampled on the scene's wall patches with the calibration, scaled to radiance "
                "and inverted with a solver backend under the Stokes constraints.",
                RECONSTRUCT_EPILOG,
                cmd_reconstruct, json_help="the report as one line of JSON on stdout")
    add_scene_args(s, "reconstruct", image=False, required=True)
    s.add_argument("--calibration", required=True, metavar="FILE.json",
                   help="calibration file written by 'polnlos calibrate'")
    s.add_argument("--images", nargs=4, required=True, metavar=("I0", "I45", "I90", "I135"),
                   help="polariser images at the scene's polariser angles, in that order")
    s.add_argument("--dark", default=None, metavar="IMAGE",
                   help="dark frame subtracted from every image (same size and bit depth; "
                        "default: none)")
    s.add_argument("--white-images", nargs=4, default=None, metavar=("W0", "W45", "W90", "W135"),
                   help="the same capture with the monitor showing full white: fits the "
                        "radiometric scale (default: none)")
    s.add_argument("--scale", type=POSITIVE, default=None, metavar="K",
                   help="radiometric scale, linear image units per radiance unit, > 0 "
                        "(default: fitted to --white-images, else the calibration file's)")
    s.add_argument("--backend", choices=list(BACKENDS), default="clarabel",
                   help="solver backend (README: Backends)")
    add_regulariser_args(s, "reconstruct")
    s.add_argument("--max-code", type=COUNT, default=None, metavar="CODE",
                   help="full-scale code of the images, integer >= 1 (default: 2**bit_depth - 1 "
                        "of the scene's sensor, capped by the file's bit depth)")
    s.add_argument("--gamma", type=POSITIVE, default=1.0,
                   help="decoding gamma, > 0: linear = (code / max_code) ** gamma (1: raw "
                        "sensor data)")
    s.add_argument("--min-valid-fraction", type=NONZERO_FRACTION, default=0.5,
                   metavar="FRACTION",
                   help="fraction of a patch's samples that must be valid (unsaturated, inside "
                        "the image) for the patch to be used, in (0, 1]")
    s.add_argument("--max-masked-fraction", type=OPEN_FRACTION, default=0.5,
                   metavar="FRACTION",
                   help="stop with an error when a larger fraction of the patches is masked, "
                        "in [0, 1)")
    s.add_argument("--camera-from-calibration", action="store_true",
                   help="build the LTM with the calibrated camera pose and intrinsics instead "
                        "of the scene's")
    s.add_argument("--time-limit", type=SECONDS, default=60.0, metavar="SECONDS",
                   help="wall-clock limit of the solver, s, > 0")
    add_tier_arg(s, "low", ": a photograph's noise dwarfs that share of the objective")
    s.add_argument("--truth", default=None, metavar="FILE.npy",
                   help="the true monitor image (rows, cols; fractions of I_max), e.g. a "
                        "synthetic capture's truth.npy: reports the relative error and PSNR "
                        "(default: none)")
    s.add_argument("--out", default=None, metavar="DIR",
                   help="folder for x.npy, reconstruction.png, patches.npz, report.json and "
                        "report.md (created; checked before any work; default: nothing "
                        "written)")
