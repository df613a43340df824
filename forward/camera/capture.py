"""Polarisation capture: from four polariser photographs to the wall patches' Stokes values.

Pipeline (:func:`load_polariser_images`, then :func:`sample_wall_patches`):

1. Read the images taken through the polariser at 0/45/90/135 degrees (any angle set that
   :func:`forward.measure.images_to_stokes` accepts) with ``cv2.imread(IMREAD_UNCHANGED)``:
   8- or 16-bit PNG/TIFF, grey or colour (colour: the mean of the channels is used and a
   pixel is saturated when any channel is). All images, and the optional dark frame, must have
   one size and one pixel type.
2. Linearise. A linear sensor is assumed: ``lin = (raw / max_code) ** gamma - (dark / max_code)
   ** gamma`` with ``gamma = 1`` by default (raw sensor data); ``gamma`` > 1 undoes a
   display-gamma encoding (e.g. 2.2 for sRGB-like 8-bit files; the dark frame is subtracted in
   the linear domain). ``max_code`` is the full-scale code, by default the container's
   (255 or 65535); 12- or 14-bit sensor data stored raw in 16-bit files needs ``max_code`` 4095
   or 16383, and a value above ``max_code`` raises (wrong bit depth). Linear values are
   fractions of full scale.
3. Mask: a pixel is invalid when it is saturated (raw >= ``saturation_level``, default
   ``max_code``) in any of the images, or saturated in the dark frame (hot pixel).
4. Stokes images per thesis eq 4.1 (``forward.measure.images_to_stokes``), in linear units.
5. Sample on the scene's wall patches via the calibration (:mod:`forward.camera.calibration`): each
   patch's footprint is sampled on an ``S x S`` grid of wall points (``S`` about one sample per
   image pixel across the footprint, 3..24), kept ``edge_margin_px`` (default 1.5) image pixels
   inside the footprint's border so that pixels straddling two patches (and the bilinear
   interpolation across them) do not mix neighbours in, projected with the lens model
   (:meth:`Calibration.wall_to_pixels`; without distortion this is the homography); Stokes
   values are interpolated bilinearly and exactly (``scipy.ndimage.map_coordinates``: ``cv2.remap``
   quantises its bilinear weights to 1/32 pixel). A sample is valid only when all four pixels
   it interpolates are valid and inside the image. Per patch the estimate is the centre value
   of the least-squares plane through its valid samples (a linear trend removed; for a
   complete patch this is the plain area average), which is what the LTM predicts: the Stokes
   vector at the patch centre.
6. Per-patch noise: the residual std of the same plane fit on nearest-pixel samples (one
   image pixel per sample, so interpolation does not smooth the noise), divided by
   ``sqrt(n_eff)``, ``n_eff = min(count, valid fraction * footprint area in pixels)`` (samples
   denser than pixels are not independent). ``count`` is the number of valid samples. Patches
   with less than ``min_valid_fraction`` valid samples are masked, with the reason
   (``outside`` the image or ``saturated``/masked pixels).

The inverse, photographs rendered from the forward model, is
:func:`forward.camera.synthetic.render_polariser_photos`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.ndimage import map_coordinates

from .calibration import Calibration
from ..measure import STANDARD_ANGLES, images_to_stokes

__all__ = [
    "CaptureError",
    "PolarisationCapture",
    "PatchStokes",
    "read_image",
    "load_polariser_images",
    "sample_wall_patches",
    "fit_radiometric_scale",
]

MIN_SAMPLES = 6  #: fewest valid samples for a patch's plane fit
_CONTAINER_MAX = {np.dtype(np.uint8): 255, np.dtype(np.uint16): 65535}


class CaptureError(ValueError):
    """Bad capture input; the message names the file and the problem."""


def read_image(path, role: str = "image") -> np.ndarray:
    """Raw pixel codes (H, W, C) of an 8- or 16-bit PNG/TIFF; C = 1 (grey) or 3 (colour)."""
    p = Path(path)
    if not p.is_file():
        raise CaptureError(f"{role} {str(p)!r}: file not found")
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise CaptureError(f"{role} {str(p)!r}: unreadable (not an image OpenCV can decode)")
    return _check_raw(img, f"{role} {str(p)!r}")


def _check_raw(img, where: str) -> np.ndarray:
    img = np.asarray(img)
    if img.dtype not in _CONTAINER_MAX:
        raise CaptureError(f"{where}: pixel type {img.dtype} not supported; expected 8- or "
                           f"16-bit integer data (uint8 or uint16)")
    if img.ndim == 2:
        img = img[..., None]
    elif img.ndim == 3 and img.shape[2] == 4:
        img = img[..., :3]
    if img.ndim != 3 or img.shape[2] not in (1, 3) or min(img.shape[:2]) < 2:
        raise CaptureError(f"{where}: expected a grey or colour image, got shape {img.shape}")
    return img


@dataclass
class PolarisationCapture:
    """Linearised Stokes images of one capture, linear units (fraction of full scale)."""

    stokes: np.ndarray  #: (H, W, 3) s0, s1, s2 per pixel (eq 4.1)
    valid: np.ndarray  #: (H, W) bool: not saturated in any image, not hot in the dark frame
    saturated: np.ndarray  #: (H, W) bool: at or above the saturation level in any image
    angles_deg: tuple
    max_code: int
    saturation_level: int
    gamma: float
    names: list  #: image names (paths) in angle order
    dark: str | None  #: dark frame name or None
    info: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)

    @property
    def shape(self) -> tuple[int, int]:
        return self.stokes.shape[:2]


def load_polariser_images(images, dark=None, *, angles_deg=STANDARD_ANGLES, max_code=None,
                          saturation_level=None, gamma: float = 1.0, names=None,
                          dark_name: str | None = None) -> PolarisationCapture:
    """Read, check, linearise and demodulate one capture (see the module docstring).

    ``images``: paths or raw integer arrays, one per angle in ``angles_deg``; ``dark``: path,
    array or None; ``names``/``dark_name`` label arrays in messages. Raises
    :class:`CaptureError` naming the file for missing/unreadable files,
    mismatched sizes or bit depths and codes above ``max_code``.
    """
    angles = tuple(float(a) for a in angles_deg)
    images = list(images)
    if len(images) != len(angles):
        raise CaptureError(f"images: expected {len(angles)} polariser images for angles "
                           f"{list(angles)}, got {len(images)}")
    if not (np.isfinite(gamma) and gamma > 0):
        raise CaptureError(f"gamma: must be > 0, got {gamma!r}")

    def load(item, role, label=None):
        if isinstance(item, (str, Path)):
            return read_image(item, role), str(item)
        nm = label or f"{role} (array)"
        return _check_raw(item, nm), nm

    raws, labels = [], []
    for i, (item, a) in enumerate(zip(images, angles)):
        r, nm = load(item, f"image {a:g} deg", names[i] if names is not None else None)
        if raws and (r.shape != raws[0].shape or r.dtype != raws[0].dtype):
            raise CaptureError(
                f"{nm}: {r.shape[1]} x {r.shape[0]} x {r.shape[2]} {r.dtype} differs from "
                f"{labels[0]} ({raws[0].shape[1]} x {raws[0].shape[0]} x {raws[0].shape[2]} "
                f"{raws[0].dtype}); all polariser images need one size, channel count and "
                f"bit depth")
        raws.append(r)
        labels.append(nm)
    dtype = raws[0].dtype
    container = _CONTAINER_MAX[dtype]
    if max_code is None:
        max_code = container
    if isinstance(max_code, bool) or int(max_code) != max_code or not 1 <= max_code <= container:
        raise CaptureError(f"max_code: must be an integer in [1, {container}] for {dtype} "
                           f"images, got {max_code!r}")
    max_code = int(max_code)
    if saturation_level is None:
        saturation_level = max_code
    if not 1 <= saturation_level <= max_code:
        raise CaptureError(f"saturation_level: must be in [1, max_code = {max_code}], got "
                           f"{saturation_level!r}")
    for r, nm in zip(raws, labels):
        top = int(r.max())
        if top > max_code:
            raise CaptureError(f"{nm}: pixel value {top} exceeds max_code {max_code}; the data "
                               f"has more bits than assumed (pass max_code, e.g. {container})")
    dark_raw = None
    if dark is None:
        dark_name = None
    else:
        dark_raw, dark_name = load(dark, "dark frame", dark_name)
        if dark_raw.shape != raws[0].shape or dark_raw.dtype != dtype:
            raise CaptureError(
                f"dark frame {dark_name}: {dark_raw.shape[1]} x {dark_raw.shape[0]} x "
                f"{dark_raw.shape[2]} {dark_raw.dtype} differs from the polariser images "
                f"({raws[0].shape[1]} x {raws[0].shape[0]} x {raws[0].shape[2]} {dtype})")
        if int(dark_raw.max()) > max_code:
            raise CaptureError(f"dark frame {dark_name}: pixel value {int(dark_raw.max())} "
                               f"exceeds max_code {max_code}")
    stack = np.stack(raws)  # (k, H, W, C)
    saturated = np.any(stack >= saturation_level, axis=(0, 3))
    hot = np.zeros_like(saturated) if dark_raw is None else np.any(
        dark_raw >= saturation_level, axis=2)
    lin = (stack.astype(np.float64) / max_code) ** gamma
    if dark_raw is not None:
        lin -= (dark_raw.astype(np.float64) / max_code) ** gamma
    lin = lin.mean(axis=3)  # channel mean
    k, H, W = lin.shape
    stokes = images_to_stokes(lin.reshape(k, H * W), angles).reshape(H, W, 3)
    valid = ~saturated & ~hot
    info = {"image_size": [W, H], "channels": int(stack.shape[3]), "dtype": str(dtype),
            "max_code": max_code, "saturation_level": int(saturation_level), "gamma": gamma,
            "dark_frame": dark_name, "saturated_pixel_fraction": float(saturated.mean()),
            "hot_pixel_fraction": float(hot.mean()), "valid_pixel_fraction": float(valid.mean())}
    warnings = []
    if valid.any():
        peak = float(lin[:, valid].max())
        info["peak_linear"] = peak
        if peak < 0.02:
            warnings.append(f"underexposed: the brightest valid value is {100 * peak:.2g}% of "
                            f"full scale; noise and quantisation dominate")
        if dark_raw is not None:
            neg = float((stokes[..., 0][valid] < 0).mean())
            info["negative_s0_fraction"] = neg
            if neg > 0.01:
                warnings.append(f"{100 * neg:.2g}% of pixels are darker than the dark frame")
    if stack.shape[3] == 3:
        warnings.append("colour images: the mean of the three channels is used")
    return PolarisationCapture(stokes=stokes, valid=valid, saturated=saturated,
                               angles_deg=angles, max_code=max_code,
                               saturation_level=int(saturation_level), gamma=gamma,
                               names=labels, dark=dark_name, info=info, warnings=warnings)


@dataclass
class PatchStokes:
    """Stokes values of the scene's wall patches (patch order of :mod:`forward.scene`)."""

    values: np.ndarray  #: (P, 3) s0, s1, s2 at the patch centres, linear image units
    std: np.ndarray  #: (P, 3) estimated noise std of ``values``
    count: np.ndarray  #: (P,) valid samples
    n_eff: np.ndarray  #: (P,) effective independent samples used for ``std``
    valid_fraction: np.ndarray  #: (P,) valid samples / samples
    valid: np.ndarray  #: (P,) bool: patch used
    reason: np.ndarray  #: (P,) str: "ok", "outside", "saturated"
    samples_per_patch: int  #: S (S x S samples per patch)
    footprint_px: np.ndarray  #: (P,) footprint area in image pixels (NaN if not visible)

    @property
    def n_patches(self) -> int:
        return len(self.valid)

    @property
    def masked_fraction(self) -> float:
        return float(1.0 - self.valid.mean())

    def y(self) -> np.ndarray:
        """Flat (P*3,) measurement, patch by patch, s0 first (masked patches included)."""
        return self.values.reshape(-1)

    def summary(self) -> dict:
        reasons, counts = np.unique(self.reason, return_counts=True)
        v = self.valid
        return {"n_patches": self.n_patches, "n_valid": int(v.sum()),
                "masked_fraction": self.masked_fraction,
                "reasons": {str(r): int(c) for r, c in zip(reasons, counts)},
                "partial_patches": int(np.sum(v & (self.valid_fraction < 1))),
                "samples_per_patch": self.samples_per_patch,
                "median_footprint_px": float(np.nanmedian(self.footprint_px))
                if np.any(np.isfinite(self.footprint_px)) else None,
                "median_std": np.median(self.std[v], axis=0).tolist() if v.any() else None,
                "median_count": float(np.median(self.count[v])) if v.any() else None}


