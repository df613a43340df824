"""CLI command ``synth-capture`` (registered by :func:`add_parsers`): a synthetic capture folder.

``polnlos synth-capture --out DIR [--scene tiny] [--image bar] [--seed 0]`` writes ChArUco
calibration shots, a dark frame, four polariser images of the wall (and four with the
monitor showing full white) with the scene's camera noise, the scene file, the true image,
``manifest.json`` and a ``README.md`` with the exact ``polnlos calibrate`` and ``polnlos
reconstruct`` commands that run on them (:mod:`polnlos_opt.reconstruct.synthetic_capture`).
Exit status 0; a bad flag or ``--out`` is one ``error:`` line naming it (status 2), checked
before anything is rendered. With ``--json`` stdout carries the manifest as one line of
strict JSON (:func:`polnlos_opt.cli.jsonio.print_json`).
"""

from __future__ import annotations

from forward.images import IMAGE_NAMES

from .jsonio import print_json
from .common import SEED, CLIError, command, number, writable_dir

#: relative Tikhonov weight of the suggested reconstruct command (tests/test_synth_capture.py)
DEFAULT_LAM = 1e-8
#: largest sensor side, px (the renderer holds several float64 images of the sensor's size)
MAX_SIDE = 4096

EPILOG = """examples:
  polnlos synth-capture --out capture-tiny --scene tiny --image bar
      then run the two commands it prints (also in capture-tiny/README.md)
  polnlos synth-capture --out capture-smiley --image smiley --seed 3 --json

Written into --out: calibration/view_*.png and calibration/wall.png (ChArUco shots),
capture/pol_<angle>.png and capture/pol_dark.png (raw sensor codes), white/white_<angle>.png
(monitor full white), scene.toml, truth.npy, manifest.json and README.md."""


def cmd_synth_capture(args) -> int:
    out = writable_dir("--out", args.out)
    if any(out.iterdir()) and not args.force:
        raise CLIError(f"--out {str(out)!r}: folder exists and is not empty (pass --force to "
                       f"overwrite its files)")
    from ..reconstruct.synthetic_capture import write_synthetic_capture

    m = write_synthetic_capture(out, args.scene, args.image, seed=args.seed, width=args.width,
                                height=args.height, lam=args.lam)
    if args.json:
        print_json(m)
        return 0
    print(f"synthetic capture of scene {m['scene']!r} showing {m['image']!r} written to {out}/ "
          f"({len(m['files'])} files; {out / 'README.md'} says what each is). Next:")
    for c in m["commands"]:
        print(f"  {c}")
    return 0


def add_parsers(subparsers) -> None:
    """Register ``synth-capture`` on an argparse ``add_subparsers()`` object."""
    s = command(subparsers, "synth-capture",
                "write a synthetic capture folder to try calibrate and reconstruct",
                "Write a synthetic capture folder, rendered from the forward model with the "
                "scene's camera noise, so that 'polnlos calibrate' and 'polnlos reconstruct' can "
                "be tried end to end from files.",
                EPILOG,
                cmd_synth_capture,
                json_help="print the manifest (files, board, true radiometric scale, commands) as "
                          "one line of JSON")
    s.add_argument("--out", required=True, metavar="DIR",
                   help="folder to write (created; it must be empty unless --force)")
    s.add_argument("--scene", default="tiny", metavar="NAME|FILE.toml",
                   help="built-in scene or scene TOML file with a linear-polariser camera "
                        "(default: tiny: 8 x 8 monitor, 12 x 12 wall patches, under a minute "
                        "end to end; the *-tiny scenes are as quick)")
    s.add_argument("--image", choices=IMAGE_NAMES, default="bar",
                   help="test image the hidden monitor shows")
    s.add_argument("--seed", type=SEED, default=0,
                   help="seed of the board poses' jitter and of all camera noise, >= 0")
    s.add_argument("--width", type=number(int, min=64, max=MAX_SIDE), default=640,
                   metavar="PX", help=f"sensor width, px, 64 to {MAX_SIDE}")
    s.add_argument("--height", type=number(int, min=48, max=MAX_SIDE), default=480,
                   metavar="PX", help=f"sensor height, px, 48 to {MAX_SIDE}")
    s.add_argument("--lam", type=number(float, min=0, max=1e6), default=DEFAULT_LAM,
                   help="relative Tikhonov weight written into the suggested reconstruct "
                        "command, 0 to 1e6")
    s.add_argument("--force", action="store_true",
                   help="write into a non-empty folder (its files of the same names are "
                        "overwritten)")
