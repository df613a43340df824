"""Light-transport matrices (LTMs) of the polarised Cook-Torrance shader (thesis eqs 3.2, 3.11).

For wall patch v and monitor pixel l the per-pair Mueller block is::

    M[v, l] = w * Rot(theta_out) [gamma_s D G / ((N.L)(N.V)) R_f + gamma_d R_d] Rot(theta_in)
    w       = sigma_l (L.N) * visible,   sigma_l = A_pix cos(theta_e)**(1 + falloff) / r**2

with R_f in the s-first frame (``forward.mueller``), theta_in the signed angle about
k_in = -L from the monitor frame (x along the monitor rows) to the s axis s = L x V, and
theta_out the angle about k_out = V from s to the camera frame (x along the image rows).
The diffuse depolariser sits inside the same rotation chain; it commutes with rotations, so
this equals ``R_d Rot(theta_in + theta_out)``. ``frames="thesis"`` is the thesis's shortcut
``Rot(-theta_in) R_f^(3.8) Rot(theta_in)`` with the printed (p-first, no 1/2) R_f and an
unrotated R_d; :func:`build_ltm` builds either, so their difference can be measured.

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

from .mueller import beckmann_D, fresnel_abc, shadowing_G
from .scene import Scene

MODELS = ("full", "linear", "intensity", "known-angle")
FRAMES = ("exact", "thesis")
FORMATS = ("dense", "bsr")

#: float64 scratch arrays of shape (patches_in_chunk, pixels) alive at once while building.
_SCRATCH_ARRAYS = 48
_STRUCTURAL = [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (1, 2), (2, 0), (2, 1), (2, 2), (3, 3)]


def model_shape(scene: Scene, model: str) -> tuple[int, int]:
    """(n_in, n_out): unknowns per pixel and measured Stokes components per patch."""
    if model not in MODELS:
        raise ValueError(f"model: must be one of {MODELS}, got {model!r}")
    if model == "known-angle":
        return 1, {"linear": 3, "full": 4, "none": 1}[scene.camera.polariser]
    return {"full": (4, 4), "linear": (3, 3), "intensity": (1, 1)}[model]


@dataclass
class LTM:
    """A built light-transport matrix and what it means.

    ``matrix`` has shape (n_patches * n_out, n_pixels * n_in); ``offset`` is the ambient term C
    of eq 3.11 in the same row layout (zeros when the scene has no ambient light).
    """

    matrix: np.ndarray | sp.bsr_matrix
    model: str
    n_in: int
    n_out: int
    n_patches: int
    n_pixels: int
    frames: str
    offset: np.ndarray
    build_seconds: float
    scene_hash: str
    info: dict = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int]:
        return self.matrix.shape

    def dense(self) -> np.ndarray:
        return self.matrix.toarray() if sp.issparse(self.matrix) else np.asarray(self.matrix)


class _Geometry:
    """Per-scene constants shared by every chunk."""

    def __init__(self, scene: Scene):
        self.scene = scene
        mo, ca, wall = scene.monitor, scene.camera, scene.wall
        self.P = ca.patch_centers()
        self.Q = mo.pixel_centers()
        self.u_m, _, self.n_m = mo.axes
        cam = np.asarray(ca.position, float)
        V = cam - self.P
        self.V = V / np.linalg.norm(V, axis=1, keepdims=True)
        x_cam = ca.axes[0]
        self.xc_cross_V = np.cross(x_cam, self.V)
        self.x_cam = x_cam
        self.A_pix = mo.pixel_pitch ** 2
        self.wall = wall
        self.falloff = mo.falloff
        self.occluder = scene.occluder


def _block3(Co, So, Ci, Si, f00, f01, f11, f22):
    """Rot(out) [[f00, f01, 0], [f01, f11, 0], [0, 0, f22]] Rot(in), 3x3 part, as 9 arrays.

    C*, S* are cos 2 theta and sin 2 theta of the two rotations.
    """
    r1 = (f11 * Ci, f11 * Si)
    r2 = (-f22 * Si, f22 * Ci)
    return {
        (0, 0): f00, (0, 1): f01 * Ci, (0, 2): f01 * Si,
        (1, 0): Co * f01, (1, 1): Co * r1[0] + So * r2[0], (1, 2): Co * r1[1] + So * r2[1],
        (2, 0): -So * f01, (2, 1): -So * r1[0] + Co * r2[0], (2, 2): -So * r1[1] + Co * r2[1],
    }


def _double_angle(c, s):
    """cos 2 theta, sin 2 theta from an unnormalised (cos theta, sin theta) pair."""
    n2 = c * c + s * s
    n2 = np.where(n2 > 0, n2, 1.0)
    return (c * c - s * s) / n2, 2 * c * s / n2


def _occlusion(g: _Geometry, P, d):
    """1 where the segment patch -> pixel misses the occluder, else 0; shape d.shape[:-1]."""
    o = g.occluder
    if o is None:
        return 1.0
    on = np.asarray(o.normal, float)
    on = on / np.linalg.norm(on)
    ou = np.asarray(o.up, float)
    ou = ou - (ou @ on) * on
    ou = ou / np.linalg.norm(ou)
    orr = np.cross(ou, on)
    oc = np.asarray(o.center, float)
    denom = d @ on
    num = ((oc - P) @ on)[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(np.abs(denom) > 1e-15, num / denom, -1.0)
    rel = P[:, None, :] + t[..., None] * d - oc
    hit = (t > 0) & (t < 1) & (np.abs(rel @ ou) <= o.height / 2) & (np.abs(rel @ orr) <= o.width / 2)
    return (~hit).astype(float)


def mueller_entries(g: _Geometry, v0: int, v1: int, frames: str = "exact") -> dict:
    """Structural non-zero entries of the 4x4 blocks for patches v0..v1 and all pixels.

    Returns {(i, j): array (v1 - v0, n_pixels)}; the six other entries are structurally zero.
    """
    wall = g.wall
    P = g.P[v0:v1]
    V = g.V[v0:v1]
    d = g.Q[None, :, :] - P[:, None, :]
    r2 = np.einsum("vlk,vlk->vl", d, d)
    Ld = d / np.sqrt(r2)[..., None]
    NL = Ld[..., 2]
    NV = V[:, 2][:, None]
    H = Ld + V[:, None, :]
    H /= np.linalg.norm(H, axis=-1, keepdims=True)
    NH = H[..., 2]
    VH = np.einsum("vlk,vk->vl", H, V)
    cos_e = -(Ld @ g.n_m)
    vis = (NL > 0) & (cos_e > 0) & (NV > 0)
    cos_e = np.where(vis, cos_e, 0.0)
    w = g.A_pix * cos_e ** (1.0 + g.falloff) / r2 * np.where(vis, NL, 0.0)
    w = w * _occlusion(g, P, d)
    NLs = np.where(vis, NL, 1.0)
    D = beckmann_D(NH, wall.m)
    G = shadowing_G(NH, NV, NLs, VH)
    a, b, c = fresnel_abc(VH, wall.n)
    spec = wall.gamma_s * D * G / (NLs * NV)
    s = np.cross(Ld, V[:, None, :])
    degenerate = np.einsum("vlk,vlk->vl", s, s) < 1e-24
    if np.any(degenerate):
        s_fallback = g.u_m - (Ld @ g.u_m)[..., None] * Ld
        s = np.where(degenerate[..., None], s_fallback, s)
    Ci, Si = _double_angle(s @ g.u_m, np.einsum("vlk,vlk->vl", s, np.cross(g.u_m, Ld)))
    Co, So = _double_angle(np.einsum("vlk,k->vl", s, g.x_cam),
                           np.einsum("vlk,vk->vl", s, g.xc_cross_V[v0:v1]))
    ed = wall.gamma_d * wall.eps_d
    edd = ed * wall.delta_d
    if frames == "exact":
        f22 = spec * c + edd
        ent = _block3(Co, So, Ci, Si, spec * a + ed, spec * b, spec * a + edd, f22)
        ent[(3, 3)] = f22
    elif frames == "thesis":
        ent = _block3(Ci, -Si, Ci, Si, 2 * spec * a, -2 * spec * b, 2 * spec * a, 2 * spec * c)
        ent[(0, 0)] = ent[(0, 0)] + ed
        ent[(1, 1)] = ent[(1, 1)] + edd
        ent[(2, 2)] = ent[(2, 2)] + edd
        ent[(3, 3)] = 2 * spec * c + edd
    else:
        raise ValueError(f"frames: must be one of {FRAMES}, got {frames!r}")
    return {k: w * v for k, v in ent.items()}


def _model_entries(ent: dict, model: str, n_out: int, k: np.ndarray) -> dict:
    """Entries (i, j) of the model's n_out x n_in blocks from the 4x4 structural entries."""
    if model == "known-angle":
        out = {}
        for i in range(n_out):
            acc = 0.0
            for j in range(4):
                if (i, j) in ent and k[j] != 0:
                    acc = acc + ent[(i, j)] * k[j]
            out[(i, 0)] = acc if not np.isscalar(acc) else np.zeros_like(ent[(0, 0)])
        return out
    n = {"full": 4, "linear": 3, "intensity": 1}[model]
    return {ij: v for ij, v in ent.items() if ij[0] < n and ij[1] < n}


