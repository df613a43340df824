"""Light-transport matrices (LTMs) of the polarised Cook-Torrance shader (thesis eqs 3.2, 3.11).

For wall patch v and monitor pixel l the per-pair Mueller block is::

    M[v, l] = w * Rot(theta_out) [gamma_s D G / ((N.L)(N.V)) R_f + gamma_d R_d] Rot(theta_in)
    w       = sigma_l (L.N) * visible,   sigma_l = A_pix cos(theta_e)**(1 + falloff) / r**2
              * cos(theta_h)**e_h cos(theta_v)**e_v

(``monitor.view_exponents`` = (e_h, e_v): an LCD's view-angle profile, theta_h / theta_v the
emission angles in the screen's horizontal / vertical planes; A_pix = ``monitor.pixel_area``;
``visible`` false when the ray crosses any rectangle of the occluder, parts included). With
``monitor.samples`` = S > 1 a pixel's block is the sum over S x S midpoint-rule points of the
pixel, each with A_pix / S^2.

with R_f in the s-first frame (``forward.mueller``), theta_in the signed angle about
k_in = -L from the monitor frame (x along the monitor rows) to the s axis s = L x V, and
theta_out the angle about k_out = V from s to the camera frame (x along the image rows).
The diffuse depolariser sits inside the same rotation chain; it commutes with rotations, so
this equals ``R_d Rot(theta_in + theta_out)``. ``frames="thesis"`` is the thesis's shortcut
``Rot(-theta_p) R_f^(3.8) Rot(theta_p)`` with the printed (p-first, no 1/2) R_f, theta_p the
angle from the monitor frame to the p axis (theta_in + 90 deg, as eq 3.8's frame is p-first)
and an unrotated R_d; it equals ``2 Rot(-theta_in) R_f Rot(theta_in)`` (a single angle and a
doubled specular term). :func:`build_ltm` builds either, so their difference can be measured.

Radiometry (``scene.convention``, :func:`radiometric_factors`): the terms above are the
thesis's ("thesis"); "physical" divides the specular term by 4 (the normalised microfacet BRDF
``D G F / (4 (N.L)(N.V))``) and the diffuse by pi (Lambertian). The wall (``scene.wall.model``):
"thesis" as above, or "pplastic" (Smith G for Cook-Torrance's, and instead of R_d the lobe
``gamma_d eps_d col_out(V) row_in(L)`` of two Fresnel transmissions around a depolariser,
each in its plane-of-incidence frame; ``forward._kernel``). The monitor frame
(``monitor.polarisation_frame``): "projected" (rows projected perpendicular to k_in, above)
or "sheet" (the frame a tilted sheet polariser gives each ray).

Models (unknowns per pixel ``n_in``, measured components per patch ``n_out``):

=============  ====  =====  =================================================================
model          n_in  n_out  meaning
=============  ====  =====  =================================================================
full           4     4      every Stokes component (needs a full polarimeter to observe s3)
linear         3     3      s0, s1, s2: what a rotating linear polariser measures (s3 dropped
                            exactly: it never mixes into s0..s2 under these Mueller blocks)
intensity      1     1      the (0, 0) entries: thesis eq 3.1, a camera without a polariser
known-angle    1     3/4    monitor's polarisation angle and degree known: x_l = I_l * k
=============  ====  =====  =================================================================

Layout: unknowns are ordered pixel by pixel (s0 first), measurements patch by patch, so A is
a block matrix of ``n_out x n_in`` blocks, A[v*n_out + i, l*n_in + j] = M[v, l][i, j].
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from ._kernel import (FRAME_CODES, MODEL_CODES, N_PARAMS, WALL_CODES, apply_blocks, fill_blocks,
                      occluder_array)
from .memory import format_bytes, require_memory
from .radiometry import radiometric_factors
from .scene import Scene

from .models import FORMATS, FRAMES, MEASURED_COMPONENTS, MODELS



def check_frames(wall_model: str, frames: str) -> None:
    """The thesis frame shortcut is eq 3.8's, for the thesis wall only."""
    if frames == "thesis" and wall_model != "thesis":
        raise ValueError(f"frames='thesis' is the thesis wall's printed shortcut (eq 3.8); "
                         f"wall.model = {wall_model!r} needs frames='exact'")


