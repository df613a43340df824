"""A second renderer nobody here wrote: Mitsuba 3 against the project's kernel and data.

Tolerances. Mitsuba renders with Monte Carlo noise; ``render_stokes`` estimates its relative
error per component from two independent halves (``mc``). The data agree when, per Stokes
component, ||mitsuba - ours|| / ||ours|| <= 1% + 3 mc; the fast tests also require mc small
enough (< 2-3%) for that to be a real test. The slow test runs at 4096 samples per point. Everything here skips cleanly without Mitsuba (the extra ``mitsuba``), except
the tests of the error that names the extra.
"""

from __future__ import annotations

import builtins
import dataclasses
import functools
import math

import numpy as np
import pytest

import forward
from forward.images import make_image
from forward.mueller import rotator


def _tiny(wall: dict, frame: str = "sheet", **monitor) -> forward.Scene:
    """tiny under the physical convention with Lambertian monitor pixels (falloff 0)."""
    base = forward.load_scene("tiny")
    sc = base.with_changes(wall={"delta_d": 0.0, **wall},
                           monitor={"falloff": 0.0, "polarisation_frame": frame, **monitor})
    return dataclasses.replace(sc, convention="physical")


SPECULAR = {"model": "pplastic", "gamma_s": 1.0}  #: pure specular dielectric (no diffuse lobe)
LAMBERTIAN = {"model": "thesis", "gamma_s": 0.0}  #: thesis wall, gamma_s = delta_d = 0
PPLASTIC = {"model": "pplastic"}


@functools.lru_cache(maxsize=4)
def _agreement(scene, spp, subdivide=2, image="smiley"):
    from forward.mitsuba import render_stokes

    img = make_image(image, scene.monitor.rows, scene.monitor.cols)
    ours = forward.simulate_data(scene, img, n_out=4, subdivide=subdivide,
                                 camera_noise=False).y_clean.reshape(-1, 4)
    theirs, info = render_stokes(scene, img, spp=spp, subdivide=subdivide)
    return ours, theirs, info


def _check(ours, theirs, info, components, mc_cap):
    for i in components:
        mc = info["mc_relative_error"][i]
        rel = np.linalg.norm(theirs[:, i] - ours[:, i]) / np.linalg.norm(ours[:, i])
        assert mc < mc_cap, (i, mc)
        assert rel <= 0.01 + 3 * mc, (i, rel, mc)


# --- without Mitsuba -------------------------------------------------------------------------

def test_missing_mitsuba_names_the_extra(monkeypatch):
    from forward import mitsuba as fm
    from polnlos_opt.problem.assemble import make_problem
    from polnlos_opt.problem.core import ProblemError

    real_import = builtins.__import__

    def no_mitsuba(name, *a, **k):
        if name == "mitsuba" or name.startswith("mitsuba."):
            raise ImportError("No module named 'mitsuba'")
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_mitsuba)
    sc = _tiny(PPLASTIC)
    with pytest.raises(fm.MitsubaUnavailable, match=r"polnlos-opt\[mitsuba\]"):
        fm.render_stokes(sc, np.ones((8, 8)), spp=4)
    with pytest.raises(ProblemError, match=r"data='mitsuba'.*polnlos-opt\[mitsuba\]"):
        make_problem(sc, "linear", data="mitsuba", camera_noise=False)


def test_falloff_is_refused_by_name():
    from forward.mitsuba import MitsubaSceneError, render_stokes

    sc = _tiny(PPLASTIC).with_changes(monitor={"falloff": 1.0})
    with pytest.raises(MitsubaSceneError, match="monitor.falloff"):
        render_stokes(sc, np.ones((8, 8)), spp=4)


def test_mitsuba_material_carries_the_convention():
    from forward.mitsuba import mitsuba_bsdf

    phys = _tiny(PPLASTIC)
    b = mitsuba_bsdf(phys)
    assert b["type"] == "pplastic" and b["alpha"] == phys.wall.m
    assert b["specular_reflectance"] == pytest.approx(phys.wall.gamma_s)
    assert b["diffuse_reflectance"] == pytest.approx(phys.wall.gamma_d * phys.wall.eps_d)
    thesis = dataclasses.replace(phys, convention="thesis")
    bt = mitsuba_bsdf(thesis)
    assert bt["specular_reflectance"] == pytest.approx(4 * phys.wall.gamma_s)
    assert bt["diffuse_reflectance"] == pytest.approx(math.pi * phys.wall.gamma_d * phys.wall.eps_d)
    assert mitsuba_bsdf(_tiny(LAMBERTIAN))["type"] == "diffuse"
    assert mitsuba_bsdf(_tiny({"model": "thesis"}))["type"] == "blendbsdf"


# --- with Mitsuba ----------------------------------------------------------------------------

