"""CLI command ``synth-capture`` (registered by :func:`add_parsers`): a synthetic capture folder.

``polnlos synth-capture --out DIR [--scene tiny] [--image bar] [--seed 0]`` writes ChArUco
calibration shots, a dark frame, four polariser images of the wall (and four with the
monitor showing full white) with the scene's camera noise, the scene file, the true image,
``manifest.json`` and a ``README.md`` with the exact ``polnlos calibrate`` and ``polnlos
reconstruct`` commands that run on them (:mod:`polnlos_opt.reconstruct.synthetic_capture`).
Exit status 0; bad input raises a ValueError subclass (one ``error:`` line, status 2).
"""

from __future__ import annotations

import json
from pathlib import Path

from .jsonio import json_default

#: relative Tikhonov weight of the suggested reconstruct command (tests/test_synth_capture.py)
DEFAULT_LAM = 1e-8
EXAMPLE = ("example: polnlos synth-capture --out capture-tiny --scene tiny --image bar, then "
           "the two commands it prints")


def cmd_synth_capture(args) -> int:
    from ..reconstruct.synthetic_capture import SyntheticCaptureError, write_synthetic_capture

    out = Path(args.out)
    if out.exists() and any(out.iterdir()) and not args.force:
        raise SyntheticCaptureError(f"--out {str(out)!r}: folder exists and is not empty "
                                    f"(pass --force to overwrite its files)")
    m = write_synthetic_capture(out, args.scene, args.image, seed=args.seed, width=args.width,
                                height=args.height, lam=args.lam)
    if args.json:
        print(json.dumps(m, default=json_default))
        return 0
    print(f"synthetic capture of scene {m['scene']!r} showing {m['image']!r} written to {out}/ "
          f"({len(m['files'])} files; {out / 'README.md'} says what each is). Next:")
    for c in m["commands"]:
        print(f"  {c}")
    return 0


def add_parsers(subparsers) -> None:
    """Register ``synth-capture`` on an argparse ``add_subparsers()`` object."""
    s = subparsers.add_parser(
        "synth-capture", help="write a synthetic capture folder to try calibrate and reconstruct",
        description=__doc__.splitlines()[0] + " " + EXAMPLE)
    s.add_argument("--out", required=True, metavar="DIR", help="folder to write")
    s.add_argument("--scene", default="tiny",
                   help="built-in scene name or TOML file with a linear-polariser camera "
                        "(default tiny: 8 x 8 monitor, 12 x 12 wall patches, under a minute "
                        "end to end; the *-tiny scenes are as quick)")
    s.add_argument("--image", default="bar", help="test image the monitor shows (default bar)")
    s.add_argument("--seed", type=int, default=0, help="seeds board poses and camera noise "
                   "(default 0)")
    s.add_argument("--width", type=int, default=640, help="sensor width, px (default 640)")
    s.add_argument("--height", type=int, default=480, help="sensor height, px (default 480)")
    s.add_argument("--lam", type=float, default=DEFAULT_LAM,
                   help=f"relative Tikhonov weight put in the suggested reconstruct command "
                        f"(default {DEFAULT_LAM:g})")
    s.add_argument("--force", action="store_true", help="write into a non-empty folder")
    s.add_argument("--json", action="store_true", help="print the manifest as JSON")
    s.set_defaults(func=cmd_synth_capture)
