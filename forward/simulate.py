"""Measured data without the inverse crime: the scene's most complete physics on a finer grid.

:func:`simulate_data` renders what the scene's camera records of the monitor showing an image:

* the full 4x4 Mueller block of every (wall patch, monitor pixel) pair applied to the monitor's
  true emitted Stokes vector ``I_l * k`` (``Monitor.stokes_direction``), i.e. row i of the data
  is ``sum_l I_l (M[v, l] @ k)[i]``; for one output component (a camera without a polariser)
  this is ``M00 k0 + M01 k1 + M02 k2`` per pair, not ``M00`` alone;
* on a finer discretisation than the inversion grid: every monitor pixel is split into
  ``s x s`` sub-pixels of pitch ``pitch / s`` showing the parent's value, every wall patch into
  ``s x s`` sub-patches whose Stokes vectors are averaged back to the parent patch;
* with the scene's occluder (in the kernel) and ambient term (s0 of every patch);
* then through the camera (:func:`forward.measure.simulate_measurement`: polariser images,
  shot / read noise, quantisation, demodulation), or plain Gaussian noise for comparison.

The fine LTM is never stored: the compiled kernel sums each (sub-patch, sub-pixel) pair's
contribution in registers (``method="fused"``, memory O(patches), one kernel evaluation per
pair with a lit sub-pixel), or, as the check, blocks of a few coarse patch rows are filled into
a scratch array and multiplied (``method="blocks"``, memory ``chunk_bytes``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .ltm import FRAMES, MEASURED_COMPONENTS, _Geometry
from .measure import simulate_measurement
from .memory import format_bytes, require_memory
from .scene import MAX_GRID, Scene

__all__ = ["SimulatedData", "simulate_data", "model_mismatch", "fine_scene"]

SIMULATION_METHODS = ("fused", "blocks")


@dataclass(frozen=True)
class SimulatedData:
    """One simulated capture; flat arrays of shape (n_patches * n_out,), patch by patch, s0 first.

    ``y`` and ``y_clean`` are what the camera records, ambient light included; subtract
    ``ambient`` (known from the scene) before comparing with ``A @ x`` of an LTM.
    """

    y: np.ndarray  #: noisy data, radiance units
    y_clean: np.ndarray  #: noiseless data, radiance units
    std: np.ndarray  #: predicted per-entry noise std (zeros without noise)
    ambient: np.ndarray  #: ambient term C of eq 3.11 in the layout of y
    n_out: int
    info: dict = field(default_factory=dict)


def fine_scene(scene: Scene, subdivide) -> Scene:
    """``scene`` with monitor pixels and wall patches split ``subdivide x subdivide``
    (an integer s, or a pair (s_monitor, s_wall) for different splits of the two).

    The screen and the camera's region of interest keep their size; pixel pitch becomes
    ``pitch / s_monitor``. Fine pixel (r, c) lies inside coarse pixel (r // s, c // s), and
    fine patch (r, c) inside coarse patch (r // s, c // s).
    """
    sm, sw = _check_subdivide(subdivide)
    mo, ca = scene.monitor, scene.camera
    if max(mo.n_pixels * sm * sm, ca.n_patches * sw * sw) > MAX_GRID:
        raise ValueError(f"subdivide: {sm} x {sm} sub-pixels and {sw} x {sw} sub-patches exceed "
                         f"the {MAX_GRID} limit of a grid ({mo.n_pixels} pixels, {ca.n_patches} "
                         f"patches); use a smaller subdivide")
    return scene.with_changes(
        monitor={"rows": mo.rows * sm, "cols": mo.cols * sm, "pixel_pitch": mo.pixel_pitch / sm},
        camera={"patches": (ca.patches[0] * sw, ca.patches[1] * sw)})


def _check_subdivide(subdivide) -> tuple[int, int]:
    """(s_monitor, s_wall) from an integer s (both) or a pair."""
    pair = tuple(subdivide) if isinstance(subdivide, (tuple, list)) else (subdivide, subdivide)
    if len(pair) != 2 or any(isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 1
                             for s in pair):
        raise ValueError(f"subdivide: must be an integer >= 1 or a pair (monitor, wall) of "
                         f"them, got {subdivide!r}")
    return int(pair[0]), int(pair[1])


def _check_image(scene: Scene, image) -> np.ndarray:
    mo = scene.monitor
    img = np.asarray(image, dtype=float)
    if img.shape != (mo.rows, mo.cols):
        raise ValueError(f"image: expected shape (rows, cols) = {(mo.rows, mo.cols)}, got {img.shape}")
    if not np.all(np.isfinite(img)):
        raise ValueError("image: contains NaN or Inf values")
    if img.min() < 0 or img.max() > 1:
        raise ValueError(f"image: values must be fractions of I_max in [0, 1], got range "
                         f"[{img.min():.3g}, {img.max():.3g}]")
    return img


def _check_n_out(scene: Scene, n_out, camera_noise: bool) -> int:
    if n_out is None:
        return MEASURED_COMPONENTS[scene.camera.polariser]
    if isinstance(n_out, bool) or n_out not in (1, 3, 4):
        raise ValueError(f"n_out: must be 1 (intensity), 3 (s0, s1, s2) or 4 (with s3), got {n_out!r}")
    if n_out == 4 and camera_noise:
        raise ValueError("n_out=4 with camera_noise: a linear-polariser camera cannot measure s3; "
                         "use n_out=3, or camera_noise=False with noise= for Gaussian noise")
    if n_out == 3 and scene.camera.polariser == "none":
        raise ValueError("n_out=3: the scene's camera has no polariser (camera.polariser='none'), "
                         "it measures s0 only; use n_out=1")
    return int(n_out)


def _rng(rng) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
        return np.random.default_rng(int(rng))
    raise ValueError(f"rng: noise is requested, pass a numpy.random.Generator or an integer seed, "
                     f"got {rng!r}")


def _chunking(scene: Scene, n_out: int, subdivide, chunk_bytes: int) -> tuple[int, int, int]:
    """(fine patches per coarse patch row, bytes per coarse row, coarse rows per chunk) of the
    grid split ``subdivide`` (s, or (s_monitor, s_wall))."""
    sm, sw = _check_subdivide(subdivide)
    nx, ny = scene.camera.patches
    patches_per_coarse_row = sw * nx * sw
    bytes_per_coarse_row = patches_per_coarse_row * n_out * scene.monitor.n_pixels * sm * sm * 8
    rows_per_chunk = int(max(1, min(ny, chunk_bytes // max(bytes_per_coarse_row, 1))))
    return patches_per_coarse_row, bytes_per_coarse_row, rows_per_chunk


def scratch_bytes(scene: Scene, n_out: int, subdivide: int = 2,
                  chunk_bytes: int = 64 * 2**20, method: str = "fused") -> int:
    """Bytes of the fine-grid scratch :func:`simulate_data` allocates (its peak, besides the
    (n_patches, n_out) outputs): the fine patches' outputs (fused) or one chunk (blocks)."""
    if method == "fused":
        sm, sw = _check_subdivide(subdivide)
        return 8 * n_out * scene.camera.n_patches * sw * sw
    _, per_row, rows = _chunking(scene, n_out, subdivide, chunk_bytes)
    return rows * per_row


def _clean_data(scene: Scene, image: np.ndarray, n_out: int, s, frames: str,
                chunk_bytes: int, method: str = "fused") -> tuple[np.ndarray, dict]:
    """Noiseless patch Stokes (n_patches, n_out) of the fine grid averaged to the coarse one.

    ``method="fused"``: the kernel sums every (sub-patch, sub-pixel) pair's contribution in
    registers (:meth:`forward.ltm._Geometry.apply_known_angle`), no block is written and
    black sub-pixels are skipped; ``"blocks"``: the fine LTM filled chunk by chunk into a
    scratch of ``chunk_bytes`` and multiplied (the former path, kept as the check)."""
    if method == "fused":
        return _clean_data_fused(scene, image, n_out, s, frames)
    fine = fine_scene(scene, s)
    patches_per_coarse_row, bytes_per_coarse_row, rows_per_chunk = _chunking(
        scene, n_out, s, chunk_bytes)
    sm, s = _check_subdivide(s)  # s: the wall's split from here on
    mo = scene.monitor
    nx, ny = scene.camera.patches
    L_f = fine.monitor.n_pixels
    intensity = mo.I_max * np.repeat(np.repeat(image, sm, axis=0), sm, axis=1).ravel()
    geometry = _Geometry(fine)
    require_memory(rows_per_chunk * bytes_per_coarse_row,
                   f"the fine LTM's scratch ({rows_per_chunk} coarse patch row(s) of "
                   f"{format_bytes(bytes_per_coarse_row)} on the subdivided grid)",
                   f"scene {scene.name!r} (subdivide, monitor.rows x monitor.cols, camera.patches)")
    scratch = np.empty((rows_per_chunk * patches_per_coarse_row, n_out, L_f, 1))
    y = np.empty((ny, nx, n_out))
    n_chunks = 0
    for r0 in range(0, ny, rows_per_chunk):
        r1 = min(ny, r0 + rows_per_chunk)
        v0, v1 = r0 * patches_per_coarse_row, r1 * patches_per_coarse_row
        blocks = scratch[: v1 - v0]
        geometry.fill(blocks, v0, v1, "known-angle", frames)
        fine_y = blocks.reshape(v1 - v0, n_out, L_f) @ intensity
        y[r0:r1] = fine_y.reshape(r1 - r0, s, nx, s, n_out).mean(axis=(1, 3))
        n_chunks += 1
    return y.reshape(-1, n_out), {"fine_pixels": [fine.monitor.rows, fine.monitor.cols],
                                  "fine_patches": list(fine.camera.patches), "n_chunks": n_chunks,
                                  "scratch_bytes": int(scratch.nbytes)}


def _clean_data_fused(scene: Scene, image: np.ndarray, n_out: int, s,
                      frames: str) -> tuple[np.ndarray, dict]:
    fine = fine_scene(scene, s)
    sm, sw = _check_subdivide(s)
    mo = scene.monitor
    nx, ny = scene.camera.patches
    intensity = mo.I_max * np.repeat(np.repeat(image, sm, axis=0), sm, axis=1).ravel()
    fine_y = _Geometry(fine).apply_known_angle(intensity, n_out, frames)
    # fine patches are row-major on the (ny sw) x (nx sw) grid: average each sw x sw block
    y = fine_y.reshape(ny, sw, nx, sw, n_out).mean(axis=(1, 3))
    return y.reshape(-1, n_out), {"fine_pixels": [fine.monitor.rows, fine.monitor.cols],
                                  "fine_patches": list(fine.camera.patches), "n_chunks": 1,
                                  "scratch_bytes": int(fine_y.nbytes), "method": "fused",
                                  "pairs_evaluated": int(np.count_nonzero(intensity))
                                  * fine.camera.n_patches}


def simulate_data(scene: Scene, image, *, n_out: int | None = None, subdivide=2,
                  camera_noise: bool = True, noise: float = 0.0,
                  rng: np.random.Generator | int | None = None, frames: str = "exact",
                  chunk_bytes: int = 64 * 2**20, method: str = "fused") -> SimulatedData:
    """What the scene's camera records of the monitor showing ``image``.

    ``image`` (rows, cols): monitor intensities as fractions of ``I_max`` in [0, 1], black
    level included (as :func:`forward.images.make_image` returns). ``n_out``: measured
    components per patch, 3 (s0, s1, s2 from a rotating linear polariser), 1 (one image
    without a polariser) or 4 (s3 too; noise-free or Gaussian only); default from
    ``scene.camera.polariser``. ``subdivide``: s, the fine grid splits monitor pixels and
    wall patches s x s (s = 1 is the inversion grid), or a pair (s_monitor, s_wall): the
    cost grows as (s_monitor s_wall)^2, so (1, 2) or (2, 1) is the documented lower
    subdivision for grids where (2, 2) takes too long (its mismatch measured in
    ``results/compressed.md``). Memory is one scratch block of ``chunk_bytes``. Noise: ``camera_noise`` runs the scene's
    camera model (``scene.noise``); else ``noise`` > 0 adds Gaussian noise of std
    ``noise * max(s0 of y_clean)``; the two exclude each other. ``rng``: Generator or seed,
    needed only when noise is drawn. ``frames``: "exact" or the thesis shortcut "thesis".
    ``method``: "fused" (default: each pair's contribution summed in the kernel, no block
    written, memory O(patches), black sub-pixels skipped) or "blocks" (the fine LTM filled
    into a scratch of ``chunk_bytes`` and multiplied; the check of the fused path).
    ``chunk_bytes`` bounds that scratch.
    """
    s = _check_subdivide(subdivide)
    img = _check_image(scene, image)
    if not isinstance(camera_noise, (bool, np.bool_)):
        raise ValueError(f"camera_noise: expected true or false, got {camera_noise!r}")
    if isinstance(noise, bool) or not isinstance(noise, (int, float, np.floating, np.integer)) \
            or not np.isfinite(noise) or noise < 0:
        raise ValueError(f"noise: must be a finite number >= 0, got {noise!r}")
    if camera_noise and noise > 0:
        raise ValueError(f"noise={noise!r} with camera_noise=True: Gaussian noise replaces the "
                         f"camera model; pass camera_noise=False to use it")
    n_out = _check_n_out(scene, n_out, bool(camera_noise))
    if frames not in FRAMES:
        raise ValueError(f"frames: must be one of {FRAMES}, got {frames!r}")
    if isinstance(chunk_bytes, bool) or not isinstance(chunk_bytes, (int, np.integer)) or chunk_bytes < 1:
        raise ValueError(f"chunk_bytes: must be a positive integer, got {chunk_bytes!r}")
    if method not in SIMULATION_METHODS:
        raise ValueError(f"method: must be one of {SIMULATION_METHODS}, got {method!r}")
    generator = _rng(rng) if (camera_noise or noise > 0) else None

    t0 = time.perf_counter()
    stokes, grid = _clean_data(scene, img, n_out, s, frames, int(chunk_bytes), method)
    ambient = np.zeros_like(stokes)
    if scene.ambient is not None:
        ambient[:, 0] = scene.ambient.intensity
    y_clean = (stokes + ambient).reshape(-1)
    build_seconds = time.perf_counter() - t0

    info = {"simulated": ("full 4x4 Mueller LTM applied to the monitor's emitted Stokes vector "
                          f"{scene.monitor.stokes_direction.round(6).tolist()} per unit intensity"),
            "subdivide": s if s[0] != s[1] else s[0], "frames": frames, "n_out": n_out,
            "ambient": float(ambient[0, 0]), "occluder": scene.occluder is not None,
            "build_seconds": build_seconds, **grid}
    if camera_noise:
        y, meas, std = simulate_measurement(y_clean, scene, generator, n_components=n_out)
        info["noise_model"] = ("camera: " + ("one unpolarised image" if n_out == 1 else
                               f"polariser images at {list(scene.camera.polariser_angles_deg)} deg")
                               + ", shot + read noise, quantisation")
        info["gain_electrons_per_unit"] = meas.gain
        info["saturated_patches"] = int(np.count_nonzero(meas.saturated))
    elif noise > 0:
        sigma = noise * float(np.max(y_clean[0::n_out]))
        y = y_clean + generator.normal(0.0, sigma, y_clean.shape)
        std = np.full_like(y_clean, sigma)
        info["noise_model"] = f"gaussian: std {noise:g} x max(s0) = {sigma:.6g}"
    else:
        y, std = y_clean.copy(), np.zeros_like(y_clean)
        info["noise_model"] = "none"
    return SimulatedData(y=y, y_clean=y_clean, std=std, ambient=ambient.reshape(-1), n_out=n_out,
                         info=info)


def model_mismatch(data: SimulatedData, y_model) -> dict:
    """How far an inversion model's clean prediction is from the simulated physics.

    ``y_model`` (n_patches * n_out,): ``A @ x_true`` of the inversion LTM, without the ambient
    term. Returns ``relative`` = ||y_clean - ambient - y_model|| / ||y_clean - ambient||, the
    same per component (``per_component``, s0 first) and ``to_noise``, the rms difference over
    the rms predicted noise std (``inf`` without noise unless the two agree): above 1 the
    model error dominates the noise.
    """
    y_model = np.asarray(y_model, dtype=float)
    truth = data.y_clean - data.ambient
    if y_model.shape != truth.shape:
        raise ValueError(f"y_model: expected shape {truth.shape}, got {y_model.shape}")
    diff = truth - y_model
    per = [float(np.linalg.norm(diff[i::data.n_out]) / max(np.linalg.norm(truth[i::data.n_out]), 1e-300))
           for i in range(data.n_out)]
    noise_rms = float(np.sqrt(np.mean(data.std ** 2)))
    diff_rms = float(np.sqrt(np.mean(diff ** 2)))
    return {"relative": float(np.linalg.norm(diff) / max(np.linalg.norm(truth), 1e-300)),
            "per_component": per,
            "to_noise": diff_rms / noise_rms if noise_rms > 0 else (0.0 if diff_rms == 0 else float("inf"))}
