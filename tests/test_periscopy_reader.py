"""Reading the computational-periscopy capture (forward/periscopy.py): crafted files of the same
format, every malformed, truncated or foreign one refused by one error naming the field; the
real file (not shipped: skipped with the reason when absent) in our frame and conventions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.io

import forward
from forward.periscopy import (CaptureFileError, CaptureModel, chair_rectangles,
                               default_capture_path, read_capture, to_ours)
from forward.scene_toml import write_scene_toml
from forward.select import select_model

REAL = default_capture_path()
needs_real = pytest.mark.skipif(
    not REAL.is_file(), reason=f"the periscopy capture {REAL} is absent (not shipped: download "
    "Data/TestPosChair/chair_test.mat of github.com/Computational-Periscopy/Ordinary-Camera and "
    "set POLNLOS_PERISCOPY to its path)")


def small_capture(rows=3, cols=4, n=8) -> dict:
    """The fields read_capture needs, for a tiny monitor and photo (their frame, metres)."""
    bs = np.array([[0.011156, 0.010544]])
    x0, z0 = 0.027, 0.139
    rng = np.random.default_rng(0)
    return {"test_image1": 1e6 * (1 + rng.random((n, n, 3))),
            "ground_truth1": rng.integers(0, 256, (rows, cols, 3)).astype(np.uint8),
            "D": np.array([[1.03]]), "FOV_LLCorner": np.array([[0.543, 0.064]]),
            "FOV_size": np.array([[0.401, 0.401]]), "NumBlocks_sim": np.array([[rows, cols]], np.uint8),
            "IlluminationBlock_Size": bs,
            "Mon_xdiscr": (x0 + bs[0, 0] * np.arange(1, cols + 1))[None],
            "Mon_zdiscr": (z0 + bs[0, 1] * np.arange(rows, 0, -1))[None],
            "Occ_LLcorner": np.array([[0.506, 0.594, 0.242]])}


def write(tmp_path, fields, name="c.mat") -> Path:
    p = tmp_path / name
    scipy.io.savemat(p, fields)
    return p


def test_small_capture_reads_in_our_conventions(tmp_path):
    d = small_capture()
    cap = read_capture(write(tmp_path, d), CaptureModel(samples=1))
    s = cap.scene
    assert cap.measurements.shape == (3, 64) and cap.truth.shape == (3, 4, 3)
    assert np.array_equal(cap.measurements[1], d["test_image1"][:, :, 1].ravel())
    assert np.allclose(cap.truth * 255, d["ground_truth1"])
    P = s.camera.patch_centers()  # patch centres are the samples, both edges included
    assert np.allclose(P[0, :2], [0.543, 0.064 + 0.401]) and np.allclose(P[-1, :2], [0.944, 0.064])
    Q = s.monitor.pixel_centers()  # column 0 = the block of largest x (their image column 1)
    assert Q[0, 0] > Q[1, 0] and Q[0, 1] > Q[4, 1] and np.allclose(Q[:, 2], 1.03)
    assert np.isclose(Q[0, 0], d["Mon_xdiscr"][0, -1] - 0.011156 / 2)
    assert np.isclose(Q[0, 1], d["Mon_zdiscr"][0, 0] - 0.010544 / 2)
    assert s.camera.polariser == "none" and s.ambient.fit == "constant"
    assert select_model(s).model == "intensity"
    back = forward.load_scene(write_scene_toml(s, tmp_path / "scene.toml"))
    assert back.ltm_hash() == s.ltm_hash()


def test_meas_channels_instead_of_test_image(tmp_path):
    d = small_capture()
    img = d.pop("test_image1")
    d.update(meas_r=img[:, :, 0], meas_g=img[:, :, 1], meas_b=img[:, :, 2])
    assert np.array_equal(read_capture(write(tmp_path, d)).measurements[2], img[:, :, 2].ravel())


@pytest.mark.parametrize("change, field", [
    (lambda d: d.pop("D"), "'D' missing"),
    (lambda d: d.pop("ground_truth1"), "'ground_truth1' missing"),
    (lambda d: d.update(FOV_size=np.array([[0.4]])), "'FOV_size': expected 2 numbers"),
    (lambda d: d.update(FOV_size=np.array([[0.4, -0.4]])), "'FOV_size': must be > 0"),
    (lambda d: d.update(Mon_xdiscr=d["Mon_xdiscr"][:, :3]), "'Mon_xdiscr': expected 4 numbers"),
    (lambda d: d.update(Mon_zdiscr=d["Mon_zdiscr"][:, ::-1]), "'Mon_zdiscr': block edges"),
    (lambda d: d.update(ground_truth1=np.zeros((3, 5, 3), np.uint8)), "'ground_truth1': expected shape"),
    (lambda d: d["test_image1"].__setitem__((0, 0, 0), np.nan), "'test_image1': contains NaN"),
    (lambda d: d.update(test_image1=np.ones((8, 6, 3))), "'test_image1': expected an"),
    (lambda d: d.update(D="far"), "'D': expected a numeric array"),
    (lambda d: d.update(Occ_LLcorner=np.array([[0.5, 1.5, 0.2]])), "'Occ_LLcorner': the occluder"),
])
def test_malformed_fields_are_named(tmp_path, change, field):
    d = small_capture()
    change(d)
    with pytest.raises(CaptureFileError, match=field):
        read_capture(write(tmp_path, d))


def test_truncated_foreign_and_missing_files(tmp_path):
    good = write(tmp_path, small_capture())
    cut = tmp_path / "cut.mat"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(CaptureFileError, match="cut.mat"):
        read_capture(cut)
    junk = tmp_path / "junk.mat"
    junk.write_bytes(b"not a MAT file at all" * 20)
    with pytest.raises(CaptureFileError, match="not a readable MATLAB v5 file"):
        read_capture(junk)
    foreign = write(tmp_path, {"A": np.eye(3), "y": np.ones(3)}, "problem.mat")
    with pytest.raises(CaptureFileError, match="field 'NumBlocks_sim' missing.*periscopy"):
        read_capture(foreign)
    with pytest.raises(CaptureFileError, match="no such file.*Computational-Periscopy"):
        read_capture(tmp_path / "absent.mat")


def test_chair_models_in_our_frame():
    D, ll = 1.03, np.array([0.506, 0.594, 0.242])
    sq, = chair_rectangles("square", ll, D)
    assert np.allclose(sq.center, to_ours(ll + [0.0375, 0, 0.0375], D)) and np.allclose(np.abs(sq.normal), [0, 0, 1])
    legs = chair_rectangles("square+legs", ll, D)
    assert len(legs) == 3 and np.isclose(legs[1].height, 0.242) and np.isclose(legs[1].width, 0.015)
    chair = chair_rectangles("chair", ll, D)
    assert len(chair) == 12
    seat = chair[0]  # horizontal: normal along our y (their z), reaching 7.5 cm towards the wall
    assert np.allclose(np.abs(seat.normal), [0, 1, 0]) and np.isclose(seat.center[2], D - 0.594 - 0.0375)
    with pytest.raises(ValueError, match="occluder"):
        chair_rectangles("table", ll, D)


@needs_real
def test_real_capture():
    cap = read_capture(REAL)
    assert cap.measurements.shape == (3, 126 * 126) and cap.truth.shape == (29, 36, 3)
    assert np.allclose(cap.occluder_ll, [0.506, 0.594, 0.242])
    assert cap.provenance["sha256"] == (REAL.parent / "SHA256SUMS").read_text().split()[0] \
        if (REAL.parent / "SHA256SUMS").is_file() else len(cap.provenance["sha256"]) == 64
    assert set(cap.provenance["authors_estimates"]) >= {"best_pos", "best_pos_4"}
    mo = cap.scene.monitor
    assert (mo.rows, mo.cols) == (29, 36) and np.isclose(mo.pixel_pitch * mo.pixel_aspect, 0.010544, atol=1e-6)
    # the photo is brighter where the unoccluded monitor light falls: the LTM's row sums
    # correlate with the photo's mean over channels
    s = cap.scene.with_changes(monitor={"samples": 1}, camera={"patches": (126, 126)})
    A = forward.build_ltm(s, "intensity").dense()
    x = cap.truth_unknowns(0)
    y = cap.measurements[0]
    M = np.column_stack([A @ x, np.ones_like(y)])
    r = y - M @ np.linalg.lstsq(M, y, rcond=None)[0]
    assert np.linalg.norm(r) / np.linalg.norm(y - y.mean()) < 0.25
