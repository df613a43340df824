"""The synthetic renderers' shared projection, and the camera pipeline's import boundary."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

import forward
from forward.camera import calibration_from_camera
from forward.camera.synthetic import normalised_pixel_coordinates, plane_coordinates

from calibration_reference import pixels_to_wall

INTRINSICS = (60.0, 61.0, 32.5, 23.5, 64, 48)


def test_import_forward_does_not_import_cv2():
    code = "import sys, forward; print('cv2' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_pixel_rays_meet_the_wall_where_the_calibration_says():
    """Pixel centres traced to the wall plane agree with ``calibration_reference.pixels_to_wall`` and
    project back through ``wall_to_pixels`` (lens distortion included), to 1e-6 px."""
    camera = forward.load_scene("tiny").with_changes(camera={"intrinsics": INTRINSICS}).camera
    cal = calibration_from_camera(camera, [-0.15, 0.05, 0.001, -0.001, 0.0])
    xn, yn = normalised_pixel_coordinates(cal.camera_matrix, cal.dist_coeffs, cal.image_size)
    assert xn.shape == yn.shape == (48, 64)
    x, y, in_front = plane_coordinates(xn, yn, cal.rotation, cal.tvec)
    assert in_front.all()
    xy = np.column_stack([x.ravel(), y.ravel()])
    U, V = np.meshgrid(np.arange(64.0), np.arange(48.0))
    uv = np.column_stack([U.ravel(), V.ravel()])
    np.testing.assert_allclose(cal.wall_to_pixels(xy), uv, atol=1e-6)
    np.testing.assert_allclose(pixels_to_wall(cal, uv), xy, atol=1e-5)


def test_supersampled_rays_and_points_behind_the_camera():
    K = np.array([[100.0, 0.0, 9.5], [0.0, 100.0, 4.5], [0.0, 0.0, 1.0]])
    xn, yn = normalised_pixel_coordinates(K, None, (20, 10), supersample=2)
    assert xn.shape == (20, 40)
    np.testing.assert_allclose(xn[0, :2], (np.array([-0.25, 0.25]) - 9.5) / 100.0)
    np.testing.assert_allclose(yn[:2, 0], (np.array([-0.25, 0.25]) - 4.5) / 100.0)
    # a plane 1 m in front (X_cam = X + (0, 0, 1)) is hit at x = xn, y = yn; one behind is not
    x, y, front = plane_coordinates(xn, yn, np.eye(3), [0.0, 0.0, 1.0])
    assert front.all()
    np.testing.assert_allclose(x, xn, atol=1e-15)
    np.testing.assert_allclose(y, yn, atol=1e-15)
    assert not plane_coordinates(xn, yn, np.eye(3), [0.0, 0.0, -1.0])[2].any()


def test_scene_toml_written_beside_photographs_loads_back_equal(tmp_path):
    """Every built-in scene, with intrinsics added, survives write_scene_toml -> load_scene
    with the same content hash (what caches and reports key on)."""
    from forward.camera import write_scene_toml

    for name in forward.builtin_scenes():
        scene = forward.load_scene(name).with_changes(
            camera={"intrinsics": (600.0, 601.0, 319.5, 239.5, 640.0, 480.0)})
        back = forward.load_scene(write_scene_toml(scene, tmp_path / f"{name}.toml"))
        assert back.content_hash() == scene.content_hash(), name
