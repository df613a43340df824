"""Synthetic photographs: ChArUco calibration shots and polariser captures of the wall.

What a real camera would record, from known geometry and the forward model, written in the
formats the pipeline reads: for tests, and for writing a synthetic capture to try the
calibration and reconstruction commands on without a lab.

Both renderers trace every output pixel (or sub-pixel) the same way: its centre is undistorted
with the lens model to normalised camera coordinates (:func:`normalised_pixel_coordinates`) and
its ray is intersected with a plane, the board's or the wall's (:func:`plane_coordinates`).

* :func:`render_charuco_views`: 8-bit grey shots of the printed board (the board's texture
  sampled bilinearly where each sub-pixel sees it, 2 x 2 supersampling and area averaging,
  optional Gaussian blur and additive noise).
* :func:`write_scene_toml` (defined in :mod:`forward.scene_toml`): a Scene as a TOML file
  that :func:`forward.load_scene` reads back, to ship the scene beside its photographs.
* :func:`render_polariser_photos`: the photographs through the polariser, inverse of
  :mod:`forward.camera.capture`: the forward model's patch Stokes vectors, Malus's law, each
  pixel painted with the wall patch it sees (nearest patch; an unpolarised background
  elsewhere), then the camera noise model of :mod:`forward.measure` and a dark frame.

Frames and conventions are those of :mod:`forward.camera.calibration`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .calibration import BoardSpec, Calibration, CalibrationError
from .capture import CaptureError, roi_patch_grid
from ..measure import NoiseModel, stokes_to_images
from ..scene import Noise, Scene
from ..scene_toml import write_scene_toml  # noqa: F401  (re-exported: forward.camera)

__all__ = [
    "normalised_pixel_coordinates",
    "plane_coordinates",
    "render_charuco_views",
    "PolariserPhotos",
    "render_polariser_photos",
    "write_scene_toml",
]

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)


def normalised_pixel_coordinates(camera_matrix, dist_coeffs, image_size, supersample: int = 1):
    """Undistorted normalised camera coordinates (xn, yn) of the (sub-)pixel centres.

    ``image_size`` (width, height) pixels; each pixel is split into ``supersample`` x
    ``supersample`` sub-pixels. Returns two float64 arrays (height * s, width * s); the ray of
    a sub-pixel is (xn, yn, 1) in the camera frame.
    """
    w, h = (int(v) for v in image_size)
    K = np.asarray(camera_matrix, float)
    d = np.zeros(5) if dist_coeffs is None else np.asarray(dist_coeffs, float).ravel()
    s = int(supersample)
    us = (np.arange(w * s) + 0.5) / s - 0.5
    vs = (np.arange(h * s) + 0.5) / s - 0.5
    if np.any(d):
        U, V = np.meshgrid(us, vs)
        pix = np.stack([U.ravel(), V.ravel()], axis=1).reshape(-1, 1, 2)
        nrm = cv2.undistortPoints(pix, K, d, criteria=_UNDISTORT_CRITERIA).reshape(h * s, w * s, 2)
        return nrm[..., 0], nrm[..., 1]
    yn_1d = (vs - K[1, 2]) / K[1, 1]
    xn = (us[None, :] - K[0, 2] - K[0, 1] * yn_1d[:, None]) / K[0, 0]
    return xn, np.broadcast_to(yn_1d[:, None], xn.shape)


def plane_coordinates(xn, yn, R, t, plane_to_texel=None):
    """Where the rays (xn, yn, 1) meet the plane z = 0 of a frame with ``X_cam = R X + t``.

    ``R`` (3, 3) or a Rodrigues vector (3,), ``t`` (3,) m. Returns (col, row, in_front), arrays
    shaped as ``xn``: ``plane_to_texel`` (3, 3) applied to the homogeneous plane point (x, y, 1)
    (default: col = x, row = y in m); ``in_front`` is False where the plane lies behind the
    camera along the ray (col and row are meaningless there). Computed in ``xn``'s dtype.
    """
    R = np.asarray(R, float)
    if R.shape != (3, 3):
        R = cv2.Rodrigues(R.reshape(3))[0]
    t = np.asarray(t, float).ravel()
    # plane z = 0: normalised camera coords ~ [r1 r2 t] (x, y, 1); invert that
    M = np.linalg.inv(np.column_stack([R[:, 0], R[:, 1], t]))
    if plane_to_texel is not None:
        M = plane_to_texel @ M
    M = M.astype(xn.dtype)
    wgt = M[2, 0] * xn + M[2, 1] * yn + M[2, 2]  # 1 / depth: > 0 in front of the camera
    with np.errstate(divide="ignore", invalid="ignore"):
        col = (M[0, 0] * xn + M[0, 1] * yn + M[0, 2]) / wgt
        row = (M[1, 0] * xn + M[1, 1] * yn + M[1, 2]) / wgt
    return col, row, wgt > 0


# --- calibration shots --------------------------------------------------------------------
def render_charuco_views(board: BoardSpec, camera_matrix, image_size, poses, dist_coeffs=None,
                         *, supersample: int = 2, texels_per_square: int = 80,
                         background: int = 110, blur_sigma: float = 0.0, noise_std: float = 0.0,
                         rng: np.random.Generator | None = None) -> list[np.ndarray]:
    """8-bit grey photographs (height, width) of the printed board seen from ``poses``.

    ``poses``: iterable of board-to-camera (R (3, 3) or rvec (3,), t (3,) m) with
    ``X_cam = R X_board + t``. The print has a white paper margin of half a square around
    the pattern; everything else is ``background`` (grey level). Optional Gaussian blur
    (``blur_sigma``, px) and additive Gaussian noise (``noise_std``, grey levels) make the
    views less ideal.
    """
    if supersample < 1:
        raise CalibrationError(f"supersample: must be >= 1, got {supersample}")
    if noise_std > 0 and rng is None:
        raise CalibrationError("rng: needed when noise_std > 0")
    w, h = (int(v) for v in image_size)
    tps = int(texels_per_square)
    margin = tps // 2
    tex = board.cv_board().generateImage((board.squares_x * tps + 2 * margin,
                                          board.squares_y * tps + 2 * margin),
                                         marginSize=margin, borderBits=1)
    xn, yn = (a.astype(np.float32) for a in normalised_pixel_coordinates(
        camera_matrix, dist_coeffs, (w, h), supersample))
    board_to_texel = np.array([[tps / board.square_length, 0.0, margin - 0.5],
                               [0.0, tps / board.square_length, margin - 0.5], [0.0, 0.0, 1.0]])
    out = []
    for R, t in poses:
        col, row, in_front = plane_coordinates(xn, yn, R, t, board_to_texel)
        col[~in_front] = -1e6
        row[~in_front] = -1e6
        big = cv2.remap(tex, col, row, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                        borderValue=int(background))
        img = cv2.resize(big.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA)
        if blur_sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), blur_sigma)
        if noise_std > 0:
            img = img + rng.normal(0.0, noise_std, img.shape)
        out.append(np.clip(np.rint(img), 0, 255).astype(np.uint8))
    return out


# --- polariser photographs ----------------------------------------------------------------
@dataclass
class PolariserPhotos:
    """Synthetic photographs from :func:`render_polariser_photos`."""

    images: list  #: one (H, W) uint16 (uint8 for <= 8 bits) raw image per angle
    dark: np.ndarray  #: (H, W) dark frame (pedestal + read noise)
    angles_deg: tuple
    gain: float  #: electrons per radiance unit
    radiometric_scale: float  #: linear image units per radiance unit: gain / full_well
    max_code: int  #: full-scale code, 2**bit_depth - 1
    pedestal: int  #: black offset added to every code
    patch_stokes: np.ndarray  #: (P, 3) noiseless patch Stokes, radiance units
    patch_index: np.ndarray  #: (H, W) int: patch seen by each pixel, -1 for background

    def write(self, directory, prefix: str = "pol", ext: str = "png") -> dict:
        """Write ``{prefix}_{angle}.{ext}`` and ``{prefix}_dark.{ext}``; returns name -> path."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        out = {}
        for a, img in zip(self.angles_deg, self.images):
            p = d / f"{prefix}_{a:g}.{ext}"
            if not cv2.imwrite(str(p), img):
                raise CaptureError(f"{p}: could not write image")
            out[f"{a:g}"] = p
        p = d / f"{prefix}_dark.{ext}"
        if not cv2.imwrite(str(p), self.dark):
            raise CaptureError(f"{p}: could not write image")
        out["dark"] = p
        return out


