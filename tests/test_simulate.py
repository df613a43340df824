"""Tests of forward.simulate: physics-consistent data on a finer grid, and the scene library."""

import numpy as np
import pytest

import forward
from forward.images import make_image
from forward.select import select_model
from forward.simulate import SimulatedData, fine_scene, model_mismatch, simulate_data

_FAMILIES = ("occluder", "glossy", "lcd", "unpolarised", "close", "glossy-close")
NEW_SCENES = _FAMILIES + tuple(f"{name}-tiny" for name in _FAMILIES)


def small_scene(**changes):
    """The tiny scene shrunk further (6 x 6 monitor, 8 x 8 patches) for fast exact checks."""
    base = forward.load_scene("tiny").with_changes(monitor={"rows": 6, "cols": 6},
                                                   camera={"patches": (8, 8)})
    return base.with_changes(**changes) if changes else base


def smiley(scene):
    mo = scene.monitor
    return make_image("smiley", mo.rows, mo.cols, black_level=mo.black_level)


def clean(scene, img, **kw):
    return simulate_data(scene, img, camera_noise=False, **kw)


def intensity(scene, img):
    return scene.monitor.I_max * np.asarray(img, float).ravel()


def test_subdivide_one_equals_known_angle_ltm_of_a_full_camera():
    scene = small_scene()
    img = smiley(scene)
    A4 = forward.build_ltm(scene.with_changes(camera={"polariser": "full"}), "known-angle").dense()
    y4 = A4 @ intensity(scene, img)
    np.testing.assert_allclose(clean(scene, img, n_out=4, subdivide=1).y_clean, y4,
                               rtol=1e-13, atol=1e-16 * np.abs(y4).max())
    y3 = clean(scene, img, subdivide=1).y_clean
    np.testing.assert_allclose(y3, y4.reshape(-1, 4)[:, :3].ravel(), rtol=1e-13,
                               atol=1e-16 * np.abs(y4).max())


def test_finer_grids_converge_to_a_fine_reference():
    scene = small_scene()
    img = smiley(scene)
    reference = clean(scene, img, subdivide=8).y_clean
    errors = [np.linalg.norm(clean(scene, img, subdivide=s).y_clean - reference) for s in (1, 2, 4)]
    assert errors[0] > 0
    assert errors[1] < 0.5 * errors[0] and errors[2] < 0.5 * errors[1]


