"""Tests of forward.measure: Malus's law, eq 4.1 demodulation and the sensor noise model."""

import dataclasses

import numpy as np
import pytest

from forward.measure import (
    STANDARD_ANGLES,
    Measurement,
    NoiseModel,
    analysis_matrix,
    images_to_stokes,
    malus_matrix,
    simulate_measurement,
    stokes_noise_std,
    stokes_to_images,
)
from forward.scene import Camera, Noise, Scene


def random_stokes(rng, P, c=3, dop_max=1.0):
    """Physically valid Stokes vectors (P, c): s0 in (0.1, 1], degree of polarisation <= dop_max."""
    s0 = rng.uniform(0.1, 1.0, P)
    dop = rng.uniform(0, dop_max, P)
    phi = rng.uniform(0, np.pi, P)
    if c == 3:
        return np.stack([s0, s0 * dop * np.cos(2 * phi), s0 * dop * np.sin(2 * phi)], axis=1)
    chi = rng.uniform(-np.pi / 4, np.pi / 4, P)
    return np.stack([s0, s0 * dop * np.cos(2 * phi) * np.cos(2 * chi),
                     s0 * dop * np.sin(2 * phi) * np.cos(2 * chi), s0 * dop * np.sin(2 * chi)],
                    axis=1)


def small_scene(patches=(2, 3), angles=STANDARD_ANGLES, polariser="linear", **noise):
    return Scene(name="t", camera=Camera(patches=patches, polariser=polariser,
                                         polariser_angles_deg=tuple(angles)),
                 noise=Noise(**noise))


# ----------------------------------------------------------------------------- Malus's law

def test_malus_fully_polarised_along_x():
    I = stokes_to_images(np.array([[2.0, 2.0, 0.0]]))[:, 0]
    np.testing.assert_allclose(I, [2.0, 1.0, 0.0, 1.0], atol=1e-15)
    assert I[2] == 0.0  # exactly dark through the crossed polariser


def test_malus_polarised_at_45_and_unpolarised():
    np.testing.assert_allclose(stokes_to_images(np.array([[1.0, 0.0, 1.0]]))[:, 0],
                               [0.5, 1.0, 0.5, 0.0], atol=1e-15)
    np.testing.assert_allclose(stokes_to_images(np.array([[1.0, 0.0, 0.0]]))[:, 0], [0.5] * 4)


@pytest.mark.parametrize("phi", [0.0, 17.0, 60.0, 123.0])
def test_malus_cos_squared_law(phi):
    theta = np.arange(0, 180, 7.5)
    p = np.deg2rad(2 * phi)
    I = stokes_to_images(np.array([[3.0, 3.0 * np.cos(p), 3.0 * np.sin(p)]]), theta)[:, 0]
    np.testing.assert_allclose(I, 3.0 * np.cos(np.deg2rad(theta - phi)) ** 2, atol=1e-13)


def test_malus_matrix_shape_and_s3_column():
    M3 = malus_matrix((0, 30, 60, 90, 120))
    M4 = malus_matrix((0, 30, 60, 90, 120), n_components=4)
    assert M3.shape == (5, 3) and M4.shape == (5, 4)
    np.testing.assert_array_equal(M4[:, :3], M3)
    np.testing.assert_array_equal(M4[:, 3], 0.0)
    np.testing.assert_allclose(M3[1], [0.5, 0.25, 0.5 * np.sin(np.deg2rad(60))])
    # s3 never enters the images
    s = random_stokes(np.random.default_rng(0), 6, c=4)
    np.testing.assert_allclose(stokes_to_images(s), stokes_to_images(s[:, :3]))


# ----------------------------------------------------------------------------- demodulation

def test_eq41_formula_on_arbitrary_images():
    im = np.random.default_rng(1).uniform(0, 1, (4, 7))
    s = images_to_stokes(im)
    np.testing.assert_array_equal(s[:, 0], (im[0] + im[1] + im[2] + im[3]) / 2)
    np.testing.assert_array_equal(s[:, 1], im[0] - im[2])
    np.testing.assert_array_equal(s[:, 2], im[1] - im[3])