def _noise_model(scene: Scene, noise) -> NoiseModel:
    if noise is None:
        return NoiseModel.from_scene(scene.noise)
    if isinstance(noise, Noise):
        return NoiseModel.from_scene(noise)
    if isinstance(noise, NoiseModel):
        return noise
    raise CaptureError(f"noise: expected a NoiseModel, a scene Noise or None, got "
                       f"{type(noise).__name__}")


def _patch_seen_by_pixel(calibration: Calibration, camera) -> np.ndarray:
    """Index (H * W,) of the ROI patch each pixel centre sees, -1 outside the ROI."""
    W, H = calibration.image_size
    xn, yn = normalised_pixel_coordinates(calibration.camera_matrix, calibration.dist_coeffs,
                                          (W, H))
    x, y, in_front = (a.ravel() for a in plane_coordinates(xn, yn, calibration.rotation,
                                                            calibration.tvec))
    nx, ny, x0, y_top, pw, ph = roi_patch_grid(camera)
    with np.errstate(invalid="ignore"):
        col = np.floor((x - x0) / pw)
        row = np.floor((y_top - y) / ph)
    inside = in_front & (col >= 0) & (col < nx) & (row >= 0) & (row < ny)
    index = np.full(H * W, -1, dtype=np.int64)
    index[inside] = (row[inside] * nx + col[inside]).astype(np.int64)
    return index


