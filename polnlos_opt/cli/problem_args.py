"""The problem flags of every command, generated from
:class:`~polnlos_opt.problem.spec.ProblemSpec`: one flag per spec field, one meaning, unit and
default policy each (``tests/test_cli_concepts.py`` holds every command to them).

Default policy: every flag defaults to its spec field's default, except where a command
states its own (:data:`COMMAND_DEFAULTS`, printed in its help): ``solve`` and
``export-problem`` simulate the camera plus Gaussian noise (1% on ``solve``, none on
``export-problem``), ``uq`` Gaussian noise only (1%: the noise its likelihood states, camera
off unless ``--camera-noise``), each picks the weight by the default rule and the operator by
size. The flags are parsed as None when not given, so :func:`spec_of_args` knows what was
given: a flag that a ``--problem`` file makes meaningless is refused.

Aliases say what they stand for on stderr: ``--lam X`` with a Tikhonov regulariser is
``--weight X`` (beside TV it is the Tikhonov term's own weight), ``--tikhonov identity`` is
``--regulariser tikhonov-all``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from functools import partial

from forward.images import IMAGE_NAMES
from forward.models import FRAMES, MODELS

from ..uq import POSTERIOR_DEFAULTS
from .common import BLACK_LEVEL, COUNT, FRACTION, SEED, AliasAction, CLIError, number

#: the Tikhonov weight kept beside a TV prior by ``uq`` (relative): the posterior needs a
#: proper Gaussian part; measured with SK-ROCK on glossy-close (results/uq/samplers.md)
UQ_TV_LAM = 1e-4
#: per command: the defaults that are not the spec's own (ProblemSpec), stated in its help
COMMAND_DEFAULTS = {
    "solve": {"scene": "tiny", "noise": 0.01, "camera_noise": True, "operator": "auto",
              "weight": "rule"},
    "export-problem": {"scene": "thesis", "noise": 0.0, "camera_noise": True, "operator": "auto",
                       "weight": "rule"},
    "uq": {"scene": "tiny", **POSTERIOR_DEFAULTS, "weight": "rule", "tv_lam": UQ_TV_LAM},
    "ltm": {"scene": "thesis"},
    "reconstruct": {"weight": "rule"},
    "periscopy": {"weight": "rule"},
}
#: flag -> spec field of every problem flag (compression's three flags fill one field)
FLAG_FIELDS = {"--scene": "scene", "--model": "model", "--image": "image",
               "--black-level": "black_level", "--frames": "frames", "--grid": "grid",
               "--noise": "noise", "--camera-noise": "camera_noise", "--data": "data",
               "--spp": "mitsuba_spp", "--subdivide": "subdivide",
               "--ltm-subdivide": "ltm_subdivide", "--seed": "seed", "--operator": "operator",
               "--rank": "compression", "--rank-tol": "compression",
               "--sketch-size": "compression", "--lam": "lam", "--regulariser": "regulariser",
               "--weight": "weight", "--weight-grid": "weight_grid",
               "--constraints": "constraints", "--capture": "capture", "--channel": "channel"}
COMPRESSION_FLAGS = ("rank", "rank_tol", "sketch_size")
#: what a capture file defines itself: its scene (unless --scene), data and their noise
CAPTURE_OWN = ("scene", "noise", "camera_noise", "image")


def default_of(command: str, field: str):
    """The default of spec ``field`` on ``command``: the command's own, else the spec's."""
    from ..problem.regularisation import DEFAULT_RULE
    from ..problem.spec import ProblemSpec

    own = COMMAND_DEFAULTS.get(command, {})
    if field in own:
        return DEFAULT_RULE if own[field] == "rule" else own[field]
    f = {f.name: f for f in dataclasses.fields(ProblemSpec)}[field]
    return f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default


def parsed_by(parse, prefix: str):
    """The argparse type of ``parse`` (``--weight``: parse_weight, a finite number >= 0 or a
    rule name; ``--weight-grid``: parse_grid, ``lo,hi,count``): its ValueError's message
    without ``prefix``."""

    def parse_arg(text: str):
        try:
            return parse(text)
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e).removeprefix(prefix)) from None

    return parse_arg


def add_scene_args(s, command: str, *, image: bool = True, required: bool = False) -> None:
    """--scene, --model, --frames and (``image``) --image, --black-level, --grid."""
    d = partial(default_of, command)
    s.add_argument("--scene", default=None, required=required, metavar="NAME|FILE.toml",
                   help="built-in scene (polnlos scenes) or a scene TOML file"
                        + ("" if required else f" (default: {d('scene')})"))
    s.add_argument("--model", choices=MODELS, default=None,
                   help="inversion model (default: the smallest adequate one for the scene, "
                        "with the reasons printed)")
    s.add_argument("--frames", choices=FRAMES, default=None,
                   help=f"Stokes frame chain of the LTM: exact, or the thesis's shortcut "
                        f"(default: {d('frames')})")
    if not image:
        return
    s.add_argument("--image", choices=IMAGE_NAMES, default=None,
                   help=f"test image shown on the hidden monitor (default: {d('image')})")
    s.add_argument("--black-level", type=BLACK_LEVEL, default=None, metavar="FRACTION",
                   help="monitor black level as a fraction of I_max, in [0, 1) (default: the "
                        "scene's)")
    s.add_argument("--grid", type=COUNT, default=None, metavar="ROWS",
                   help="split the monitor into ROWS rows of pixels (columns in proportion) "
                        "over the same screen, the wall patches scaled alike (default: the "
                        "scene's own grid; large grids take the compressed operator)")


def add_data_args(s, command: str) -> None:
    """The data and noise flags, the operator and the compression's rank."""
    d = partial(default_of, command)
    cam = "on" if d("camera_noise") else "off"
    s.add_argument("--noise", type=FRACTION, default=None, metavar="FRACTION",
                   help=f"Gaussian noise added to the data (on top of the camera's when "
                        f"--camera-noise): std as a fraction of the peak s0 of the clean data, "
                        f"in [0, 1] (default: {d('noise'):g})")
    s.add_argument("--camera-noise", action=argparse.BooleanOptionalAction, default=None,
                   help=f"simulate the scene's camera: polariser images, shot and read noise, "
                        f"quantisation (default: {cam})")
    s.add_argument("--data", choices=("physics", "model", "mitsuba"), default=None,
                   help="physics: y from the full Mueller model on a finer grid; model: "
                        "y = A x_true with the inverting LTM (the inverse crime, for "
                        "comparison only); mitsuba: rendered by Mitsuba 3 (optional extra "
                        "'mitsuba'; monitor.falloff must be 0) (default: physics)")
    s.add_argument("--spp", type=number(int, min=4, max=65536), default=None, metavar="N",
                   help="mitsuba data: samples per wall point (rounded down to 2 x a power of "
                        "4), 4 to 65536 (default: 512)")
    s.add_argument("--subdivide", type=number(int, min=1, max=8), default=None, metavar="N",
                   help="physics data: monitor pixels and wall patches split N x N, 1 to 8 "
                        "(default: 2)")
    s.add_argument("--ltm-subdivide", type=number(int, min=1, max=4), default=None, metavar="N",
                   help="invert with the LTM integrated over N x N sub-pixels and sub-patches "
                        "(forward/fine_ltm.py; costs N**4 x the LTM's memory while built), 1 "
                        "to 4; keep it below --subdivide, or the model is the data's own "
                        "(default: 1)")
    s.add_argument("--capture", default=None, metavar="FILE.mat",
                   help="invert a real periscopy photograph (forward/periscopy.py, "
                        "chair_test.mat of Saunders et al. 2019) instead of simulated data; "
                        "its own scene unless --scene (default: none)")
    s.add_argument("--channel", choices=("r", "g", "b"), default=None,
                   help="--capture: the colour channel (default: r)")
    s.add_argument("--seed", type=SEED, default=None,
                   help="seed of the camera and Gaussian noise (and of a compression's "
                        "sketch), >= 0 (default: 0)")
    s.add_argument("--operator", choices=("dense", "compressed", "auto"), default=None,
                   help=f"the inversion LTM: dense, compressed (A ~ U_k S_k V_k^T by a "
                        f"randomised range finder, never stored: forward/compress.py), or "
                        f"auto (compressed above 1.5e8 LTM entries, about a 45 x 45 "
                        f"glossy-close monitor) (default: {d('operator')})")
    s.add_argument("--rank", type=number(int, min=1, max=100000), default=None,
                   help="compressed: the rank k (default: from --rank-tol)")
    s.add_argument("--rank-tol", type=number(float, min=1e-7, max=0.5), default=None,
                   help="compressed: keep singular values above this fraction of sigma_1 "
                        "(default: 4.1e-5, where the compressed answer's full objective is "
                        "measured within 1e-7 of the full optimum"
                        + ("; uq: the posterior's own rank, a tenth of the samplers' Gram "
                           "floor)" if command == "uq" else ")"))
    s.add_argument("--sketch-size", type=number(int, min=2, max=100000), default=None,
                   help="compressed: range-sketch columns l > k (default: auto, 2000 and a "
                        "second pass of 1.65 x the extrapolated rank when 2000 < 1.5 k)")


