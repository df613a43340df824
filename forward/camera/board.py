"""The printed ChArUco board: its spec, its pose on the wall, what OpenCV finds in its photos.

* :class:`BoardSpec`: the board as printed (squares, marker size, ArUco dictionary).
* :func:`board_to_wall`, :func:`board_pose_in_camera`: the board-to-wall offset convention of
  :mod:`forward.camera.calibration`
  (``X_wall = Rz(rotation) diag(1, -1, -1) X_board + (x0, y0, 0)``).
* :func:`detect_board` (``cv2.aruco.CharucoDetector`` + ``CharucoBoard.matchImagePoints``),
  :func:`calibrate_intrinsics` (``cv2.calibrateCameraExtended``) and :func:`estimate_wall_pose`
  (``cv2.solvePnP`` IPPE refined by Levenberg-Marquardt): the two fitting steps that
  :func:`forward.camera.calibration.calibrate` chains into a :class:`Calibration`.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path

import cv2
import numpy as np

__all__ = ["CalibrationError", "BoardSpec", "board_to_wall", "board_pose_in_camera",
           "read_board_image", "detect_board", "calibrate_intrinsics", "estimate_wall_pose"]

MIN_CORNERS = 6  #: fewest ChArUco corners accepted in one view
MIN_VIEWS = 3  #: fewest usable views for intrinsics


class CalibrationError(ValueError):
    """Bad calibration input or result; the message names the file or field."""


@dataclass(frozen=True)
class BoardSpec:
    """A printed ChArUco board: ``squares_x`` columns by ``squares_y`` rows of squares."""

    squares_x: int = 7
    squares_y: int = 5
    square_length: float = 0.05  #: m, side of one chessboard square as printed
    marker_length: float = 0.0375  #: m, side of one ArUco marker, < square_length
    dictionary: str = "DICT_4X4_50"  #: name of a predefined cv2.aruco dictionary
    legacy_pattern: bool = False  #: OpenCV < 4.6 / calib.io pattern for even row counts

    def __post_init__(self):
        for name in ("squares_x", "squares_y"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 2:
                raise CalibrationError(f"board.{name}: must be an integer >= 2, got {v!r}")
        if not (np.isfinite(self.square_length) and self.square_length > 0):
            raise CalibrationError(f"board.square_length: must be > 0 m, got "
                                   f"{self.square_length!r}")
        if not (np.isfinite(self.marker_length) and 0 < self.marker_length < self.square_length):
            raise CalibrationError(f"board.marker_length: must be in (0, square_length = "
                                   f"{self.square_length}), got {self.marker_length!r}")
        if not isinstance(self.dictionary, str) or not self.dictionary.startswith("DICT_") or \
                not hasattr(cv2.aruco, self.dictionary):
            raise CalibrationError(f"board.dictionary: unknown ArUco dictionary "
                                   f"{self.dictionary!r}")
        n_markers = (self.squares_x * self.squares_y) // 2
        capacity = int(self.dictionary.rsplit("_", 1)[-1]) if self.dictionary.rsplit(
            "_", 1)[-1].isdigit() else None
        if capacity is not None and n_markers > capacity:
            raise CalibrationError(f"board: {n_markers} markers do not fit dictionary "
                                   f"{self.dictionary} ({capacity} markers)")

    @property
    def size(self) -> tuple[float, float]:
        """(width, height) of the chessboard area, m."""
        return self.squares_x * self.square_length, self.squares_y * self.square_length

    def cv_board(self):
        """The ``cv2.aruco.CharucoBoard``."""
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        b = cv2.aruco.CharucoBoard((int(self.squares_x), int(self.squares_y)),
                                   float(self.square_length), float(self.marker_length), d)
        b.setLegacyPattern(bool(self.legacy_pattern))
        return b

    def to_dict(self) -> dict:
        return {"squares_x": int(self.squares_x), "squares_y": int(self.squares_y),
                "square_length": float(self.square_length),
                "marker_length": float(self.marker_length), "dictionary": self.dictionary,
                "legacy_pattern": bool(self.legacy_pattern)}

    @classmethod
    def from_dict(cls, d) -> "BoardSpec":
        if not isinstance(d, dict):
            raise CalibrationError(f"board: expected an object, got {type(d).__name__}")
        allowed = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - allowed)
        if unknown:
            raise CalibrationError(f"board: unknown key(s) {unknown}; allowed {sorted(allowed)}")
        return cls(**d)

def _rot_z(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    return np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])


def board_to_wall(board_origin=(0.0, 0.0), board_rotation_deg: float = 0.0):
    """(B, t) with ``X_wall = B @ X_board + t`` (see the module's board-to-wall convention)."""
    B = _rot_z(board_rotation_deg) @ np.diag([1.0, -1.0, -1.0])
    return B, np.array([board_origin[0], board_origin[1], 0.0], float)


def board_pose_in_camera(R_wc, t_wc, board_origin=(0.0, 0.0), board_rotation_deg: float = 0.0):
    """Board-to-camera pose (R, t) of a board on the wall, given the wall-to-camera pose."""
    B, tb = board_to_wall(board_origin, board_rotation_deg)
    R_wc = np.asarray(R_wc, float)
    return R_wc @ B, R_wc @ tb + np.asarray(t_wc, float).ravel()


def read_board_image(path) -> np.ndarray:
    """A board photograph as 8-bit grey (16-bit and colour images are converted)."""
    p = Path(path)
    if not p.is_file():
        raise CalibrationError(f"board image {str(p)!r}: file not found")
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise CalibrationError(f"board image {str(p)!r}: unreadable (not an image OpenCV can "
                               f"decode)")
    return _to_gray8(img, str(p))


def _to_gray8(img: np.ndarray, name: str) -> np.ndarray:
    img = np.asarray(img)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        img = cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2GRAY)
    if img.ndim != 2:
        raise CalibrationError(f"board image {name}: expected a grey or colour image, got shape "
                               f"{img.shape}")
    if img.dtype == np.uint8:
        return img
    if img.dtype == np.uint16 or np.issubdtype(img.dtype, np.floating):
        f = img.astype(np.float64)
        top = float(np.nanmax(f)) if f.size else 0.0
        if not np.isfinite(top) or top <= 0:
            raise CalibrationError(f"board image {name}: blank (no positive pixel values)")
        return np.clip(np.rint(255.0 * f / top), 0, 255).astype(np.uint8)
    raise CalibrationError(f"board image {name}: unsupported pixel type {img.dtype}")