def test_pplastic_blocks_equal_mitsubas_bsdf():
    """Every Mueller entry of the kernel's pplastic block equals Mitsuba's pplastic.eval, once
    both Stokes frames are rotated to Mitsuba's implicit bases (frames and signs included)."""
    pytest.importorskip("mitsuba")
    from forward.mitsuba import _mitsuba

    mi = _mitsuba()
    sc = _tiny(PPLASTIC, frame="projected")
    w = sc.wall
    bsdf = mi.load_dict({"type": "pplastic", "alpha": w.m, "int_ior": w.n, "ext_ior": 1.0,
                         "distribution": "beckmann", "specular_reflectance": w.gamma_s,
                         "diffuse_reflectance": w.gamma_d * w.eps_d})
    blocks = forward.build_ltm(sc, "full").dense().reshape(sc.camera.n_patches, 4,
                                                            sc.monitor.n_pixels, 4)
    P, Q = sc.camera.patch_centers(), sc.monitor.pixel_centers()
    um, _, nm = sc.monitor.axes
    x_cam = sc.camera.axes[0]
    si = mi.SurfaceInteraction3f()
    si.sh_frame = mi.Frame3f(mi.ScalarVector3f(0, 0, 1))
    si.wavelengths = [550.0] * 4

    def basis(k):
        return np.array(mi.coordinate_system(mi.ScalarVector3f(*k))[0], float)

    def angle(a, b, k):  # signed angle about k turning a onto b (both perpendicular to k)
        return math.atan2(np.cross(a, b) @ k, a @ b)

    def proj(x, k):
        x = x - (x @ k) * k
        return x / np.linalg.norm(x)

    checked = 0
    for v, l in [(0, 0), (5, 20), (77, 63), (143, 9), (66, 35), (12, 50)]:
        L = Q[l] - P[v]
        r = np.linalg.norm(L)
        L /= r
        V = np.asarray(sc.camera.position) - P[v]
        V /= np.linalg.norm(V)
        cos_e = -(L @ nm)
        si.wi = mi.Vector3f(*V)
        M = bsdf.eval(mi.BSDFContext(), si, mi.Vector3f(*L))
        mit = np.array([[M[i, j][0] for j in range(4)] for i in range(4)])
        k_in = -L
        t1 = angle(proj(um, k_in), basis(k_in), k_in)
        t2 = angle(basis(V), proj(x_cam, V), V)
        expected = rotator(t2) @ mit @ rotator(t1)
        ours = blocks[v, :, l, :] / (sc.monitor.pixel_pitch ** 2 * cos_e / r ** 2)
        np.testing.assert_allclose(ours[:3, :3], expected[:3, :3], rtol=2e-4,
                                   atol=2e-5 * abs(expected[0, 0]))
        checked += 1
    assert checked == 6


def test_sheet_is_unbiased_on_a_lambertian_wall():
    """Twice the s0 through an ideal sheet equals the unpolarised s0 (a Lambertian wall does
    not see polarisation), and an opaque sheet gives black: the trap of issue 24 avoided."""
    pytest.importorskip("mitsuba")
    from forward import mitsuba as fm

    mi = fm._mitsuba()
    sc = _tiny(LAMBERTIAN)
    img = make_image("smiley", 8, 8)
    free = fm._render_once(mi, sc, img, 256, 1, False, 1)
    through = fm._render_once(mi, sc, img, 256, 2, True, 1)
    np.testing.assert_allclose(2 * through[:, 0].sum(), free[:, 0].sum(), rtol=0.01)
    assert np.linalg.norm(2 * through[:, 0] - free[:, 0]) / np.linalg.norm(free[:, 0]) < 0.06
    d = fm._scene_dict(mi, sc, img, 16, 3, True, fm._sample_points(sc, 1))
    d["sheet"]["bsdf"]["transmittance"] = 0.0
    opaque = mi.load_dict(d)
    mi.render(opaque)
    s0 = np.asarray(dict(opaque.sensors()[0].film().bitmap(raw=False).split())["S0"])
    assert float(np.abs(s0).max()) == 0.0


@pytest.mark.parametrize("wall", [SPECULAR, LAMBERTIAN], ids=["specular", "lambertian"])
def test_cross_renderer_fast(wall):
    """Few samples, fully polarised monitor light (only the part through the sheet is
    rendered): agreement within 1% + 3 x the Monte Carlo error (which must be < 3%)."""
    pytest.importorskip("mitsuba")
    sc = _tiny(wall, polarisation_degree=1.0)
    ours, theirs, info = _agreement(sc, spp=512, subdivide=2)
    comps = (0, 1, 2) if wall is SPECULAR else (0,)
    _check(ours, theirs, info, comps, mc_cap=0.03)
    if wall is LAMBERTIAN:  # both depolarise completely: s1 = s2 = 0 exactly on both sides
        assert np.abs(ours[:, 1:3]).max() == 0.0 and np.abs(theirs[:, 1:3]).max() < 1e-12


