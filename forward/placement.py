"""Where a scene's monitor and camera sit: the placement checks of
:func:`forward.scene.validate_scene` (the monitor in front of the wall and facing it, the
camera in front of the wall seeing its region of interest, the intrinsics' image covering it),
each naming its field as every scene check does."""

from __future__ import annotations

import numpy as np

from .errors import SceneError

#: at most this many monitor pixels and this many wall patches (an LTM of 10^6 x 10^6 blocks
#: is far beyond any memory; larger grids are refused before anything is allocated)
MAX_GRID = 10 ** 6


def _check(cond: bool, field_name: str, msg: str, value) -> None:
    """SceneError ``field_name: msg, got value`` unless ``cond``."""
    if not cond:
        raise SceneError(f"{field_name}: {msg}, got {value!r}")


def _finite(vals, field_name: str) -> None:
    arr = np.asarray(vals, dtype=float)
    _check(bool(np.all(np.isfinite(arr))), field_name, "must be finite", vals)


def _grid_corners(n_first: int, n_second: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the first/last entries of a grid's two axes (its corner samples)."""
    return np.unique([0, n_first - 1]), np.unique([0, n_second - 1])


def check_placement(mo, ca) -> None:
    """SceneError naming the field when the monitor ``mo`` or the camera ``ca``
    (forward.scene.Monitor, Camera) is placed where the model cannot hold."""
    right, up, nrm = mo.axes
    # z is linear over the pixel grid: its corners bound every pixel
    rr, cc = _grid_corners(mo.rows, mo.cols)
    pix = (np.asarray(mo.center, float)[None, None, :]
           + (((mo.rows - 1) / 2 - rr) * mo.pixel_pitch * mo.pixel_aspect)[:, None, None] * up
           + ((cc - (mo.cols - 1) / 2) * mo.pixel_pitch)[None, :, None] * right).reshape(-1, 3)
    _check(bool(np.all(pix[:, 2] > 0)), "monitor.center",
           "monitor is behind (or cuts) the wall plane z = 0: every pixel needs z > 0", mo.center)
    _check(nrm[2] < 0, "monitor.normal", "the screen must face the wall (normal z < 0)", mo.normal)
    for f in ("position", "look_at", "up", "roi_center", "roi_size"):
        _finite(getattr(ca, f), f"camera.{f}")
    _check(ca.roi_size[0] > 0 and ca.roi_size[1] > 0, "camera.roi_size", "must be > 0", ca.roi_size)
    _check(len(ca.patches) == 2 and ca.patches[0] >= 1 and ca.patches[1] >= 1, "camera.patches",
           "must be two integers >= 1", ca.patches)
    _check(ca.n_patches <= MAX_GRID, "camera.patches", f"nx x ny must be at most {MAX_GRID} patches",
           ca.patches)
    _check(ca.polariser in ("linear", "full", "none"), "camera.polariser",
           "must be 'linear', 'full' or 'none'", ca.polariser)
    if ca.polariser != "none":
        from .measure import analysis_matrix

        try:
            analysis_matrix(ca.polariser_angles_deg)
        except ValueError as e:
            raise SceneError(f"camera.polariser_angles_deg: {str(e).split(': ', 1)[-1]}") from None
    _check(ca.position[2] > 0, "camera.position", "camera must be in front of the wall (z > 0)",
           ca.position)
    cam_right, _, fwd = ca.axes
    # the depth along fwd is linear over the patch grid: some patch is in front of the
    # camera exactly when some corner patch is
    w_roi, h_roi = ca.roi_size
    ix, iy = _grid_corners(ca.patches[0], ca.patches[1])
    X, Y = np.meshgrid(ca.roi_center[0] - w_roi / 2 + (ix + 0.5) * w_roi / ca.patches[0],
                       ca.roi_center[1] + h_roi / 2 - (iy + 0.5) * h_roi / ca.patches[1])
    corners = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1)
    rel = corners - np.asarray(ca.position)
    _check(bool(np.any(rel @ fwd > 0)), "camera.look_at", "camera sees none of the wall ROI",
           ca.look_at)
    if ca.intrinsics is not None:
        patches = ca.patch_centers()
        fx, fy, cx, cy, wd, ht = ca.intrinsics
        _check(fx > 0 and fy > 0 and wd >= 1 and ht >= 1, "camera.intrinsics",
               "need fx, fy > 0 and width, height >= 1", ca.intrinsics)
        uv = ca.project(patches)
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < wd) & (uv[:, 1] >= 0) & (uv[:, 1] < ht)
        _check(bool(np.any(inside)), "camera.intrinsics",
               "no wall patch of the ROI falls inside the image", ca.intrinsics)