def _load_view(view, name: str) -> tuple[np.ndarray, str]:
    if isinstance(view, (str, Path)):
        return read_board_image(view), str(view)
    return _to_gray8(view, name), name


def detect_board(image, board: BoardSpec, name: str = "image",
                 min_corners: int = MIN_CORNERS) -> tuple[np.ndarray, np.ndarray]:
    """Matched (object points (k, 3) board frame m, image points (k, 2) px) of one view.

    Raises :class:`CalibrationError` naming ``name`` when fewer than ``min_corners`` ChArUco
    corners are found (board not in view, too small, blurred or a different board).
    """
    gray, name = _load_view(image, name)
    cvb = board.cv_board()
    corners, ids, marker_corners, _ = cv2.aruco.CharucoDetector(cvb).detectBoard(gray)
    n_markers = 0 if marker_corners is None else len(marker_corners)
    n = 0 if ids is None else len(ids)
    if n < min_corners:
        raise CalibrationError(
            f"{name}: ChArUco board not found ({n} corners from {n_markers} markers, need "
            f">= {min_corners}); check the board spec ({board.squares_x} x {board.squares_y} "
            f"squares, {board.dictionary}, legacy_pattern={board.legacy_pattern}) and focus")
    obj, img = cvb.matchImagePoints(corners, ids)
    return obj.reshape(-1, 3).astype(np.float64), img.reshape(-1, 2).astype(np.float64)


