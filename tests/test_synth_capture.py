"""``polnlos synth-capture`` -> ``calibrate`` -> ``reconstruct``, end to end from the files.

The tiny scene (8 x 8 monitor, 12 x 12 wall patches) showing "bar", seed 0, on a 640 x 480
sensor: the commands the folder's README gives are run as written (shell glob expanded).
Measured: calibration reprojection RMS 0.053 px (intrinsics) / 0.094 px (wall pose); the
white capture fits the radiometric scale 39.317 against the true 39.3 (0.03%); relative s0
error 0.0164 at lam 1e-8 (0.014 at 1e-9, 0.028 at 1e-7, 0.119 at 1e-6), residual 1.03 times
the estimated noise. Tolerances are in the tests.
"""

from __future__ import annotations

import contextlib
import glob
import io
import json
import shlex

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

import forward
from polnlos_opt.cli import reconstruct
from polnlos_opt.cli.main import main


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    """One BLAS thread (see tests/test_capture.py: small LAPACK calls slow down on the
    shared machine with two)."""
    with threadpool_limits(1):
        yield


def strict_json(text: str):
    """json.loads that refuses NaN / Infinity (not JSON)."""
    def refuse(c):
        raise ValueError(f"not JSON: {c}")
    return json.loads(text, parse_constant=refuse)


def _run(line: str, capsys) -> tuple[int, str]:
    """Run one README command line (``polnlos ...``) in-process through the CLI's ``main``
    (flags parsed and checked, --json output diverted as from the shell); (exit status,
    stdout)."""
    words = shlex.split(line)
    assert words[0] == "polnlos"
    argv = [w2 for w in words[1:] for w2 in (sorted(glob.glob(w)) if "*" in w else [w])]
    rc = main(argv)
    return rc, capsys.readouterr().out


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "capture"
    assert main(["synth-capture", "--out", str(out), "--scene", "tiny", "--image", "bar",
                 "--seed", "0"]) == 0
    return out


@pytest.fixture(scope="module")
def calibrated(folder):
    """The README's calibrate command with --json: (exit status, its strict-JSON summary)."""
    m = json.loads((folder / "manifest.json").read_text())
    words = shlex.split(m["commands"][0] + " --json")
    with contextlib.redirect_stdout(io.StringIO()) as buf:
        rc = main([w2 for w in words[1:] for w2 in (sorted(glob.glob(w)) if "*" in w else [w])])
    lines = buf.getvalue().splitlines()
    assert len(lines) == 1, lines
    return rc, strict_json(lines[0])


def test_folder_is_complete_and_says_what_each_file_is(folder):
    m = json.loads((folder / "manifest.json").read_text())
    readme = (folder / "README.md").read_text()
    names = set(m["files"])
    assert {"calibration/wall.png", "capture/pol_0.png", "capture/pol_135.png",
            "capture/pol_dark.png", "white/white_90.png", "truth.npy", "scene.toml"} <= names
    assert sum(n.startswith("calibration/view_") for n in names) == 8
    for n in names:
        assert (folder / n).stat().st_size > 0, n
        assert f"`{n}`" in readme, n
    for c in m["commands"]:
        assert c in readme
    # raw 16-bit codes of a 14-bit sensor with a pedestal; the dark frame holds the pedestal
    from forward.camera import read_image
    img, dark = read_image(folder / "capture/pol_0.png"), read_image(folder / "capture/pol_dark.png")
    assert img.dtype == np.uint16 and img.max() <= 2 ** 14 - 1
    assert abs(float(np.median(dark)) - m["pedestal"]) <= 1
    # the scene file is the scene the photographs were rendered for, intrinsics included
    scene = forward.load_scene(folder / "scene.toml")
    assert scene.content_hash() == m["scene_hash"] and scene.camera.intrinsics is not None
    truth = np.load(folder / "truth.npy")
    assert truth.shape == (scene.monitor.rows, scene.monitor.cols)