def add_regulariser_args(s, command: str) -> None:
    """--regulariser, --weight, --weight-grid, --lam (and its alias --tikhonov), --constraints."""
    from ..problem.regularisation import (DEFAULT_GRIDS, REGULARISERS, TV_LAM, WEIGHT_RULES,
                                          parse_grid, parse_weight)

    d = partial(default_of, command)
    tv_lam = COMMAND_DEFAULTS.get(command, {}).get("tv_lam", TV_LAM)
    s.add_argument("--regulariser", choices=list(REGULARISERS), default=None,
                   help="; ".join(f"{k}: {v.description}" for k, v in REGULARISERS.items())
                        + " (default: tikhonov)")
    s.add_argument("--weight", type=parsed_by(parse_weight, "weight: "), metavar="NUMBER|RULE",
                   help=f"the regulariser's weight, relative to ||A||_2^2 (stored lam = w "
                        f"||A||_2^2, tv_weight = w ||A||_2^2 I_max): a number >= 0 or a rule "
                        f"evaluated on this problem: {', '.join(WEIGHT_RULES)} (oracle uses "
                        f"the ground truth: simulated scenes only); the chosen weight and the "
                        f"rule's curve are printed, and saved with --out (default: {d('weight')})")
    grids = "; ".join(f"{k} {lo:g},{hi:g},{n}" for k, (lo, hi, n) in DEFAULT_GRIDS.items())
    s.add_argument("--weight-grid", type=parsed_by(parse_grid, "weight grid: "),
                   metavar="LO,HI,COUNT",
                   help=f"geometric grid of relative weights a rule tries (default: {grids})")
    s.add_argument("--lam", type=number(float, min=0, max=1e6), default=None,
                   help=f"relative weight of the Tikhonov term, 0 to 1e6: with a Tikhonov "
                        f"--regulariser that is --weight (an alias), beside TV the small "
                        f"Tikhonov term kept (default beside TV: {tv_lam:g})")
    s.add_argument("--tikhonov", choices=("s0", "identity"), default=None,
                   action=AliasAction, canonical="--regulariser {value}",
                   const_map={"s0": ("regulariser", "tikhonov"),
                              "identity": ("regulariser", "tikhonov-all")},
                   help="alias: --tikhonov identity is --regulariser tikhonov-all, --tikhonov "
                        "s0 is --regulariser tikhonov")
    s.add_argument("--constraints", choices=("exact", "thesis"), default=None,
                   help=f"exact Stokes cone, or the thesis's clipped form (default: "
                        f"{d('constraints')})")


