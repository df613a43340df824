"""NLopt (MMA, CCSAQ, L-BFGS for boxes) and SciPy (lsq_linear, trust-constr) backends.

Accuracy each backend is held to on the tiny scene (noise 0.01, seed 1), against Clarabel
(itself accurate to ~1e-8 relative; lsq_linear lands ~1e-8 *below* it):
* box-only models: scipy lsq_linear (bvls) |gap| <= 1e-7 and projected-gradient optimality
  <= 1e-10; nlopt L-BFGS |gap| <= 1e-6 (measured ~1e-8).
* cone models, nlopt MMA / CCSAQ: these crawl on the 8 x 8 monitor (62 of 64 cones active,
  dense ill-conditioned Q against CCSA's separable model; measured relative gap 0.13-0.23 after
  150 evaluations, ~0.1 after 20 s), so they are held to: feasible to 1e-9, never below the
  certified optimum, gap <= 0.5 after 150 evaluations (the start point is at gap ~1e3), and
  gap <= 1e-3 on a 3 x 3 monitor (measured: MMA 5e-6, CCSAQ 1e-4).
* cone models, trust-constr: feasible to 1e-6, gap <= 0.1 after 150 iterations (measured
  1e-2 to 3e-2 after 200).
"""

from functools import lru_cache

import numpy as np
import pytest

import forward
from polnlos_opt.problem import Problem, tikhonov_weights
from polnlos_opt.problem.assemble import make_problem
from polnlos_opt.solvers import SolverOptions, run
from polnlos_opt.solvers import nlopt_solver, scipy_solver
from polnlos_opt.solvers.scipy_solver import (CONE_MAX_UNKNOWNS, _constraint_hessian,
                                              scaled_bounds, smooth_pixel_constraints)

CONE_CASES = [(m, c) for m in ("linear", "full") for c in ("exact", "thesis")]  # rows checks
BOX_CASES = [(m, c) for m in ("intensity", "known-angle") for c in ("exact", "thesis")]


@lru_cache(maxsize=None)
def _ltm(model, monitor_size=None):
    scene = forward.load_scene("tiny")
    if monitor_size:
        scene = scene.with_changes(monitor={"rows": monitor_size, "cols": monitor_size})
    return scene, forward.build_ltm(scene, model)


@lru_cache(maxsize=None)
def tiny(model, constraints, monitor_size=None):
    """(problem, Clarabel objective) for the tiny scene."""
    scene, ltm = _ltm(model, monitor_size)
    p = make_problem(scene, model, noise=0.01, seed=1, constraints=constraints, ltm=ltm)
    ref = run(p, "clarabel")
    assert ref.status == "optimal"
    return p, ref.objective


def check(p, res, f_ref):
    assert np.all(np.isfinite(res.x)), res.message
    return p.relative_gap(res.x, f_ref), p.max_violation(res.x)


# --- the smooth constraint rows, bounds and Jacobians ------------------------------------
@pytest.mark.parametrize("model,constraints", CONE_CASES)
def test_constraint_rows_describe_the_set(model, constraints):
    p, _ = tiny(model, constraints)
    sc, rng = p.scaled, np.random.default_rng(0)
    groups = smooth_pixel_constraints(p)
    lo, hi = scaled_bounds(p)
    for _ in range(5):
        inside = sc.constraints.project(rng.normal(0, 0.7, p.n))
        assert all(np.max(g.value(inside)) <= 1e-12 for g in groups)
        assert np.all(inside >= lo - 1e-12) and np.all(inside <= hi + 1e-12)
        u = rng.normal(0, 0.7, p.n)
        u[0::p.n_components] = np.minimum(np.abs(u[0::p.n_components]), 1.0)  # the box holds
        rows_ok = np.all([g.value(u).reshape(-1, p.n_pixels).max(axis=0) <= 0 for g in groups],
                         axis=0)
        per_pixel = [sc.constraints.max_violation(b) == 0 for b in u.reshape(p.n_pixels, -1)]
        np.testing.assert_array_equal(rows_ok, per_pixel)


@pytest.mark.parametrize("model,constraints", CONE_CASES)
def test_jacobians_and_hessians_match_finite_differences(model, constraints):
    p, _ = tiny(model, constraints)
    rng = np.random.default_rng(1)
    u, du = rng.normal(size=p.n), rng.normal(size=p.n)
    h = 1e-6
    for g in smooth_pixel_constraints(p):
        J = g.sparse_jac(u, p.n)
        fd = (g.value(u + h * du) - g.value(u - h * du)) / (2 * h)
        np.testing.assert_allclose(J @ du, fd, rtol=1e-7, atol=1e-9)
        dense = np.full((g.m, p.n), 7.0)  # stale values must be cleared
        nlopt_solver._dense_jacobian_filler(g, p.n)(dense, u)
        np.testing.assert_array_equal(dense, J.toarray())
        if g.hess_diag is not None:
            v = rng.uniform(size=g.m)
            Hdu = _constraint_hessian(g, v, p.n) @ du
            fd = (g.sparse_jac(u + h * du, p.n) - g.sparse_jac(u - h * du, p.n)).T @ v / (2 * h)
            np.testing.assert_allclose(Hdu, fd, rtol=1e-6, atol=1e-8)


# --- box-only models -----------------------------------------------------------------------
@pytest.mark.parametrize("model,constraints", BOX_CASES)
def test_box_models_agree_with_clarabel(model, constraints):
    p, f_ref = tiny(model, constraints)
    res = run(p, "scipy")
    gap, viol = check(p, res, f_ref)
    assert res.status == "optimal" and "bvls" in res.info["method"], res.message
    assert abs(gap) <= 1e-7 and viol == 0.0
    assert p.optimality(res.x) <= 1e-10
    for name in ("nlopt-mma", "nlopt-ccsaq"):
        res = run(p, name)
        gap, viol = check(p, res, f_ref)
        assert res.status == "optimal" and "L-BFGS" in res.info["algorithm"], res.message
        assert abs(gap) <= 1e-6 and viol <= 1e-9


