"""The vectorised LTM builder against the scalar reference, and its bookkeeping."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from forward import build_ltm, estimate_memory, load_scene
from forward.ltm import MODELS

import scalar_reference as ref

FRAMES = ("exact", "thesis")


def reduction_matrix(scene, n_components: int = 3) -> sp.csr_matrix:
    """K (L*n_components x L) with x = K I for known polarisation: A_known = A_model @ K (the
    test's independent reference for the known-angle LTM)."""
    L = scene.monitor.n_pixels
    k = scene.monitor.stokes_direction[:n_components]
    rows = np.arange(L * n_components)
    cols = np.repeat(np.arange(L), n_components)
    return sp.csr_matrix((np.tile(k, L), (rows, cols)), shape=(L * n_components, L))


def _random_scene(seed: int, occluder: bool = False, ambient: float = 0.0, polariser="linear"):
    rng = np.random.default_rng(seed)
    u = lambda lo, hi: float(rng.uniform(lo, hi))
    roll = u(-1.0, 1.0)
    s = load_scene("tiny").with_changes(
        monitor={"center": (u(-0.4, -0.2), u(-0.1, 0.1), u(0.3, 0.5)),
                 "normal": (u(0.4, 0.8), u(-0.2, 0.2), -0.8),
                 "up": (np.sin(roll), np.cos(roll), 0.0),
                 "rows": 3, "cols": 4, "pixel_pitch": 0.05, "falloff": u(0.5, 2.0),
                 "polarisation_angle_deg": u(-90, 90), "polarisation_degree": u(0.2, 0.9)},
        camera={"position": (u(0.3, 0.6), u(-0.2, 0.2), u(0.6, 1.0)),
                "look_at": (u(-0.05, 0.05), u(-0.05, 0.05), 0.0),
                "up": (u(-0.3, 0.3), 1.0, u(-0.3, 0.3)),
                "roi_center": (u(-0.05, 0.05), u(-0.05, 0.05)), "roi_size": (0.5, 0.45),
                "patches": (4, 5), "polariser": polariser},
        wall={"m": u(0.15, 0.5), "n": u(1.3, 1.8), "gamma_s": u(0.2, 0.6),
              "eps_d": u(0.5, 0.9), "delta_d": u(0.05, 0.3)})
    if occluder:
        # halfway between the monitor and the ROI, facing along the monitor -> wall line
        mc = np.asarray(s.monitor.center)
        wc = np.array([*s.camera.roi_center, 0.0])
        s = s.with_changes(occluder={"center": tuple(0.5 * (mc + wc)), "normal": tuple(mc - wc),
                                     "up": (0.0, 1.0, 0.0), "width": 0.1, "height": 0.12})
    if ambient:
        s = s.with_changes(ambient={"intensity": ambient})
    return s


def _blocks(A, scene, n_out, n_in):
    V, L = scene.camera.n_patches, scene.monitor.n_pixels
    return A.reshape(V, n_out, L, n_in).transpose(0, 2, 1, 3)


@pytest.fixture(scope="module")
def scenes():
    out = {}
    for seed in (1, 2):
        out[("plain", seed)] = _random_scene(seed)
    out[("occluder", 3)] = _random_scene(3, occluder=True)
    out[("ambient", 4)] = _random_scene(4, ambient=0.05, polariser="full")
    return out


@pytest.fixture(scope="module")
def ref_blocks(scenes):
    return {(key, fr): ref.reference_blocks(s, fr) for key, s in scenes.items() for fr in FRAMES}


# --- builder == scalar reference ---------------------------------------------------------------

@pytest.mark.parametrize("frames", FRAMES)
@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("key", [("plain", 1), ("plain", 2), ("occluder", 3), ("ambient", 4)])
def test_matches_reference(scenes, ref_blocks, key, model, frames):
    scene = scenes[key]
    lt = build_ltm(scene, model, frames=frames)
    A = lt.dense()
    R = ref.reference_ltm(scene, model, frames, blocks=ref_blocks[(key, frames)])
    assert A.shape == R.shape == (scene.camera.n_patches * lt.n_out, scene.monitor.n_pixels * lt.n_in)
    # pair by pair, relative to each block's own size
    Ab, Rb = _blocks(A, scene, lt.n_out, lt.n_in), _blocks(R, scene, lt.n_out, lt.n_in)
    bscale = np.abs(Rb).max(axis=(2, 3), keepdims=True)
    assert np.all(np.abs(Ab - Rb) <= 1e-10 * bscale + 1e-300)
    assert np.count_nonzero(R) > 0


def test_occluder_blocks_some_pairs(scenes, ref_blocks):
    scene = scenes[("occluder", 3)]
    B = _blocks(build_ltm(scene, "full").dense(), scene, 4, 4)
    zero = ~np.any(B != 0, axis=(2, 3))
    Rzero = ~np.any(ref_blocks[(("occluder", 3), "exact")] != 0, axis=(2, 3))
    np.testing.assert_array_equal(zero, Rzero)
    free = scene.with_changes(occluder=None)
    zero_free = ~np.any(_blocks(build_ltm(free, "full").dense(), free, 4, 4) != 0, axis=(2, 3))
    assert 0 < zero.sum() < zero.size
    assert zero.sum() > zero_free.sum()
    assert np.all(zero[zero_free])  # occluding only adds zero blocks


def test_ambient_offset(scenes):
    scene = scenes[("ambient", 4)]
    V = scene.camera.n_patches
    for model in MODELS:
        lt = build_ltm(scene, model)
        assert lt.offset.shape == (V * lt.n_out,)
        expect = np.zeros((V, lt.n_out))
        expect[:, 0] = 0.05  # R_a = diag(1, 0, 0, 0): ambient adds to s0 only
        np.testing.assert_array_equal(lt.offset.reshape(V, lt.n_out), expect)
    lt = build_ltm(scenes[("plain", 1)], "linear")
    np.testing.assert_array_equal(lt.offset, 0.0)


# --- relations between the models -------------------------------------------------------------

@pytest.mark.parametrize("frames", FRAMES)
@pytest.mark.parametrize("polariser", ["linear", "full"])
def test_models_are_sub_blocks_of_full(frames, polariser):
    scene = _random_scene(5, polariser=polariser)
    V, L = scene.camera.n_patches, scene.monitor.n_pixels
    full = build_ltm(scene, "full", frames=frames).dense()
    F = full.reshape(V, 4, L, 4)
    lin = build_ltm(scene, "linear", frames=frames).dense()
    inten = build_ltm(scene, "intensity", frames=frames).dense()
    np.testing.assert_array_equal(inten, F[:, 0, :, 0])
    np.testing.assert_array_equal(lin.reshape(V, 3, L, 3), F[:, :3, :, :3])
    known = build_ltm(scene, "known-angle", frames=frames).dense()
    full_k = (sp.csr_matrix(full) @ reduction_matrix(scene, 4)).toarray().reshape(V, 4, L)
    if polariser == "linear":
        np.testing.assert_allclose(known, lin @ reduction_matrix(scene, 3), rtol=1e-12, atol=0)
        np.testing.assert_allclose(known, full_k[:, :3].reshape(V * 3, L), rtol=1e-12, atol=0)
    else:
        assert known.shape == (V * 4, L)
        np.testing.assert_allclose(known, full_k.reshape(V * 4, L), rtol=1e-12, atol=0)


def test_known_angle_without_polariser_is_intensity_times_k():
    scene = _random_scene(6, polariser="none")
    known = build_ltm(scene, "known-angle").dense()
    lin = build_ltm(scene, "linear").dense()
    V = scene.camera.n_patches
    np.testing.assert_allclose(known, (lin @ reduction_matrix(scene, 3))[0::3], rtol=1e-12)
    assert known.shape == (V, scene.monitor.n_pixels)


@pytest.mark.parametrize("frames", FRAMES)
def test_s3_decoupled(frames):
    scene = _random_scene(7)
    B = _blocks(build_ltm(scene, "full", frames=frames).dense(), scene, 4, 4)
    assert np.all(B[..., :3, 3] == 0) and np.all(B[..., 3, :3] == 0)
    assert np.abs(B[..., 3, 3]).max() > 0


# --- formats, dtypes, chunking, out= -----------------------------------------------------------

@pytest.mark.parametrize("model", MODELS)
def test_dense_equals_bsr(model):
    scene = _random_scene(3, occluder=True)
    d = build_ltm(scene, model, fmt="dense").dense()
    b = build_ltm(scene, model, fmt="bsr")
    assert sp.issparse(b.matrix) and b.matrix.format == "bsr"
    assert b.matrix.blocksize == (b.n_out, b.n_in)
    np.testing.assert_array_equal(b.matrix.toarray(), d)
    # occluded / invisible blocks are dropped from storage
    n_blocks = b.n_patches * b.n_pixels
    assert b.matrix.data.shape[0] < n_blocks


@pytest.mark.parametrize("model", MODELS)
def test_float32(model):
    scene = _random_scene(1)
    a64 = build_ltm(scene, model).dense()
    lt32 = build_ltm(scene, model, dtype=np.float32)
    a32 = lt32.dense()
    assert a32.dtype == np.float32
    np.testing.assert_allclose(a32, a64, rtol=2e-7, atol=2e-7 * np.abs(a64).max() * 1e-3)
    b32 = build_ltm(scene, model, dtype=np.float32, fmt="bsr").matrix
    assert b32.dtype == np.float32
    np.testing.assert_array_equal(b32.toarray(), a32)


@pytest.mark.parametrize("model", ["full", "known-angle"])
@pytest.mark.parametrize("fmt", ["dense", "bsr"])
def test_chunking_does_not_change_result(fmt, model):
    scene = _random_scene(3, occluder=True)
    V = scene.camera.n_patches
    default = build_ltm(scene, model, fmt=fmt)
    small = build_ltm(scene, model, fmt=fmt, chunk_bytes=1)
    np.testing.assert_array_equal(small.dense(), default.dense())
    if fmt == "bsr":  # the dense build writes straight into the output, unchunked
        assert small.info["patches_per_chunk"] == 1 and small.info["n_chunks"] == V
        per_patch = small.info["scratch_bytes"]
        mid = build_ltm(scene, model, fmt=fmt, chunk_bytes=3 * per_patch)
        assert mid.info["patches_per_chunk"] == 3 and mid.info["n_chunks"] == -(-V // 3)
        np.testing.assert_array_equal(mid.dense(), default.dense())
        for lt in (small, mid, default):
            np.testing.assert_array_equal(lt.matrix.indptr, default.matrix.indptr)
            np.testing.assert_array_equal(lt.matrix.indices, default.matrix.indices)


def test_out_preallocated():
    scene = _random_scene(1)
    ref_A = build_ltm(scene, "linear").dense()
    out = np.full(ref_A.shape, np.nan)
    lt = build_ltm(scene, "linear", out=out)
    assert lt.matrix is out
    np.testing.assert_array_equal(out, ref_A)
    out32 = np.full(ref_A.shape, np.nan, dtype=np.float32)
    build_ltm(scene, "linear", out=out32, dtype=np.float32)
    np.testing.assert_array_equal(out32, ref_A.astype(np.float32))
    with pytest.raises(ValueError):
        build_ltm(scene, "linear", out=np.empty((ref_A.shape[0] + 1, ref_A.shape[1])))
    with pytest.raises(ValueError):
        build_ltm(scene, "linear", out=np.empty(ref_A.shape[::-1]))
    with pytest.raises(ValueError):
        build_ltm(scene, "linear", out=np.empty(ref_A.shape, dtype=np.float32))


def test_out_non_contiguous_is_filled_or_refused():
    """A right-shape, right-dtype but non-C-contiguous ``out`` (Fortran order, or a view into a
    bigger array) must either be filled correctly or be refused with ValueError; silently
    returning it unfilled is wrong."""
    scene = _random_scene(1)
    ref_A = build_ltm(scene, "linear").dense()
    for out in (np.asfortranarray(np.zeros(ref_A.shape)),
                np.zeros((ref_A.shape[0], ref_A.shape[1] + 3))[:, :ref_A.shape[1]]):
        try:
            lt = build_ltm(scene, "linear", out=out)
        except ValueError:
            continue
        np.testing.assert_array_equal(lt.dense(), ref_A)
        np.testing.assert_array_equal(out, ref_A)


def test_bad_arguments():
    scene = _random_scene(1)
    for kw in ({"fmt": "csr"}, {"frames": "fast"}, {"dtype": np.int32}):
        with pytest.raises(ValueError):
            build_ltm(scene, "linear", **kw)
    with pytest.raises(ValueError):
        build_ltm(scene, "polarised")


# --- exact vs thesis frames --------------------------------------------------------------------

def test_exact_and_thesis_frames_differ():
    scene = load_scene("tiny")
    ex = build_ltm(scene, "full", frames="exact").dense()
    th = build_ltm(scene, "full", frames="thesis").dense()
    rel = np.linalg.norm(th - ex) / np.linalg.norm(ex)
    assert rel > 1e-2
    # the polarised (non-intensity) part differs too, not only the specular brightness
    V, L = scene.camera.n_patches, scene.monitor.n_pixels
    Be, Bt = ex.reshape(V, 4, L, 4), th.reshape(V, 4, L, 4)
    pol = (slice(None), slice(1, 3), slice(None), slice(1, 3))
    assert np.linalg.norm(Bt[pol] - Be[pol]) > 1e-2 * np.linalg.norm(Be[pol])


def test_thesis_intensity_is_diffuse_plus_twice_specular():
    """The thesis's R_f (3.8) has no 1/2, so its specular intensity is twice the physical one
    ((Rs + Rp)/2 for unpolarised light); the diffuse (0, 0) part is the same.  So the (0, 0)
    entries do NOT agree between the frames unless gamma_s = 0."""
    scene = load_scene("tiny")
    ex = build_ltm(scene, "intensity", frames="exact").dense()
    th = build_ltm(scene, "intensity", frames="thesis").dense()
    diff_only = scene.with_changes(wall={"gamma_s": 0.0})
    d_ex = build_ltm(diff_only, "intensity", frames="exact").dense()
    d_th = build_ltm(diff_only, "intensity", frames="thesis").dense()
    np.testing.assert_allclose(d_th, d_ex, rtol=1e-13)
    d = d_ex * (scene.wall.gamma_d / diff_only.wall.gamma_d)  # diffuse part of the scene
    np.testing.assert_allclose(th - d, 2 * (ex - d), rtol=1e-9, atol=1e-14 * np.abs(ex).max())
    assert np.abs(th - ex).max() > 1e-3 * np.abs(ex).max()


# --- memory estimate ---------------------------------------------------------------------------

def test_estimate_memory_small_and_large():
    tiny = load_scene("tiny")
    for model in MODELS:
        for fmt in ("dense", "bsr"):
            m = estimate_memory(tiny, model, fmt=fmt)
            n_in, n_out = ref.n_in_out(tiny, model)
            assert m["output_bytes"] == tiny.camera.n_patches * n_out * tiny.monitor.n_pixels * n_in * 8
            assert m["scratch_bytes"] >= 0
            if fmt == "bsr":  # the BSR build fills a dense chunk of blocks
                assert m["scratch_bytes"] > 0
            assert 1 <= m["patches_per_chunk"] <= tiny.camera.n_patches
            assert m["n_chunks"] == -(-tiny.camera.n_patches // m["patches_per_chunk"])
    big = load_scene("thesis")
    for chunk_bytes in (32 * 2**20, 2**40):
        for fmt in ("dense", "bsr"):
            for dtype in (np.float64, np.float32):
                m = estimate_memory(big, "full", dtype=dtype, fmt=fmt, chunk_bytes=chunk_bytes)
                assert m["output_bytes"] == 1600 * 4 * 900 * 4 * np.dtype(dtype).itemsize
                assert m["scratch_bytes"] <= m["output_bytes"] / 2
                assert m["scratch_bytes"] <= chunk_bytes
    m = estimate_memory(big, "full", fmt="bsr", chunk_bytes=1)
    assert m["patches_per_chunk"] == 1 and m["n_chunks"] == 1600


# --- the exact chain against 3-D field vectors (no rotators, no angles) --------------------------

def _mueller_of_jones(J):
    A = np.array([[1, 0, 0, 1], [1, 0, 0, -1], [0, 1, 1, 0], [0, 1j, -1j, 0]])
    return (A @ np.kron(J, J.conj()) @ np.linalg.inv(A)).real


@pytest.mark.parametrize("seed", [1, 2, 8])
def test_exact_chain_is_vector_fresnel_reflection(seed):
    """Pure specular wall: every block is (w spec) times the Mueller matrix of the field map
    E_out = rs (E.s) s + rp (E.p_in) p_out, p = k x s (the convention that goes with
    rp = (n cos i - cos t)/(n cos i + cos t)), read in the monitor frame (x_src, k_in x x_src)
    and the camera frame (x_cam, V x x_cam), all as 3-vectors."""
    from forward.mueller import fresnel_coefficients
    scene = _random_scene(seed).with_changes(wall={"gamma_s": 1.0})
    B = _blocks(build_ltm(scene, "full").dense(), scene, 4, 4)
    P, Q = scene.camera.patch_centers(), scene.monitor.pixel_centers()
    cam = np.asarray(scene.camera.position)
    right_m, right_c = scene.monitor.axes[0], scene.camera.axes[0]
    unit = lambda x: x / np.linalg.norm(x)
    checked = 0
    for v in range(len(P)):
        for l in range(len(Q)):
            if B[v, l, 0, 0] == 0:
                continue
            L, V = unit(Q[l] - P[v]), unit(cam - P[v])
            H = unit(L + V)
            rs, rp = fresnel_coefficients(L @ H, scene.wall.n)
            s = unit(np.cross(L, V))
            k_in, k_out = -L, V
            R3 = rs * np.outer(s, s) + rp * np.outer(np.cross(k_out, s), np.cross(k_in, s))
            x_in = unit(right_m - (right_m @ k_in) * k_in)
            x_out = unit(right_c - (right_c @ k_out) * k_out)
            e_in = (x_in, np.cross(k_in, x_in))
            e_out = (x_out, np.cross(k_out, x_out))
            J = np.array([[e_out[i] @ R3 @ e_in[j] for j in range(2)] for i in range(2)])
            Mv = _mueller_of_jones(J)
            np.testing.assert_allclose(B[v, l] / B[v, l, 0, 0], Mv / Mv[0, 0], atol=1e-10)
            checked += 1
    assert checked > len(P) * len(Q) // 2