def add_problem_args(s, command: str) -> None:
    """Every problem flag of ``command``: scene, data and regulariser."""
    add_scene_args(s, command)
    add_data_args(s, command)
    add_regulariser_args(s, command)


def given_flags(args) -> list[str]:
    """The problem flags given on the command line (each parsed as None when absent)."""
    return [flag for flag, field in FLAG_FIELDS.items()
            if getattr(args, flag[2:].replace("-", "_"), None) is not None]


def regulariser_of_args(args, command: str) -> tuple[str, object, float | None]:
    """(regulariser, weight: a number or a rule, lam beside TV or None) of the flags: a
    Tikhonov regulariser's weight is --weight or its alias --lam (a different --weight
    beside --lam is refused), TV takes --weight and --lam as the Tikhonov term."""
    from ..problem.regularisation import REGULARISERS

    name = getattr(args, "regulariser", None) or "tikhonov"
    lam, weight = getattr(args, "lam", None), getattr(args, "weight", None)
    if REGULARISERS[name].kind == "lam":
        if lam is not None and weight is not None and weight != lam:
            raise CLIError(f"--lam {lam:g} and --weight {weight}: both set the Tikhonov weight; "
                           f"give one")
        if lam is not None and weight is None:
            print(f"note: --lam {lam:g} stands for --weight {lam:g} (the {name} regulariser's "
                  f"weight)", file=sys.stderr)
        w = weight if weight is not None else lam
        return name, (w if w is not None else default_of(command, "weight")), None
    tv_lam = COMMAND_DEFAULTS.get(command, {}).get("tv_lam")
    return name, (weight if weight is not None else default_of(command, "weight")), (
        lam if lam is not None else tv_lam)