def calibrate_intrinsics(views, board: BoardSpec, *, fix_k3: bool = True, flags: int = 0,
                         min_corners: int = MIN_CORNERS, names=None) -> dict:
    """Intrinsics and distortion from board views (paths or arrays).

    Views where the board is not found are skipped and listed in ``rejected``; fewer than
    :data:`MIN_VIEWS` usable views, or views of different sizes, raise. Returns a dict with
    ``camera_matrix``, ``dist_coeffs`` (k1, k2, p1, p2, k3; k3 fixed at 0 with ``fix_k3``),
    ``image_size``, ``rms`` (px), ``per_view_rms`` (px), ``used`` and ``rejected``
    (name, reason) lists.
    """
    obj_pts, img_pts, used, rejected = [], [], [], []
    size = None
    size_from = None
    for i, v in enumerate(views):
        if names is not None:
            nm = names[i]
        else:
            nm = str(v) if isinstance(v, (str, Path)) else f"view {i}"
        gray, nm = _load_view(v, nm)
        s = (gray.shape[1], gray.shape[0])
        if size is None:
            size, size_from = s, nm
        elif s != size:
            raise CalibrationError(f"{nm}: image size {s[0]} x {s[1]} differs from {size_from} "
                                   f"({size[0]} x {size[1]}); all views must come from one camera "
                                   f"at one resolution")
        try:
            o, p = detect_board(gray, board, nm, min_corners)
        except CalibrationError as e:
            rejected.append((nm, str(e)))
            continue
        obj_pts.append(o.astype(np.float32).reshape(-1, 1, 3))
        img_pts.append(p.astype(np.float32).reshape(-1, 1, 2))
        used.append(nm)
    if len(used) < MIN_VIEWS:
        raise CalibrationError(f"intrinsics: only {len(used)} usable board view(s), need >= "
                               f"{MIN_VIEWS}; rejected: {[r[0] for r in rejected]}")
    fl = flags | (cv2.CALIB_FIX_K3 if fix_k3 else 0)
    rms, K, dist, _, _, _, _, per_view = cv2.calibrateCameraExtended(
        obj_pts, img_pts, size, None, None, flags=fl)[:8]
    return {"camera_matrix": K, "dist_coeffs": dist.ravel(),
            "image_size": size, "rms": float(rms),
            "per_view_rms": [float(e) for e in np.asarray(per_view).ravel()],
            "used": used, "rejected": rejected}


def estimate_wall_pose(image, board: BoardSpec, camera_matrix, dist_coeffs,
                       board_origin=(0.0, 0.0), board_rotation_deg: float = 0.0,
                       name: str = "wall image", min_corners: int = MIN_CORNERS) -> dict:
    """Wall-to-camera pose from a photograph of the board on the wall.

    Returns ``rvec``, ``tvec`` (wall frame), ``rms`` (px), ``n_corners``. The board-to-wall
    convention is the module's; a pose with the camera behind the wall raises.
    """
    obj, img = detect_board(image, board, name, min_corners)
    K = np.asarray(camera_matrix, float)
    d = np.asarray(dist_coeffs, float).ravel()
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, d, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise CalibrationError(f"{name}: solvePnP failed for {len(obj)} corners")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, d, rvec, tvec)
    proj = cv2.projectPoints(obj, rvec, tvec, K, d)[0].reshape(-1, 2)
    rms = float(np.sqrt(np.mean(np.sum((proj - img) ** 2, axis=1))))
    R_bc = cv2.Rodrigues(rvec)[0]
    B, tb = board_to_wall(board_origin, board_rotation_deg)
    R_wc = R_bc @ B.T
    t_wc = tvec.ravel() - R_wc @ tb
    return {"rvec": cv2.Rodrigues(R_wc)[0].ravel(), "tvec": t_wc, "rms": rms,
            "n_corners": int(len(obj))}
