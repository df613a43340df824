"""Camera measurement: polariser images, Stokes demodulation and sensor noise (thesis eq 4.1).

A camera looks at the wall through an ideal linear polariser turned to angle ``theta`` (degrees,
measured from the camera's x axis, the axis along which ``s1 > 0``) and records Malus's law::

    I(theta) = (s0 + s1 cos 2theta + s2 sin 2theta) / 2

``s3`` never enters, so a linear-polariser camera cannot measure it. For the thesis's four angles
0/45/90/135 the Stokes vector is recovered with eq 4.1::

    s0 = (I0 + I45 + I90 + I135) / 2,   s1 = I0 - I90,   s2 = I45 - I135

(this equals the least-squares solution for those angles); any other set of at least three
distinct angles (mod 180) uses the least-squares pseudo-inverse of the Malus matrix.

Array layout: patch Stokes vectors have shape ``(..., P, c)`` (``P`` wall patches, ``c`` in
{3, 4} components, ``s0`` first); polariser images have shape ``(..., k, P)``, one image of ``P``
patch values per angle. Leading ``...`` dimensions broadcast (e.g. repeated captures).

Noise model (:class:`NoiseModel`): noiseless images in radiance units are converted to expected
electrons ``e = gain * I``; the sensor adds Poisson shot noise and Gaussian read noise, an ADC of
``bit_depth`` bits maps 0..``full_well`` electrons onto counts 0..``2**bit_depth - 1`` (step
``q = full_well / (2**bit_depth - 1)`` electrons, rounding to the nearest count) and clips at 0
and full scale (saturation). The predicted per-pixel std ``sqrt(e + read**2 + q**2/12) / gain``
ignores clipping: it holds for pixels well inside (0, full scale). The ``q**2/12`` term assumes
the analogue noise spans at least about one ADC step (true for the default 14-bit sensor); with
a coarse ADC and little noise the rounding error is deterministic and the prediction fails.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # annotations only: the scene's validation imports this module
    from forward.scene import Noise, Scene

__all__ = [
    "STANDARD_ANGLES",
    "MAX_CONDITION",
    "malus_matrix",
    "analysis_matrix",
    "stokes_to_images",
    "images_to_stokes",
    "stokes_noise_std",
    "NoiseModel",
    "Measurement",
    "simulate_measurement",
]

STANDARD_ANGLES = (0.0, 45.0, 90.0, 135.0)
#: Largest accepted condition number of the (k, 3) Malus matrix of a polariser angle set.
MAX_CONDITION = 1e6
_ANGLE_TOL = 1e-9  # degrees: polariser angles closer than this (mod 180) are the same angle
_SNAP_TOL = 1e-12  # cos/sin values this close to 0 or +-1 are snapped to the exact value


def _angles(angles_deg) -> np.ndarray:
    a = np.asarray(angles_deg, dtype=float)
    if a.ndim != 1 or a.size == 0:
        raise ValueError(f"angles_deg: expected a non-empty 1-D sequence of angles in degrees, "
                         f"got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"angles_deg: contains NaN or Inf: {a.tolist()}")
    return a


def _snap(v: np.ndarray) -> np.ndarray:
    for exact in (-1.0, 0.0, 1.0):
        v = np.where(np.abs(v - exact) < _SNAP_TOL, exact, v)
    return v


def _angle_diff(a: float, b: float) -> float:
    d = abs(a - b) % 180.0
    return min(d, 180.0 - d)


def _distinct(a: np.ndarray) -> list[float]:
    out: list[float] = []
    for x in np.mod(a, 180.0):
        if all(_angle_diff(x, y) > _ANGLE_TOL for y in out):
            out.append(float(x))
    return out


def _standard_order(a: np.ndarray):
    """Indices of the 0, 45, 90, 135 degree images if ``a`` is a permutation of them, else None."""
    if a.size != 4:
        return None
    idx = []
    for target in STANDARD_ANGLES:
        hits = [i for i, x in enumerate(a) if _angle_diff(x, target) <= _ANGLE_TOL]
        if len(hits) != 1:
            return None
        idx.append(hits[0])
    return idx if len(set(idx)) == 4 else None


def malus_matrix(angles_deg, n_components: int = 3) -> np.ndarray:
    """Ideal linear-polariser measurement matrix, shape (k, n_components).

    Row ``i`` is ``(1, cos 2theta_i, sin 2theta_i[, 0]) / 2``, so ``images = M @ stokes``.
    """
    if n_components not in (3, 4):
        raise ValueError(f"n_components: expected 3 or 4, got {n_components!r}")
    t = np.deg2rad(2.0 * _angles(angles_deg))
    cols = [np.ones_like(t), _snap(np.cos(t)), _snap(np.sin(t))]
    if n_components == 4:
        cols.append(np.zeros_like(t))
    return 0.5 * np.stack(cols, axis=1)


def analysis_matrix(angles_deg) -> np.ndarray:
    """Linear map from polariser images to (s0, s1, s2), shape (3, k): ``stokes = W @ images``.

    Eq 4.1 for 0/45/90/135 (in any order), else the pseudo-inverse of the Malus matrix.
    Raises ValueError for fewer than 3 distinct angles (mod 180) or an ill-conditioned set.
    """
    a = _angles(angles_deg)
    order = _standard_order(a)
    if order is not None:
        W = np.zeros((3, 4))
        i0, i45, i90, i135 = order
        W[0, order] = 0.5
        W[1, i0], W[1, i90] = 1.0, -1.0
        W[2, i45], W[2, i135] = 1.0, -1.0
        return W
    n_distinct = len(_distinct(a))
    if n_distinct < 3:
        raise ValueError(f"angles_deg: need at least 3 distinct polariser angles (mod 180) to "
                         f"recover s0, s1, s2; got {n_distinct} distinct in {a.tolist()}")
    M = malus_matrix(a, 3)
    cond = np.linalg.cond(M)
    if not np.isfinite(cond) or cond > MAX_CONDITION:
        raise ValueError(f"angles_deg: polariser angle set {a.tolist()} is ill-conditioned "
                         f"(Malus matrix condition number {cond:.3g} > {MAX_CONDITION:.0e}); "
                         f"spread the angles over 0..180 degrees")
    return np.linalg.pinv(M)


def _finite_array(x, name: str) -> np.ndarray:
    arr = np.asarray(x, dtype=float)
    if not np.all(np.isfinite(arr)):
        bad = "NaN" if np.any(np.isnan(arr)) else "Inf"
        raise ValueError(f"{name}: contains {bad} values")
    return arr


def stokes_to_images(stokes, angles_deg=STANDARD_ANGLES) -> np.ndarray:
    """Noiseless polariser images, shape (..., k, P), from patch Stokes vectors (..., P, c).

    ``c`` is 3 or 4 (``s3`` is ignored); radiance units are kept. Negative ``s0`` raises.
    """
    s = _finite_array(stokes, "stokes")
    if s.ndim < 2 or s.shape[-1] not in (3, 4):
        raise ValueError(f"stokes: expected shape (..., P, 3) or (..., P, 4), got {s.shape}")
    if np.any(s[..., 0] < 0):
        raise ValueError(f"stokes: negative s0 (intensity) in noiseless input, min "
                         f"{s[..., 0].min():.3g}")
    M = malus_matrix(angles_deg, s.shape[-1])
    return np.einsum("kc,...pc->...kp", M, s)


def images_to_stokes(images, angles_deg=STANDARD_ANGLES) -> np.ndarray:
    """Patch Stokes vectors (s0, s1, s2), shape (..., P, 3), from polariser images (..., k, P).

    Thesis eq 4.1 for exactly 0/45/90/135 degrees (any order), least squares otherwise.
    """
    a = _angles(angles_deg)
    im = _finite_array(images, "images")
    if im.ndim < 2 or im.shape[-2] != a.size:
        raise ValueError(f"images: expected shape (..., {a.size}, P) for {a.size} polariser "
                         f"angles, got {im.shape}")
    order = _standard_order(a)
    if order is not None:
        I0, I45, I90, I135 = (im[..., i, :] for i in order)
        return np.stack([(I0 + I45 + I90 + I135) / 2, I0 - I90, I45 - I135], axis=-1)
    W = analysis_matrix(a)
    return np.einsum("ck,...kp->...pc", W, im)


def stokes_noise_std(sigma_images, angles_deg=STANDARD_ANGLES) -> np.ndarray:
    """Std of (s0, s1, s2), shape (..., P, 3), from independent per-image std (..., k, P).

    Propagates through the linear map of :func:`images_to_stokes`:
    ``std_c = sqrt(sum_k W[c, k]**2 sigma_k**2)``; units are those of ``sigma_images``.
    """
    a = _angles(angles_deg)
    sig = _finite_array(sigma_images, "sigma_images")
    if sig.ndim < 2 or sig.shape[-2] != a.size:
        raise ValueError(f"sigma_images: expected shape (..., {a.size}, P) for {a.size} "
                         f"polariser angles, got {sig.shape}")
    if np.any(sig < 0):
        raise ValueError("sigma_images: standard deviations must be >= 0")
    W = analysis_matrix(a)
    return np.sqrt(np.einsum("ck,...kp->...pc", W ** 2, sig ** 2))


@dataclass(frozen=True)
class Measurement:
    """One noisy capture. Arrays have the shape of the noiseless images, (..., k, P)."""

    digital: np.ndarray  #: int64 ADC counts in [0, 2**bit_depth - 1] (raw file values)
    images: np.ndarray  #: counts linearised back to radiance units (counts * q / gain)
    saturated: np.ndarray  #: bool (..., P): patch at full scale in any angle's image
    gain: float  #: electrons per radiance unit
    sigma: np.ndarray  #: predicted per-pixel noise std, radiance units
    max_count: int  #: full-scale ADC count, 2**bit_depth - 1


@dataclass(frozen=True)
class NoiseModel:
    """Shot + read + quantisation noise of the camera sensor.

    ``exposure`` sets the gain so the brightest noiseless image value lands at
    ``exposure * full_well`` electrons; scenes restrict it to (0, 1], this class also accepts
    values above 1 to simulate deliberate over-exposure (saturation).
    """

    full_well: float = 20000.0  #: electrons at ADC full scale
    read_noise: float = 5.0  #: electrons rms
    bit_depth: int = 14  #: ADC bits
    exposure: float = 0.8  #: brightest noiseless value as a fraction of full scale

    def __post_init__(self):
        if not (np.isfinite(self.full_well) and self.full_well > 0):
            raise ValueError(f"full_well: must be a finite number > 0, got {self.full_well!r}")
        if not (np.isfinite(self.read_noise) and self.read_noise >= 0):
            raise ValueError(f"read_noise: must be a finite number >= 0, got {self.read_noise!r}")
        if (isinstance(self.bit_depth, bool) or not isinstance(self.bit_depth, (int, np.integer))
                or not 1 <= self.bit_depth <= 32):
            raise ValueError(f"bit_depth: must be an integer in [1, 32], got {self.bit_depth!r}")
        if not (np.isfinite(self.exposure) and self.exposure > 0):
            raise ValueError(f"exposure: must be a finite number > 0, got {self.exposure!r}")

    @classmethod
    def from_scene(cls, noise: Noise) -> "NoiseModel":
        """Build from a scene's :class:`forward.scene.Noise` section."""
        return cls(full_well=float(noise.full_well), read_noise=float(noise.read_noise),
                   bit_depth=int(noise.bit_depth), exposure=float(noise.exposure))

    @property
    def max_count(self) -> int:
        """Full-scale ADC count, ``2**bit_depth - 1``."""
        return 2 ** int(self.bit_depth) - 1

    @property
    def electrons_per_count(self) -> float:
        """ADC step ``q`` in electrons."""
        return self.full_well / self.max_count

    def gain_for(self, images) -> float:
        """Gain (electrons per radiance unit) that puts max(images) at exposure * full_well."""
        peak = float(np.max(images))
        if peak <= 0:
            raise ValueError("images: all noiseless values are zero, the exposure cannot be set; "
                             "pass scale= (electrons per radiance unit)")
        return self.exposure * self.full_well / peak

    def predicted_sigma(self, images, gain: float) -> np.ndarray:
        """Per-pixel noise std in radiance units: sqrt(e + read**2 + q**2/12) / gain."""
        e = gain * np.asarray(images, dtype=float)
        q = self.electrons_per_count
        return np.sqrt(e + self.read_noise ** 2 + q ** 2 / 12.0) / gain

    def apply(self, images, rng: np.random.Generator, scale: float | None = None) -> Measurement:
        """Noisy capture of noiseless images (..., k, P) in radiance units.

        ``scale`` (electrons per radiance unit) fixes the gain, e.g. so several captures share
        one exposure; by default it comes from ``exposure`` and the brightest value.
        """
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng: expected a numpy.random.Generator (np.random.default_rng(seed)), "
                            f"got {type(rng).__name__}")
        im = _finite_array(images, "images")
        if im.ndim < 2:
            raise ValueError(f"images: expected shape (..., k, P), got {im.shape}")
        if im.size == 0:
            raise ValueError(f"images: empty array of shape {im.shape}")
        peak = float(np.max(np.abs(im)))
        if np.any(im < -1e-12 * peak):
            raise ValueError(f"images: noiseless radiance must be >= 0, min {im.min():.3g} "
                             f"(Stokes vector with degree of polarisation > 1?)")
        im = np.maximum(im, 0.0)
        if scale is None:
            gain = self.gain_for(im)
        else:
            if isinstance(scale, bool) or not np.isscalar(scale) or not (
                    np.isfinite(scale) and scale > 0):
                raise ValueError(f"scale: must be a finite number > 0 (electrons per radiance "
                                 f"unit), got {scale!r}")
            gain = float(scale)
        e = gain * im
        # Far above full scale the pixel saturates with certainty; capping keeps Poisson finite.
        cap = 10.0 * self.full_well + 100.0 * self.read_noise + 1e4
        electrons = rng.poisson(np.minimum(e, cap)).astype(float)
        if self.read_noise > 0:
            electrons += rng.normal(0.0, self.read_noise, size=e.shape)
        q = self.electrons_per_count
        digital = np.clip(np.rint(electrons / q), 0, self.max_count).astype(np.int64)
        return Measurement(digital=digital, images=digital * (q / gain),
                           saturated=np.any(digital == self.max_count, axis=-2), gain=gain,
                           sigma=self.predicted_sigma(im, gain), max_count=self.max_count)


