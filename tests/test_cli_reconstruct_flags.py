"""``calibrate``, ``reconstruct`` and ``synth-capture`` as a user meets them: a description and
examples, every option with its meaning and default, checked flags (one ``error:`` line naming
the flag, exit 2, nothing on stdout, before any file is read), ``--out`` checked first.

Nothing here renders or solves: every case fails in the first second (the end-to-end runs
with ``--json`` are in tests/test_synth_capture.py)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from polnlos_opt.backends import BACKENDS
from polnlos_opt.cli.main import build_parser, main

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = ("calibrate", "reconstruct", "synth-capture")
#: required arguments of each command (files that do not exist: the flag errors come first)
REQUIRED = {
    "calibrate": ["--views", "v1.png", "v2.png", "v3.png", "--wall-image", "w.png",
                  "--board-origin", "0", "0", "--output", "cal.json"],
    "reconstruct": ["--scene", "tiny", "--calibration", "cal.json",
                    "--images", "a.png", "b.png", "c.png", "d.png"],
    "synth-capture": ["--out", "capture"],
}


def _subparsers():
    parser = build_parser()
    action = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    return action.choices


def test_reconstruct_backend_choices_are_the_registry():
    sub = _subparsers()["reconstruct"]
    backend = next(a for a in sub._actions if a.dest == "backend")
    assert list(backend.choices) == list(BACKENDS)
    help_text = sub.format_help()
    assert "(default: clarabel)" in help_text and "(default: 60.0)" in help_text


def test_help_exits_zero_with_examples(capsys):
    for name in COMMANDS:
        assert main([name, "--help"]) == 0
        assert "examples:" in capsys.readouterr().out


BAD_FLAGS = [
    ("reconstruct", ["--time-limit", "0"], "--time-limit"),
    ("reconstruct", ["--time-limit", "inf"], "--time-limit"),
    ("reconstruct", ["--time-limit", "1e9"], "--time-limit"),
    ("reconstruct", ["--lam", "-1"], "--lam"),
    ("reconstruct", ["--lam", "1e308"], "--lam"),
    ("reconstruct", ["--gamma", "0"], "--gamma"),
    ("reconstruct", ["--gamma", "nan"], "--gamma"),
    ("reconstruct", ["--scale", "-2"], "--scale"),
    ("reconstruct", ["--min-valid-fraction", "0"], "--min-valid-fraction"),
    ("reconstruct", ["--min-valid-fraction", "1.5"], "--min-valid-fraction"),
    ("reconstruct", ["--max-masked-fraction", "1"], "--max-masked-fraction"),
    ("reconstruct", ["--max-masked-fraction", "-0.1"], "--max-masked-fraction"),
    ("reconstruct", ["--max-code", "0"], "--max-code"),
    ("reconstruct", ["--max-code", "4.5"], "--max-code"),
    ("reconstruct", ["--backend", "nosuch"], "--backend"),
    ("reconstruct", ["--model", "nosuch"], "--model"),
    ("reconstruct", ["--constraints", "clipped"], "--constraints"),
    ("calibrate", ["--square-length", "0"], "--square-length"),
    ("calibrate", ["--marker-length", "-1"], "--marker-length"),
    ("calibrate", ["--squares", "1", "5"], "--squares"),
    ("calibrate", ["--board-rotation", "1000"], "--board-rotation"),
    ("calibrate", ["--scale", "0"], "--scale"),
    ("synth-capture", ["--seed", "-1"], "--seed"),
    ("synth-capture", ["--seed", "1.5"], "--seed"),
    ("synth-capture", ["--width", "10"], "--width"),
    ("synth-capture", ["--height", "100000"], "--height"),
    ("synth-capture", ["--lam", "-1"], "--lam"),
    ("synth-capture", ["--image", "nope"], "--image"),
]


def _one_error_line(capsys, *names) -> str:
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert cap.out == "" and len(lines) == 1 and lines[0].startswith("error: "), cap.err
    assert "Traceback" not in cap.err
    for n in names:
        assert n in lines[0], (n, lines[0])
    return lines[0]


@pytest.mark.parametrize("command,extra,flag", BAD_FLAGS,
                         ids=[f"{c} {' '.join(e)}" for c, e, _ in BAD_FLAGS])
def test_bad_flag_is_one_error_line_naming_it(command, extra, flag, capsys, tmp_path,
                                              monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main([command, *REQUIRED[command], *extra]) == 2
    _one_error_line(capsys, flag)
    assert list(tmp_path.iterdir()) == []  # refused before anything was written


def test_board_values_are_checked_before_any_photograph_is_read(capsys, tmp_path,
                                                                monkeypatch):
    monkeypatch.chdir(tmp_path)
    base = REQUIRED["calibrate"]
    assert main(["calibrate", *base, "--marker-length", "0.06"]) == 2
    _one_error_line(capsys, "--marker-length", "--square-length")
    assert main(["calibrate", *base, "--dictionary", "DICT_NOPE"]) == 2
    line = _one_error_line(capsys, "--dictionary", "DICT_NOPE")
    assert "DICT_4X4_50" in line  # the accepted names are listed


def test_out_is_checked_before_any_work(capsys, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    calib = ["calibrate", *REQUIRED["calibrate"][:-2]]
    assert main([*calib, "--output", str(tmp_path)]) == 2
    _one_error_line(capsys, "--output", "is a folder")
    assert main([*calib, "--output", str(blocker / "cal.json")]) == 2
    _one_error_line(capsys, "--output", "not a folder")
    assert main(["reconstruct", *REQUIRED["reconstruct"], "--out", str(blocker)]) == 2
    _one_error_line(capsys, "--out", "not a folder")
    assert main(["synth-capture", "--out", str(blocker)]) == 2
    _one_error_line(capsys, "--out", "not a folder")
    # a missing input file after a valid --out: one line naming the file
    assert main(["reconstruct", *REQUIRED["reconstruct"], "--out", str(tmp_path / "r")]) == 2
    _one_error_line(capsys, "cal.json")


def test_bad_flag_from_the_shell_exits_2_without_traceback():
    r = subprocess.run([sys.executable, "-m", "polnlos_opt.cli", "reconstruct",
                        *REQUIRED["reconstruct"], "--gamma", "-1", "--json"], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.startswith("error: argument --gamma") and "Traceback" not in r.stderr
