"""CLI commands ``calibrate`` and ``reconstruct`` (registered by :func:`add_parsers`).

``polnlos calibrate --views V1 V2 ... --wall-image W --board-origin X Y --out calib.json``
calibrates intrinsics, distortion and the wall pose from ChArUco photographs.

``polnlos reconstruct --scene FILE --calibration FILE --images I0 I45 I90 I135 [--dark FILE]
[--backend B] [--lam L] [--truth FILE.npy] [--out DIR] [--json]`` runs :func:`polnlos_opt.reconstruct.reconstruct`.
The radiometric scale comes from ``--scale``, ``--white-images`` or the calibration file.
Exit status 0 when the solver reports success, 1 otherwise (the report is still written); bad
input raises a ValueError subclass, which ``polnlos_opt.cli.main`` prints as one error line.
"""

from __future__ import annotations

import json
import sys

from ..backends import BACKENDS


def cmd_calibrate(args) -> int:
    from forward.camera.calibration import BoardSpec, calibrate

    from ..reconstruct.pipeline import to_jsonable
    board = BoardSpec(squares_x=args.squares[0], squares_y=args.squares[1],
                      square_length=args.square_length, marker_length=args.marker_length,
                      dictionary=args.dictionary, legacy_pattern=args.legacy_pattern)
    cal = calibrate(args.views, args.wall_image, board, board_origin=tuple(args.board_origin),
                    board_rotation_deg=args.board_rotation, fix_k3=not args.fit_k3,
                    radiometric_scale=args.scale)
    cal.save(args.out)
    summary = {"out": args.out, "intrinsics_rms_px": cal.rms_intrinsics,
               "wall_pose_rms_px": cal.rms_wall_pose, "n_views": cal.n_views,
               "rejected_views": cal.notes.get("rejected_views", []),
               "camera_position_m": cal.camera_position.tolist(),
               "intrinsics": list(cal.intrinsics), "dist_coeffs": cal.dist_coeffs.tolist()}
    if args.json:
        print(json.dumps(to_jsonable(summary)))
    else:
        print(f"calibration written to {args.out}: reprojection RMS {cal.rms_intrinsics:.3g} px "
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


def cmd_reconstruct(args) -> int:
    from ..reconstruct.pipeline import format_report, reconstruct, to_jsonable
    from ..solvers.base import SolverOptions
    options = SolverOptions(time_limit=args.time_limit)
    truth = load_truth(args.truth)
    rec = reconstruct(args.scene, args.calibration, args.images, dark=args.dark,
                      backend=args.backend, lam=args.lam, out=args.out, scale=args.scale,
                      white_images=args.white_images, model=args.model,
                      constraints=args.constraints, max_code=args.max_code, gamma=args.gamma,
                      min_valid_fraction=args.min_valid_fraction,
                      max_masked_fraction=args.max_masked_fraction,
                      camera_from_calibration=args.camera_from_calibration, options=options,
                      x_true=truth)
    if args.json:
        print(json.dumps(to_jsonable(rec.report)))
    else:
        sys.stdout.write(format_report(rec.report))
        if rec.files:
            print(f"\nwritten: {', '.join(str(p) for p in rec.files.values())}")
    return 0 if rec.result.status == "optimal" else 1


def add_parsers(subparsers) -> None:
    """Register ``calibrate`` and ``reconstruct`` on an argparse subparsers object."""
    s = subparsers.add_parser("calibrate", help="camera intrinsics and wall pose from ChArUco "
                              "photographs")
    s.add_argument("--views", nargs="+", required=True,
                   help="board photographs at varied poses (intrinsics)")
    s.add_argument("--wall-image", required=True,
                   help="photograph of the board flat on the wall, taken from the capture position")
    s.add_argument("--board-origin", nargs=2, type=float, required=True, metavar=("X", "Y"),
                   help="wall (x, y), m, of the board's top-left outer corner")
    s.add_argument("--board-rotation", type=float, default=0.0,
                   help="board rows' angle from wall +x, degrees counter-clockwise (default 0)")
    s.add_argument("--squares", nargs=2, type=int, default=(7, 5), metavar=("X", "Y"),
                   help="squares along the board's columns and rows (default 7 5)")
    s.add_argument("--square-length", type=float, default=0.05, help="m (default 0.05)")
    s.add_argument("--marker-length", type=float, default=0.0375, help="m (default 0.0375)")
    s.add_argument("--dictionary", default="DICT_4X4_50")
    s.add_argument("--legacy-pattern", action="store_true",
                   help="board printed by OpenCV < 4.6 or calib.io (even row counts)")
    s.add_argument("--fit-k3", action="store_true", help="also fit the k3 radial term")
    s.add_argument("--scale", type=float, default=None,
                   help="radiometric scale to store (linear image units per radiance unit)")
    s.add_argument("--out", required=True, help="calibration JSON file to write")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_calibrate)

    s = subparsers.add_parser("reconstruct", help="reconstruct the hidden image from four "
                              "polariser photographs of the wall")
    s.add_argument("--scene", required=True, help="built-in scene name or TOML file")
    s.add_argument("--calibration", required=True, help="calibration JSON (polnlos calibrate)")
    s.add_argument("--images", nargs=4, required=True, metavar=("I0", "I45", "I90", "I135"),
                   help="polariser images at the scene's polariser angles, in order")
    s.add_argument("--dark", default=None, help="dark frame (same size and bit depth)")
    s.add_argument("--white-images", nargs=4, default=None, metavar=("W0", "W45", "W90", "W135"),
                   help="capture with the monitor showing full white: fits the radiometric scale")
    s.add_argument("--scale", type=float, default=None,
                   help="radiometric scale, linear image units per radiance unit")
    s.add_argument("--backend", choices=sorted(BACKENDS), default="clarabel")
    s.add_argument("--lam", type=float, default=1e-4, help="Tikhonov weight relative to ||A||_2^2")
    s.add_argument("--model", default=None, help="LTM model (default: the scene's adequate one)")
    s.add_argument("--constraints", choices=("exact", "thesis"), default="exact")
    s.add_argument("--max-code", type=int, default=None,
                   help="full-scale code (default: 2**bit_depth - 1 of the scene's sensor, "
                        "capped by the file's bit depth)")
    s.add_argument("--gamma", type=float, default=1.0,
                   help="decoding gamma: linear = (code / max_code) ** gamma (default 1: raw data)")
    s.add_argument("--min-valid-fraction", type=float, default=0.5,
                   help="a patch needs this fraction of valid samples (default 0.5)")
    s.add_argument("--max-masked-fraction", type=float, default=0.5,
                   help="stop when more patches than this fraction are masked (default 0.5)")
    s.add_argument("--camera-from-calibration", action="store_true",
                   help="build the LTM with the calibrated camera pose instead of the scene's")
    s.add_argument("--time-limit", type=float, default=60.0, help="solver time limit, s")
    s.add_argument("--truth", default=None, metavar="FILE.npy",
                   help="the true monitor image (rows, cols; fractions of I_max), e.g. a "
                        "synthetic capture's truth.npy: reports the relative error and PSNR")
    s.add_argument("--out", default=None, help="directory for x.npy, PNG and reports")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_reconstruct)
