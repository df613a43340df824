"""From photographs to a reconstruction: ChArUco calibration, polariser capture, reconstruct.

Synthetic end to end on the tiny scene (8 x 8 monitor, 12 x 12 wall patches) seen by a
640 x 480 camera (f = 600 px, principal point off-centre by (3, -2) px): board photographs
rendered from known poses are calibrated, the four polariser photographs of the wall are
rendered from the forward model with the camera noise model (full well 1e5 electrons,
14-bit ADC, pedestal 200 codes, dark frame) and written as 16-bit PNG files, and
``reconstruct`` recovers the hidden "bar" image. Stated tolerances are in the tests.
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import cv2
import numpy as np
import pytest
from threadpoolctl import threadpool_limits

import forward
from forward.camera import (BoardSpec, Calibration, CalibrationError, CaptureError,
                            board_pose_in_camera, board_to_wall, calibrate, calibrate_intrinsics,
                            calibration_from_camera, detect_board, load_polariser_images,
                            pose_looking_at, render_charuco_views, render_polariser_photos,
                            sample_wall_patches, write_scene_toml)
from forward.measure import NoiseModel
from polnlos_opt import solvers
from polnlos_opt.problem.assemble import make_problem
from forward.images import make_image
from forward.select import select_model
from polnlos_opt.reconstruct.pipeline import reconstruct
from polnlos_opt.cli.reconstruct import add_parsers
from calibration_reference import homography, pixels_to_wall

W, H, F = 640, 480, 600.0
INTRINSICS = (F, F, W / 2 - 0.5 + 3.0, H / 2 - 0.5 - 2.0, W, H)
FULL_WELL = 1e5
LAM = 1e-8  # relative to ||A||_2^2
IMAGE = "bar"
BOARD = BoardSpec()  # 7 x 5 squares of 5 cm, 3.75 cm DICT_4X4_50 markers
BOARD_ORIGIN = (-BOARD.size[0] / 2, BOARD.size[1] / 2)  # board centred on the wall origin
# handheld intrinsics views: camera position in the board frame (z < 0 faces the print), up
VIEW_POSES = [((0.175, 0.125, -0.70), (0, -1, 0)), ((0.50, 0.10, -0.60), (0, -1, 0)),
              ((-0.15, 0.20, -0.60), (0, -1, 0)), ((0.20, 0.45, -0.60), (0, -1, 0)),
              ((0.20, -0.20, -0.65), (0, -1, 0)), ((0.40, 0.35, -0.55), (0.3, -1, 0)),
              ((0.00, -0.10, -0.60), (-0.3, -1, 0)), ((0.175, 0.125, -0.45), (1, -1, 0))]


def truth_for(scene: forward.Scene, image: str, model: str | None = None) -> np.ndarray:
    """x_true of ``scene`` showing the named test image (for synthetic runs)."""
    mo = scene.monitor
    return forward.true_unknowns(scene, make_image(image, mo.rows, mo.cols,
                                                   black_level=mo.black_level),
                                 select_model(scene, model).model)


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    """Small dense LAPACK calls (||A||_2 of a 432 x 192 matrix) took 5 s instead of 0.02 s with
    two OpenBLAS threads on the shared, overloaded 2-core machine; one thread avoids that."""
    with threadpool_limits(1):
        yield


def board_views(camera_matrix, dist, rng, poses=VIEW_POSES):
    centre = np.array([BOARD.size[0] / 2, BOARD.size[1] / 2, 0.0])
    ps = [pose_looking_at(pos, centre + rng.normal(0, 0.03, 3) * [1, 1, 0], up)
          for pos, up in poses]
    return render_charuco_views(BOARD, camera_matrix, (W, H), ps, dist, blur_sigma=0.5,
                                noise_std=1.0, rng=rng)


@pytest.fixture(scope="module")
def scene():
    return forward.load_scene("tiny").with_changes(camera={"intrinsics": INTRINSICS},
                                                   noise={"full_well": FULL_WELL})


@pytest.fixture(scope="module")
def true_cal(scene):
    return calibration_from_camera(scene.camera)


@pytest.fixture(scope="module")
def shots(true_cal):
    """(intrinsics views, wall view) rendered without lens distortion."""
    rng = np.random.default_rng(0)
    views = board_views(true_cal.camera_matrix, None, rng)
    R_bc, t_bc = board_pose_in_camera(true_cal.rotation, true_cal.tvec, BOARD_ORIGIN)
    wall = render_charuco_views(BOARD, true_cal.camera_matrix, (W, H), [(R_bc, t_bc)],
                                blur_sigma=0.5, noise_std=1.0, rng=rng)[0]
    return views, wall


@pytest.fixture(scope="module")
def cal(shots):
    views, wall = shots
    return calibrate(views, wall, BOARD, board_origin=BOARD_ORIGIN)


@pytest.fixture(scope="module")
def x_true(scene):
    return truth_for(scene, IMAGE)


# --- calibration --------------------------------------------------------------------------
def test_board_to_wall_convention():
    B, t = board_to_wall((0.1, 0.2))
    corners = {(0, 0): (0.1, 0.2), (0.35, 0): (0.45, 0.2), (0, 0.25): (0.1, -0.05)}
    for (bx, by), (wx, wy) in corners.items():
        np.testing.assert_allclose(B @ [bx, by, 0] + t, [wx, wy, 0], atol=1e-15)
    np.testing.assert_allclose(B @ [0, 0, 1], [0, 0, -1])  # board z points into the wall
    B90, _ = board_to_wall((0, 0), 90.0)
    np.testing.assert_allclose(B90 @ [1, 0, 0], [0, 1, 0], atol=1e-15)  # rows turned to +y


def test_calibration_recovers_intrinsics_and_wall_pose(cal, scene):
    """Measured: fx, fy within 0.05%, principal point within 1.2 px, camera centre within
    0.5 mm, rotation within 0.16 deg, RMS reprojection 0.06 px (intrinsics) / 0.07 px (wall)."""
    fx, fy, cx, cy, w, h = cal.intrinsics
    assert (w, h) == (W, H)
    assert abs(fx / F - 1) < 5e-3 and abs(fy / F - 1) < 5e-3
    assert abs(cx - INTRINSICS[2]) < 3 and abs(cy - INTRINSICS[3]) < 3
    cmp = cal.compare_camera(scene.camera)
    assert cmp["position_error_m"] < 5e-3
    assert cmp["rotation_error_deg"] < 0.5
    assert abs(cmp["x_axis_roll_deg"]) < 0.2
    assert cal.rms_intrinsics < 0.3 and cal.rms_wall_pose < 0.3
    assert cal.n_views == len(VIEW_POSES) and cal.n_wall_corners >= 20
    # the wall ROI lands where the true camera sees it (within 1.5 px everywhere)
    corners = scene.camera.patch_centers()[:, :2]
    uv_true = scene.camera.project(scene.camera.patch_centers())
    assert np.max(np.abs(cal.wall_to_pixels(corners) - uv_true)) < 1.5


def test_calibration_with_lens_distortion(true_cal):
    dist = np.array([-0.15, 0.05, 0.0, 0.0, 0.0])
    truth = calibration_from_camera(
        forward.load_scene("tiny").with_changes(camera={"intrinsics": INTRINSICS}).camera, dist)
    rng = np.random.default_rng(3)
    views = board_views(truth.camera_matrix, dist, rng)
    R_bc, t_bc = board_pose_in_camera(truth.rotation, truth.tvec, BOARD_ORIGIN)
    wall = render_charuco_views(BOARD, truth.camera_matrix, (W, H), [(R_bc, t_bc)], dist,
                                rng=rng)[0]
    cal = calibrate(views, wall, BOARD, board_origin=BOARD_ORIGIN)
    assert abs(cal.dist_coeffs[0] - dist[0]) < 0.03
    xy = np.stack(np.meshgrid(np.linspace(-0.25, 0.25, 9), np.linspace(-0.25, 0.25, 9)),
                  -1).reshape(-1, 2)
    err = np.abs(cal.wall_to_pixels(xy) - truth.wall_to_pixels(xy))
    assert np.max(err) < 1.5
    # pixels -> wall inverts wall -> pixels through the distortion model
    np.testing.assert_allclose(pixels_to_wall(cal, cal.wall_to_pixels(xy)), xy, atol=1e-6)
    # ignoring the distortion would be visibly wrong: the homography alone is off by pixels
    Hh = homography(cal) @ np.column_stack([xy, np.ones(len(xy))]).T
    assert np.max(np.abs((Hh[:2] / Hh[2]).T - truth.wall_to_pixels(xy))) > 3


def test_homography_matches_projection(true_cal, scene):
    xy = scene.camera.patch_centers()[:, :2]
    Hh = homography(true_cal) @ np.column_stack([xy, np.ones(len(xy))]).T
    uv_h = (Hh[:2] / Hh[2]).T
    np.testing.assert_allclose(uv_h, true_cal.wall_to_pixels(xy), atol=1e-9)
    np.testing.assert_allclose(uv_h, scene.camera.project(scene.camera.patch_centers()), atol=1e-9)
    np.testing.assert_allclose(pixels_to_wall(true_cal, uv_h), xy, atol=1e-9)
    np.testing.assert_allclose(true_cal.camera_position, scene.camera.position, atol=1e-12)


def test_calibration_json_roundtrip_and_validation(cal, tmp_path):
    p = cal.save(tmp_path / "cal.json")
    back = Calibration.load(p)
    np.testing.assert_allclose(back.camera_matrix, cal.camera_matrix)
    np.testing.assert_allclose(back.dist_coeffs, cal.dist_coeffs)
    np.testing.assert_allclose(homography(back), homography(cal))
    assert back.board == cal.board and back.rms_wall_pose == pytest.approx(cal.rms_wall_pose)
    good = json.loads(p.read_text())

    def bad(change, match):
        d = json.loads(json.dumps(good))
        change(d)
        q = tmp_path / "bad.json"
        q.write_text(json.dumps(d))
        with pytest.raises(CalibrationError, match=match):
            Calibration.load(q)

    bad(lambda d: d.update(format="other"), "not a polnlos calibration")
    bad(lambda d: d.update(camera_matrix=[[1, 0], [0, 1]]), "camera_matrix")
    bad(lambda d: d["camera_matrix"][0].__setitem__(0, -600.0), "camera_matrix")
    bad(lambda d: d.update(dist_coeffs=[0.1, 0.2]), "dist_coeffs")
    bad(lambda d: d.update(image_size=[640.5, 480]), "image_size")
    bad(lambda d: d.pop("wall_tvec"), "missing")
    bad(lambda d: d.update(wall_tvec=[0.0, 0.0, -d["wall_tvec"][2] - 5.0]), "behind the wall")
    bad(lambda d: d["board"].update(dictionary="DICT_NOPE"), "dictionary")
    bad(lambda d: d.update(radiometric_scale=-1.0), "radiometric_scale")
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(CalibrationError, match="not valid JSON"):
        Calibration.load(tmp_path / "junk.json")
    with pytest.raises(CalibrationError, match="not found"):
        Calibration.load(tmp_path / "missing.json")


def test_board_not_found_and_bad_views(shots, tmp_path):
    views, wall = shots
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((H, W), 128, np.uint8))
    with pytest.raises(CalibrationError, match="blank.png.*board not found"):
        detect_board(blank, BOARD)
    with pytest.raises(CalibrationError, match="board not found"):  # the wrong board spec
        detect_board(wall, BoardSpec(squares_x=5, squares_y=7, dictionary="DICT_5X5_50"))
    with pytest.raises(CalibrationError, match="wall image.*board not found"):
        calibrate(views, np.full((H, W), 128, np.uint8), BOARD, board_origin=BOARD_ORIGIN)
    res = calibrate_intrinsics(list(views[:4]) + [str(blank)], BOARD)
    assert [r[0] for r in res["rejected"]] == [str(blank)] and len(res["used"]) == 4
    with pytest.raises(CalibrationError, match="only 2 usable"):
        calibrate_intrinsics([views[0], views[1], str(blank)], BOARD)
    with pytest.raises(CalibrationError, match="differs"):
        calibrate_intrinsics([views[0], views[1][:-10]], BOARD)
    with pytest.raises(CalibrationError, match="file not found"):
        calibrate_intrinsics([tmp_path / "nope.png"], BOARD)
    with pytest.raises(CalibrationError, match="marker_length"):
        BoardSpec(marker_length=0.06)


# --- capture and sampling -----------------------------------------------------------------
def test_sampled_patches_match_the_forward_model(scene, true_cal, x_true):
    """Noiseless: patch values equal the model to 1e-4 relative; noisy: the estimated per-patch
    std is calibrated (z-scores of std 0.75..1.35 for every Stokes component)."""
    rng = np.random.default_rng(5)
    clean = render_polariser_photos(scene, true_cal, x_true,
                                    NoiseModel(full_well=1e9, read_noise=0.0, bit_depth=16), rng)
    p0 = sample_wall_patches(load_polariser_images(clean.images), true_cal, scene.camera)
    ref = clean.patch_stokes * clean.radiometric_scale
    assert p0.valid.all() and p0.samples_per_patch >= 12
    assert np.max(np.abs(p0.values - ref)) < 1e-4 * np.max(ref[:, 0])
    ph = render_polariser_photos(scene, true_cal, x_true, None, rng, pedestal=200)
    cap = load_polariser_images(ph.images, ph.dark, max_code=ph.max_code)
    pat = sample_wall_patches(cap, true_cal, scene.camera)
    z = (pat.values - ph.patch_stokes * ph.radiometric_scale) / pat.std
    assert np.all((z.std(axis=0) > 0.75) & (z.std(axis=0) < 1.35)), z.std(axis=0)
    # without the dark frame the pedestal biases s0 by pedestal / max_code * 2
    nodark = sample_wall_patches(load_polariser_images(ph.images, max_code=ph.max_code),
                                 true_cal, scene.camera)
    bias = np.mean(nodark.values[:, 0] - pat.values[:, 0])
    assert bias == pytest.approx(2 * 200 / ph.max_code, rel=0.02)


def test_prebuilt_ltm_accepted_for_its_scene_only(scene, true_cal, x_true):
    """A prebuilt 'linear' LTM is checked against ``Scene.ltm_hash()`` (what ``LTM.scene_hash``
    holds), so the LTM of a scene differing only in noise is accepted and gives the same
    photographs as the one built inside; another scene's LTM, or another model's, is refused."""
    noiseless = NoiseModel(full_well=1e9, read_noise=0.0, bit_depth=16)
    same_geometry = scene.with_changes(noise={"full_well": 2 * FULL_WELL})
    ltm = forward.build_ltm(same_geometry, "linear")
    assert ltm.scene_hash == scene.ltm_hash()
    assert same_geometry.content_hash() != scene.content_hash()
    given = render_polariser_photos(scene, true_cal, x_true, noiseless, np.random.default_rng(7),
                                    ltm=ltm)
    built = render_polariser_photos(scene, true_cal, x_true, noiseless, np.random.default_rng(7))
    assert all(np.array_equal(a, b) for a, b in zip(given.images, built.images))
    other = forward.build_ltm(scene.with_changes(wall={"m": 0.2}), "linear")
    with pytest.raises(CaptureError, match="'linear' LTM of this scene"):
        render_polariser_photos(scene, true_cal, x_true, noiseless, np.random.default_rng(7),
                                ltm=other)
    with pytest.raises(CaptureError, match="'linear' LTM of this scene"):
        render_polariser_photos(scene, true_cal, x_true, noiseless, np.random.default_rng(7),
                                ltm=forward.build_ltm(scene, "full"))


def test_linearisation_gamma_colour_and_saturation():
    rng = np.random.default_rng(1)
    lin = rng.uniform(0.05, 0.9, (4, 20, 30))
    codes = np.rint(65535 * lin ** (1 / 2.2)).astype(np.uint16)
    cap = load_polariser_images(list(codes), gamma=2.2)
    I0, I45, I90, I135 = lin
    np.testing.assert_allclose(cap.stokes[..., 0], (I0 + I45 + I90 + I135) / 2, atol=2e-4)
    np.testing.assert_allclose(cap.stokes[..., 1], I0 - I90, atol=2e-4)
    grey = np.rint(4000 * lin).astype(np.uint16)
    grey[2, 3, 4] = 4095  # saturated in one image only
    cap12 = load_polariser_images(list(grey), max_code=4095)
    colour = load_polariser_images([np.repeat(g[..., None], 3, axis=2) for g in grey],
                                   max_code=4095)
    np.testing.assert_allclose(colour.stokes, cap12.stokes, atol=1e-12)
    assert not cap12.valid[3, 4] and cap12.valid.sum() == 20 * 30 - 1
    assert any("colour" in w for w in colour.warnings)
    with pytest.raises(CaptureError, match="exceeds max_code 4095"):
        load_polariser_images(list(codes), max_code=4095)


def test_bad_capture_files(tmp_path):
    imgs = [np.full((20, 30), 1000 + 10 * i, np.uint16) for i in range(4)]
    paths = []
    for i, a in enumerate(imgs):
        paths.append(tmp_path / f"p{i}.png")
        cv2.imwrite(str(paths[-1]), a)
    with pytest.raises(CaptureError, match="nope.png.*file not found"):
        load_polariser_images(paths[:3] + [tmp_path / "nope.png"])
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"this is not a png")
    with pytest.raises(CaptureError, match="junk.png.*unreadable"):
        load_polariser_images(paths[:3] + [junk])
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), imgs[0][:10])
    with pytest.raises(CaptureError, match="small.png.*differs from .*p0.png"):
        load_polariser_images(paths[:3] + [small])
    eight = tmp_path / "eight.png"
    cv2.imwrite(str(eight), (imgs[0] // 256).astype(np.uint8))
    with pytest.raises(CaptureError, match="eight.png.*uint8 differs"):
        load_polariser_images(paths[:3] + [eight])
    with pytest.raises(CaptureError, match="dark frame.*small.png.*differs"):
        load_polariser_images(paths, dark=small)
    with pytest.raises(CaptureError, match="pixel type float32"):
        load_polariser_images([a.astype(np.float32) for a in imgs])
    with pytest.raises(CaptureError, match="expected 4 polariser images"):
        load_polariser_images(paths[:3])
    assert load_polariser_images(paths).stokes.shape == (20, 30, 3)


# --- the whole path -----------------------------------------------------------------------
def _parser():
    p = argparse.ArgumentParser(prog="polnlos")
    add_parsers(p.add_subparsers(dest="command", required=True))
    return p


def test_end_to_end_photographs_to_reconstruction(scene, cal, true_cal, x_true, tmp_path,
                                                  capsys):
    """Rendered 16-bit photographs -> calibrated sampling -> reconstruct (CLI, clarabel).

    Measured (full well 1e5, lam 1e-8): relative s0 error 0.0068 for this seed, 0.0014-0.0088
    over three other seeds (0.013-0.022 at the tiny scene's full well 2e4), against 0.0015 from
    the forward model's noiseless y at the same lam; the estimated calibration costs nothing
    measurable against the exact one; residual 1.04 times the estimated noise. Tolerance:
    error < 0.03 and within 0.025 of the noiseless direct solve.
    """
    rng = np.random.default_rng(11)
    ph = render_polariser_photos(scene, true_cal, x_true, None, rng, pedestal=200)
    assert all(im.dtype == np.uint16 for im in ph.images)
    files = ph.write(tmp_path / "photos")
    back = cv2.imread(str(files["0"]), cv2.IMREAD_UNCHANGED)
    assert back.dtype == np.uint16 and np.array_equal(back, ph.images[0])
    scene_file = write_scene_toml(scene, tmp_path / "scene.toml")
    cal_file = cal.save(tmp_path / "cal.json")
    out = tmp_path / "out"
    args = _parser().parse_args([
        "reconstruct", "--scene", str(scene_file), "--calibration", str(cal_file),
        "--images", *(str(files[k]) for k in ("0", "45", "90", "135")),
        "--dark", str(files["dark"]), "--scale", repr(ph.radiometric_scale),
        "--lam", repr(LAM), "--out", str(out), "--json"])
    assert args.func(args) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["solver"]["status"] == "optimal"
    # verified independently (Clarabel's answer is 2.4e-4 above the certified optimum here:
    # not verified at the mid tier, whatever its status says)
    assert rep["solver"]["verified"] and rep["solver"]["relative_gap"] <= 1e-3
    assert rep["patches"]["masked_fraction"] == 0 and rep["problem"]["rows_dropped"] == 0
    assert rep["calibration"]["intrinsics_rms_px"] < 0.3
    assert 0.7 < rep["solver"]["residual_over_noise_rms"] < 1.5
    assert rep["capture"]["max_code"] == 2 ** 14 - 1 and rep["capture"]["dark_frame"]
    for name in ("x.npy", "reconstruction.png", "report.md", "report.json", "patches.npz"):
        assert (out / name).is_file(), name
    x = np.load(out / "x.npy")
    s0, t0 = x[0::3], x_true[0::3]
    err = np.linalg.norm(s0 - t0) / np.linalg.norm(t0)
    direct = make_problem(scene, image=IMAGE, lam=LAM)
    err_direct = direct.relative_error(solvers.run(direct, "clarabel").x)
    assert err < 0.03 and err < err_direct + 0.025, (err, err_direct)
    # far better than the best constant image (error 0.93 for the bar): a real recovery
    assert err < 0.1 * np.linalg.norm(t0 - t0.mean()) / np.linalg.norm(t0)
    md = (out / "report.md").read_text()
    assert "reprojection RMS" in md and "status optimal" in md and "verified at the low" in md


def test_white_reference_fits_the_scale(scene, cal, true_cal, x_true):
    rng = np.random.default_rng(2)
    ph = render_polariser_photos(scene, true_cal, x_true, None, rng)
    mo = scene.monitor
    white = forward.true_unknowns(scene, np.ones((mo.rows, mo.cols)), "linear")
    wph = render_polariser_photos(scene, true_cal, white, None, rng, gain=ph.gain)
    rec = reconstruct(scene, cal, ph.images, white_images=wph.images, lam=LAM, x_true=x_true)
    sc = rec.report["radiometric_scale"]
    assert sc["source"] == "white reference capture"
    assert sc["scale"] == pytest.approx(ph.radiometric_scale, rel=5e-3)
    assert rec.report["solver"]["relative_error"] < 0.05
    with pytest.raises(ValueError, match="radiometric scale unknown"):
        reconstruct(scene, cal, ph.images, lam=LAM)


def test_roi_partly_outside_the_image_is_masked_and_reported(scene, x_true):
    shifted = calibration_from_camera(scene.with_changes(camera={"intrinsics": (
        F, F, INTRINSICS[2] + 200, INTRINSICS[3], W, H)}).camera)
    rng = np.random.default_rng(4)
    ph = render_polariser_photos(scene, shifted, x_true, None, rng)
    rec = reconstruct(scene, shifted, ph.images, scale=ph.radiometric_scale, lam=LAM,
                      x_true=x_true)
    summ = rec.report["patches"]
    assert 0 < summ["masked_fraction"] < 0.5 and set(summ["reasons"]) == {"ok", "outside"}
    assert rec.report["problem"]["rows_dropped"] == 3 * (summ["n_patches"] - summ["n_valid"])
    masked = np.flatnonzero(~rec.patches.valid)
    assert np.all(masked % 12 >= 6)  # the right-hand columns leave the image
    assert any("masked" in w for w in rec.report["warnings"])
    assert rec.result.status == "optimal" and np.isfinite(rec.report["solver"]["relative_error"])
    K_away = shifted.camera_matrix.copy()
    K_away[0, 2] += 700  # the whole ROI now projects right of the image
    away = dataclasses.replace(shifted, camera_matrix=K_away)
    with pytest.raises(CaptureError, match="no wall patch is usable.*outside"):
        reconstruct(scene, away, ph.images, scale=ph.radiometric_scale, lam=LAM)
    with pytest.raises(CaptureError, match="calibration is for"):
        reconstruct(scene, shifted, [im[:, :-2] for im in ph.images], scale=1.0, lam=LAM)


def test_saturation_masked_or_refused(scene, true_cal, x_true):
    rng = np.random.default_rng(6)
    over = NoiseModel.from_scene(scene.noise)
    some = render_polariser_photos(scene, true_cal, x_true,
                                   NoiseModel(over.full_well, over.read_noise, over.bit_depth,
                                              exposure=1.03), rng)
    rec = reconstruct(scene, true_cal, some.images, scale=some.radiometric_scale, lam=LAM,
                      x_true=x_true)
    summ = rec.report["patches"]
    assert summ["reasons"].get("saturated", 0) > 0 and summ["masked_fraction"] < 0.5
    assert rec.report["capture"]["saturated_pixel_fraction"] > 0
    mostly = render_polariser_photos(scene, true_cal, x_true,
                                     NoiseModel(over.full_well, over.read_noise, over.bit_depth,
                                                exposure=4.0), rng)
    with pytest.raises(CaptureError, match="masked.*saturated"):
        reconstruct(scene, true_cal, mostly.images, scale=mostly.radiometric_scale, lam=LAM)


def test_cli_arguments():
    p = _parser()
    with pytest.raises(SystemExit):
        p.parse_args(["reconstruct", "--scene", "tiny", "--calibration", "c.json",
                      "--images", "a.png", "b.png"])
    a = p.parse_args(["reconstruct", "--scene", "tiny", "--calibration", "c.json",
                      "--images", "a", "b", "c", "d"])
    assert a.backend == "clarabel" and a.lam is None and a.dark is None and a.out is None
    assert a.weight is None and a.regulariser is None  # the default: the weight rule
    with pytest.raises(CalibrationError, match="not found"):
        a.func(a)
