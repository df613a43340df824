"""Physical invariants of the Stokes / Mueller algebra and of the per-pair LTM blocks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy import integrate

import forward
from forward import SceneError, build_ltm, load_scene
from forward.mueller import (beckmann_D, fresnel_coefficients,
                             fresnel_mueller, fresnel_mueller_thesis, rotator, shadowing_G)

import scalar_reference as ref

def degree_of_polarisation(stokes) -> np.ndarray:
    """Degree of polarisation |(s1, s2[, s3])| / s0 of Stokes vectors, shape (..., k)."""
    s = np.asarray(stokes, dtype=float)
    return np.linalg.norm(s[..., 1:], axis=-1) / np.maximum(s[..., 0], np.finfo(float).tiny)


FAST = settings(max_examples=30, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
indices = st.floats(1.05, 3.0)
cosines = st.floats(0.0, 1.0)
angles = st.floats(-2 * math.pi, 2 * math.pi)


# --- Fresnel amplitudes -------------------------------------------------------------------------

@FAST
@given(indices)
def test_fresnel_normal_incidence(n):
    rs, rp = fresnel_coefficients(1.0, n)
    R = ((n - 1) / (n + 1)) ** 2
    assert rs ** 2 == pytest.approx(R, rel=1e-12)
    assert rp ** 2 == pytest.approx(R, rel=1e-12)
    assert rs * rp == pytest.approx(-R, rel=1e-12)
    assert rs < 0 < rp  # the documented sign convention


@FAST
@given(indices)
def test_fresnel_brewster(n):
    rs, rp = fresnel_coefficients(math.cos(math.atan(n)), n)
    assert abs(rp) < 1e-12
    assert rs ** 2 > 0
    # c = rs rp changes sign through Brewster's angle: < 0 below, > 0 above
    tb = math.atan(n)
    rs1, rp1 = fresnel_coefficients(math.cos(tb - 0.05), n)
    rs2, rp2 = fresnel_coefficients(math.cos(tb + 0.05), n)
    assert rs1 * rp1 < 0 < rs2 * rp2


@FAST
@given(indices)
def test_fresnel_grazing(n):
    rs, rp = fresnel_coefficients(0.0, n)
    assert rs == pytest.approx(-1.0, abs=1e-12)
    assert rp == pytest.approx(-1.0, abs=1e-12)
    rs, rp = fresnel_coefficients(1e-7, n)
    assert rs ** 2 == pytest.approx(1.0, abs=1e-5) and rp ** 2 == pytest.approx(1.0, abs=1e-5)


@FAST
@given(indices, cosines)
def test_fresnel_bounded_and_s_dominates(n, ci):
    rs, rp = fresnel_coefficients(ci, n)
    assert 0 <= rp ** 2 <= rs ** 2 <= 1 + 1e-12  # external reflection: Rs >= Rp


# --- Fresnel Mueller matrices -------------------------------------------------------------------

@FAST
@given(indices)
def test_fresnel_mueller_normal_incidence(n):
    R = ((n - 1) / (n + 1)) ** 2
    np.testing.assert_allclose(fresnel_mueller(1.0, n), np.diag([R, R, -R, -R]), atol=1e-14)


@FAST
@given(indices)
def test_fresnel_mueller_brewster_fully_s_polarised(n):
    F = fresnel_mueller(math.cos(math.atan(n)), n)
    out = F @ np.array([1.0, 0.0, 0.0, 0.0])
    assert out[0] > 0
    assert degree_of_polarisation(out) == pytest.approx(1.0, abs=1e-9)
    assert out[1] == pytest.approx(out[0], rel=1e-9)  # s1 > 0: polarised along x = s
    # also for any input polarisation: only the s component survives
    for S in ([1, -1, 0, 0], [1, 0, 1, 0], [1, 0, 0, -1]):
        o = F @ np.array(S, float)
        assert o[1] == pytest.approx(o[0], rel=1e-9, abs=1e-15)


@FAST
@given(indices, st.floats(0.01, 1.0))
def test_fresnel_mueller_unpolarised_dop(n, ci):
    rs, rp = fresnel_coefficients(ci, n)
    Rs, Rp = rs ** 2, rp ** 2
    out = fresnel_mueller(ci, n) @ np.array([1.0, 0, 0, 0])
    assert out[0] == pytest.approx((Rs + Rp) / 2, rel=1e-12)
    assert degree_of_polarisation(out) == pytest.approx(abs(Rs - Rp) / (Rs + Rp), rel=1e-9, abs=1e-12)
    assert out[1] >= -1e-15  # the s component dominates, s1 >= 0 in the s-first frame


@FAST
@given(indices, cosines)
def test_fresnel_mueller_is_pure(n, ci):
    """Non-depolarising: a^2 - b^2 = c^2, so fully polarised light stays fully polarised."""
    F = fresnel_mueller(ci, n)
    a, b, c = F[0, 0], F[0, 1], F[2, 2]
    assert a * a - b * b == pytest.approx(c * c, rel=1e-9, abs=1e-15)
    np.testing.assert_allclose(F, ref.fresnel_s_first(*fresnel_coefficients(ci, n)), atol=1e-15)


@FAST
@given(indices, cosines)
def test_fresnel_mueller_from_jones(n, ci):
    """F is the Mueller matrix of the Jones matrix diag(rs, rp) in the frames (s, k x s)."""
    rs, rp = fresnel_coefficients(ci, n)
    J = np.diag([rs, rp]).astype(complex)
    A = np.array([[1, 0, 0, 1], [1, 0, 0, -1], [0, 1, 1, 0], [0, 1j, -1j, 0]])
    M = (A @ np.kron(J, J.conj()) @ np.linalg.inv(A)).real
    np.testing.assert_allclose(fresnel_mueller(ci, n), M, atol=1e-14)


def test_frame_turn_by_90_degrees_flips_s1_s2():
    R90 = rotator(math.pi / 2)
    np.testing.assert_allclose(R90, np.diag([1.0, -1.0, -1.0, 1.0]), atol=1e-15)
    S = np.array([1.0, 0.3, -0.4, 0.2])
    np.testing.assert_allclose(R90 @ S, [1.0, -0.3, 0.4, 0.2], atol=1e-15)
    # the s-first Fresnel matrix in the p-first frame: s1 coupling flips, s2/s3 entries do not
    F = fresnel_mueller(0.6, 1.5)
    Fp = R90 @ F @ R90
    np.testing.assert_allclose(Fp[0, 1], -F[0, 1])
    np.testing.assert_allclose(Fp[1, 0], -F[1, 0])
    np.testing.assert_allclose(np.diag(Fp), np.diag(F))


@FAST
@given(indices, cosines)
def test_thesis_fresnel_is_p_first_doubled(n, ci):
    """Derived: R_f^(3.8) = 2 Rot(90 deg) F_s-first Rot(90 deg), exactly, including the sign of
    the 2 rs rp entries (Rot(90 deg) = diag(1, -1, -1, 1) flips s2 twice and leaves s3)."""
    F = fresnel_mueller(ci, n)
    R90 = rotator(math.pi / 2)
    np.testing.assert_allclose(fresnel_mueller_thesis(ci, n), 2 * R90 @ F @ R90, atol=1e-14)
    np.testing.assert_allclose(fresnel_mueller_thesis(ci, n),
                               ref.fresnel_thesis(*fresnel_coefficients(ci, n)), atol=1e-15)


# --- rotator ------------------------------------------------------------------------------------

@FAST
@given(angles, angles)
def test_rotator_group(a, b):
    I = np.eye(4)
    np.testing.assert_allclose(rotator(a) @ rotator(-a), I, atol=1e-13)
    np.testing.assert_allclose(rotator(a) @ rotator(b), rotator(a + b), atol=1e-12)
    np.testing.assert_allclose(rotator(a), ref.rot(a), atol=1e-13)
    np.testing.assert_allclose(rotator(a).T @ rotator(a), I, atol=1e-13)


def test_rotator_pi_is_identity_and_broadcasts():
    np.testing.assert_allclose(rotator(math.pi), np.eye(4), atol=1e-15)
    t = np.linspace(0, 1, 6).reshape(2, 3)
    R = rotator(t)
    assert R.shape == (2, 3, 4, 4)
    np.testing.assert_allclose(R[1, 2], rotator(t[1, 2]))


def test_rotator_turns_frame_by_plus_theta():
    """Light polarised at psi from x is at psi - theta in the frame turned by +theta."""
    psi, theta = 0.7, 0.25
    S = np.array([1.0, math.cos(2 * psi), math.sin(2 * psi), 0.0])
    np.testing.assert_allclose(rotator(theta) @ S,
                               [1.0, math.cos(2 * (psi - theta)), math.sin(2 * (psi - theta)), 0.0],
                               atol=1e-14)


# --- microfacet terms ---------------------------------------------------------------------------

@pytest.mark.parametrize("m", [0.05, 0.1, 0.3, 0.6, 1.0])
def test_beckmann_normalised(m):
    f = lambda a: float(beckmann_D(math.cos(a), m)) * math.cos(a) * math.sin(a)
    val, _ = integrate.quad(f, 0.0, math.pi / 2, points=[min(m, 1.0)], limit=200)
    assert 2 * math.pi * val == pytest.approx(1.0, rel=1e-6)


def _hemi(theta, phi):
    return np.array([math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi), math.cos(theta)])


hemi_theta = st.floats(0.0, math.pi / 2 - 1e-6)
hemi_phi = st.floats(0.0, 2 * math.pi)


@FAST
@given(hemi_theta, hemi_phi, hemi_theta, hemi_phi)
def test_shadowing_in_unit_interval(tl, pl, tv, pv):
    L, V = _hemi(tl, pl), _hemi(tv, pv)
    assume(np.linalg.norm(L + V) > 1e-6)
    H = (L + V) / np.linalg.norm(L + V)
    NH, NV, NL, VH = H[2], V[2], L[2], V @ H
    g = float(shadowing_G(NH, NV, NL, VH))
    assert 0.0 <= g <= 1.0
    expect = min(1.0, 2 * NH * NV / VH, 2 * NH * NL / VH)
    assert g == pytest.approx(max(expect, 0.0), rel=1e-12, abs=1e-15)
    # both shadowing/masking ratios are >= 0 for front-facing geometry
    assert 2 * NH * NV / VH >= 0 and 2 * NH * NL / VH >= 0


# --- per-pair blocks map realisable Stokes vectors to realisable ones -----------------------------

def _stokes_samples(rng, n):
    """Fully polarised Stokes vectors (the cone's extreme rays) plus partially polarised ones."""
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    dop = np.concatenate([np.ones(n // 2), rng.uniform(0, 1, n - n // 2)])
    basis = np.array([[1, 1, 0, 0], [1, -1, 0, 0], [1, 0, 1, 0], [1, 0, -1, 0], [1, 0, 0, 1],
                      [1, 0, 0, -1], [1, 0, 0, 0]], float)
    return np.concatenate([basis, np.column_stack([np.ones(n), dop[:, None] * d])])


@st.composite
def small_scenes(draw):
    base = load_scene("tiny")
    mon = {"center": (draw(st.floats(-0.5, 0.5)), draw(st.floats(-0.4, 0.4)), draw(st.floats(0.15, 0.8))),
           "normal": (draw(st.floats(-1, 1)), draw(st.floats(-1, 1)), -1.0),
           "up": (math.sin(r := draw(st.floats(-math.pi, math.pi))), math.cos(r), 0.0),
           "rows": 3, "cols": 3, "pixel_pitch": 0.04,
           "falloff": draw(st.floats(0.0, 3.0))}
    cam = {"position": (draw(st.floats(-0.8, 0.8)), draw(st.floats(-0.8, 0.8)), draw(st.floats(0.2, 1.5))),
           "look_at": (draw(st.floats(-0.1, 0.1)), draw(st.floats(-0.1, 0.1)), 0.0),
           "up": (math.sin(q := draw(st.floats(-math.pi, math.pi))), math.cos(q), 0.2),
           "patches": (4, 4), "roi_size": (0.6, 0.6)}
    wall = {"m": draw(st.floats(0.05, 1.0)), "n": draw(st.floats(1.1, 2.5)),
            "gamma_s": draw(st.floats(0.0, 1.0)), "eps_d": draw(st.floats(0.0, 1.0)),
            "delta_d": draw(st.floats(0.0, 1.0))}
    try:
        return base.with_changes(monitor=mon, camera=cam, wall=wall)
    except SceneError:
        assume(False)


def _blocks_of(scene, frames):
    A = build_ltm(scene, "full", frames=frames).dense()
    V, L = scene.camera.n_patches, scene.monitor.n_pixels
    return A.reshape(V, 4, L, 4).transpose(0, 2, 1, 3)


@pytest.mark.parametrize("frames", ["exact", "thesis"])
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                   HealthCheck.filter_too_much])
@given(scene=small_scenes(), seed=st.integers(0, 2**32 - 1))
def test_blocks_preserve_realisability(frames, scene, seed):
    rng = np.random.default_rng(seed)
    S = _stokes_samples(rng, 40)  # (k, 4), all with DoP <= 1
    _assert_realisable(_blocks_of(scene, frames), S)


def _assert_realisable(B, S):
    """Every Mueller block of B (V, L, 4, 4) maps the Stokes vectors S (k, 4) into the cone."""
    assert np.all(np.isfinite(B))
    # on B's own scale: a tiny gamma_s gives entries near 1e-160, whose squares in the norm
    # underflow to subnormals (DoP 1.39 unscaled, 1 + 1e-15 scaled)
    out = np.einsum("vlij,kj->vlki", B / (np.abs(B).max() + 1e-300), S)
    assert np.all(out[..., 0] >= -1e-12)
    pol = np.linalg.norm(out[..., 1:], axis=-1)
    assert np.all(pol <= (1 + 1e-9) * out[..., 0] + 1e-12)


def test_a_nearly_black_specular_wall_is_judged_on_its_own_scale():
    """The case hypothesis found (gamma_s 2.3e-152, no diffuse term): entries near 1e-160."""
    scene = load_scene("tiny").with_changes(
        monitor={"rows": 3, "cols": 3, "falloff": 0.0},
        camera={"position": (0.0, 0.0, 1.0), "look_at": (0.0, 0.0, 0.0), "up": (0.0, 1.0, 0.2),
                "patches": (4, 4), "roi_size": (0.6, 0.6)},
        wall={"m": 0.125, "n": 2.0, "gamma_s": 2.253275263523176e-152, "eps_d": 0.0,
              "delta_d": 0.0})
    B = _blocks_of(scene, "exact")
    assert np.abs(B).max() < 1e-150
    _assert_realisable(B, _stokes_samples(np.random.default_rng(0), 40))


# --- mirror symmetry about x = 0 ------------------------------------------------------------------

def _mirror_scene(with_occluder=False):
    s = load_scene("tiny").with_changes(
        monitor={"center": (0.0, -0.3, 0.4), "normal": (0.0, 0.6, -0.8), "up": (0.0, 1.0, 0.0),
                 "rows": 4, "cols": 6, "pixel_pitch": 0.04, "polarisation_angle_deg": 30.0},
        camera={"position": (0.0, 0.45, 0.8), "look_at": (0.0, 0.0, 0.0), "up": (0.0, 1.0, 0.0),
                "roi_center": (0.0, 0.02), "roi_size": (0.5, 0.4), "patches": (6, 4)},
        wall={"gamma_s": 0.5, "m": 0.25})
    if with_occluder:
        s = s.with_changes(occluder={"center": (0.0, -0.15, 0.2), "normal": (0.0, 0.3, 1.0),
                                     "up": (0.0, 1.0, 0.0), "width": 0.12, "height": 0.08})
    return s


def _mirror_maps(scene):
    """Index maps v -> mirror(v), l -> mirror(l) for reflection x -> -x.

    Pixels: l = r * cols + c with c along the monitor's right axis (+-x here), rows along up (in
    the y-z plane, mirror invariant): mirror(l) = r * cols + (cols - 1 - c).  Patches: v = r * nx
    + c, c along +x over an ROI centred at x = 0: mirror(v) = r * nx + (nx - 1 - c).
    """
    mo, ca = scene.monitor, scene.camera
    r, c = np.divmod(np.arange(mo.n_pixels), mo.cols)
    ml = r * mo.cols + (mo.cols - 1 - c)
    nx = ca.patches[0]
    r, c = np.divmod(np.arange(ca.n_patches), nx)
    mv = r * nx + (nx - 1 - c)
    # the maps really are mirror images of the sample points
    flip = np.array([-1.0, 1.0, 1.0])
    np.testing.assert_allclose(mo.pixel_centers()[ml], mo.pixel_centers() * flip, atol=1e-12)
    np.testing.assert_allclose(ca.patch_centers()[mv], ca.patch_centers() * flip, atol=1e-12)
    return mv, ml


@pytest.mark.parametrize("frames", ["exact", "thesis"])
@pytest.mark.parametrize("with_occluder", [False, True])
def test_mirror_symmetry(frames, with_occluder):
    scene = _mirror_scene(with_occluder)
    mv, ml = _mirror_maps(scene)
    A = build_ltm(scene, "intensity", frames=frames).dense()
    assert np.count_nonzero(A) > A.size // 2
    np.testing.assert_allclose(A[np.ix_(mv, ml)], A, rtol=1e-10, atol=1e-14 * np.abs(A).max())
    B = _blocks_of(scene, frames)
    P = np.diag([1.0, 1.0, -1.0, -1.0])
    PBP = np.einsum("ij,vljk,km->vlim", P, B, P)
    np.testing.assert_allclose(B[np.ix_(mv, ml)], PBP, rtol=1e-10, atol=1e-12 * np.abs(B).max())
    # the test has teeth: the blocks do have s2-coupling entries that the mirror flips
    assert np.abs(B[..., 0, 2]).max() > 1e-3 * np.abs(B[..., 0, 0]).max()
    if with_occluder:
        zero = ~np.any(B != 0, axis=(2, 3))
        assert zero.any() and not zero.all()