def model_shape(scene: Scene, model: str) -> tuple[int, int]:
    """(n_in, n_out): unknowns per pixel and measured Stokes components per patch."""
    if model not in MODELS:
        raise ValueError(f"model: must be one of {MODELS}, got {model!r}")
    if model == "known-angle":
        return 1, MEASURED_COMPONENTS[scene.camera.polariser]
    return {"full": (4, 4), "linear": (3, 3), "intensity": (1, 1)}[model]


@dataclass
class LTMLayout:
    """What an LTM means, stored or compressed: its model, n_in Stokes components per pixel
    and n_out per patch (rows n_patches * n_out, columns n_pixels * n_in), its frames, and
    ``offset``, the ambient term C of eq 3.11 in the same row layout (zeros when the scene has
    no ambient light, or when its level is unknown, ``ambient.fit`` "constant" or "plane":
    the inversion then fits it)."""

    model: str
    n_in: int
    n_out: int
    n_patches: int
    n_pixels: int
    frames: str
    offset: np.ndarray


@dataclass
class LTM(LTMLayout):
    """A built light-transport matrix: ``matrix`` (n_patches * n_out, n_pixels * n_in), the
    layout's fields (:class:`LTMLayout`), its build time and its scene's LTM hash."""

    matrix: np.ndarray | sp.bsr_matrix
    build_seconds: float
    scene_hash: str  #: Scene.ltm_hash() of the scene it was built for
    info: dict = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int]:
        return self.matrix.shape

    def dense(self) -> np.ndarray:
        return self.matrix.toarray() if sp.issparse(self.matrix) else np.asarray(self.matrix)


class _Geometry:
    """Per-scene constants shared by every chunk, packed for the compiled kernel."""

    def __init__(self, scene: Scene):
        mo, ca, wall = scene.monitor, scene.camera, scene.wall
        self.P = ca.patch_centers()
        self.Q = mo.sample_points()
        u_m, _, n_m = mo.axes
        V = np.asarray(ca.position, float) - self.P
        self.V = V / np.linalg.norm(V, axis=1, keepdims=True)
        x_cam = ca.axes[0]
        self.vectors = (np.ascontiguousarray(x_cam), np.ascontiguousarray(u_m), np.ascontiguousarray(n_m))
        self.xc_cross_V = np.cross(x_cam, self.V)
        spec_scale, diffuse_scale = radiometric_factors(scene.convention)
        a = np.deg2rad(mo.polarisation_angle_deg)
        right, up, _ = mo.axes
        absorbing = -np.sin(a) * right + np.cos(a) * up  #: a sheet polariser's absorbing axis
        self.params = np.zeros(N_PARAMS)
        self.params[:7] = [mo.pixel_area / mo.samples ** 2, mo.falloff, wall.m, wall.n,
                           wall.gamma_s * spec_scale, wall.gamma_d * wall.eps_d * diffuse_scale,
                           wall.gamma_d * wall.eps_d * wall.delta_d * diffuse_scale]
        self.params[7] = WALL_CODES[wall.model]
        self.params[8] = FRAME_CODES[mo.polarisation_frame]
        self.params[9:12] = absorbing
        self.params[12:14] = np.cos(a), np.sin(a)
        self.params[14:16] = mo.view_exponents
        self.wall_model = wall.model
        self.occ = occluder_array(scene.occluder)
        self.kvec = mo.stokes_direction

    def fill(self, out4: np.ndarray, v0: int, v1: int, model: str, frames: str) -> None:
        """Write the blocks of patches v0..v1 into ``out4`` (v1 - v0, n_out, L, n_in)."""
        check_frames(self.wall_model, frames)
        x_cam, u_m, n_m = self.vectors
        fill_blocks(self.P[v0:v1], self.V[v0:v1], self.xc_cross_V[v0:v1], x_cam, self.Q, u_m, n_m,
                    self.params, self.occ, frames == "thesis", MODEL_CODES[model], self.kvec, out4)

    def apply_known_angle(self, x: np.ndarray, n_out: int, frames: str) -> np.ndarray:
        """(n_patches, n_out): the known-angle LTM (the monitor's own polarisation) times the
        pixel intensities ``x`` (L,), every pair computed and summed in registers (no block
        is written: memory O(n_patches), time one kernel evaluation per pair with x != 0)."""
        check_frames(self.wall_model, frames)
        x_cam, u_m, n_m = self.vectors
        out = np.zeros((self.P.shape[0], n_out))
        apply_blocks(self.P, self.V, self.xc_cross_V, x_cam, self.Q, u_m, n_m, self.params,
                     self.occ, frames == "thesis", self.kvec, np.ascontiguousarray(x, float), out)
        return out