def simulate_measurement(y_clean, scene: Scene, rng: np.random.Generator, n_components: int = 3,
                         *, scale: float | None = None):
    """Noisy measurement of flat patch Stokes ``y_clean`` (P*c,), patch by patch, s0 first.

    ``c = n_components``: 3 photographs the wall through ``scene.camera.polariser_angles_deg``
    and demodulates; 1 is an intensity camera without polariser (one image ``I = s0``); 4 raises
    (a linear-polariser camera cannot measure s3). Noise from ``scene.noise``.

    Returns ``(y_noisy, measurement, std)``: ``y_noisy`` and ``std`` (predicted per-entry
    noise std) are flat (P*c,) in the layout of ``y_clean``, in radiance units.
    """
    cam = scene.camera
    if n_components == 4:
        raise ValueError("n_components=4: a camera behind a linear polariser cannot measure s3; "
                         "use n_components=3 (s0, s1, s2) or 1 (intensity only)")
    if n_components not in (1, 3):
        raise ValueError(f"n_components: expected 1, 3 (or 4, unsupported), got {n_components!r}")
    if n_components == 3 and cam.polariser != "linear":
        raise ValueError(f"camera.polariser={cam.polariser!r}: n_components=3 needs a 'linear' "
                         f"polariser camera; use n_components=1 for intensity only")
    y = _finite_array(y_clean, "y_clean")
    P = cam.n_patches
    if y.shape != (P * n_components,):
        raise ValueError(f"y_clean: expected shape ({P * n_components},) = {P} patches x "
                         f"{n_components} components, got {y.shape}")
    model = NoiseModel.from_scene(scene.noise)
    stokes = y.reshape(P, n_components)
    if n_components == 1:
        if np.any(stokes < 0):
            raise ValueError(f"y_clean: negative s0 (intensity) in noiseless input, min "
                             f"{stokes.min():.3g}")
        meas = model.apply(stokes.T, rng, scale=scale)
        return meas.images[0].copy(), meas, meas.sigma[0].copy()
    angles = cam.polariser_angles_deg
    analysis_matrix(angles)
    meas = model.apply(stokes_to_images(stokes, angles), rng, scale=scale)
    y_noisy = images_to_stokes(meas.images, angles).reshape(-1)
    std = stokes_noise_std(meas.sigma, angles).reshape(-1)
    return y_noisy, meas, std