def spec_of_args(args, command: str):
    """The :class:`~polnlos_opt.problem.spec.ProblemSpec` of a command's flags (defaults:
    :func:`default_of`)."""
    import forward

    from ..problem.spec import ProblemSpec

    fields = {}
    for flag, field in FLAG_FIELDS.items():
        if field in ("compression", "lam", "regulariser", "weight", "weight_grid"):
            continue
        v = getattr(args, flag[2:].replace("-", "_"), None)
        if v is not None:
            fields[field] = v
        elif field in COMMAND_DEFAULTS.get(command, {}) and not (
                getattr(args, "capture", None) and field in CAPTURE_OWN):
            fields[field] = default_of(command, field)
    if getattr(args, "capture", None) and "scene" not in fields:
        fields["scene"] = None  # the capture's own scene
    name, weight, lam = regulariser_of_args(args, command)
    fields.update(regulariser=name, weight=weight, lam=lam,
                  weight_grid=getattr(args, "weight_grid", None),
                  compression={k: getattr(args, k) for k in COMPRESSION_FLAGS
                               if getattr(args, k, None) is not None})
    spec = ProblemSpec(**fields)
    try:
        spec.resolved_scene
    except forward.SceneError as e:
        if str(e).startswith("grid:") and spec.grid is not None:
            raise CLIError(f"--grid {spec.grid}: {str(e).removeprefix('grid: ')}") from None
        raise
    return spec


def problem_of_args(args, command: str, spec=None, searches: list | None = None):
    """The problem of a command's flags: the ``--problem`` file as it is (``--weight`` a
    number reweights its own regulariser; every other problem flag is refused: the file
    defines them), or ``spec`` (default :func:`spec_of_args`) built (a rule is evaluated here
    by admm search solves, each capped by ``--time-limit`` when given; the searches made are
    appended to ``searches``, so the final solve can start where they ended)."""
    from ..problem.io import load_problem
    from ..solvers.weight_search import SEARCH_WALL_GUARD, WeightSearch

    if getattr(args, "problem", None):
        refused = [f for f in given_flags(args) if f != "--weight"]
        if refused:
            raise CLIError(f"{refused[0]}: a problem file defines its scene, data, operator and "
                           f"regulariser; give --scene instead (or only --weight NUMBER to "
                           f"reweight the file's regulariser)")
        p = load_problem(args.problem)
        p.meta.pop("weight_rule_curve", None)  # no rule runs now: the file's weight is given
        return reweighted_file(p, getattr(args, "weight", None))
    spec = spec_of_args(args, command) if spec is None else spec
    def search(kind):
        made = WeightSearch(kind, time_limit=getattr(args, "time_limit", None)
                            or SEARCH_WALL_GUARD)
        if searches is not None:
            searches.append(made)
        return made

    return spec.build(search=search)


def reweighted_file(p, weight):
    """A loaded problem at ``weight`` (a number: its own regulariser reweighted; None: as it
    is; a rule: refused, the file carries no scene to search on)."""
    from ..problem.regularisation import check_rule_possible
    from ..problem.weights import reweighted

    if weight is None:
        return p
    if isinstance(weight, str):
        check_rule_possible(weight, p)
        raise CLIError(f"--weight {weight}: a rule needs the problem built from --scene "
                       f"(a problem file is solved at its own weights)")
    q = reweighted(p, "tv_weight" if p.has_tv else "lam", weight)
    q.meta.update(regulariser=q.meta.get("regulariser") or ("tv" if p.has_tv else "tikhonov"),
                  weight_rule="number", weight_relative=weight, weight_rule_seconds=0.0)
    return q