def estimate_memory(scene: Scene, model: str = "full", dtype=np.float64, fmt: str = "dense",
                    chunk_bytes: int = 32 * 2**20) -> dict:
    """Bytes of the output array and of the per-chunk scratch, and the chunk size used.

    The chunk is limited both by ``chunk_bytes`` and by half the output size, so peak memory
    stays below 1.5x the output (plus the scene's geometry, O(patches + pixels)).
    """
    n_in, n_out = model_shape(scene, model)
    V, L = scene.camera.n_patches, scene.monitor.n_pixels
    itemsize = np.dtype(dtype).itemsize
    out_bytes = V * n_out * L * n_in * itemsize
    per_patch = _SCRATCH_ARRAYS * L * 8 + (L * n_out * n_in * (8 + itemsize) if fmt == "bsr" else 0)
    budget = min(chunk_bytes, max(out_bytes // 2, per_patch))
    patches_per_chunk = int(max(1, min(V, budget // per_patch)))
    return {"output_bytes": out_bytes, "scratch_bytes": patches_per_chunk * per_patch,
            "patches_per_chunk": patches_per_chunk, "n_chunks": -(-V // patches_per_chunk)}


def build_ltm(scene: Scene, model: str = "linear", *, dtype=np.float64, fmt: str = "dense",
              frames: str = "exact", chunk_bytes: int = 32 * 2**20, zero_tol: float = 0.0,
              out: np.ndarray | None = None) -> LTM:
    """Build the LTM of ``scene`` for ``model``, vectorised over chunks of wall patches.

    ``fmt="dense"`` fills a (V*n_out, L*n_in) array (``out`` may be preallocated);
    ``fmt="bsr"`` returns a scipy BSR matrix of n_out x n_in blocks that keeps the structural
    zeros inside blocks and drops blocks whose entries are all <= ``zero_tol`` in magnitude
    (invisible or occluded pairs). dtype float64 or float32 (computed in float64, stored as dtype).
    """
    if fmt not in FORMATS:
        raise ValueError(f"fmt: must be one of {FORMATS}, got {fmt!r}")
    if frames not in FRAMES:
        raise ValueError(f"frames: must be one of {FRAMES}, got {frames!r}")
    dtype = np.dtype(dtype)
    if dtype not in (np.float64, np.float32):
        raise ValueError(f"dtype: must be float64 or float32, got {dtype}")
    t0 = time.perf_counter()
    n_in, n_out = model_shape(scene, model)
    V, L = scene.camera.n_patches, scene.monitor.n_pixels
    mem = estimate_memory(scene, model, dtype, fmt, chunk_bytes)
    g = _Geometry(scene)
    k = scene.monitor.stokes_direction
    shape = (V * n_out, L * n_in)
    if fmt == "dense":
        if out is None:
            out = np.empty(shape, dtype=dtype)
        elif out.shape != shape or out.dtype != dtype:
            raise ValueError(f"out: expected shape {shape} and dtype {dtype}, got {out.shape} {out.dtype}")
        view = out.reshape(V, n_out, L, n_in)
    data, indices, counts = [], [], []
    step = mem["patches_per_chunk"]
    for v0 in range(0, V, step):
        v1 = min(V, v0 + step)
        ent = _model_entries(mueller_entries(g, v0, v1, frames), model, n_out, k)
        if fmt == "dense":
            view[v0:v1] = 0
            for (i, j), val in ent.items():
                view[v0:v1, i, :, j] = val
        else:
            blocks = np.zeros((v1 - v0, L, n_out, n_in), dtype=dtype)
            for (i, j), val in ent.items():
                blocks[:, :, i, j] = val
            keep = np.abs(blocks).max(axis=(2, 3)) > zero_tol
            data.append(blocks[keep])
            indices.append(np.nonzero(keep)[1])
            counts.append(keep.sum(axis=1))
        del ent
    if fmt == "bsr":
        indptr = np.concatenate([[0], np.cumsum(np.concatenate(counts))])
        matrix = sp.bsr_matrix((np.concatenate(data), np.concatenate(indices), indptr),
                               shape=shape, blocksize=(n_out, n_in))
    else:
        matrix = out
    mem["measured_components"] = {"linear": 3, "full": 4, "none": 1}[scene.camera.polariser]
    offset = np.zeros(V * n_out)
    if scene.ambient is not None and scene.ambient.intensity > 0:
        offset[0::n_out] = scene.ambient.intensity
    return LTM(matrix=matrix, model=model, n_in=n_in, n_out=n_out, n_patches=V, n_pixels=L,
               frames=frames, offset=offset, build_seconds=time.perf_counter() - t0,
               scene_hash=scene.content_hash(), info=mem)


def reduction_matrix(scene: Scene, n_components: int = 3) -> sp.csr_matrix:
    """K (L*n_components x L) with x = K I for known polarisation: A_known = A_model @ K."""
    L = scene.monitor.n_pixels
    k = scene.monitor.stokes_direction[:n_components]
    rows = np.arange(L * n_components)
    cols = np.repeat(np.arange(L), n_components)
    return sp.csr_matrix((np.tile(k, L), (rows, cols)), shape=(L * n_components, L))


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
