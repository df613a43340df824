"""Every command's flags held to one table of concepts: one name, one meaning, one unit and
one default policy per concept across the whole command line (issue 30).

A flag that several commands take must parse the same values the same way (its type and
choices), say the same unit, and state its default; the problem flags are the spec's fields
(:mod:`polnlos_opt.cli.problem_args`), parse as None when absent (so that a ``--problem``
file refuses them) and state the command's default (:data:`COMMAND_DEFAULTS`, else the
spec's). An alias says what it stands for.
"""

from __future__ import annotations

import argparse

import pytest

from polnlos_opt.cli.common import AliasAction
from polnlos_opt.cli.main import build_parser, main
from polnlos_opt.cli.problem_args import FLAG_FIELDS, default_of

#: flag -> (concept, unit or value the help or metavar names); one meaning each
CONCEPTS = {
    "--json": ("one line of strict JSON on stdout", "JSON"),
    "--out": ("the folder the command writes into (created, checked before any work)", "DIR"),
    "--output": ("the one file a single-file command writes", "FILE"),
    "--scene": ("the scene: a built-in name or a scene TOML file", "NAME|FILE.toml"),
    "--model": ("inversion model (default: the smallest adequate one)", "model"),
    "--frames": ("Stokes frame chain of the LTM", "exact"),
    "--image": ("test image on the hidden monitor", "image"),
    "--black-level": ("monitor black level", "fraction of I_max"),
    "--grid": ("monitor rows over the same screen", "ROWS"),
    "--noise": ("Gaussian noise added to the data", "fraction of the peak s0"),
    "--camera-noise": ("simulate the scene's camera", "camera"),
    "--no-camera-noise": ("simulate the scene's camera", "camera"),
    "--data": ("how the data are made", "physics"),
    "--spp": ("mitsuba samples per wall point", "samples"),
    "--subdivide": ("physics data's finer grid", "N x N"),
    "--ltm-subdivide": ("the LTM integrated over sub-pixels", "N x N"),
    "--seed": ("seed of the noise", ">= 0"),
    "--operator": ("how the inversion LTM is held", "compressed"),
    "--rank": ("compressed: the rank", "rank"),
    "--rank-tol": ("compressed: the singular-value cut", "sigma_1"),
    "--sketch-size": ("compressed: range-sketch columns", "columns"),
    "--regulariser": ("the regulariser", "tikhonov"),
    "--weight": ("the regulariser's relative weight or rule", "relative to ||A||_2^2"),
    "--weight-grid": ("the grid a weight rule tries", "LO,HI,COUNT"),
    "--lam": ("relative weight of the Tikhonov term", "Tikhonov"),
    "--tikhonov": ("alias of --regulariser", "alias"),
    "--constraints": ("the constraint set", "Stokes cone"),
    "--problem": ("a problem file instead of a scene", "FILE"),
    "--backend": ("the method that computes the answer (optimiser or sampler)", "backend"),
    "--sampler": ("alias of --backend", "alias"),
    "--formulation": ("alias of --backend NAME:FORMULATION", "alias"),
    "--backends": ("benchmark: only these backends", "A,B"),
    "--time-limit": ("wall-clock limit of the backend's run", "s"),
    "--reference-time-limit": ("budget of the certified reference", "s"),
    "--no-reference": ("skip the certified reference", "reference"),
    "--tier": ("accuracy tier of the verdict", "1e-6"),
    "--tol": ("the backend's own stopping tolerance", "tolerance"),
    "--max-iter": ("iteration cap of the backend", ">= 1"),
    "--force": ("proceed where the command would refuse (bench: alias of --rerun)", "alias|"
                "empty|limit"),
    "--rerun": ("benchmark: rerun recorded runs", "rerun"),
    "--list": ("benchmark: list scenarios and backends", "scenarios"),
    "--scenarios": ("benchmark: only these scenarios", "S1,S3"),
    "--repeat": ("benchmark: repetitions", "N"),
    "--jobs": ("benchmark: runs at once", "N"),
    "--dask": ("benchmark: a dask scheduler", "ADDRESS"),
    "--timing-mode": ("benchmark: one worker, one BLAS thread", "one worker"),
    "--quiet": ("no progress output", "progress"),
    "--no-report": ("benchmark: no report", "report"),
    "--stages": ("scaling: per-stage cost", "stage"),
    "--sizes": ("scaling: monitor sizes of --stages", "N,N"),
    "--allow-custom-backends": ("benchmark: allow custom backend code", "module"),
    "--benchopt-out": ("benchmark: also write benchopt's result table", "DIR|FILE.parquet"),
    "--add-benchopt": ("report: add a benchopt result table's curves", "RUN.parquet"),
    "--zero-tol": ("ltm: zero threshold of sparsity", "zero"),
    "--float32": ("ltm: float32 LTM", "float32"),
    "--no-spectrum": ("ltm: skip the singular values", "singular"),
    "--rank-vs-grid": ("ltm: effective rank against the grid", "N1,N2"),
    "--superpixel": ("map-region: superpixel side", "B"),
    "--samples": ("draws or steps per chain", "N"),
    "--chains": ("independent chains", "chains"),
    "--sigma": ("absolute noise std of the likelihood", "std"),
    "--weak-prior-std": ("std of the weak prior", "I_max"),
    "--my-width": ("Moreau-Yosida width", "I_max"),
    "--extrapolate": ("Richardson-Romberg over two MY widths", "Richardson"),
    "--views": ("calibration photographs", "IMAGE"),
    "--wall-image": ("the board flat on the wall", "IMAGE"),
    "--board-origin": ("board corner on the wall", "m"),
    "--board-rotation": ("board angle on the wall", "degrees"),
    "--squares": ("board squares", "squares"),
    "--square-length": ("board square side", "m"),
    "--marker-length": ("board marker side", "m"),
    "--dictionary": ("ArUco dictionary", "DICT_"),
    "--legacy-pattern": ("board printed by old OpenCV", "OpenCV"),
    "--fit-k3": ("fit the k3 distortion", "k3"),
    "--scale": ("radiometric scale", "linear image units per radiance unit"),
    "--calibration": ("calibration file", "FILE.json"),
    "--images": ("the polariser images", "I0"),
    "--dark": ("dark frame", "IMAGE"),
    "--white-images": ("the white capture", "W0"),
    "--max-code": ("full-scale code", "CODE"),
    "--gamma": ("decoding gamma", "gamma"),
    "--min-valid-fraction": ("valid share of a patch", "FRACTION"),
    "--max-masked-fraction": ("masked share that stops", "FRACTION"),
    "--camera-from-calibration": ("LTM with the calibrated camera", "calibrat"),
    "--truth": ("the true image", "FILE.npy"),
    "--width": ("sensor width", "px"),
    "--occluder": ("periscopy: the occluder's seat corner", "estimate"),
    "--select": ("periscopy: choose the model by BIC on the photograph", "BIC"),
    "--no-select": ("periscopy: choose the model by BIC on the photograph", "BIC"),
    "--occluder-model": ("periscopy: the occluder's shape", "occluder"),
    "--layout": ("periscopy: the monitor's block layout", "layout"),
    "--view-exponents": ("periscopy: LCD view-angle exponents", "H,V"),
    "--block-samples": ("periscopy: LTM sample points per block", "N x N"),
    "--background": ("periscopy: the background fitted per channel", "background"),
    "--channels": ("periscopy: colour channels", "r,g,b"),
    "--uq": ("periscopy: also sample each channel's posterior", "posterior"),
    "--uq-sampler": ("periscopy --uq: the Langevin sampler", "sampler"),
    "--uq-time-limit": ("periscopy --uq: sampling budget per channel", "s"),
    "--capture": ("a real periscopy photograph as the data", "FILE.mat"),
    "--channel": ("--capture: the colour channel", "colour channel"),
    "--height": ("sensor height", "px"),
}
#: where a flag's values may differ between commands, and why
TYPE_EXCEPTIONS = {
    "--backend": "solve takes NAME[:FORMULATION] of the registry, reconstruct a registry name, "
                 "uq a sampler (or map-region): the same concept, each command's choices",
    "--scene": "reconstruct requires it (photographs have no default scene)",
    "--force": "store_true where it overrides a refusal; bench's is the alias of --rerun",
    "--out": "bench's default is results/bench-NAME, the others write nothing without it",
    "--image": "synth-capture's default image is bar (its README's commands), problems' smiley",
}
PROBES = ("-1", "0", "0.5", "1", "3", "1e6", "1e308", "nan", "inf", "abc", "s0", "exact")