def test_readme_commands_calibrate_and_reconstruct_end_to_end(folder, calibrated, capsys):
    m = json.loads((folder / "manifest.json").read_text())
    reconstruct_cmd = m["commands"][1]
    rc, cal = calibrated
    assert rc == 0 and cal["n_views"] == 8 and not cal["rejected_views"]
    assert cal["intrinsics_rms_px"] < 0.3 and cal["wall_pose_rms_px"] < 0.3
    rc, text = _run(reconstruct_cmd + " --json", capsys)
    assert len(text.splitlines()) == 1
    rep = strict_json(text)
    assert rc == 0 and rep["solver"]["status"] == "optimal"
    # the exit status is the independent check's (the default low tier), not the status
    assert rep["solver"]["verified"] and rep["solver"]["tier"] == "low"
    assert rep["solver"]["relative_gap"] <= 1e-3 and "verified at the low" in \
        rep["solver"]["verdict_reason"]
    assert rep["patches"]["masked_fraction"] == 0
    assert rep["radiometric_scale"]["source"] == "white reference capture"
    assert rep["radiometric_scale"]["scale"] == pytest.approx(m["radiometric_scale_true"],
                                                              rel=5e-3)
    assert 0.8 < rep["solver"]["residual_over_noise_rms"] < 1.3
    # the error against the true image is reported, and small: a real recovery of the bar
    assert rep["solver"]["relative_error"] < 0.03
    assert (folder / "reconstruction" / "reconstruction.png").stat().st_size > 0
    assert "against the truth: relative error" in (folder / "reconstruction/report.md").read_text()


def _one_error_line(capsys, *names):
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert cap.out == "" and len(lines) == 1 and lines[0].startswith("error: "), cap.err
    for n in names:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def test_bad_options_are_refused_by_name(folder, tmp_path, capsys):
    assert main(["synth-capture", "--out", str(folder)]) == 2
    _one_error_line(capsys, "--out", "not empty", "--force")
    assert main(["synth-capture", "--out", str(tmp_path / "x"), "--image", "nope"]) == 2
    _one_error_line(capsys, "--image", "nope")
    for flag, value in (("--width", "10"), ("--height", "1e9"), ("--seed", "-1"),
                        ("--lam", "nan")):
        assert main(["synth-capture", "--out", str(tmp_path / "y"), flag, value]) == 2
        _one_error_line(capsys, flag)
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["synth-capture", "--out", str(blocker)]) == 2
    _one_error_line(capsys, "--out", "not a folder")
    with pytest.raises(ValueError, match="--truth"):
        reconstruct.load_truth(str(tmp_path / "no.npy"))


def test_failed_reconstruction_is_strict_json_and_exit_1(folder, calibrated, capsys, tmp_path):
    """A backend that refuses the problem (emcee: 192 unknowns > 32) is a recorded status:
    one line of strict JSON, exit status 1, the report still written."""
    m = json.loads((folder / "manifest.json").read_text())
    cmd = m["commands"][1].replace(f"--out {folder / 'reconstruction'}",
                                   f"--backend emcee --json --out {tmp_path / 'rec'}")
    assert "--backend emcee" in cmd
    rc, text = _run(cmd, capsys)
    assert rc == 1 and len(text.splitlines()) == 1
    rep = strict_json(text)
    assert rep["solver"]["backend"] == "emcee" and rep["solver"]["status"] == "unsupported"
    assert (tmp_path / "rec" / "report.json").stat().st_size > 0



def test_reconstruct_exit_status_is_the_independent_checks(folder, calibrated, capsys,
                                                           tmp_path, monkeypatch):
    """A backend that claims an optimum with a bad x: exit 1 and says why (before, the exit
    status was the backend's status)."""
    from test_lying_backends import LIAR

    from polnlos_opt import backends

    (tmp_path / "liar_backend.py").write_text(LIAR)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(backends.BACKENDS, "liar", "liar_backend")
    m = json.loads((folder / "manifest.json").read_text())
    rc, text = _run(m["commands"][1] + " --backend liar --json", capsys)
    rep = strict_json(text)
    assert rep["solver"]["status"] == "optimal" and rc == 1
    assert not rep["solver"]["verified"] and rep["solver"]["verdict"] == "failed"
    assert "claims an optimum but the independent check fails" in rep["solver"]["verdict_reason"]