def roi_patch_grid(camera) -> tuple:
    """(nx, ny, x0, y_top, pw, ph) of ``camera``'s ROI patches: counts, left and top edges and
    patch width and height on the wall, m; patch (row, col) is number row * nx + col."""
    nx, ny = (int(v) for v in camera.patches)
    w, h = camera.roi_size
    x0 = camera.roi_center[0] - w / 2
    y_top = camera.roi_center[1] + h / 2
    return nx, ny, x0, y_top, w / nx, h / ny


def _footprints(calibration: Calibration, camera) -> np.ndarray:
    """Image-pixel area (P,) of every patch's footprint (NaN where a corner is not visible)."""
    nx, ny, x0, y_top, pw, ph = roi_patch_grid(camera)
    X, Y = np.meshgrid(x0 + np.arange(nx + 1) * pw, y_top - np.arange(ny + 1) * ph)
    uv = calibration.wall_to_pixels(np.column_stack([X.ravel(), Y.ravel()]))
    uv = uv.reshape(ny + 1, nx + 1, 2)
    a, b, c, d = uv[:-1, :-1], uv[:-1, 1:], uv[1:, 1:], uv[1:, :-1]
    quad = np.stack([a, b, c, d])  # (4, ny, nx, 2)
    xs, ys = quad[..., 0], quad[..., 1]
    area = 0.5 * np.abs(np.sum(xs * np.roll(ys, -1, axis=0) - np.roll(xs, -1, axis=0) * ys, axis=0))
    return area.reshape(-1)