def _commands() -> dict:
    parser = build_parser()
    return next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices


def _options(sub) -> dict:
    return {o: a for a in sub._actions for o in a.option_strings if o not in ("-h", "--help")}


def _parses(action, text: str):
    """What the flag's type and choices make of ``text`` (the error class when refused)."""
    try:
        v = action.type(text) if action.type else text
    except (argparse.ArgumentTypeError, ValueError, TypeError) as e:
        return type(e).__name__
    if action.choices is not None and v not in action.choices:
        return "not a choice"
    return repr(v)


def test_every_flag_of_every_command_is_a_known_concept():
    unknown = {(name, flag) for name, sub in _commands().items() for flag in _options(sub)
               if flag not in CONCEPTS}
    assert not unknown, f"flags without a concept: {sorted(unknown)}"


def test_a_flag_means_and_parses_the_same_in_every_command():
    seen = {}
    for name, sub in _commands().items():
        for flag, action in _options(sub).items():
            if isinstance(action, AliasAction):  # held by test_aliases_say_what_they_stand_for
                continue
            help_text = (action.help or "") + " " + str(action.metavar or "")
            unit = CONCEPTS[flag][1]
            assert any(u.lower() in help_text.lower() for u in unit.split("|")), \
                f"{name} {flag}: its help does not name {unit!r}: {help_text!r}"
            behaviour = (type(action).__name__, tuple(_parses(action, p) for p in PROBES)
                         if action.nargs != 0 else None)
            seen.setdefault(flag, {})[name] = behaviour
    for flag, by_command in seen.items():
        if flag in TYPE_EXCEPTIONS or len(set(by_command.values())) == 1:
            continue
        raise AssertionError(f"{flag} parses differently in {sorted(by_command)}: {by_command}")