def test_round_trip_standard_angles_exact():
    s = random_stokes(np.random.default_rng(2), 50)
    np.testing.assert_allclose(images_to_stokes(stokes_to_images(s)), s, rtol=0, atol=1e-15)


def test_round_trip_permuted_standard_angles():
    s = random_stokes(np.random.default_rng(3), 20)
    ang = (90, 0, 135, 45)
    np.testing.assert_allclose(images_to_stokes(stokes_to_images(s, ang), ang), s, atol=1e-15)
    # angles equal mod 180 are the same polariser position
    ang2 = (180, 225, 270, -45)
    np.testing.assert_allclose(images_to_stokes(stokes_to_images(s, ang2), ang2), s, atol=1e-15)


@pytest.mark.parametrize("ang", [(0, 60, 120), (10, 50, 100, 170), (0, 30, 60, 90, 120, 150),
                                 (0, 0, 60, 120), (5, 185, 70, 130)])
def test_round_trip_nonstandard_angles(ang):
    s = random_stokes(np.random.default_rng(4), 30)
    np.testing.assert_allclose(images_to_stokes(stokes_to_images(s, ang), ang), s, atol=1e-13)


def test_round_trip_with_s3_and_leading_dims():
    s = random_stokes(np.random.default_rng(5), 2 * 3 * 8, c=4).reshape(2, 3, 8, 4)
    im = stokes_to_images(s)
    assert im.shape == (2, 3, 4, 8)
    np.testing.assert_allclose(images_to_stokes(im), s[..., :3], atol=1e-15)


def test_eq41_is_the_least_squares_solution():
    W = analysis_matrix(STANDARD_ANGLES)
    np.testing.assert_allclose(W, np.linalg.pinv(malus_matrix(STANDARD_ANGLES)), atol=1e-15)
    np.testing.assert_array_equal(W, [[.5, .5, .5, .5], [1, 0, -1, 0], [0, 1, 0, -1]])


def test_least_squares_on_inconsistent_overdetermined_images():
    ang = (0, 30, 60, 90, 120, 150)
    M = malus_matrix(ang)
    im = np.random.default_rng(6).uniform(0, 1, (6, 5))
    expect = np.linalg.lstsq(M, im, rcond=None)[0].T
    np.testing.assert_allclose(images_to_stokes(im, ang), expect, atol=1e-13)


@pytest.mark.parametrize("ang", [(0, 90), (0, 90, 180), (0, 45, 45.0 + 1e-12), (30,)])
def test_too_few_distinct_angles(ang):
    with pytest.raises(ValueError, match="at least 3 distinct"):
        images_to_stokes(np.ones((len(ang), 2)), ang)


def test_ill_conditioned_angles():
    with pytest.raises(ValueError, match="ill-conditioned"):
        images_to_stokes(np.ones((3, 2)), (0, 1e-5, 2e-5))


# ----------------------------------------------------------------------------- noise model

def repeat(clean, n):
    return np.broadcast_to(clean, (n,) + clean.shape)


def test_noise_unbiased_and_std_matches_sigma():
    nm = NoiseModel(full_well=20000, read_noise=5, bit_depth=14, exposure=0.8)
    clean = np.array([[1.0, 0.5, 0.1, 0.02, 0.003], [0.7, 0.3, 0.05, 0.01, 0.2]])
    N = 100_000
    m = nm.apply(repeat(clean, N), np.random.default_rng(7))
    assert m.gain == pytest.approx(0.8 * 20000 / 1.0)
    sigma = m.sigma[0]
    np.testing.assert_allclose(m.sigma, repeat(sigma, N))
    se = sigma / np.sqrt(N)
    assert np.all(np.abs(m.images.mean(0) - clean) < 5 * se)
    np.testing.assert_allclose(m.images.std(0) / sigma, 1.0, atol=0.02)
    # sigma is the model's formula, and read noise matters for the darkest pixel
    e = m.gain * clean
    q = 20000 / (2 ** 14 - 1)
    np.testing.assert_allclose(sigma, np.sqrt(e + 25 + q ** 2 / 12) / m.gain)
    assert m.images.std(0)[0, 4] > 1.1 * np.sqrt(e[0, 4]) / m.gain