def test_projected_frame_differs_from_the_sheet_mitsuba_renders():
    """The monitor frame matters: against Mitsuba's sheet polariser, the kernel's sheet frame
    agrees and the projected frame's s2 does not (on tiny)."""
    pytest.importorskip("mitsuba")
    sc = _tiny(SPECULAR)
    ours, theirs, info = _agreement(sc, spp=2048, subdivide=1)
    img = make_image("smiley", 8, 8)
    projected = forward.simulate_data(sc.with_changes(monitor={"polarisation_frame": "projected"}),
                                      img, n_out=4, subdivide=1, camera_noise=False).y_clean.reshape(-1, 4)
    rel_sheet = np.linalg.norm(theirs[:, 2] - ours[:, 2]) / np.linalg.norm(ours[:, 2])
    rel_proj = np.linalg.norm(theirs[:, 2] - projected[:, 2]) / np.linalg.norm(ours[:, 2])
    assert rel_proj > 2 * rel_sheet and rel_proj > 0.15, (rel_proj, rel_sheet)


@pytest.mark.slow
@pytest.mark.parametrize("wall", [SPECULAR, LAMBERTIAN, PPLASTIC],
                         ids=["specular", "lambertian", "pplastic"])
def test_cross_renderer_slow(wall):
    """4096 samples per point, 2 x 2 points per patch: within 1% + 3 mc with mc < 1%."""
    pytest.importorskip("mitsuba")
    sc = _tiny(wall)
    ours, theirs, info = _agreement(sc, spp=4096, subdivide=2)
    comps = (0,) if wall is LAMBERTIAN else (0, 1, 2)
    _check(ours, theirs, info, comps, mc_cap=0.01)


def test_make_problem_with_mitsuba_data():
    """data='mitsuba' feeds the same assembly: the pplastic LTM's mismatch against Mitsuba's
    pplastic data is at Monte Carlo level; the thesis wall inverting the same data
    (data_scene) is told so and mismatches several times more (unpolarised monitor: the
    efficient part of the rendering)."""
    pytest.importorskip("mitsuba")
    from polnlos_opt.problem.assemble import make_problem

    sc = _tiny(PPLASTIC, polarisation_degree=0.0)
    p = make_problem(sc, "linear", data="mitsuba", camera_noise=False, mitsuba_spp=512)
    assert p.meta["data"] == "mitsuba" and p.meta["data_wall_model"] == "pplastic"
    assert "Mitsuba" in p.meta["simulation"]["renderer"]
    assert p.meta["model_mismatch"] < 0.02
    thesis = sc.with_changes(wall={"model": "thesis"})
    p_thesis = make_problem(thesis, "linear", data="mitsuba", camera_noise=False,
                            mitsuba_spp=512, data_scene=sc)
    assert p_thesis.meta["wall_model"] == "thesis" and p_thesis.meta["data_wall_model"] == "pplastic"
    assert any("wall-model mismatch" in r for r in p_thesis.meta["model_reasons"])
    assert p_thesis.meta["model_mismatch"] > 3 * p.meta["model_mismatch"]


def test_benchmark_files_choose_the_data_source(tmp_path):
    """A benchmark's ``data`` key: physics keys unchanged, mitsuba problems keyed apart and
    built from Mitsuba's rendering by the worker; a bad value is refused by name."""
    from polnlos_opt.bench.grid import expand
    from polnlos_opt.bench.spec import BenchmarkError, benchmark_from_dict

    base = {"name": "m", "backends": ["admm"], "camera_noise": False,
            "grid": {"scenes": [{"scene": "tiny", "label": "tiny-flat",
                                 "monitor": {"falloff": 0.0, "polarisation_degree": 0.0}}],
                     "models": ["linear"], "images": ["smiley"], "black_levels": [0.0],
                     "noise_levels": [0.0], "lams": [1e-4], "constraints": ["exact"],
                     "seeds": [0]}}
    phys = benchmark_from_dict(base)
    mits = benchmark_from_dict({**base, "data": "mitsuba", "mitsuba_spp": 256})
    assert (phys.data, mits.data, mits.mitsuba_spp) == ("physics", "mitsuba", 256)
    (kp, _), (km, _) = expand(phys)[0].popitem(), expand(mits)[0].popitem()
    assert kp != km
    with pytest.raises(BenchmarkError, match="data"):
        benchmark_from_dict({**base, "data": "radiance"})
    with pytest.raises(BenchmarkError, match="mitsuba_spp"):
        benchmark_from_dict({**base, "mitsuba_spp": 0})
    pytest.importorskip("mitsuba")
    from polnlos_opt.bench import worker
    from polnlos_opt.bench.cache import load_cached_problem

    problems, _ = expand(mits)
    ps = next(iter(problems.values()))
    task = {"scene": dataclasses.asdict(ps.scene), "ltm_path": str(tmp_path / "ltm.npz"),
            "problems": [{**ps.task_fields(), "scene_hash": ps.scene_hash,
                          "path": str(tmp_path / "p.npz")}]}
    out = worker.prepare(task, lambda msg: None)
    assert not out["errors"], out["errors"]
    p = load_cached_problem(tmp_path / "p.npz")
    # 256 samples: mismatch 0.0066-0.0073 measured (64 gave 0.027-0.072: Mitsuba's draw
    # differs per call, forward/mitsuba.py)
    assert p.meta["data"] == "mitsuba" and p.meta["model_mismatch"] < 0.05
