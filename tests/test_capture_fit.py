"""Fits of data to an LTM (forward/fit.py), model selection and occluder localisation on a
capture (forward/select.py, forward/localise.py), and the real-data problem path
(polnlos_opt/problem/capture.py): on small simulated captures of the periscopy geometry
(the honest simulator, known truth), so they need no file and run in seconds."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.io

from forward.fit import (Spectrum, background_basis, orthonormal, project_out, tikhonov_fit,
                         truth_fit)
from forward.localise import localise_occluder
from forward.periscopy import CaptureModel, read_capture, simulate_capture
from forward.select import fit_capture_model, select_capture_model


def small_geometry(tmp_path, rows=12, cols=16, n=24):
    """A capture file of the real geometry with a coarse monitor (blocks 2.25 x larger over the
    same screen) and a 24 x 24 wall; its photo is replaced by simulations below."""
    bs = np.array([0.011156 * 36 / cols, 0.010544 * 29 / rows])
    x_right, z_top = 0.429, 0.4445
    d = {"test_image1": np.ones((n, n, 3)), "ground_truth1": np.zeros((rows, cols, 3), np.uint8),
         "D": 1.03, "FOV_LLCorner": [0.543, 0.064], "FOV_size": [0.401, 0.401],
         "NumBlocks_sim": np.array([rows, cols], np.uint8), "IlluminationBlock_Size": bs,
         "Mon_xdiscr": x_right - bs[0] * np.arange(cols)[::-1],
         "Mon_zdiscr": z_top - bs[1] * np.arange(rows), "Occ_LLcorner": [0.506, 0.594, 0.242]}
    p = tmp_path / "small.mat"
    scipy.io.savemat(p, d)
    return read_capture(p, CaptureModel(samples=2))


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    base = small_geometry(tmp_path_factory.mktemp("cap"))
    rng = np.random.default_rng(3)
    img = (rng.random(base.truth.shape) > 0.5).astype(float)
    true_ll = base.occluder_ll + np.array([0.01, -0.01, 0.005])
    cap = simulate_capture(base, img, model=dataclasses.replace(base.model, background="plane"),
                           ll=true_ll, scale=[2.0e6, 1.5e6, 1.0e6],
                           background=[[3e4, 2e3, -1e3], [2e4, 0.0, 1e3], [1e4, 1e3, 0.0]],
                           sigma=[20.0, 20.0, 20.0], subdivide=2, rng=0)
    return cap, true_ll


def test_tikhonov_fit_closed_form_equals_a_direct_solve():
    rng = np.random.default_rng(0)
    A = rng.random((60, 12))
    B = np.column_stack([np.ones(60), np.linspace(-1, 1, 60)])
    y = A @ rng.random(12) + B @ [5.0, 2.0] + 0.01 * rng.standard_normal(60)
    Q = orthonormal(B)
    spec = Spectrum.of(A, Q)
    f = tikhonov_fit(spec, A, Q, y, lam_rel=1e-3)
    Ap, yp = project_out(Q, A), project_out(Q, y)
    lam = 1e-3 * spec.s2[0]
    x = np.linalg.solve(Ap.T @ Ap + lam * np.eye(12), Ap.T @ yp)
    assert np.allclose(f["x"], x, rtol=1e-8)
    assert np.isclose(f["rss"], np.sum((yp - Ap @ x) ** 2), rtol=1e-8)
    H = Ap @ np.linalg.solve(Ap.T @ Ap + lam * np.eye(12), Ap.T)
    assert np.isclose(f["df"], np.trace(H), rtol=1e-8) and f["parameters"] == f["df"] + 2
    # eliminating the background = fitting its coefficients as free unknowns (lam -> 0)
    free = np.linalg.lstsq(np.column_stack([A, B]), y, rcond=None)
    g = tikhonov_fit(spec, A, Q, y, lam_rel=1e-14)
    assert np.isclose(g["rss"], free[1][0], rtol=1e-6)
    assert np.isclose(g["background_mean"], (B @ free[0][12:]).mean(), rtol=1e-4)


def test_truth_fit_recovers_scale_and_background(simulated):
    cap, true_ll = simulated
    import forward

    A = forward.build_ltm(cap.scene_for(ll=true_ll), "intensity").dense()
    B = background_basis(cap.scene, "plane")
    tf = truth_fit(A, cap.measurements[0], cap.truth_unknowns(0), B)
    # the simulator's finer grid (2 x 2 points per block and cell) differs from the LTM's
    # sample points a little (shadow edges across 2.5 cm blocks): a few per cent
    assert np.isclose(tf["scale"], 2.0e6, rtol=0.05) and tf["relative_residual"] < 0.08


def test_model_selection_finds_the_simulated_terms(simulated):
    cap, true_ll = simulated
    base = dataclasses.replace(cap.model, background="constant", occluder="square")
    sel = select_capture_model(cap, base, ll=true_ll, factors={
        "background": ("none", "constant", "plane"),
        "occluder": ("none", "square", "chair")}, passes=1)
    assert sel.model.background == "plane" and sel.model.occluder == "chair"
    assert len(sel.tried) == 5 and {s["factor"] for s in sel.steps} == {"background", "occluder"}
    fits = {(c.model.background, c.model.occluder): c for c in sel.tried}
    assert fits[("plane", "chair")].bic < fits[("plane", "square")].bic < fits[("constant", "square")].bic
    row = sel.as_dict()["tried"][0]
    assert {"aic", "bic", "parameters", "channels"} <= set(row)
    one = fit_capture_model(cap, sel.model, ll=true_ll, channels=[1])
    assert len(one.channels) == 1


def _localised(cap, model, true_ll, **kw):
    box = tuple((c - 0.03, c + 0.03) for c in true_ll)
    return localise_occluder(cap, model, box=box, stages=((0.03, None, 1, 1),), wall_bin=1, **kw)


def test_localisation_machinery_on_the_models_own_data(simulated, tmp_path):
    """Data made by the inverting model itself (no discretisation mismatch): the search must
    land on the position (grid, Nelder-Mead, Hessian)."""
    cap, true_ll = simulated
    model = dataclasses.replace(cap.model, background="plane", samples=1)
    own = simulate_capture(cap, cap.truth, model=model, ll=true_ll, scale=[1e6] * 3,
                           background=[[1e4, 0.0, 0.0]] * 3, subdivide=1)
    est = _localised(own, model, true_ll)
    assert np.linalg.norm(est.ll - true_ll) < 0.003, est.ll - true_ll  # 6 mm response surface
    d = est.as_dict(cap.occluder_ll)
    assert np.isclose(d["distance"], np.linalg.norm(est.ll - cap.occluder_ll))
    assert est.per_channel.shape == (3, 3) and np.all(np.isfinite(est.std))
    assert [s["stage"] for s in est.stages][:2] == ["grid", "response surface"]


@pytest.mark.slow
def test_localisation_on_honest_data_needs_enough_block_samples(simulated):
    """Data of the honest simulator (4 x 4 points per block, wall cells averaged): with 4 x 4
    sample points the model finds the position within 3 mm; with 2 x 2 its shadows'
    penumbrae are coarser and the depth (y) comes out short (measured with Nelder-Mead:
    -12 mm on these 2.5 cm blocks)."""
    cap, true_ll = simulated
    good = _localised(cap, dataclasses.replace(cap.model, background="plane", samples=4), true_ll)
    assert np.linalg.norm(good.ll - true_ll) < 0.003, good.ll - true_ll
    coarse = _localised(cap, dataclasses.replace(cap.model, background="plane", samples=2), true_ll)
    assert coarse.ll[1] - true_ll[1] < -0.005


def test_capture_problem_is_the_full_projected_least_squares(simulated):
    from polnlos_opt.problem.capture import (background_fit, capture_problem, capture_system,
                                             image_scores)

    cap, true_ll = simulated
    model = dataclasses.replace(cap.model, background="plane")
    system = capture_system(cap, model, true_ll)
    p = capture_problem(system, 1, lam=1e-6)
    assert p.A.shape == (p.n, p.n) and p.meta["background_parameters"] == 3
    x = np.random.default_rng(1).random(p.n) * p.I_max / 100
    Q = orthonormal(system.B)
    r = project_out(Q, cap.measurements[1] - system.A @ x)
    full = float(r @ r) + p.lam * float(x @ x)
    assert np.isclose(p.objective(x), full, rtol=1e-9)
    # the truth scaled by the fitted scale explains the data; scores are scale-free
    assert np.isclose(p.meta["x_true_scale"], 1.5e6, rtol=0.05)
    s = image_scores(3.0 * cap.truth_unknowns(1), cap.truth_unknowns(1), i_max=p.I_max)
    assert np.isclose(s["error_after_scale"], 0.0, atol=1e-12) and np.isclose(s["correlation"], 1.0)
    assert s["at_upper"] == 0 and p.I_max > 5 * p.x_true.max()  # 20 x the mean level
    bg = background_fit(system, 1, p.x_true)
    assert np.isclose(bg["mean"], 2e4, rtol=0.05)