def test_quantisation_noise_term():
    nm = NoiseModel(full_well=20000, read_noise=5, bit_depth=7, exposure=0.8)
    clean = np.array([[1.0], [0.5]])
    m = nm.apply(repeat(clean, 200_000), np.random.default_rng(8))
    emp = m.images.std(0)
    np.testing.assert_allclose(emp / m.sigma[0], 1.0, atol=0.01)
    no_q = np.sqrt(m.gain * clean + 25) / m.gain
    assert np.all(emp / no_q > 1.04)


def test_shot_noise_variance_scales_with_signal():
    nm = NoiseModel(full_well=50000, read_noise=0.0, bit_depth=20, exposure=0.9)
    levels = np.array([[0.05, 0.1, 0.2, 0.4, 0.8, 1.0]])
    m = nm.apply(repeat(levels, 50_000), np.random.default_rng(9))
    var_e = m.images.var(0)[0] * m.gain ** 2
    mean_e = levels[0] * m.gain
    np.testing.assert_allclose(var_e / mean_e, 1.0, atol=0.03)  # Poisson: variance = mean
    slope = np.polyfit(mean_e, var_e, 1)[0]
    assert slope == pytest.approx(1.0, abs=0.03)


def test_saturation_mask_and_clipping():
    nm = NoiseModel(full_well=1000, read_noise=2, bit_depth=12, exposure=1.5)
    clean = np.array([[1.0, 0.2, 0.3], [0.1, 0.25, 0.95], [0.2, 0.1, 0.1]])  # (k=3, P=3)
    m = nm.apply(clean, np.random.default_rng(10))
    full = 2 ** 12 - 1
    assert m.max_count == full
    assert m.gain == pytest.approx(1500.0)
    assert m.digital[0, 0] == full and m.digital[1, 2] == full
    np.testing.assert_allclose(m.images[0, 0], 1000 / m.gain)  # clipped at full scale
    np.testing.assert_array_equal(m.saturated, [True, False, True])
    assert m.saturated.shape == (3,)
    assert m.digital.max() == full


def test_saturation_with_shared_scale():
    nm = NoiseModel(full_well=1000, read_noise=0, bit_depth=12)
    clean = np.array([[0.1, 1.0]])
    m = nm.apply(clean, np.random.default_rng(11), scale=5000.0)
    assert m.gain == 5000.0
    np.testing.assert_array_equal(m.saturated, [False, True])
    assert m.digital[0, 1] == 2 ** 12 - 1
    huge = nm.apply(np.array([[1e30]]), np.random.default_rng(0), scale=1e10)
    assert huge.saturated.all()


def test_dark_pixels_clip_at_zero():
    nm = NoiseModel(full_well=20000, read_noise=50, bit_depth=14)
    m = nm.apply(np.array([[1.0, 0.0]]), np.random.default_rng(12))
    assert m.digital.min() >= 0 and m.images.min() >= 0


def test_quantisation_integer_counts():
    nm = NoiseModel(full_well=20000, read_noise=5, bit_depth=4, exposure=0.9)
    clean = np.linspace(0, 1, 200).reshape(4, 50)
    m = nm.apply(clean, np.random.default_rng(13))
    assert np.issubdtype(m.digital.dtype, np.integer)
    assert m.digital.min() >= 0 and m.digital.max() <= 15
    assert len(np.unique(m.digital)) <= 16
    q = 20000 / 15
    np.testing.assert_allclose(m.images, m.digital * q / m.gain)
    # nearest level: the error is at most half a step plus noise
    assert np.max(np.abs(m.images - clean)) * m.gain < 0.5 * q + 6 * np.sqrt(0.9 * 20000)


def test_reproducible_with_seed():
    nm = NoiseModel()
    clean = np.random.default_rng(14).uniform(0, 1, (4, 30))
    a = nm.apply(clean, np.random.default_rng(42))
    b = nm.apply(clean, np.random.default_rng(42))
    c = nm.apply(clean, np.random.default_rng(43))
    np.testing.assert_array_equal(a.digital, b.digital)
    np.testing.assert_array_equal(a.images, b.images)
    assert np.any(a.digital != c.digital)