def test_box_model_can_run_the_named_ccsa_algorithm():
    p, f_ref = tiny("intensity", "exact")
    res = run(p, "nlopt-mma", SolverOptions(max_iter=50, extra={"box_algorithm": "mma"}))
    assert "MMA" in res.info["algorithm"] and res.status == "max_iter"
    assert res.iterations == 50 and p.max_violation(res.x) == 0.0


# --- cone models -----------------------------------------------------------------------------
@pytest.mark.parametrize("name,model,constraints", [
    ("nlopt-mma", "linear", "exact"), ("nlopt-mma", "full", "thesis"),
    ("nlopt-ccsaq", "linear", "thesis"), ("nlopt-ccsaq", "full", "exact")])
def test_nlopt_cone_models_descend_and_stay_feasible(name, model, constraints):
    p, f_ref = tiny(model, constraints)
    res = run(p, name, SolverOptions(max_iter=150, time_limit=30))
    gap, viol = check(p, res, f_ref)
    assert res.status in ("optimal", "max_iter", "time_limit"), res.message
    assert viol <= nlopt_solver.FEASIBILITY_TOL
    assert -1e-7 <= gap <= 0.5
    start = p.objective(p.from_scaled(scipy_solver.start_point(p, SolverOptions())))
    assert (start - f_ref) / f_ref > 100 * gap  # far from the start: real descent
    assert res.trace and res.trace[-1][1] == pytest.approx(res.objective)


@pytest.mark.parametrize("name", ["nlopt-mma", "nlopt-ccsaq"])
def test_nlopt_converges_on_a_small_monitor(name):
    p, f_ref = tiny("linear", "exact", monitor_size=3)
    res = run(p, name, SolverOptions(tol=1e-12, max_iter=20000, time_limit=20))
    gap, viol = check(p, res, f_ref)
    assert viol <= nlopt_solver.FEASIBILITY_TOL and -1e-7 <= gap <= 1e-3, (res.message, gap)


@pytest.mark.parametrize("constraints", ["exact", "thesis"])
def test_trust_constr_cone_models_near_clarabel(constraints):
    p, f_ref = tiny("linear", constraints)
    res = run(p, "scipy", SolverOptions(max_iter=150, time_limit=30))
    gap, viol = check(p, res, f_ref)
    assert res.status in ("optimal", "max_iter", "time_limit"), res.message
    assert res.info["method"] == "trust-constr"
    assert viol <= 1e-6 and -1e-7 <= gap <= 0.1


# --- limits, statuses, refusals -------------------------------------------------------------
@pytest.mark.parametrize("name,model", [("nlopt-mma", "linear"), ("nlopt-ccsaq", "full"),
                                        ("nlopt-mma", "intensity"), ("scipy", "linear")])
def test_tiny_max_iter_reports_max_iter_with_finite_x(name, model):
    p, _ = tiny(model, "thesis")
    res = run(p, name, SolverOptions(max_iter=3))
    assert res.status == "max_iter", res.message
    assert np.all(np.isfinite(res.x)) and np.isfinite(res.objective)
    assert p.max_violation(res.x) <= 1e-9


@pytest.mark.parametrize("name", ["nlopt-ccsaq", "scipy"])
def test_time_limit_is_reported(name):
    p, _ = tiny("full", "exact")
    res = run(p, name, SolverOptions(tol=1e-14, time_limit=0.3))
    assert res.status == "time_limit", res.message
    assert np.all(np.isfinite(res.x)) and res.solve_seconds < 5


def _random_cone_problem(n_pixels, rng):
    n = 3 * n_pixels
    return Problem(A=rng.normal(size=(40, n)), y=rng.normal(size=40), n_components=3, I_max=1.0,
                   rho_max=0.6, lam=1e-3, tikhonov_diag=tikhonov_weights(n_pixels, 3))


def test_scipy_refuses_large_cone_problems():
    rng = np.random.default_rng(2)
    big = _random_cone_problem(CONE_MAX_UNKNOWNS // 3 + 1, rng)
    res = run(big, "scipy")
    assert res.status == "unsupported"
    assert str(CONE_MAX_UNKNOWNS) in res.message and str(big.n) in res.message
    small = _random_cone_problem(CONE_MAX_UNKNOWNS // 3, rng)
    assert scipy_solver.supports(small) == (True, "")
    box = Problem(A=rng.normal(size=(40, 1500)), y=rng.normal(size=40), n_components=1,
                  I_max=1.0, rho_max=0.6, lam=1e-3, tikhonov_diag=np.ones(1500))
    assert scipy_solver.supports(box)[0]


def test_bad_options_are_recorded_failures():
    p, _ = tiny("linear", "exact")
    res = run(p, "nlopt-mma", SolverOptions(extra={"warm": 1}))
    assert res.status == "failed" and "warm" in res.message
    res = run(p, "nlopt-ccsaq", SolverOptions(extra={"x0": np.zeros(3)}))
    assert res.status == "failed" and "x0" in res.message
    assert not nlopt_solver.supports_named(p, "nlopt-slsqp")[0]


def test_nlopt_warm_start_from_the_optimum_stays_there():
    p, f_ref = tiny("linear", "thesis")
    x_ref = run(p, "clarabel").x
    res = run(p, "nlopt-ccsaq", SolverOptions(max_iter=20, extra={"x0": x_ref}))
    gap, viol = check(p, res, f_ref)
    assert abs(gap) <= 1e-6 and viol <= nlopt_solver.FEASIBILITY_TOL, gap
