"""Scene fields of issue 29 (a real capture): per-axis pixel pitch, LCD view-angle profile,
pixel sample points, unknown background, occluders of several rectangles. Each is validated by
its dotted name, left out of the hash at its default, written and read back as TOML, and used
by the LTM (against the scalar reference), the honest simulator and the model selection."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

import forward
from forward.scene import Rectangle, SCENE_DIR, SceneError
from forward.scene_toml import write_scene_toml
from forward.select import select_model
from forward.simulate import fine_scene

import scalar_reference as ref

#: the built-in scenes' hashes before these fields existed (they must not change)
HASHES = {"tiny": ("e573ed98b88eac15", "c78697c0645a1b09"),
          "thesis": ("785b0c37dbe38591", "a4fa61b25ebf83f4"),
          "occluder": ("46c88239902d6fab", "25d4a164cc969d38"),
          "glossy-close": ("c5f486e047031372", "74eda169a30b450e")}


def _scene(**monitor):
    """A small random-ish scene with a two-rectangle occluder and the new monitor fields."""
    s = forward.load_scene("tiny").with_changes(
        monitor={"rows": 3, "cols": 4, "pixel_pitch": 0.05, "falloff": 0.5,
                 "normal": (0.5, 0.1, -0.8), "up": (0.1, 1.0, 0.0), **monitor},
        camera={"patches": (5, 4)})
    mc = np.asarray(s.monitor.center)
    wc = np.array([*s.camera.roi_center, 0.0])
    c = 0.5 * (mc + wc)
    leg = Rectangle(center=tuple(c + [0.0, -0.1, 0.0]), normal=tuple(mc - wc), up=(0.0, 1.0, 0.0),
                    width=0.02, height=0.15)
    return s.with_changes(occluder={"center": tuple(c + [0.0, 0.04, 0.0]), "normal": tuple(mc - wc),
                                    "up": (0.0, 1.0, 0.0), "width": 0.08, "height": 0.06,
                                    "parts": (leg,)})


def test_builtin_hashes_unchanged():
    for name, (content, ltm) in HASHES.items():
        s = forward.load_scene(name)
        assert (s.content_hash(), s.ltm_hash()) == (content, ltm), name


def test_fields_change_the_hashes():
    base = forward.load_scene("tiny")
    changed = [base.with_changes(monitor={"pixel_aspect": 0.9}),
               base.with_changes(monitor={"view_exponents": (1.0, 18.0)}),
               base.with_changes(monitor={"samples": 2}),
               base.with_changes(ambient={"intensity": 0.1, "fit": "constant"}),
               _scene()]
    hashes = {s.ltm_hash() for s in changed} | {base.ltm_hash()}
    assert len(hashes) == len(changed) + 1


@pytest.mark.parametrize("section, change, field", [
    ("monitor", {"pixel_aspect": 0.0}, "monitor.pixel_aspect"),
    ("monitor", {"view_exponents": (-1.0, 2.0)}, "monitor.view_exponents"),
    ("monitor", {"view_exponents": (1.0,)}, "monitor.view_exponents"),
    ("monitor", {"samples": 0}, "monitor.samples"),
    ("monitor", {"samples": 17}, "monitor.samples"),
    ("monitor", {"samples": 2.0}, "monitor.samples"),
    ("ambient", {"fit": "maybe"}, "ambient.fit"),
])
def test_bad_values_name_their_field(section, change, field):
    with pytest.raises(SceneError, match=field.replace(".", r"\.")):
        forward.load_scene("tiny").with_changes(**{section: change})


def test_bad_occluder_part_names_its_index(tmp_path):
    text = (SCENE_DIR / "occluder-tiny.toml").read_text()
    part = ("\n[[occluder.parts]]\ncenter = [0.0, 0.0, 0.2]\nnormal = [0.0, 0.0, 1.0]\n"
            "up = [0.0, 1.0, 0.0]\nwidth = 0.1\nheight = 0.1\n")
    p = tmp_path / "s.toml"
    p.write_text(text + part + part.replace("width = 0.1", "width = 0.0"))
    with pytest.raises(SceneError, match=r"occluder\.parts\[1\]\.width"):
        forward.load_scene(p)
    p.write_text(text + part.replace("height = 0.1\n", ""))
    with pytest.raises(SceneError, match=r"occluder\.parts\[0\]\.height: missing"):
        forward.load_scene(p)
    p.write_text(text.replace("[occluder]", "[occluder]\nparts = 3"))
    with pytest.raises(SceneError, match=r"occluder\.parts"):
        forward.load_scene(p)


def test_toml_round_trip_with_the_new_fields(tmp_path):
    s = _scene(pixel_aspect=0.8, view_exponents=(1.0, 18.0), samples=3).with_changes(
        ambient={"intensity": 0.01, "fit": "constant"})
    back = forward.load_scene(write_scene_toml(s, tmp_path / "s.toml"))
    assert back.to_dict() == s.to_dict()  # the name is written too
    assert len(tomllib.loads((tmp_path / "s.toml").read_text())["occluder"]["parts"]) == 1


def test_pixel_aspect_and_samples_geometry():
    mo = _scene(pixel_aspect=0.5, samples=2).monitor
    P = mo.pixel_centers().reshape(mo.rows, mo.cols, 3)
    right, up, _ = mo.axes
    assert np.allclose((P[0, 0] - P[1, 0]) @ up, 0.05 * 0.5)
    assert np.allclose((P[0, 1] - P[0, 0]) @ right, 0.05)
    pts = mo.sample_points().reshape(mo.n_pixels, 4, 3)
    assert np.allclose(pts.mean(axis=1), mo.pixel_centers())  # midpoint rule, centred
    assert np.allclose(np.ptp(pts[0] @ right), 0.025) and np.allclose(np.ptp(pts[0] @ up), 0.0125)


@pytest.mark.parametrize("model", ["linear", "intensity", "known-angle"])
def test_ltm_matches_scalar_reference(model):
    """View-angle profile, non-square pixels and two occluder rectangles, pair by pair."""
    s = _scene(pixel_aspect=0.7, view_exponents=(1.5, 12.0))
    A = forward.build_ltm(s, model).dense()
    R = ref.reference_ltm(s, model)
    assert np.count_nonzero(R) > 0 and np.allclose(A, R, rtol=1e-10, atol=1e-14 * np.abs(R).max())
    # both rectangles cast shadows: each blocks pairs the other does not
    one = forward.build_ltm(s.with_changes(occluder={"parts": ()}), model).dense()
    legs = s.with_changes(occluder={**s.occluder.parts[0].__dict__, "parts": ()})
    other = forward.build_ltm(legs, model).dense()
    free = forward.build_ltm(s.with_changes(occluder=None), model).dense()
    assert np.array_equal(A, np.where((one == 0) | (other == 0), 0.0, free))
    assert np.count_nonzero((one == 0) & (other != 0)) and np.count_nonzero((other == 0) & (one != 0))


def test_samples_equal_the_subdivided_pixels_summed():
    s = _scene(pixel_aspect=0.8, view_exponents=(1.0, 6.0), samples=2)
    A = forward.build_ltm(s, "intensity").dense()
    fine = fine_scene(s.with_changes(monitor={"samples": 1}), (2, 1))
    F = forward.build_ltm(fine, "intensity").dense()
    mo = s.monitor
    summed = F.reshape(-1, mo.rows, 2, mo.cols, 2).sum(axis=(2, 4)).reshape(F.shape[0], -1)
    assert np.allclose(A, summed, rtol=1e-12, atol=0)


def test_simulator_uses_the_fields():
    """The honest simulator sees the same view profile, parts and background: its noiseless
    data on a grid not subdivided equal the known-angle LTM times the image, plus ambient."""
    s = _scene(view_exponents=(1.0, 10.0), samples=2).with_changes(
        ambient={"intensity": 0.02, "fit": "constant"})
    img = np.random.default_rng(1).random((s.monitor.rows, s.monitor.cols))
    sim = forward.simulate_data(s, img, subdivide=1, camera_noise=False)
    A = forward.build_ltm(s, "known-angle").dense()
    ambient = np.zeros_like(sim.y_clean)
    ambient[0::sim.n_out] = 0.02
    assert np.allclose(sim.y_clean, A @ img.ravel() + ambient, rtol=1e-10)
    assert not np.any(forward.build_ltm(s, "known-angle").offset)  # unknown: not subtracted


def test_model_selection_reports_them():
    s = _scene().with_changes(ambient={"intensity": 0.0, "fit": "constant"},
                              camera={"polariser": "none"},
                              wall={"gamma_s": 0.0})
    c = select_model(s)
    assert c.model == "intensity" and c.background == "constant" and not c.warnings
    text = json.dumps(c.as_dict())
    assert "eliminated exactly" in text and "2 rectangles" in text and "purely diffuse" in text
    glossy = s.with_changes(wall={"gamma_s": 0.3})
    assert any("under-modelled" in w for w in select_model(glossy).warnings)
