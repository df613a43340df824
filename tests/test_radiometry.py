"""Radiometric conventions, the energy check, the pplastic wall and the sheet frame."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import forward
from forward.radiometry import check_energy, directional_albedo, max_albedo


def _scene(convention="physical", **wall):
    sc = forward.load_scene("tiny")
    if wall:
        sc = sc.with_changes(wall=wall)
    return dataclasses.replace(sc, convention=convention)


def test_physical_is_the_thesis_terms_over_4_and_pi():
    """The convention only rescales: specular / 4 (normalised microfacet BRDF), diffuse / pi."""
    for wall, factor in (({"gamma_s": 1.0}, 0.25), ({"gamma_s": 0.0}, 1 / math.pi)):
        thesis = forward.build_ltm(_scene("thesis", **wall), "full").dense()
        physical = forward.build_ltm(_scene("physical", **wall), "full").dense()
        np.testing.assert_allclose(physical, factor * thesis, rtol=1e-12, atol=0)


def test_builtin_scenes_are_labelled_or_energy_conserving():
    for name in forward.builtin_scenes():
        sc = forward.load_scene(name)
        assert sc.convention == "thesis" or max_albedo(sc.wall, sc.convention)["albedo"] <= 1
        if sc.convention == "thesis":  # the labelled ones: their albedo is what the label warns of
            assert max_albedo(sc.wall, "thesis")["albedo"] > 1


def test_albedo_values():
    """Lambertian: gamma_d eps_d (physical), pi gamma_d eps_d (thesis: 1.76 on tiny)."""
    w = _scene().wall
    thesis = directional_albedo(dataclasses.replace(w, gamma_s=0.0), "thesis", 30.0)
    assert thesis["albedo"] == pytest.approx(math.pi * 0.8, rel=1e-12)
    assert max_albedo(w, "thesis")["diffuse"] == pytest.approx(math.pi * 0.7 * 0.8)
    phys = directional_albedo(dataclasses.replace(w, gamma_s=0.0), "physical", 30.0)
    assert phys["albedo"] == pytest.approx(0.8, rel=1e-12)
    # a pure specular dielectric reflects its mean Fresnel reflectance (~4% near the normal)
    spec = directional_albedo(dataclasses.replace(w, gamma_s=1.0, m=0.05), "physical", 0.0)
    assert spec["specular"] == pytest.approx(0.04, rel=0.05)
    # pplastic: the diffuse lobe loses what both Fresnel transmissions reflect
    pp = dataclasses.replace(w, model="pplastic", delta_d=0.0, gamma_s=0.0)
    assert 0.8 * 0.85 < directional_albedo(pp, "physical", 0.0)["diffuse"] < 0.8 * 0.96


def test_energy_check_refuses_by_field_names():
    hot = dataclasses.replace(_scene().wall, gamma_s=0.0, eps_d=1.5)  # past validation's ranges
    with pytest.raises(forward.SceneError, match=r"wall.gamma_s, wall.eps_d, wall.m: .*1.5"):
        check_energy(hot, "physical")
    check_energy(hot, "thesis")  # labelled: allowed


def test_scene_file_fields(tmp_path):
    text = (forward.scene.SCENE_DIR / "tiny.toml").read_text()
    assert 'convention = "thesis"' in text
    p = tmp_path / "s.toml"
    p.write_text(text.replace('convention = "thesis"', ""))
    assert forward.load_scene(p).convention == "physical"  # the default for new scenes
    p.write_text(text.replace('convention = "thesis"', 'convention = "radiant"'))
    with pytest.raises(forward.SceneError, match="convention"):
        forward.load_scene(p)
    p.write_text(text.replace('delta_d = 0.1', 'delta_d = 0.1\nmodel = "pplastic"'))
    with pytest.raises(forward.SceneError, match="wall.delta_d"):
        forward.load_scene(p)
    p.write_text(text.replace('delta_d = 0.1', 'delta_d = 0.0\nmodel = "pplastic"'))
    assert forward.load_scene(p).wall.model == "pplastic"
    p.write_text(text.replace('delta_d = 0.1', 'delta_d = 0.1\nmodel = "lambert"'))
    with pytest.raises(forward.SceneError, match="wall.model"):
        forward.load_scene(p)
    p.write_text(text.replace('polarisation_known = false',
                              'polarisation_known = false\npolarisation_frame = "tilted"'))
    with pytest.raises(forward.SceneError, match="monitor.polarisation_frame"):
        forward.load_scene(p)


def test_legacy_hashes_unchanged_new_fields_hashed():
    sc = forward.load_scene("tiny")
    assert sc.content_hash() == "e573ed98b88eac15"  # as before convention / wall.model existed
    assert dataclasses.replace(sc, convention="physical").ltm_hash() != sc.ltm_hash()
    assert sc.with_changes(wall={"model": "pplastic", "delta_d": 0.0}).ltm_hash() != \
        sc.with_changes(wall={"delta_d": 0.0}).ltm_hash()
    assert sc.with_changes(monitor={"polarisation_frame": "sheet"}).ltm_hash() != sc.ltm_hash()


def test_pplastic_against_a_numpy_reference():
    """Kernel pplastic blocks against an independent numpy evaluation of one pair: specular
    (Smith G, s-first Fresnel) plus ed (T_a, T_b)_out (x) (T_a, T_b)_in in N x V / N x L frames."""
    from forward.mueller import beckmann_D, fresnel_abc, rotator, smith_G1_beckmann

    def transmission_ab(cos_i, n: float):
        """(T_a, T_b) = (1 - a, -b) of Fresnel power transmission in the s-first frame."""
        a, b, _ = fresnel_abc(cos_i, n)
        return 1.0 - a, -b

    sc = _scene(model="pplastic", delta_d=0.0)
    w = sc.wall
    A = forward.build_ltm(sc, "full").dense().reshape(sc.camera.n_patches, 4, sc.monitor.n_pixels, 4)
    P, Q = sc.camera.patch_centers(), sc.monitor.pixel_centers()
    um, _, nm = sc.monitor.axes
    x_cam = sc.camera.axes[0]

    def angle(a, b, k):
        return math.atan2(np.cross(a, b) @ k, a @ b)

    def proj(x, k):
        x = x - (x @ k) * k
        return x / np.linalg.norm(x)

    for v, l in [(3, 7), (100, 40), (140, 0)]:
        L = Q[l] - P[v]
        r = np.linalg.norm(L)
        L = L / r
        V = np.asarray(sc.camera.position) - P[v]
        V = V / np.linalg.norm(V)
        NL, NV = L[2], V[2]
        H = (L + V) / np.linalg.norm(L + V)
        a, b, c = fresnel_abc(H @ V, w.n)
        spec = (w.gamma_s / 4 * beckmann_D(H[2], w.m) * smith_G1_beckmann(NL, w.m)
                * smith_G1_beckmann(NV, w.m) / (NL * NV))
        F = spec * np.array([[a, b, 0, 0], [b, a, 0, 0], [0, 0, c, 0], [0, 0, 0, c]])
        s = proj(np.cross(L, V), -L)
        M = rotator(angle(s, proj(x_cam, V), V)) @ F @ rotator(angle(proj(um, -L), s, -L))
        ta_l, tb_l = transmission_ab(NL, w.n)
        ta_v, tb_v = transmission_ab(NV, w.n)
        s_in, s_out = proj(np.cross([0, 0, 1.0], L), -L), proj(np.cross([0, 0, 1.0], V), V)
        row = np.array([ta_l, tb_l, 0, 0]) @ rotator(angle(proj(um, -L), s_in, -L))
        col = rotator(angle(s_out, proj(x_cam, V), V)) @ np.array([ta_v, tb_v, 0, 0])
        M = M + w.gamma_d * w.eps_d / math.pi * np.outer(col, row)
        weight = sc.monitor.pixel_pitch ** 2 * (-(L @ nm)) ** (1 + sc.monitor.falloff) / r ** 2 * NL
        np.testing.assert_allclose(A[v, :, l, :], weight * M, rtol=1e-9, atol=1e-15)


def test_sheet_frame_is_the_tilted_polariser_axis():
    """The sheet frame changes only the incoming polarisation columns (s0 column identical),
    and at a = 0 its reference axis is k x up, which differs from the projected rows off-axis."""
    sc = _scene()
    proj = forward.build_ltm(sc, "full").dense()
    sheet = forward.build_ltm(sc.with_changes(monitor={"polarisation_frame": "sheet"}), "full").dense()
    np.testing.assert_array_equal(proj[:, 0::4], sheet[:, 0::4])
    assert not np.allclose(proj[:, 2::4], sheet[:, 2::4])
    # unpolarised power is frame-free: the s1, s2 columns rotate within their plane
    n12 = lambda a: np.hypot(a[:, 1::4], a[:, 2::4])  # noqa: E731
    np.testing.assert_allclose(n12(proj), n12(sheet), rtol=1e-9, atol=1e-18)


def test_thesis_frames_shortcut_refused_for_pplastic():
    sc = _scene(model="pplastic", delta_d=0.0)
    with pytest.raises(ValueError, match="frames='thesis'"):
        forward.build_ltm(sc, "linear", frames="thesis")