def estimate_memory(scene: Scene, model: str = "full", dtype=np.float64, fmt: str = "dense",
                    chunk_bytes: int = 32 * 2**20) -> dict:
    """Bytes of the output and of the build's scratch, and the chunk size used.

    The dense build writes straight into the output (no scratch). The BSR build fills one
    dense chunk of blocks at a time, limited by ``chunk_bytes`` and by half the stored size
    of a fully dense result, then keeps its nonzero blocks.
    """
    n_in, n_out = model_shape(scene, model)
    V, L = scene.camera.n_patches, scene.monitor.n_pixels
    itemsize = np.dtype(dtype).itemsize
    out_bytes = V * n_out * L * n_in * itemsize
    if fmt == "dense":
        return {"output_bytes": out_bytes, "scratch_bytes": 0, "patches_per_chunk": V, "n_chunks": 1}
    per_patch = L * n_out * n_in * itemsize + L * 9
    budget = min(chunk_bytes, max(out_bytes // 2, per_patch))
    step = int(max(1, min(V, budget // per_patch)))
    return {"output_bytes": out_bytes, "scratch_bytes": step * per_patch,
            "patches_per_chunk": step, "n_chunks": -(-V // step)}


def build_ltm(scene: Scene, model: str = "linear", *, dtype=np.float64, fmt: str = "dense",
              frames: str = "exact", chunk_bytes: int = 32 * 2**20, zero_tol: float = 0.0,
              out: np.ndarray | None = None) -> LTM:
    """Build the LTM of ``scene`` for ``model``, vectorised over chunks of wall patches.

    ``fmt="dense"`` fills a (V*n_out, L*n_in) array (``out`` may be preallocated);
    ``fmt="bsr"`` returns a scipy BSR matrix of n_out x n_in blocks that keeps the structural
    zeros inside blocks and drops blocks whose entries are all <= ``zero_tol`` in magnitude
    (invisible or occluded pairs). dtype float64 or float32 (computed in float64, stored as dtype).
    The memory it needs (:func:`estimate_memory`, a fully dense result for BSR) is checked
    against the machine's available memory first: a grid that does not fit raises
    :class:`forward.memory.InsufficientMemoryError` with the estimate, before allocating.
    """
    if fmt not in FORMATS:
        raise ValueError(f"fmt: must be one of {FORMATS}, got {fmt!r}")
    if frames not in FRAMES:
        raise ValueError(f"frames: must be one of {FRAMES}, got {frames!r}")
    dtype = np.dtype(dtype)
    if dtype not in (np.float64, np.float32):
        raise ValueError(f"dtype: must be float64 or float32, got {dtype}")
    if isinstance(zero_tol, bool) or not isinstance(zero_tol, (int, float, np.integer, np.floating)) \
            or not np.isfinite(zero_tol) or zero_tol < 0:
        raise ValueError(f"zero_tol: must be a finite number >= 0, got {zero_tol!r}")
    if isinstance(chunk_bytes, bool) or not isinstance(chunk_bytes, (int, np.integer)) \
            or chunk_bytes < 1:
        raise ValueError(f"chunk_bytes: must be a positive integer, got {chunk_bytes!r}")
    check_frames(scene.wall.model, frames)
    t0 = time.perf_counter()
    n_in, n_out = model_shape(scene, model)
    V, L = scene.camera.n_patches, scene.monitor.n_pixels
    mem = estimate_memory(scene, model, dtype, fmt, chunk_bytes)
    need = (mem["output_bytes"] if out is None or fmt != "dense" else 0) + mem["scratch_bytes"]
    require_memory(need, f"the {model} LTM ({V * n_out} x {L * n_in} {dtype.name}, "
                         f"{format_bytes(mem['output_bytes'])} dense)",
                   f"scene {scene.name!r} (monitor.rows x monitor.cols, camera.patches)")
    g = _Geometry(scene)
    shape = (V * n_out, L * n_in)
    if fmt == "dense":
        if out is None:
            out = np.empty(shape, dtype=dtype)
        elif out.shape != shape or out.dtype != dtype:
            raise ValueError(f"out: expected shape {shape} and dtype {dtype}, got {out.shape} {out.dtype}")
        g.fill(out.reshape(V, n_out, L, n_in), 0, V, model, frames)
        matrix = out
    else:
        data, indices, counts = [], [], []
        step = mem["patches_per_chunk"]
        blocks = np.empty((step, n_out, L, n_in), dtype=dtype)
        for v0 in range(0, V, step):
            v1 = min(V, v0 + step)
            chunk = blocks[: v1 - v0]
            g.fill(chunk, v0, v1, model, frames)
            keep = np.abs(chunk).max(axis=(1, 3)) > zero_tol
            data.append(chunk.transpose(0, 2, 1, 3)[keep])
            indices.append(np.nonzero(keep)[1])
            counts.append(keep.sum(axis=1))
        indptr = np.concatenate([[0], np.cumsum(np.concatenate(counts))])
        matrix = sp.bsr_matrix((np.concatenate(data), np.concatenate(indices), indptr),
                               shape=shape, blocksize=(n_out, n_in))
    mem["measured_components"] = MEASURED_COMPONENTS[scene.camera.polariser]
    return LTM(matrix=matrix, model=model, n_in=n_in, n_out=n_out, n_patches=V, n_pixels=L,
               frames=frames, offset=ambient_offset(scene, V * n_out, n_out),
               build_seconds=time.perf_counter() - t0, scene_hash=scene.ltm_hash(), info=mem)


def ambient_offset(scene: Scene, m: int, n_out: int) -> np.ndarray:
    """The ambient term C of eq 3.11 (m,), in the LTM's row layout (n_out rows per patch, the
    level on each patch's s0 row): zeros without ambient light or when its level is an unknown
    of the model (``ambient.fit`` "constant" or "plane")."""
    offset = np.zeros(m)
    if scene.ambient is not None and scene.ambient.intensity > 0 and scene.ambient.fit == "none":
        offset[0::n_out] = scene.ambient.intensity
    return offset


def true_unknowns(scene: Scene, image: np.ndarray, model: str) -> np.ndarray:
    """The unknown vector x of ``model`` for a monitor showing ``image``.

    ``image`` (rows, cols) in [0, 1] (black level included) scales I_max; every pixel emits
    the monitor's polarisation state. Returns shape (n_pixels * n_in,).
    """
    mo = scene.monitor
    image = np.asarray(image, dtype=float)
    if image.shape != (mo.rows, mo.cols):
        raise ValueError(f"image: expected shape {(mo.rows, mo.cols)}, got {image.shape}")
    if not np.all(np.isfinite(image)) or image.min() < 0:
        raise ValueError("image: must be finite and non-negative")
    intensity = mo.I_max * image.ravel()
    n_in, _ = model_shape(scene, model)
    if n_in == 1:
        return intensity
    return (intensity[:, None] * mo.stokes_direction[None, :n_in]).ravel()
