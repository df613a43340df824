"""Total variation in the one problem definition (issue 11): operator, objective, certificate,
problem files, backends and the weight rule. Small problems only."""

import importlib
import math
import re
import sys
from pathlib import Path

import numpy as np
import pytest

import forward
from polnlos_opt import backends
from polnlos_opt.problem import Problem, ProblemError, tikhonov_weights
from polnlos_opt.problem.assemble import make_problem
from polnlos_opt.problem.io import load_problem, save_problem
from polnlos_opt.problem.regularisers import (gradient_operator, shrink_groups, total_variation,
                                              tv_operator)
from polnlos_opt.problem.weights import (CurvePoint, discrepancy_weight, lcurve_weight,
                                         quasi_optimal_weight, reweighted, weight_curve)
from polnlos_opt.solvers import SolverOptions

TV_BACKENDS = ("admm", "clarabel", "ipopt", "pdhg", "fista")


def _tv_problem(seed=0, tv_weight=0.05, comps=(0,), shape=(3, 4), c=3) -> Problem:
    rng = np.random.default_rng(seed)
    P = shape[0] * shape[1]
    A = rng.random((2 * P * c, P * c))
    x = np.zeros((P, c))
    x[:, 0] = np.where(np.arange(P) % shape[1] < shape[1] // 2, 0.2, 0.8)
    if c > 1:
        x[:, 1] = 0.3 * x[:, 0]
    x = x.ravel()
    return Problem(A=A, y=A @ x + 0.02 * rng.standard_normal(A.shape[0]), n_components=c,
                   I_max=1.0, rho_max=0.6, lam=1e-4, tikhonov_diag=tikhonov_weights(P, c, "s0"),
                   image_shape=shape, x_true=x, tv_weight=tv_weight, tv_components=comps)


@pytest.fixture(scope="module")
def glossy_tv():
    return make_problem(forward.load_scene("glossy-close-tiny"), "linear", noise=1e-3, seed=2,
                        lam=1e-6, tv_weight=1e-3)


def gradient(image: np.ndarray) -> np.ndarray:
    """(rows, cols, 2) forward differences of a 2-D image (the matrix-free D)."""
    v = np.asarray(image, float)
    out = np.zeros(v.shape + (2,))
    out[:-1, :, 0] = v[1:] - v[:-1]
    out[:, :-1, 1] = v[:, 1:] - v[:, :-1]
    return out


def gradient_adjoint(field: np.ndarray) -> np.ndarray:
    """The matrix-free D^T of a (rows, cols, 2) field (minus the divergence), (rows, cols)."""
    g = np.asarray(field, float)
    out = np.zeros(g.shape[:2])
    out[:-1] -= g[:-1, :, 0]
    out[1:] += g[:-1, :, 0]
    out[:, :-1] -= g[:, :-1, 1]
    out[:, 1:] += g[:, :-1, 1]
    return out


# --- operator --------------------------------------------------------------------------
@pytest.mark.parametrize("shape", [(1, 5), (4, 1), (3, 4), (6, 6)])
def test_gradient_matrix_matches_matrix_free_and_its_adjoint(shape):
    rng = np.random.default_rng(1)
    v, g = rng.standard_normal(shape), rng.standard_normal(shape + (2,))
    D = gradient_operator(shape)
    assert np.allclose(D @ v.ravel(), gradient(v).ravel())
    assert np.allclose(D.T @ g.ravel(), gradient_adjoint(g).ravel())
    assert math.isclose(float(g.ravel() @ (D @ v.ravel())),
                        float(v.ravel() @ gradient_adjoint(g).ravel()), rel_tol=1e-12)
    assert np.linalg.norm(D.toarray(), 2) ** 2 <= 8.0 + 1e-12


def test_tv_of_a_step_is_its_edge_length():
    img = np.zeros((4, 5))
    img[:, 2:] = 1.0  # one vertical edge, 4 pixels long, height 1
    op = tv_operator((4, 5), 1, (0,))
    assert total_variation(img.ravel(), op) == pytest.approx(4.0)
    assert total_variation(np.ones(20), op) == 0.0


def test_shrink_is_the_prox_moreau_identity():
    rng = np.random.default_rng(2)
    v, t = rng.standard_normal(10), 0.7
    prox = shrink_groups(v, t)
    from polnlos_opt.problem.regularisers import project_groups
    assert np.allclose(prox + project_groups(v, t), v)  # Moreau: v = prox + P_{ball}(v)


# --- objective, epigraph, certificate ------------------------------------------------------
def test_objective_adds_the_weighted_tv_and_equals_its_epigraph_form():
    p = _tv_problem()
    rng = np.random.default_rng(3)
    x = p.project(rng.random(p.n))
    plain = Problem(**{**{k: getattr(p, k) for k in ("A", "y", "n_components", "I_max",
                                                     "rho_max", "lam", "tikhonov_diag",
                                                     "image_shape")}})
    assert p.objective(x) == pytest.approx(plain.objective(x) + p.tv_weight
                                           * p.total_variation(x), rel=1e-12)
    res = backends.run(p, "clarabel", SolverOptions(tol=1e-10))
    assert res.status == "optimal", res.message
    epigraph = p.alpha ** 2 * res.info["epigraph_objective_scaled"]  # min over t of the cone form
    assert epigraph == pytest.approx(res.objective, rel=1e-7)


def test_certified_gap_bounds_the_true_gap_and_vanishes_at_the_optimum():
    p = _tv_problem()
    ref = backends.run(p, "clarabel", SolverOptions(tol=1e-10))
    assert p.optimality(ref.x) < 1e-6  # TV problems: optimality is the certified gap
    rng = np.random.default_rng(4)
    x = p.project(ref.x + 0.05 * rng.standard_normal(p.n))
    assert p.certified_gap(x) >= p.relative_gap(x, ref.objective) > 0


def test_gradient_is_the_derivative_where_tv_is_smooth():
    p = _tv_problem()
    rng = np.random.default_rng(5)
    x, d = rng.random(p.n), rng.standard_normal(p.n)
    h = 1e-6
    fd = (p.objective(x + h * d) - p.objective(x - h * d)) / (2 * h)
    assert fd == pytest.approx(float(p.gradient(x) @ d), rel=1e-5)


@pytest.mark.parametrize("field, value, match", [
    ("tv_weight", -1.0, "tv_weight"), ("tv_weight", float("nan"), "tv_weight"),
    ("tv_components", ("s3",), "tv_components"), ("tv_components", (5,), "tv_components"),
    ("tv_components", (), "tv_components"), ("tv_components", ("s0", "s0"), "tv_components"),
    ("image_shape", (), "image_shape")])
def test_invalid_tv_fields_name_the_field(field, value, match):
    kw = {k: getattr(_tv_problem(), k) for k in ("A", "y", "n_components", "I_max", "rho_max",
                                                 "lam", "tikhonov_diag", "image_shape",
                                                 "tv_weight", "tv_components")}
    kw[field] = value
    with pytest.raises(ProblemError, match=match):
        Problem(**kw)


# --- problem files ---------------------------------------------------------------------
@pytest.mark.parametrize("suffix", [".npz", ".mat"])
def test_tv_problem_round_trips(tmp_path, suffix):
    p = _tv_problem(comps=("s0", "s1"))
    q = load_problem(save_problem(p, tmp_path / f"p{suffix}"))
    assert q.tv_weight == p.tv_weight and q.tv_components == (0, 1)
    x = np.random.default_rng(6).random(p.n)
    assert q.objective(x) == pytest.approx(p.objective(x), rel=1e-14)


def test_schema_1_file_without_tv_loads_as_tikhonov(tmp_path):
    p = _tv_problem(tv_weight=0.0)
    from polnlos_opt.problem.io import problem_arrays
    arrays = {k: v for k, v in problem_arrays(p).items()
              if k not in ("tv_weight", "tv_components", "noise_std", "a_norm")}
    arrays["schema_version"] = np.int64(1)
    np.savez(tmp_path / "old.npz", **arrays)
    q = load_problem(tmp_path / "old.npz")
    assert q.tv_weight == 0.0 and not q.has_tv


# --- backends --------------------------------------------------------------------------
def test_tv_backends_agree_on_a_tiny_scene(glossy_tv):
    ref = backends.run(glossy_tv, "clarabel", SolverOptions(tol=1e-10))
    assert ref.status == "optimal", ref.message
    for name in TV_BACKENDS:
        res = backends.run(glossy_tv, name, SolverOptions(tol=1e-8, time_limit=30))
        assert res.status == "optimal", (name, res.message)
        assert abs(glossy_tv.relative_gap(res.x, ref.objective)) <= 1e-6, name
        assert glossy_tv.max_violation(res.x) <= 1e-8


def test_admm_certificate_is_honest_on_s012_tv():
    p = _tv_problem(comps=("s0", "s1", "s2"), tv_weight=0.2)
    ref = backends.run(p, "clarabel", SolverOptions(tol=1e-10))
    res = backends.run(p, "admm", SolverOptions(tol=1e-7))
    assert res.status == "optimal"
    assert p.relative_gap(res.x, ref.objective) <= res.info["certified_gap"] + 1e-9


@pytest.mark.parametrize("name", sorted(backends.BACKENDS))
def test_every_backend_solves_or_refuses_a_tv_problem(name):
    p = _tv_problem(shape=(2, 2))
    res = backends.run(p, name, SolverOptions(tol=1e-6, time_limit=20))
    if name in TV_BACKENDS:
        assert res.status == "optimal", res.message
        ref = backends.run(p, "clarabel", SolverOptions(tol=1e-10))
        assert p.relative_gap(res.x, ref.objective) <= 1e-6
    else:
        assert res.status == "unsupported", res.message
        assert re.search("total.variation|TV", res.message), res.message
        assert np.all(np.isnan(res.x))


# --- weight rule -----------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["lam", "tv_weight"])
def test_discrepancy_rule_recovers_the_weight_whose_residual_is_the_noise(kind):
    rng = np.random.default_rng(7)
    P, m = 16, 40
    A = rng.random((m, P))
    x = np.repeat([0.3, 0.9], P // 2)
    p = Problem(A=A, y=A @ x + 0.05 * rng.standard_normal(m), n_components=1, I_max=10.0,
                rho_max=0.6, lam=0.0, tikhonov_diag=np.ones(P), image_shape=(4, 4),
                tv_weight=0.0 if kind == "lam" else 1e-12, x_true=x)
    solve = lambda q: backends.run(q, "clarabel", SolverOptions(tol=1e-10)).x  # noqa: E731
    w_true = 1e-3  # residual strictly increasing here (TV flattens the image fully at ~3e-3)
    q0 = reweighted(p, kind, w_true)
    r0 = float(np.sum((A @ solve(q0) - q0.y) ** 2))
    p.noise_std = np.full(m, math.sqrt(r0 / m))  # the discrepancy is known: it is r0
    choice = discrepancy_weight(p, kind, solve, rtol=0.01)
    assert choice.bracketed
    assert choice.weight == pytest.approx(w_true, rel=0.03)


def test_discrepancy_rule_needs_the_noise():
    p = _tv_problem()
    with pytest.raises(ProblemError, match="noise_std"):
        discrepancy_weight(p, "tv_weight", lambda q: np.zeros(q.n))


def _curve_problem():
    rng = np.random.default_rng(8)
    A = rng.random((40, 16))
    x = np.repeat([0.3, 0.9], 8)
    return Problem(A=A, y=A @ x + 0.05 * rng.standard_normal(40), n_components=1, I_max=10.0,
                   rho_max=0.6, lam=0.0, tikhonov_diag=np.ones(16), image_shape=(4, 4),
                   tv_weight=1e-12, x_true=x)


def test_weight_curve_solves_every_weight_largest_first_and_records_tv():
    p = _curve_problem()
    seen = []

    def solve(q):
        seen.append(q.meta["tv_relative"])
        return np.full(q.n, q.meta["tv_relative"])

    curve = weight_curve(p, "tv_weight", solve, [1e-3, 1e-1, 1e-2, 1e-2])
    assert seen == [1e-1, 1e-2, 1e-3]
    assert [c.weight for c in curve] == [1e-3, 1e-2, 1e-1]
    assert curve[0].penalty == 0.0  # a constant image has no variation
    with pytest.raises(ProblemError, match="weights"):
        weight_curve(p, "tv_weight", solve, [1e-3, 1e-2])


def _points(xs, residuals, penalties):
    return [CurvePoint(10.0 ** -k, np.asarray(x, float), r, q)
            for k, (x, r, q) in enumerate(zip(xs, residuals, penalties))][::-1]


def test_quasi_optimality_picks_the_weight_where_the_solution_moves_least():
    # solutions of weights 1e-4 .. 1: steps 1, 0.5, 0.01, 0.3 between neighbours
    xs = [[0.0], [1.0], [1.5], [1.51], [1.81]]
    curve = _points(xs[::-1], [1.0] * 5, [1.0] * 5)
    choice = quasi_optimal_weight("tv_weight", curve)
    assert choice.weight == pytest.approx(1e-2) and choice.bracketed


def test_lcurve_picks_the_corner_of_an_l():
    # increasing weight: the penalty falls at constant residual, then the residual grows
    residuals = [1.0, 1.01, 1.02, 1.03, 10.0, 100.0]
    penalties = [1000.0, 100.0, 10.0, 1.0, 0.99, 0.98]
    curve = [CurvePoint(10.0 ** (k - 6), np.zeros(1), r, q)
             for k, (r, q) in enumerate(zip(residuals, penalties))]
    assert lcurve_weight("tv_weight", curve).weight == pytest.approx(1e-3)


def test_make_problem_stores_relative_tv_weight():
    p = make_problem(forward.load_scene("tiny"), "linear", noise=1e-3, seed=0, tv_weight=2e-3)
    assert p.tv_weight == pytest.approx(2e-3 * p.a_norm ** 2 * p.I_max)
    assert p.scaled.tv_weight == pytest.approx(2e-3)
    assert p.meta["tv_relative"] == 2e-3 and p.meta["noise_sigma"] > 0


# --- experiment ------------------------------------------------------------------------
def test_experiment_quick_runs_end_to_end(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parent.parent / "experiments"))
    mod = importlib.import_module("tv_regularisers")
    assert mod.main(["--quick", "--out", str(tmp_path)]) == 0
    for ext in ("csv", "md", "png"):
        assert (tmp_path / f"tv_regularisers.{ext}").stat().st_size > 0
    sys.modules.pop("tv_regularisers", None)


def test_clarabel_polish_around_the_solution_keeps_it_and_tightens_the_certificate(glossy_tv):
    """The shifted polish (a solve in the step from the first solution) is a solve of the same
    problem: same objective, feasible, and a certificate no looser than the first one's."""
    import scipy.sparse as sp

    from polnlos_opt.problem.constraints import conic_constraints
    from polnlos_opt.solvers import clarabel_solver as cs

    p = glossy_tv
    sc = p.scaled
    G, h, cones = conic_constraints(p.n_components, p.n_pixels, p.rho_max, p.constraints)
    G, h, cones, n_t = cs.tv_epigraph(p, G, h, cones)
    P = sp.block_diag([cs.upper_csc(sc.gram, 2.0), sp.csc_matrix((n_t, n_t))], format="csc")
    q = np.concatenate([-2.0 * sc.Aty, np.full(n_t, sc.tv_weight)])
    sol, status = cs._clarabel(P, q, G, h, cones, SolverOptions(), 1e-6, 60.0)
    assert status == "Solved"
    gap0 = cs._tv_certificate(sc, sol, np.asarray(sol.x)[:p.n], n_t)
    pol, status2 = cs._shifted_polish(P, q, G, h, cones, SolverOptions(), sol, 60.0)
    u = pol.x[:p.n]
    assert status2 in ("Solved", "AlmostSolved")
    assert np.isclose(pol.obj_val, 0.5 * pol.x @ (P @ pol.x + P.T @ pol.x - P.diagonal() * pol.x)
                      + q @ pol.x, rtol=1e-8, atol=1e-12)
    assert p.max_violation(p.from_scaled(u)) <= 1e-8
    gap = cs._tv_certificate(sc, pol, u, n_t)
    assert gap <= max(gap0, 1e-9) and gap <= 1e-7, (gap0, gap)