def test_from_scene():
    nm = NoiseModel.from_scene(Noise(full_well=1234.0, read_noise=3.0, bit_depth=10, exposure=0.5))
    assert nm == NoiseModel(1234.0, 3.0, 10, 0.5)
    assert nm.max_count == 1023


# ----------------------------------------------------------------------------- Stokes noise

@pytest.mark.parametrize("ang", [STANDARD_ANGLES, (0, 60, 120), (10, 50, 100, 170)])
def test_stokes_noise_std_matches_monte_carlo(ang):
    s = random_stokes(np.random.default_rng(15), 6, dop_max=0.6)
    clean = stokes_to_images(s, ang)
    nm = NoiseModel(full_well=20000, read_noise=5, bit_depth=14, exposure=0.8)
    N = 50_000
    m = nm.apply(repeat(clean, N), np.random.default_rng(16))
    est = images_to_stokes(m.images, ang)
    pred = stokes_noise_std(m.sigma[0], ang)
    assert pred.shape == (6, 3)
    np.testing.assert_allclose(est.std(0) / pred, 1.0, atol=0.025)
    np.testing.assert_array_less(np.abs(est.mean(0) - s), 5 * pred / np.sqrt(N))


def test_stokes_noise_std_closed_form_eq41():
    sig = np.array([[1.0], [2.0], [3.0], [4.0]])
    np.testing.assert_allclose(stokes_noise_std(sig),
                               [[np.sqrt(1 + 4 + 9 + 16) / 2, np.sqrt(1 + 9), np.sqrt(4 + 16)]])


# ----------------------------------------------------------------------------- simulate_measurement

def test_simulate_measurement_polarised():
    scene = small_scene()
    P = scene.camera.n_patches
    s = random_stokes(np.random.default_rng(17), P, dop_max=0.6)
    y = s.reshape(-1)
    yn, m, std = simulate_measurement(y, scene, np.random.default_rng(18))
    assert yn.shape == y.shape == std.shape
    assert isinstance(m, Measurement) and m.digital.shape == (4, P)
    np.testing.assert_allclose(yn, images_to_stokes(m.images).reshape(-1))
    np.testing.assert_allclose(std, stokes_noise_std(m.sigma).reshape(-1))
    assert np.all(np.abs(yn - y) < 6 * std)
    assert m.gain == pytest.approx(0.8 * 20000 / stokes_to_images(s).max())
    yn2, _, _ = simulate_measurement(y, scene, np.random.default_rng(18))
    np.testing.assert_array_equal(yn, yn2)


def test_simulate_measurement_nonstandard_angles_layout():
    scene = small_scene(angles=(0, 60, 120))
    P = scene.camera.n_patches
    s = random_stokes(np.random.default_rng(19), P, dop_max=0.6)
    s[:, 1:] = 0.0  # unpolarised: the noisy s1, s2 scatter around 0, s0 around its value
    yn, m, std = simulate_measurement(s.reshape(-1), scene, np.random.default_rng(20))
    assert m.digital.shape == (3, P)
    yn = yn.reshape(P, 3)
    assert np.all(np.abs(yn[:, 0] - s[:, 0]) < 6 * std.reshape(P, 3)[:, 0])
    assert np.all(np.abs(yn[:, 1:]) < 6 * std.reshape(P, 3)[:, 1:])


def test_simulate_measurement_intensity_only():
    scene = small_scene()
    P = scene.camera.n_patches
    s0 = np.random.default_rng(21).uniform(0.1, 1, P)
    yn, m, std = simulate_measurement(s0, scene, np.random.default_rng(22), n_components=1)
    assert yn.shape == std.shape == (P,) and m.digital.shape == (1, P)
    assert m.gain == pytest.approx(0.8 * 20000 / s0.max())
    np.testing.assert_allclose(std, np.sqrt(m.gain * s0 + 25 + (20000 / 16383) ** 2 / 12) / m.gain)
    assert np.all(np.abs(yn - s0) < 6 * std)


