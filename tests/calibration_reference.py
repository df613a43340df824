"""Pinhole-camera maps of a :class:`forward.camera.Calibration` written out by hand (tests only):
the checks of its ``wall_to_pixels`` (``cv2.projectPoints``, lens distortion included)."""

from __future__ import annotations

import cv2
import numpy as np


def homography(cal) -> np.ndarray:
    """H (3, 3) = K [r1 r2 t]: homogeneous wall (x, y, 1) -> undistorted pixel coordinates."""
    R = cal.rotation
    H = cal.camera_matrix @ np.column_stack([R[:, 0], R[:, 1], cal.tvec])
    return H / H[2, 2]


def pixels_to_wall(cal, uv) -> np.ndarray:
    """Wall (x, y) (k, 2) seen at pixel coordinates (k, 2); NaN where rays miss the wall."""
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    n = cv2.undistortPoints(uv.reshape(-1, 1, 2), cal.camera_matrix,
                            cal.dist_coeffs).reshape(-1, 2)
    rays = np.einsum("ki,ij->kj", np.column_stack([n, np.ones(len(n))]), cal.rotation)  # wall
    c = cal.camera_position
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = -c[2] / rays[:, 2]
    out = c[None, :2] + lam[:, None] * rays[:, :2]
    out[~(lam > 0)] = np.nan
    return out