def render_polariser_photos(scene: Scene, calibration: Calibration, x_true, noise=None,
                            rng: np.random.Generator | None = None, *, background: float = 0.5,
                            pedestal: int = 0, gain: float | None = None,
                            ltm=None) -> PolariserPhotos:
    """The four polariser photographs of the wall predicted by the forward model.

    ``x_true`` (n_pixels * 3,) are the monitor's Stokes unknowns of the linear model;
    ``noise`` a :class:`forward.measure.NoiseModel`, a scene :class:`forward.scene.Noise` or
    None (the scene's); ``rng`` a numpy Generator; ``ltm`` the scene's prebuilt 'linear' LTM
    or None (built here). Patch Stokes ``A @ x + C`` go through Malus's law; a pixel whose ray
    meets the wall inside the ROI shows its patch, any other pixel an unpolarised background
    of ``background`` times the brightest patch's s0. ``gain`` (electrons per radiance unit)
    defaults to the noise model's exposure rule applied to the patch images, so several
    captures can share one exposure by passing the first one's gain. ``pedestal`` (codes) is
    added after the ADC.
    """
    from ..ltm import build_ltm

    cam = scene.camera
    if cam.polariser != "linear":
        raise CaptureError(f"camera.polariser={cam.polariser!r}: polariser photographs need a "
                           f"'linear' polariser camera")
    if not isinstance(rng, np.random.Generator):
        raise CaptureError("rng: expected a numpy.random.Generator (np.random.default_rng(seed))")
    model = _noise_model(scene, noise)
    if model.bit_depth > 16:
        raise CaptureError(f"noise.bit_depth={model.bit_depth}: image files hold at most 16 bits")
    if not 0 <= background < 1:
        raise CaptureError(f"background: must be in [0, 1), got {background!r}")
    if ltm is None:
        ltm = build_ltm(scene, "linear")
    elif ltm.model != "linear" or ltm.scene_hash != scene.ltm_hash():
        raise CaptureError("ltm: must be the 'linear' LTM of this scene")
    x = np.asarray(x_true, float)
    if x.shape != (ltm.shape[1],):
        raise CaptureError(f"x_true: expected shape ({ltm.shape[1]},) (linear model), got "
                           f"{x.shape}")
    stokes = (ltm.dense() @ x + ltm.offset).reshape(-1, 3)
    angles = tuple(float(a) for a in cam.polariser_angles_deg)
    patch_images = stokes_to_images(stokes, angles)  # (k, P)
    W, H = calibration.image_size
    index = _patch_seen_by_pixel(calibration, cam)
    inside = index >= 0
    if not inside.any():
        raise CaptureError("render: no image pixel sees the wall ROI")
    bg = background * float(stokes[:, 0].max()) / 2.0
    clean = np.full((len(angles), H * W), bg)
    clean[:, inside] = patch_images[:, index[inside]]
    if gain is None:
        gain = model.gain_for(patch_images)
    meas = model.apply(clean, rng, scale=gain)
    top = model.max_count
    dtype = np.uint8 if model.bit_depth <= 8 else np.uint16
    if not 0 <= pedestal < top:
        raise CaptureError(f"pedestal: must be in [0, {top}), got {pedestal!r}")
    codes = np.minimum(meas.digital + int(pedestal), top).astype(dtype).reshape(len(angles), H, W)
    q = model.electrons_per_count
    dark = np.clip(int(pedestal) + np.rint(rng.normal(0.0, model.read_noise, (H, W)) / q), 0, top)
    return PolariserPhotos(images=[c for c in codes], dark=dark.astype(dtype), angles_deg=angles,
                           gain=float(gain), radiometric_scale=float(gain) / model.full_well,
                           max_code=top, pedestal=int(pedestal), patch_stokes=stokes,
                           patch_index=index.reshape(H, W))