def test_simulate_measurement_errors():
    scene = small_scene()
    P = scene.camera.n_patches
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="cannot measure s3"):
        simulate_measurement(np.ones(4 * P), scene, rng, n_components=4)
    with pytest.raises(ValueError, match=rf"expected shape \({3 * P},\).*got \({3 * P + 3},\)"):
        simulate_measurement(np.ones(3 * P + 3), scene, rng)
    with pytest.raises(ValueError, match="n_components"):
        simulate_measurement(np.ones(2 * P), scene, rng, n_components=2)
    with pytest.raises(ValueError, match="polariser"):
        simulate_measurement(np.ones(3 * P), small_scene(polariser="none"), rng)
    bad = np.ones(P)
    bad[2] = -0.1
    with pytest.raises(ValueError, match="negative s0"):
        simulate_measurement(bad, scene, rng, n_components=1)
    with pytest.raises(ValueError, match="NaN"):
        simulate_measurement(np.full(3 * P, np.nan), scene, rng)


# ----------------------------------------------------------------------------- bad inputs

def test_bad_stokes_inputs():
    with pytest.raises(ValueError, match="stokes: contains NaN"):
        stokes_to_images(np.array([[1.0, np.nan, 0.0]]))
    with pytest.raises(ValueError, match="stokes: contains Inf"):
        stokes_to_images(np.array([[np.inf, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="negative s0"):
        stokes_to_images(np.array([[1.0, 0, 0], [-0.5, 0, 0]]))
    with pytest.raises(ValueError, match=r"expected shape \(\.\.\., P, 3\).*got \(5, 2\)"):
        stokes_to_images(np.ones((5, 2)))
    with pytest.raises(ValueError, match="n_components"):
        malus_matrix((0, 45, 90), n_components=2)
    with pytest.raises(ValueError, match="angles_deg: contains NaN"):
        malus_matrix((0, np.nan, 90))


def test_bad_image_inputs():
    with pytest.raises(ValueError, match=r"expected shape \(\.\.\., 4, P\).*got \(3, 5\)"):
        images_to_stokes(np.ones((3, 5)))
    with pytest.raises(ValueError, match="images: contains Inf"):
        images_to_stokes(np.array([[1.0], [np.inf], [1.0], [1.0]]))
    with pytest.raises(ValueError, match=r"sigma_images: expected shape \(\.\.\., 3, P\)"):
        stokes_noise_std(np.ones((4, 2)), (0, 60, 120))
    nm = NoiseModel()
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="images: contains NaN"):
        nm.apply(np.array([[1.0, np.nan]]), rng)
    with pytest.raises(ValueError, match=">= 0"):
        nm.apply(np.array([[1.0, -0.2]]), rng)
    with pytest.raises(ValueError, match="all noiseless values are zero"):
        nm.apply(np.zeros((4, 3)), rng)
    with pytest.raises(ValueError, match="scale"):
        nm.apply(np.ones((4, 3)), rng, scale=-1.0)
    with pytest.raises(ValueError, match=r"expected shape \(\.\.\., k, P\)"):
        nm.apply(np.ones(3), rng)
    with pytest.raises(TypeError, match="Generator"):
        nm.apply(np.ones((4, 3)), 42)


@pytest.mark.parametrize("field,value", [("full_well", 0.0), ("read_noise", -1.0),
                                         ("bit_depth", 0), ("bit_depth", 33), ("bit_depth", 8.5),
                                         ("exposure", 0.0), ("full_well", np.inf)])
def test_bad_noise_model(field, value):
    with pytest.raises(ValueError, match=field):
        dataclasses.replace(NoiseModel(), **{field: value})


def test_fully_polarised_roundoff_is_not_negative():
    s = np.array([[1.0, 0.0, -1.0], [1.0, -1.0, 0.0]])
    im = stokes_to_images(s)
    assert im.min() == 0.0
    NoiseModel().apply(im, np.random.default_rng(0))
