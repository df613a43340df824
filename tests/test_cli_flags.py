"""The command line as a user meets it: help, --version, flags checked up front with one
``error:`` line naming the flag (exit 2), strict JSON on a clean stdout, --out checked first."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from polnlos_opt import __version__
from polnlos_opt.backends import BACKENDS
from polnlos_opt.cli.jsonio import dumps, json_safe
from polnlos_opt.cli.main import build_parser, main

ROOT = Path(__file__).resolve().parents[1]


def _subparsers_action(parser):
    return next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")


def _subparsers(parser):
    return _subparsers_action(parser).choices


def _strict(text: str):
    """json.loads that refuses NaN / Infinity (not JSON)."""
    def refuse(c):
        raise ValueError(f"not JSON: {c}")
    return json.loads(text, parse_constant=refuse)


MY_COMMANDS = ("scenes", "ltm", "export-problem", "solve", "bench", "report", "uq")


@pytest.mark.parametrize("name", MY_COMMANDS + ("calibrate", "reconstruct", "synth-capture"))
def test_every_command_has_a_description_an_example_and_documented_options(name):
    sub = _subparsers(build_parser())[name]
    assert sub.description and "``" not in sub.description
    assert max(len(line) for line in sub.description.splitlines()) <= 100
    assert sub.epilog and "example" in sub.epilog and f"polnlos {name} " in sub.epilog
    text = sub.format_help()
    assert "``" not in text and "(default: None)" not in text
    formatter = sub._get_formatter()
    for action in sub._actions:
        if action.option_strings and action.dest != "help":
            assert action.help, f"{name} {action.option_strings}: no help"
            if action.default is not None and action.default is not False:
                assert "default" in formatter._get_help_string(action), \
                    f"{name} {action.option_strings}: default not shown"


def test_top_level_help_lists_every_command_with_a_line():
    parser = build_parser()
    helps = {a.dest: a.help for a in _subparsers_action(parser)._choices_actions}
    assert set(MY_COMMANDS) <= set(helps) and all(helps[c] for c in MY_COMMANDS)
    assert "``" not in parser.format_help()


def test_backend_choices_are_the_registry_and_problem_flag_is_described():
    sub = _subparsers(build_parser())
    backend = next(a for a in sub["solve"]._actions if a.dest == "backend")
    # NAME[:FORMULATION]: every registry name is listed in the help and checked on use
    assert all(name in backend.help for name in BACKENDS)
    assert main(["solve", "--backend", "no-such-backend"]) == 2
    problem = next(a for a in sub["export-problem"]._actions if a.dest == "problem")
    assert "export" in problem.help and "solve" not in problem.help


def test_version_and_help_exit_zero(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"polnlos {__version__}"
    assert main(["solve", "--help"]) == 0
    out = capsys.readouterr().out
    assert "(default: clarabel)" in " ".join(out.split()) and "examples:" in out


BAD_FLAGS = [
    (["solve", "--seed", "-1"], "--seed"),
    (["solve", "--seed", "1.5"], "--seed"),
    (["solve", "--noise", "1e308"], "--noise"),
    (["solve", "--noise", "-0.1"], "--noise"),
    (["solve", "--noise", "nan"], "--noise"),
    (["solve", "--time-limit", "0"], "--time-limit"),
    (["solve", "--time-limit", "-5"], "--time-limit"),
    (["solve", "--time-limit", "inf"], "--time-limit"),
    (["solve", "--max-iter", "0"], "--max-iter"),
    (["solve", "--tol", "0"], "--tol"),
    (["solve", "--lam", "-1"], "--lam"),
    (["solve", "--lam", "1e308"], "--lam"),
    (["solve", "--black-level", "1"], "--black-level"),
    (["solve", "--subdivide", "0"], "--subdivide"),
    (["solve", "--backend", "nosuch"], "--backend"),
    (["ltm", "--zero-tol", "-1"], "--zero-tol"),
    (["ltm", "--zero-tol", "nan"], "--zero-tol"),
    (["export-problem", "--seed", "-1", "--output", "P.npz"], "--seed"),
    (["bench", "--jobs", "0"], "--jobs"),
    (["bench", "--repeat", "-2"], "--repeat"),
    (["uq", "--seed", "-1"], "--seed"),
    (["uq", "--noise", "0"], "--noise"),
    (["uq", "--chains", "1"], "--chains"),
    (["uq", "--samples", "0"], "--samples"),
    (["uq", "--time-limit", "0"], "--time-limit"),
    (["uq", "--image", "nosuch"], "--image"),
    (["uq", "--grid", "0"], "--grid"),
    (["solve", "--grid", "-3"], "--grid"),
]


@pytest.mark.parametrize("argv,flag", BAD_FLAGS, ids=[" ".join(a) for a, _ in BAD_FLAGS])
def test_bad_flag_is_one_error_line_naming_it(argv, flag, capsys):
    assert main(argv) == 2
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and flag in lines[0], cap.err
    assert cap.out == ""


def test_bad_flag_from_the_shell_exits_2_without_traceback():
    r = subprocess.run([sys.executable, "-m", "polnlos_opt.cli", "solve", "--noise", "1e308",
                        "--json"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.startswith("error: argument --noise") and "Traceback" not in r.stderr


def test_out_is_checked_before_any_work(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["solve", "--out", str(blocker / "sub")]) == 2
    assert "--out" in capsys.readouterr().err
    assert main(["solve", "--out", str(blocker)]) == 2
    assert "not a folder" in capsys.readouterr().err
    assert main(["export-problem", "--scene", "tiny", "--output", str(tmp_path / "P.txt")]) == 2
    assert ".npz or .mat" in capsys.readouterr().err
    assert main(["export-problem", "--scene", "tiny", "--output", str(tmp_path)]) == 2
    assert "is a folder" in capsys.readouterr().err
    assert main(["bench", "quick", "--out", str(blocker)]) == 2
    assert "--out" in capsys.readouterr().err


def test_json_safe_turns_non_finite_numbers_into_null():
    import numpy as np

    obj = {"a": float("nan"), "b": [np.inf, np.float64(2.5), -math.inf], "c": np.array([1.0, np.nan]),
           "d": np.int64(3), "e": (None, "x")}
    assert _strict(dumps(obj)) == {"a": None, "b": [None, 2.5, None], "c": [1.0, None], "d": 3,
                                   "e": [None, "x"]}
    assert json_safe(float("inf")) is None


def test_failed_solve_json_is_strict_json_with_a_status():
    r = subprocess.run([sys.executable, "-m", "polnlos_opt.cli", "solve", "--backend", "emcee",
                        "--no-reference", "--json"], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 1
    lines = r.stdout.splitlines()
    assert len(lines) == 1
    out = _strict(lines[0])
    assert out["status"] == "unsupported" and out["objective"] is None
    assert out["verified"] is False and out["relative_gap"] is None


LIBRARY_NOISE = textwrap.dedent('''
    import ctypes, importlib, os, sys
    cli = importlib.import_module("polnlos_opt.cli.main")
    from polnlos_opt.cli.jsonio import print_json

    def noisy(args):
        os.write(1, b"** On entry to DGESDD parameter number 5 had an illegal value\\n")
        ctypes.CDLL(None).printf(b"IPOPT banner via C stdio\\n")
        print("a Python print inside a library")
        print_json({"status": "failed", "objective": float("nan")})
        return 1

    parser = cli.build_parser()
    args = parser.parse_args(["scenes", "--json"])
    args.func = noisy
    cli.build_parser = lambda: type("P", (), {"parse_args": lambda self, argv: args})()
    code = cli.main([])
    print("after the command: stdout restored")
    sys.exit(code)
''')


def test_library_output_never_reaches_stdout_with_json(tmp_path):
    script = tmp_path / "noisy.py"
    script.write_text(LIBRARY_NOISE)
    r = subprocess.run([sys.executable, str(script)], cwd=ROOT, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 1, r.stderr
    lines = r.stdout.splitlines()
    assert _strict(lines[0]) == {"status": "failed", "objective": None}
    assert lines[1:] == ["after the command: stdout restored"]
    for noise in ("DGESDD", "IPOPT banner", "a Python print"):
        assert noise in r.stderr and noise not in r.stdout


def test_scenes_json_is_one_line(capsys):
    assert main(["scenes", "--json"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 1 and {"name", "description"} <= set(_strict(out[0])[0])


def test_grid_regrids_the_scene_over_the_same_screen(tmp_path, capsys):
    """--grid N: an N x N monitor over the same screen, patches scaled alike; a grid that
    changes a non-square monitor's aspect ratio is one error line."""
    import forward
    from forward.regrid import regridded_scene

    s = regridded_scene(forward.load_scene("glossy-close"), 64)
    assert (s.monitor.rows, s.monitor.cols, s.camera.patches) == (64, 64, (86, 86))
    assert abs(s.monitor.pixel_pitch * 64 - 0.3) < 1e-12
    wide = forward.load_scene("tiny").with_changes(monitor={"rows": 4, "cols": 6})
    assert regridded_scene(wide, 6).monitor.cols == 9
    with pytest.raises(forward.SceneError, match="grid: 3 rows would give the 4 x 6 monitor 4.5"):
        regridded_scene(wide, 3)
    text = (Path(forward.__file__).parent / "scenes" / "tiny.toml").read_text()
    wide_file = tmp_path / "wide.toml"
    wide_file.write_text(text.replace("rows = 8", "rows = 4").replace("cols = 8", "cols = 6"))
    assert main(["solve", "--scene", str(wide_file), "--grid", "3", "--no-reference"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --grid 3: 3 rows would give the 4 x 6 monitor 4.5") and \
        err.count("\n") == 1, err
    assert main(["solve", "--scene", "tiny", "--grid", "4", "--no-reference", "--json"]) == 0
    assert _strict(capsys.readouterr().out.strip().splitlines()[-1])["n_unknowns"] == 48
