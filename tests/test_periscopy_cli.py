"""``polnlos periscopy CAPTURE.mat``: one command from a capture file to a verified colour
reconstruction, on a small simulated capture of the real format (seconds); bad input is one
error line and exit status 2."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.io

from forward.images import make_image
from forward.periscopy import CaptureModel, read_capture, simulate_capture
from polnlos_opt.cli.main import main

from test_capture_fit import small_geometry


@pytest.fixture(scope="module")
def capture_file(tmp_path_factory):
    """A .mat file of the real format whose photo the honest simulator made (12 x 16
    blocks, 24 x 24 samples, the chair at the file's measured position)."""
    tmp = tmp_path_factory.mktemp("cli")
    base = small_geometry(tmp)
    img = make_image("candy", 12, 16, rgb=True)
    sim = simulate_capture(base, img, model=CaptureModel(samples=2, background="constant"),
                           scale=[2e6, 1.5e6, 1e6], background=[[3e4]] * 3, sigma=[30.0] * 3,
                           subdivide=2, rng=0)
    d = scipy.io.loadmat(tmp / "small.mat")
    d["test_image1"] = np.stack([m.reshape(24, 24) for m in sim.measurements], axis=-1)
    d["ground_truth1"] = np.round(255 * img).astype(np.uint8)
    p = tmp / "capture.mat"
    scipy.io.savemat(p, {k: v for k, v in d.items() if not k.startswith("__")})
    return p


def test_one_command_writes_the_reconstruction(capture_file, tmp_path, capsys):
    out = tmp_path / "out"
    code = main(["periscopy", str(capture_file), "--occluder", "measured", "--no-select",
                 "--background", "constant", "--no-reference", "--tier", "low", "--out", str(out),
                 "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0 and summary["verified"]
    rec = np.load(out / "reconstruction.npy")
    assert rec.shape == (12, 16, 3) and np.all(rec >= 0)
    assert np.load(out / "reconstruction_tikhonov.npy").shape == (12, 16, 3)
    assert (out / "reconstruction.png").stat().st_size > 0
    on_disk = json.loads((out / "summary.json").read_text())
    assert {r["regulariser"] for r in on_disk["results"]} == {"tv", "tikhonov"}
    assert len(on_disk["results"]) == 6 and on_disk["occluder"]["source"].startswith("tape")
    for r in on_disk["results"]:
        assert r["weight_rule"] == "quasi-optimality" and r["at_upper"] == 0
        assert r["correlation"] > 0.5, r  # the candy is recognisable on this simulated wall
    back = read_capture(capture_file)
    assert back.truth.shape == (12, 16, 3)
    assert "background" in on_disk["results"][0] and on_disk["model"].startswith("chair")


@pytest.mark.slow
def test_selection_and_estimated_occluder_run(capture_file, tmp_path, capsys):
    """The whole default pipeline (about 5 minutes here: the authors' search box at full
    resolution on this small capture)."""
    code = main(["periscopy", str(capture_file), "--channels", "g", "--regulariser",
                 "tikhonov", "--weight", "1e-6", "--no-reference", "--json"])
    s = json.loads(capsys.readouterr().out)
    assert code == 0 and s["occluder"]["source"] == "estimated from the photograph"
    assert s["occluder"]["distance"] < 0.02
    assert s["selection"]["criterion"] == "bic" and len(s["results"]) == 1


@pytest.mark.parametrize("argv, message", [
    (["--channels", "r,x"], "--channels"),
    (["--regulariser", "tv-s012"], "--regulariser"),
    (["--occluder", "1,2"], "--occluder"),
    (["--view-exponents", "-1,2"], "--view-exponents"),
])
def test_bad_flags_are_one_error_line(capture_file, capsys, argv, message):
    code = main(["periscopy", str(capture_file), *argv])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("error:") and message in err and err.count("\n") == 1


def test_bad_files_are_one_error_line(tmp_path, capsys):
    junk = tmp_path / "junk.mat"
    junk.write_bytes(b"\x00" * 300)
    assert main(["periscopy", str(junk)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and "junk.mat" in err and err.count("\n") == 1
    assert main(["periscopy", str(tmp_path / "none.mat")]) == 2
    assert "no such file" in capsys.readouterr().err
