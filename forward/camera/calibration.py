"""Camera calibration with a ChArUco board (OpenCV contrib aruco, modern >= 4.7 API).

Two steps, both from photographs of one printed ChArUco board (:class:`BoardSpec`):

1. Intrinsics and lens distortion from several views of the board held at different poses
   (:func:`calibrate_intrinsics`: ``cv2.aruco.CharucoDetector`` finds the chessboard corners,
   ``CharucoBoard.matchImagePoints`` pairs them with board coordinates,
   ``cv2.calibrateCameraExtended`` fits the pinhole + distortion model and reports the RMS
   reprojection error, overall and per view).
2. The wall's pose from one photograph taken from the capture position with the board flat on
   the wall (:func:`estimate_wall_pose`: ``cv2.solvePnP`` with the planar IPPE solver, refined by
   Levenberg-Marquardt).

Frames and conventions
----------------------
* Wall frame = the scene's world frame (:mod:`forward.scene`): wall plane z = 0, +z towards the
  camera, wall (x, y) in metres.
* OpenCV board frame: origin at the board's top-left outer corner, x along the board's columns
  (to the right in the printed pattern), y along its rows (downwards in the print), z = x cross y
  pointing into the wall.
* Board-to-wall offset convention: the board is mounted printed side out with its top-left
  outer corner at wall ``board_origin = (x0, y0)`` and its rows turned by ``board_rotation_deg``
  counter-clockwise (seen from the camera side) from the wall's +x axis; with rotation 0 the
  print is upright: board x = wall +x, board y = wall -y, board z = wall -z. Explicitly
  ``X_wall = Rz(rotation) diag(1, -1, -1) X_board + (x0, y0, 0)``.
* Camera frame: OpenCV (x right along the image rows, y down, z forward), as
  :attr:`forward.scene.Camera.axes`. A :class:`Calibration` stores the wall-to-camera pose
  ``X_cam = R X_wall + t`` as a Rodrigues vector ``rvec`` and ``tvec`` (metres).
* Pixels: OpenCV coordinates, (0, 0) is the centre of the top-left pixel.

:meth:`Calibration.wall_to_pixels` maps wall (x, y) to pixel coordinates through the lens
distortion (``cv2.projectPoints``): what image sampling uses (without distortion, the
homography ``H = K [r1 r2 t]``). Calibrations are saved to and loaded from JSON
(:meth:`Calibration.save`, :meth:`Calibration.load`) with every field validated.

The board and both fitting steps live in :mod:`forward.camera.board` (re-exported here); this
module holds their result, :class:`Calibration`. Synthetic photographs of the board from known
cameras are rendered by :func:`forward.camera.synthetic.render_charuco_views`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from .board import (BoardSpec, CalibrationError, _load_view, board_pose_in_camera, board_to_wall,
                    calibrate_intrinsics, detect_board, estimate_wall_pose, read_board_image)

__all__ = ["CalibrationError", "BoardSpec", "Calibration", "detect_board", "calibrate_intrinsics",
           "estimate_wall_pose", "calibrate", "calibration_from_camera", "board_to_wall",
           "board_pose_in_camera", "pose_looking_at", "read_board_image"]

FORMAT = "polnlos-calibration"
VERSION = 1
_DIST_LENGTHS = (4, 5, 8, 12, 14)


def pose_looking_at(position, look_at, up=(0.0, 1.0, 0.0)):
    """World-to-camera (R, t) of a camera at ``position`` looking at ``look_at``.

    Same axes as :attr:`forward.scene.Camera.axes` (x right, y down, z forward):
    ``X_cam = R (X - position)``, so ``t = -R position``.
    """
    c = np.asarray(position, float)
    f = np.asarray(look_at, float) - c
    f = f / np.linalg.norm(f)
    right = np.cross(f, np.asarray(up, float))
    n = np.linalg.norm(right)
    if n < 1e-12:
        raise CalibrationError("pose_looking_at: up is parallel to the viewing direction")
    right = right / n
    R = np.stack([right, np.cross(f, right), f])
    return R, -R @ c


def _as_vec(v, n: int, name: str) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=float).ravel()
    except (TypeError, ValueError):
        raise CalibrationError(f"{name}: expected {n} numbers, got {v!r}") from None
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise CalibrationError(f"{name}: expected {n} finite numbers, got {v!r}")
    return a


@dataclass
class Calibration:
    """Intrinsics, distortion and wall pose of the capture camera (see the module docstring)."""

    camera_matrix: np.ndarray  #: (3, 3) K, pixels
    dist_coeffs: np.ndarray  #: OpenCV order (k1, k2, p1, p2[, k3, ...]), length 4/5/8/12/14
    image_size: tuple  #: (width, height), pixels
    rvec: np.ndarray  #: (3,) Rodrigues vector of the wall-to-camera rotation
    tvec: np.ndarray  #: (3,) wall-to-camera translation, m
    board: BoardSpec | None = None
    board_origin: tuple = (0.0, 0.0)  #: wall (x, y) of the board's top-left corner, m
    board_rotation_deg: float = 0.0
    rms_intrinsics: float = float("nan")  #: RMS reprojection error of calibrateCamera, px
    rms_wall_pose: float = float("nan")  #: RMS reprojection error of the wall-pose view, px
    per_view_rms: tuple = ()  #: px, per intrinsics view used
    n_views: int = 0  #: views used for the intrinsics
    n_wall_corners: int = 0  #: corners used for the wall pose
    radiometric_scale: float | None = None  #: linear image units per radiance unit (optional)
    notes: dict = field(default_factory=dict)  #: provenance (file names, rejected views, ...)

    def __post_init__(self):
        self.validate()

    def validate(self) -> "Calibration":
        """Raise :class:`CalibrationError` naming the first invalid field."""
        K = np.asarray(self.camera_matrix, dtype=float)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)):
            raise CalibrationError(f"camera_matrix: expected a finite 3 x 3 matrix, got shape "
                                   f"{K.shape}")
        if not (K[0, 0] > 0 and K[1, 1] > 0) or np.any(K[2] != [0, 0, 1]) or K[1, 0] != 0:
            raise CalibrationError(f"camera_matrix: expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]] "
                                   f"with fx, fy > 0, got {K.tolist()}")
        self.camera_matrix = K
        d = np.asarray(self.dist_coeffs, dtype=float).ravel()
        if d.size not in _DIST_LENGTHS or not np.all(np.isfinite(d)):
            raise CalibrationError(f"dist_coeffs: expected {_DIST_LENGTHS} finite numbers, got "
                                   f"{d.size}")
        self.dist_coeffs = d
        try:
            w, h = (int(v) for v in self.image_size)
        except (TypeError, ValueError):
            raise CalibrationError(f"image_size: expected (width, height), got "
                                   f"{self.image_size!r}") from None
        if w < 1 or h < 1 or tuple(self.image_size) != (w, h):
            raise CalibrationError(f"image_size: expected positive integers (width, height), got "
                                   f"{self.image_size!r}")
        self.image_size = (w, h)
        self.rvec = _as_vec(self.rvec, 3, "rvec")
        self.tvec = _as_vec(self.tvec, 3, "tvec")
        self.board_origin = tuple(_as_vec(self.board_origin, 2, "board_origin"))
        if not np.isfinite(self.board_rotation_deg):
            raise CalibrationError(f"board_rotation_deg: must be finite, got "
                                   f"{self.board_rotation_deg!r}")
        for name in ("rms_intrinsics", "rms_wall_pose"):
            v = float(getattr(self, name))
            if not (np.isnan(v) or v >= 0):
                raise CalibrationError(f"{name}: must be >= 0 (or NaN if unknown), got {v!r}")
        if self.radiometric_scale is not None and not (
                np.isfinite(self.radiometric_scale) and self.radiometric_scale > 0):
            raise CalibrationError(f"radiometric_scale: must be > 0 or null, got "
                                   f"{self.radiometric_scale!r}")
        if self.camera_position[2] <= 0:
            raise CalibrationError(
                f"wall pose: the camera lies behind the wall (z = {self.camera_position[2]:.3g} m "
                f"in the wall frame); check the board-to-wall convention (printed side out, "
                f"board_origin = its top-left corner, board_rotation_deg)")
        return self

    # --- geometry -------------------------------------------------------------------------
    @property
    def rotation(self) -> np.ndarray:
        """R (3, 3): X_cam = R X_wall + t."""
        return cv2.Rodrigues(self.rvec)[0]

    @property
    def camera_position(self) -> np.ndarray:
        """Camera centre in the wall frame, m."""
        return -self.rotation.T @ self.tvec

    @property
    def intrinsics(self) -> tuple:
        """(fx, fy, cx, cy, width, height) as :attr:`forward.scene.Camera.intrinsics`."""
        K = self.camera_matrix
        return (float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]),
                float(self.image_size[0]), float(self.image_size[1]))

    def wall_to_pixels(self, xy) -> np.ndarray:
        """Pixel coordinates (k, 2) of wall points (k, 2), lens distortion included.

        Points behind the camera give NaN.
        """
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        pts = np.column_stack([xy, np.zeros(len(xy))])
        uv = cv2.projectPoints(pts.reshape(-1, 1, 3), self.rvec, self.tvec, self.camera_matrix,
                               self.dist_coeffs)[0].reshape(-1, 2)
        z = pts @ self.rotation[2] + self.tvec[2]
        uv[z <= 0] = np.nan
        return uv

    def compare_camera(self, camera) -> dict:
        """Differences to a scene camera's pose (and intrinsics if it has them)."""
        R_scene = np.stack(camera.axes)
        cos = np.clip((np.trace(R_scene @ self.rotation.T) - 1) / 2, -1.0, 1.0)
        x_s, x_c = R_scene[0], self.rotation[0]
        f = self.rotation[2]
        roll = np.degrees(np.arctan2(np.cross(x_s, x_c) @ f, x_s @ x_c))
        out = {"position_error_m": float(np.linalg.norm(self.camera_position
                                                        - np.asarray(camera.position, float))),
               "rotation_error_deg": float(np.degrees(np.arccos(cos))),
               "x_axis_roll_deg": float(roll)}
        if camera.intrinsics is not None:
            out["intrinsics_difference"] = [float(a - b) for a, b in
                                            zip(self.intrinsics, camera.intrinsics)]
        return out

    def scene_camera_changes(self) -> dict:
        """``Scene.with_changes(camera=...)`` fields that put the scene camera at this pose."""
        R = self.rotation
        c = self.camera_position
        return {"position": tuple(map(float, c)), "look_at": tuple(map(float, c + R[2])),
                "up": tuple(map(float, -R[1])), "intrinsics": self.intrinsics}

    # --- files ----------------------------------------------------------------------------
    def to_dict(self) -> dict:
        def num(v):
            return None if v is None or (isinstance(v, float) and np.isnan(v)) else float(v)
        return {"format": FORMAT, "version": VERSION,
                "camera_matrix": self.camera_matrix.tolist(),
                "dist_coeffs": self.dist_coeffs.tolist(),
                "image_size": list(self.image_size),
                "wall_rvec": self.rvec.tolist(), "wall_tvec": self.tvec.tolist(),
                "board": self.board.to_dict() if self.board is not None else None,
                "board_origin": list(self.board_origin),
                "board_rotation_deg": float(self.board_rotation_deg),
                "reprojection": {"intrinsics_rms_px": num(self.rms_intrinsics),
                                 "wall_pose_rms_px": num(self.rms_wall_pose),
                                 "per_view_rms_px": [float(v) for v in self.per_view_rms]},
                "n_views": int(self.n_views), "n_wall_corners": int(self.n_wall_corners),
                "radiometric_scale": num(self.radiometric_scale),
                "camera_position_m": self.camera_position.tolist(),
                "notes": self.notes}

    @classmethod
    def from_dict(cls, d: dict, source: str = "calibration") -> "Calibration":
        if not isinstance(d, dict):
            raise CalibrationError(f"{source}: expected a JSON object")
        if d.get("format") != FORMAT:
            raise CalibrationError(f"{source}: not a polnlos calibration file (format "
                                   f"{d.get('format')!r}, expected {FORMAT!r})")
        if d.get("version") != VERSION:
            raise CalibrationError(f"{source}: unsupported version {d.get('version')!r}")
        required = ("camera_matrix", "dist_coeffs", "image_size", "wall_rvec", "wall_tvec")
        missing = [k for k in required if k not in d]
        if missing:
            raise CalibrationError(f"{source}: missing field(s) {missing}")
        rep = d.get("reprojection") or {}
        if not isinstance(rep, dict):
            raise CalibrationError(f"{source}: reprojection: expected an object")

        def num(v, name):
            if v is None:
                return float("nan")
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise CalibrationError(f"{source}: {name}: expected a number, got {v!r}")
            return float(v)
        try:
            return cls(camera_matrix=np.asarray(d["camera_matrix"], dtype=float),
                       dist_coeffs=np.asarray(d["dist_coeffs"], dtype=float),
                       image_size=tuple(d["image_size"]), rvec=d["wall_rvec"], tvec=d["wall_tvec"],
                       board=BoardSpec.from_dict(d["board"]) if d.get("board") else None,
                       board_origin=tuple(d.get("board_origin", (0.0, 0.0))),
                       board_rotation_deg=num(d.get("board_rotation_deg", 0.0),
                                              "board_rotation_deg"),
                       rms_intrinsics=num(rep.get("intrinsics_rms_px"), "intrinsics_rms_px"),
                       rms_wall_pose=num(rep.get("wall_pose_rms_px"), "wall_pose_rms_px"),
                       per_view_rms=tuple(num(v, "per_view_rms_px")
                                          for v in rep.get("per_view_rms_px", [])),
                       n_views=int(d.get("n_views", 0)),
                       n_wall_corners=int(d.get("n_wall_corners", 0)),
                       radiometric_scale=(None if d.get("radiometric_scale") is None else
                                          num(d["radiometric_scale"], "radiometric_scale")),
                       notes=d.get("notes") or {})
        except CalibrationError as e:
            raise CalibrationError(f"{source}: {e}") from None
        except (TypeError, ValueError) as e:
            raise CalibrationError(f"{source}: invalid field ({e})") from None

    def save(self, path) -> Path:
        p = Path(path)
        p.write_text(json.dumps(self.to_dict(), indent=2, allow_nan=False))
        return p

    @classmethod
    def load(cls, path) -> "Calibration":
        p = Path(path)
        if not p.is_file():
            raise CalibrationError(f"calibration file {str(p)!r}: not found")
        try:
            data = json.loads(p.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise CalibrationError(f"calibration file {str(p)!r}: not valid JSON ({e})") from None
        return cls.from_dict(data, source=f"calibration file {str(p)!r}")


def calibration_from_camera(camera, dist_coeffs=None, **kw) -> Calibration:
    """Exact :class:`Calibration` of a scene camera with ``intrinsics`` (for synthetic data)."""
    if camera.intrinsics is None:
        raise CalibrationError("camera.intrinsics: needed to build a calibration from a scene "
                               "camera")
    fx, fy, cx, cy, w, h = camera.intrinsics
    if not (float(w).is_integer() and float(h).is_integer()):
        raise CalibrationError(f"camera.intrinsics: width and height must be integers, got "
                               f"{w}, {h}")
    R, t = pose_looking_at(camera.position, camera.look_at, camera.up)
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    d = np.zeros(5) if dist_coeffs is None else np.asarray(dist_coeffs, float)
    return Calibration(camera_matrix=K, dist_coeffs=d, image_size=(int(w), int(h)),
                       rvec=cv2.Rodrigues(R)[0].ravel(), tvec=t, **kw)


def calibrate(views, wall_image, board: BoardSpec, *, board_origin=(0.0, 0.0),
              board_rotation_deg: float = 0.0, fix_k3: bool = True,
              radiometric_scale: float | None = None) -> Calibration:
    """The whole calibration: intrinsics from ``views``, wall pose from ``wall_image``."""
    intr = calibrate_intrinsics(views, board, fix_k3=fix_k3)
    gray, wname = _load_view(wall_image, "wall image")
    if (gray.shape[1], gray.shape[0]) != tuple(intr["image_size"]):
        raise CalibrationError(f"{wname}: image size {gray.shape[1]} x {gray.shape[0]} differs "
                               f"from the calibration views {intr['image_size']}")
    pose = estimate_wall_pose(gray, board, intr["camera_matrix"], intr["dist_coeffs"],
                              board_origin, board_rotation_deg, name=wname)
    return Calibration(camera_matrix=intr["camera_matrix"], dist_coeffs=intr["dist_coeffs"],
                       image_size=intr["image_size"], rvec=pose["rvec"], tvec=pose["tvec"],
                       board=board, board_origin=tuple(board_origin),
                       board_rotation_deg=board_rotation_deg, rms_intrinsics=intr["rms"],
                       rms_wall_pose=pose["rms"], per_view_rms=tuple(intr["per_view_rms"]),
                       n_views=len(intr["used"]), n_wall_corners=pose["n_corners"],
                       radiometric_scale=radiometric_scale,
                       notes={"views": intr["used"], "rejected_views": intr["rejected"],
                              "wall_image": wname})