@pytest.mark.parametrize("command", ["solve", "export-problem", "uq", "ltm"])
def test_problem_flags_are_spec_fields_parsed_as_none_with_the_default_stated(command):
    sub = _commands()[command]
    for flag, action in _options(sub).items():
        field = FLAG_FIELDS.get(flag)
        if field is None or flag in ("--rank", "--rank-tol", "--sketch-size", "--no-camera-noise"):
            continue
        assert action.default is None, f"{command} {flag}: parsed default {action.default!r}"
        if field in ("scene", "noise", "camera_noise", "operator", "frames", "image",
                     "constraints"):
            value = default_of(command, field)
            shown = (("on" if value else "off") if isinstance(value, bool)
                     else f"{value:g}" if isinstance(value, float) else value)
            assert f"(default: {shown})" in " ".join(action.help.split()), \
                f"{command} {flag}: help does not state its default {shown!r}: {action.help!r}"


def test_aliases_say_what_they_stand_for(capsys):
    for name, sub in _commands().items():
        for flag, action in _options(sub).items():
            if isinstance(action, AliasAction):
                assert action.help.startswith("alias"), (name, flag)
    parser = build_parser()
    parser.parse_args(["uq", "--sampler", "exact-hmc"])
    parser.parse_args(["solve", "--tikhonov", "identity"])
    parser.parse_args(["bench", "--force"])
    parser.parse_args(["export-problem", "--out", "P.npz"])
    err = capsys.readouterr().err
    for note in ("--sampler exact-hmc stands for --backend exact-hmc",
                 "--tikhonov identity stands for --regulariser tikhonov-all",
                 "--force stands for --rerun", "--out P.npz stands for --output P.npz"):
        assert f"note: {note}" in err, err


def test_a_problem_file_refuses_the_flags_it_makes_meaningless(tmp_path, capsys):
    from polnlos_opt.problem.io import save_problem
    from polnlos_opt.problem.spec import ProblemSpec

    path = tmp_path / "P.npz"
    save_problem(ProblemSpec("tiny", noise=0.01).build(), path)
    for extra in (["--noise", "0.01"], ["--scene", "thesis"], ["--grid", "4"],
                  ["--regulariser", "tv"], ["--no-camera-noise"], ["--tikhonov", "identity"]):
        assert main(["solve", "--problem", str(path), "--no-reference", *extra]) == 2
        err = capsys.readouterr().err
        line = err.strip().splitlines()[-1]
        assert line.startswith("error: --") and ("problem file" in line), (extra, err)
    # the file itself still solves, reweighted by a number
    assert main(["solve", "--problem", str(path), "--no-reference", "--weight", "1e-3",
                 "--json"]) in (0, 1)