def sample_wall_patches(capture: PolarisationCapture, calibration: Calibration, camera, *,
                        samples_per_patch: int | None = None, edge_margin_px: float = 1.5,
                        min_valid_fraction: float = 0.5) -> PatchStokes:
    """Patch Stokes values and noise estimates of ``camera``'s wall patches (module docstring).

    ``camera`` is the scene's :class:`forward.scene.Camera` (its ROI and patch grid).
    Raises :class:`CaptureError` when the image size differs from the calibration's or no
    patch of the ROI is visible in the image.
    """
    H, W = capture.shape
    if (W, H) != tuple(calibration.image_size):
        raise CaptureError(f"images are {W} x {H} pixels but the calibration is for "
                           f"{calibration.image_size[0]} x {calibration.image_size[1]}")
    if not 0 < min_valid_fraction <= 1:
        raise CaptureError(f"min_valid_fraction: must be in (0, 1], got {min_valid_fraction!r}")
    nx, ny, x0, y_top, pw, ph = roi_patch_grid(camera)
    P = nx * ny
    footprint = _footprints(calibration, camera)
    if samples_per_patch is None:
        med = np.nanmedian(footprint) if np.any(np.isfinite(footprint)) else 9.0
        samples_per_patch = int(np.clip(np.ceil(np.sqrt(med)), 3, 24))
    S = int(samples_per_patch)
    if S < 3:
        raise CaptureError(f"samples_per_patch: must be >= 3, got {samples_per_patch!r}")
    if not edge_margin_px >= 0:
        raise CaptureError(f"edge_margin_px: must be >= 0, got {edge_margin_px!r}")
    frac = (np.arange(S) + 0.5) / S
    side = np.sqrt(np.where(np.isfinite(footprint) & (footprint > 0), footprint, np.inf))
    margin = np.clip(edge_margin_px / side, 0.0, 0.25).reshape(ny, nx)  # fraction of a side
    span = margin[:, None, :, None] + (1 - 2 * margin[:, None, :, None]) * frac[None, :, None, None]
    X = x0 + (np.arange(nx)[None, None, :, None] + np.swapaxes(span, 1, 3)) * pw  # (ny, 1, nx, S)
    Y = y_top - (np.arange(ny)[:, None, None, None] + span) * ph  # (ny, S, nx, 1)
    X, Y = np.broadcast_arrays(X, Y)
    uv = calibration.wall_to_pixels(np.column_stack([X.ravel(), Y.ravel()]))
    u, v = uv[:, 0], uv[:, 1]
    finite = np.isfinite(u) & np.isfinite(v)
    inside = finite & (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
    u = np.where(finite, u, -10.0)
    v = np.where(finite, v, -10.0)
    coords = np.stack([v, u])
    valid_px = capture.valid.astype(np.float64)
    weight = map_coordinates(valid_px, coords, order=1, mode="constant", cval=0.0)
    ok = inside & (weight >= 1.0 - 1e-9)
    stokes = np.where(capture.valid[..., None], capture.stokes, 0.0)
    lin = np.stack([map_coordinates(stokes[..., c], coords, order=1, mode="constant", cval=0.0)
                    for c in range(3)], axis=1)
    ui = np.clip(np.rint(u), 0, W - 1).astype(int)
    vi = np.clip(np.rint(v), 0, H - 1).astype(int)
    near = stokes[vi, ui]  # (N, 3)
    ok_near = inside & capture.valid[vi, ui]

    def per_patch(a):  # (ny, S, nx, S, ...) -> (P, S*S, ...)
        a = a.reshape((ny, S, nx, S) + a.shape[1:])
        a = np.moveaxis(a, 2, 1)
        return a.reshape((P, S * S) + a.shape[4:])

    ok_p, lin_p = per_patch(ok).astype(float), per_patch(lin)
    okn_p, near_p = per_patch(ok_near).astype(float), per_patch(near)
    inside_p = per_patch(inside)
    # plane fit a + b s + c t over the patch's local sample coordinates (centred)
    s_loc = np.tile(frac - 0.5, S)
    t_loc = np.repeat(frac - 0.5, S)
    Xd = np.stack([np.ones(S * S), s_loc, t_loc], axis=1)  # (S*S, 3)

    def plane(w, vals):
        G = np.einsum("ps,si,sj->pij", w, Xd, Xd)
        rhs = np.einsum("ps,si,psc->pic", w, Xd, vals)
        good = np.linalg.cond(G) < 1e8
        G[~good] = np.eye(3)
        coef = np.linalg.solve(G, rhs)  # (P, 3, c)
        resid = vals - np.einsum("si,pic->psc", Xd, coef)
        n = w.sum(axis=1)
        var = np.einsum("ps,psc->pc", w, resid ** 2) / np.maximum(n - 3, 1)[:, None]
        return coef[:, 0, :], var, good

    count = ok_p.sum(axis=1)
    count_near = okn_p.sum(axis=1)
    values, _, good = plane(ok_p, lin_p)
    _, var_near, good_near = plane(okn_p, near_p)
    valid_fraction = count / (S * S)
    area = np.where(np.isfinite(footprint), footprint, 0.0)
    n_eff = np.maximum(np.minimum(count_near, valid_fraction * area), 1.0)
    std = np.sqrt(var_near / n_eff[:, None])
    valid = ((valid_fraction >= min_valid_fraction) & (count >= MIN_SAMPLES)
             & (count_near >= MIN_SAMPLES) & good & good_near & np.isfinite(footprint))
    outside_frac = 1.0 - inside_p.mean(axis=1)
    reason = np.where(valid, "ok", np.where(outside_frac >= 1.0 - valid_fraction - outside_frac,
                                            "outside", "saturated")).astype(object)
    values = np.where(valid[:, None], values, np.nan)
    std = np.where(valid[:, None], std, np.nan)
    if not valid.any():
        n_out = int(np.sum(reason == "outside"))
        raise CaptureError(
            f"no wall patch is usable: {n_out} of {P} patches lie (mostly) outside the "
            f"{W} x {H} image and {P - n_out} are (mostly) saturated or masked; check the "
            f"calibration's wall pose and the scene's ROI (camera.roi_center/roi_size)")
    return PatchStokes(values=values, std=std, count=count.astype(int), n_eff=n_eff,
                       valid_fraction=valid_fraction, valid=valid, reason=reason,
                       samples_per_patch=S, footprint_px=footprint)


def fit_radiometric_scale(patches: PatchStokes, y_model, n_components: int = 3
                          ) -> tuple[float, dict]:
    """Least-squares scale k with ``patches.values ~ k * y_model`` over the valid patches.

    ``y_model`` (P * n_components,): the forward model's patch Stokes vectors (radiance units,
    patch by patch; ``n_components`` 3 = s0, s1, s2 or 1 = s0) for the same capture, e.g. a
    reference capture with the monitor showing full white. Returns k (linear image units per
    radiance unit) and fit diagnostics.
    """
    if n_components not in (1, 3):
        raise CaptureError(f"n_components: must be 1 or 3, got {n_components!r}")
    P = patches.n_patches
    ym = np.asarray(y_model, float)
    if ym.size != P * n_components:
        raise CaptureError(f"y_model: expected {P} patches x {n_components} components, got "
                           f"{ym.size} values")
    ym = ym.reshape(P, n_components)
    m = patches.values[patches.valid, :n_components].ravel()
    y = ym[patches.valid].ravel()
    yy = float(y @ y)
    if not yy > 0:
        raise CaptureError("y_model: zero on every valid patch; cannot fit the radiometric scale")
    k = float(m @ y) / yy
    if not k > 0:
        raise CaptureError(f"radiometric scale: fitted {k:.3g} <= 0; the reference capture does "
                           f"not look like the model's prediction")
    resid = float(np.linalg.norm(m - k * y) / max(np.linalg.norm(m), np.finfo(float).tiny))
    return k, {"scale": k, "relative_residual": resid, "n_patches": int(patches.valid.sum())}