def test_chunked_build_equals_dense_fine_ltm():
    scene = small_scene(occluder={"center": (-0.15, 0.0, 0.2), "normal": (0.6, 0.0, -0.8),
                                  "width": 0.08, "height": 0.08},
                        ambient={"intensity": 0.01})
    img = smiley(scene)
    s = 2
    fine = fine_scene(scene, s)
    A = forward.build_ltm(fine, "known-angle").dense()
    fine_img = np.kron(img, np.ones((s, s)))
    nx, ny = scene.camera.patches
    y_fine = (A @ intensity(fine, fine_img)).reshape(ny, s, nx, s, 3).mean(axis=(1, 3)).ravel()
    expected = y_fine + np.tile([0.01, 0.0, 0.0], nx * ny)
    for chunk_bytes in (1, 10**9):
        data = clean(scene, img, subdivide=s, chunk_bytes=chunk_bytes, method="blocks")
        np.testing.assert_allclose(data.y_clean, expected, rtol=1e-12, atol=1e-15)
    assert clean(scene, img, subdivide=s, chunk_bytes=1, method="blocks").info["n_chunks"] == ny
    # the fused kernel (the default: no block written, black sub-pixels skipped) agrees
    for split in (s, (1, 2), (2, 1)):
        fused = clean(scene, img, subdivide=split)
        blocks = clean(scene, img, subdivide=split, method="blocks")
        assert fused.info["method"] == "fused"
        np.testing.assert_allclose(fused.y_clean, blocks.y_clean, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(clean(scene, img, subdivide=s).y_clean, expected, rtol=1e-12,
                               atol=1e-15)
    with pytest.raises(ValueError, match="method"):
        clean(scene, img, method="dense")
    np.testing.assert_allclose(data.ambient, np.tile([0.01, 0.0, 0.0], nx * ny))


def test_intensity_camera_sees_the_s0_row_of_the_full_model():
    scene = small_scene()
    img = smiley(scene)
    y1 = clean(scene, img, n_out=1).y_clean
    y3 = clean(scene, img, n_out=3).y_clean
    np.testing.assert_allclose(y1, y3[0::3], rtol=1e-13)
    m00_only = forward.build_ltm(scene, "intensity").dense() @ intensity(scene, img)
    polarised = clean(scene, img, n_out=1, subdivide=1).y_clean
    assert np.linalg.norm(polarised - m00_only) > 1e-3 * np.linalg.norm(m00_only)
    unpolarised = scene.with_changes(monitor={"polarisation_degree": 0.0})
    np.testing.assert_allclose(clean(unpolarised, img, n_out=1, subdivide=1).y_clean,
                               forward.build_ltm(unpolarised, "intensity").dense()
                               @ intensity(unpolarised, img), rtol=1e-13)


def test_camera_noise_statistics_match_prediction():
    scene = forward.load_scene("tiny").with_changes(camera={"patches": (30, 30)})
    img = np.full((8, 8), 0.8)
    for n_out in (3, 1):
        data = simulate_data(scene, img, n_out=n_out, rng=np.random.default_rng(1))
        z = (data.y - data.y_clean) / data.std
        assert data.y.shape == (900 * n_out,) and np.all(data.std > 0)
        assert abs(z.mean()) < 0.15 and 0.85 < z.std() < 1.15
        assert data.info["noise_model"].startswith("camera")
    again = simulate_data(scene, img, rng=1)
    np.testing.assert_array_equal(again.y, simulate_data(scene, img, rng=1).y)


def test_gaussian_noise_has_the_requested_std():
    scene = forward.load_scene("tiny").with_changes(camera={"patches": (30, 30)})
    img = smiley(scene)
    data = simulate_data(scene, img, camera_noise=False, noise=1e-2, rng=3)
    sigma = 1e-2 * data.y_clean[0::3].max()
    np.testing.assert_allclose(data.std, sigma)
    assert abs(np.std(data.y - data.y_clean) / sigma - 1) < 0.1
    noiseless = clean(scene, img)
    np.testing.assert_array_equal(noiseless.y, noiseless.y_clean)
    assert np.all(noiseless.std == 0) and noiseless.info["noise_model"] == "none"


def test_info_and_model_mismatch():
    scene = small_scene()
    img = smiley(scene)
    data = simulate_data(scene, img, camera_noise=False, noise=1e-3, rng=0)
    assert isinstance(data, SimulatedData)
    assert data.info["subdivide"] == 2 and data.info["fine_pixels"] == [12, 12]
    assert data.info["build_seconds"] >= 0 and "Mueller" in data.info["simulated"]
    x = forward.true_unknowns(scene, img, "linear")
    linear = model_mismatch(data, forward.build_ltm(scene, "linear").dense() @ x)
    assert 0 < linear["relative"] < 0.02 and len(linear["per_component"]) == 3
    one = simulate_data(scene, img, n_out=1, camera_noise=False, noise=1e-3, rng=0)
    m00 = model_mismatch(one, forward.build_ltm(scene, "intensity").dense() @ intensity(scene, img))
    assert m00["relative"] > linear["relative"] and m00["to_noise"] > 1
    with pytest.raises(ValueError, match="y_model"):
        model_mismatch(data, np.zeros(5))


@pytest.mark.parametrize("kwargs, match", [
    (dict(image=np.full((6, 6), np.nan)), "image"),
    (dict(image=np.zeros((5, 6))), "image"),
    (dict(image=np.full((6, 6), 1.5)), "image"),
    (dict(subdivide=0), "subdivide"),
    (dict(subdivide=1.5), "subdivide"),
    (dict(n_out=2), "n_out"),
    (dict(n_out=4), "n_out"),
    (dict(noise=-1.0, camera_noise=False), "noise"),
    (dict(noise=1e-3), "camera_noise"),
    (dict(rng=None), "rng"),
    (dict(frames="sloppy", camera_noise=False), "frames"),
    (dict(chunk_bytes=0, camera_noise=False), "chunk_bytes"),
])
def test_bad_input_names_the_argument(kwargs, match):
    scene = small_scene()
    kw = {"image": smiley(scene), "rng": 0, **kwargs}
    with pytest.raises(ValueError, match=match):
        simulate_data(scene, kw.pop("image"), **kw)


def test_n_out_three_needs_a_polariser():
    scene = small_scene(camera={"polariser": "none"})
    with pytest.raises(ValueError, match="n_out"):
        simulate_data(scene, smiley(scene), n_out=3, camera_noise=False)
    assert simulate_data(scene, smiley(scene), camera_noise=False).n_out == 1


@pytest.mark.parametrize("name", NEW_SCENES)
def test_new_scene_loads_with_description_and_gives_finite_data(name):
    scene = forward.load_scene(name)
    assert scene.name == name and len(scene.description) > 80
    if "tiny" not in name:
        tiny = forward.load_scene(f"{name}-tiny")
        assert tiny.monitor.n_pixels <= 64 and tiny.camera.n_patches <= 144
        return
    img = smiley(scene)
    data = simulate_data(scene, img, rng=0)
    model = select_model(scene).model
    ltm = forward.build_ltm(scene, model)
    assert np.all(np.isfinite(data.y)) and data.y_clean[0::data.n_out].max() > 0
    assert data.y.shape == (ltm.n_patches * data.n_out,)
    assert np.all(np.isfinite(ltm.dense())) and np.abs(ltm.dense()).max() > 0
