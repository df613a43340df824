"""ADMM backends against the certified Clarabel reference, on the tiny scene.

``admm`` must agree with Clarabel (relative objective gap <= 1e-6, max violation <= 1e-8) on
every model and both constraint sets; ``admm-thesis`` (the thesis's clipping ADMM) must return a
clipped-feasible point whose gap is finite and recorded, never better than the optimum. Limits,
traces, option errors and the building blocks (exact thesis-set projection, support function,
low-rank Woodbury solve, Anderson) are tested directly.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

import forward
from polnlos_opt.problem.constraints import ThesisConstraints, make_constraints, project_thesis_set
from polnlos_opt.problem.assemble import make_problem
from polnlos_opt.solvers import SolverOptions, run
from polnlos_opt.solvers import admm, admm_parts, admm_tv

MODELS = ("linear", "intensity", "known-angle", "full")
SETS = ("exact", "thesis")
CASES = [(m, c) for m in MODELS for c in SETS]

_cache: dict = {}


def tiny_problem(model: str, constraints: str):
    """(problem, clarabel result), built once per case (seeded noise 0.01)."""
    key = (model, constraints)
    if key not in _cache:
        scene = forward.load_scene("tiny")
        p = make_problem(scene, model, noise=0.01, seed=3, constraints=constraints)
        ref = run(p, "clarabel", SolverOptions())
        assert ref.status == "optimal", ref.message
        _cache[key] = (p, ref)
    return _cache[key]


# --- agreement with the reference --------------------------------------------------------
@pytest.mark.parametrize("model,constraints", CASES)
def test_admm_matches_clarabel(model, constraints, record_property):
    p, ref = tiny_problem(model, constraints)
    res = run(p, "admm", SolverOptions())
    assert res.status == "optimal", res.message
    gap = p.relative_gap(res.x, ref.objective)
    record_property("admm_gap", gap)
    assert abs(gap) <= 1e-6
    assert p.max_violation(res.x) <= 1e-8
    # the certificate bounds the true gap from above (f* <= clarabel's objective)
    assert res.info["certified_gap"] >= gap - 1e-9


@pytest.mark.parametrize("model,constraints", CASES)
def test_admm_thesis_runs_and_gap_is_recorded(model, constraints, record_property):
    p, ref = tiny_problem(model, constraints)
    res = run(p, "admm-thesis", SolverOptions(max_iter=300))
    assert res.status in ("optimal", "max_iter"), res.message
    gap = p.relative_gap(res.x, ref.objective)
    record_property("admm_thesis_gap", gap)
    assert np.isfinite(gap)
    assert gap >= -1e-6  # a feasible point cannot beat the optimum
    assert p.max_violation(res.x) <= 1e-12
    np.testing.assert_allclose(p.constraint_set.clip(res.x), res.x, atol=1e-15)


def test_admm_thesis_is_not_the_exact_method():
    """The clipping ADMM stalls measurably above the optimum where the exact ADMM does not."""
    p, ref = tiny_problem("linear", "exact")
    res = run(p, "admm-thesis", SolverOptions(max_iter=300))
    assert p.relative_gap(res.x, ref.objective) > 1e-4


def test_admm_thesis_printed_dual_sign_diverges():
    p, _ = tiny_problem("linear", "exact")
    res = run(p, "admm-thesis", SolverOptions(max_iter=3000, extra={"dual_update": "as-printed"}))
    assert res.status == "failed"
    assert "diverged" in res.message


# --- limits, traces, options -------------------------------------------------------------
@pytest.mark.parametrize("backend,keys", [("admm", ("r_prim", "r_dual", "certified_gap")),
                                          ("admm-thesis", ("c_norm", "dz_norm"))])
def test_max_iter_returns_best_iterate(backend, keys):
    p, _ = tiny_problem("linear", "exact")
    res = run(p, backend, SolverOptions(max_iter=3))
    assert res.status == "max_iter"
    assert res.iterations == 3
    assert np.all(np.isfinite(res.x)) and np.isfinite(res.objective)
    assert p.max_violation(res.x) <= 1e-12
    for key in keys:
        assert key in res.info and np.isfinite(res.info[key])


@pytest.mark.parametrize("backend", ["admm", "admm-thesis"])
def test_time_limit(backend):
    p, _ = tiny_problem("full", "thesis")
    res = run(p, backend, SolverOptions(time_limit=1e-9))
    assert res.status == "time_limit"
    assert np.all(np.isfinite(res.x))


@pytest.mark.parametrize("backend", ["admm", "admm-thesis"])
def test_trace_is_nonempty_and_times_increase(backend):
    p, _ = tiny_problem("linear", "thesis")
    res = run(p, backend, SolverOptions(max_iter=200))
    t = np.array([s[0] for s in res.trace])
    assert t.size >= 5
    assert np.all(np.diff(t) > 0)
    assert all(np.isfinite(s[1]) and s[2] <= 1e-12 for s in res.trace)
    # the last sample is the returned point
    assert res.trace[-1][1] == pytest.approx(res.objective, rel=1e-12)


def test_no_trace_when_disabled():
    p, _ = tiny_problem("linear", "exact")
    assert run(p, "admm", SolverOptions(trace=False)).trace == []


@pytest.mark.parametrize("factor", ["eig", "chol"])
def test_factorisations_agree(factor):
    p, ref = tiny_problem("full", "exact")
    res = run(p, "admm", SolverOptions(extra={"factor": factor}))
    assert res.status == "optimal"
    assert abs(p.relative_gap(res.x, ref.objective)) <= 1e-6
    assert res.info["factor"] == factor


def test_without_acceleration_still_converges():
    p, ref = tiny_problem("linear", "exact")
    res = run(p, "admm", SolverOptions(extra={"anderson": 0, "alpha": 1.0}))
    assert res.status == "optimal"
    assert abs(p.relative_gap(res.x, ref.objective)) <= 1e-6


def test_warm_start_from_the_optimum_is_fast():
    p, ref = tiny_problem("linear", "exact")
    cold = run(p, "admm", SolverOptions())
    warm = run(p, "admm", SolverOptions(extra={"x0": ref.x}))
    assert warm.status == "optimal"
    assert warm.iterations < cold.iterations
    assert abs(p.relative_gap(warm.x, ref.objective)) <= 1e-6


@pytest.mark.parametrize("backend,extra,word", [
    ("admm", {"factor": "qr"}, "factor"), ("admm", {"alpha": 2.5}, "alpha"),
    ("admm", {"rho0": -1.0}, "rho0"), ("admm", {"bogus": 1}, "bogus"),
    ("admm", {"x0": np.zeros(3)}, "x0"), ("admm", {"tv_factor": "qr"}, "tv_factor"),
    ("admm-thesis", {"mu0": 0.0}, "mu0"), ("admm-thesis", {"beta": 0.5}, "beta"),
    ("admm-thesis", {"dual_update": "up"}, "dual_update")])
def test_bad_admm_options_are_reported(backend, extra, word):
    p, _ = tiny_problem("linear", "exact")
    res = run(p, backend, SolverOptions(extra=extra))
    assert res.status == "failed"
    assert word in res.message


# --- building blocks ---------------------------------------------------------------------
@pytest.mark.parametrize("c", [3, 4])
def test_thesis_projection_is_exact(c):
    """Feasible, satisfies the projection inequality, and never farther than Dykstra's point."""
    rng = np.random.default_rng(c)
    rho = 0.6
    K = ThesisConstraints(c, 1.0, rho)
    pts = rng.normal(0.0, 1.0, (400, c)) + np.r_[0.5, np.zeros(c - 1)]
    P = project_thesis_set(pts.ravel(), c, rho, 1.0).reshape(-1, c)
    assert K.max_violation(P.ravel()) <= 1e-14
    feasible = K.clip(rng.normal(0.0, 1.0, (300, c)).ravel() + np.tile(np.r_[0.5, np.zeros(c - 1)],
                                                                     300)).reshape(-1, c)
    vi = np.einsum("ij,kj->ik", pts - P, feasible) - np.sum((pts - P) * P, axis=1)[:, None]
    assert np.max(vi) <= 1e-12  # (p - P(p)) . (q - P(p)) <= 0 for every feasible q
    dyk = K.project(pts.ravel()).reshape(-1, c)
    d_ours = np.linalg.norm(P - pts, axis=1)
    d_dyk = np.linalg.norm(dyk - pts, axis=1)
    assert np.all(d_ours <= d_dyk + 1e-12)
    inside = K.clip(pts.ravel())
    np.testing.assert_allclose(project_thesis_set(inside, c, rho, 1.0), inside, atol=1e-15)


@pytest.mark.parametrize("name,c", [("exact", 1), ("exact", 3), ("exact", 4), ("thesis", 3),
                                    ("thesis", 4)])
def test_support_function_is_the_max_over_the_set(name, c):
    rng = np.random.default_rng(7)
    K = make_constraints(name, c, 1.0, 0.6)
    y = rng.normal(size=5 * c)
    sigma = admm.support_function(K, y)
    samples = K.clip(rng.uniform(-1.5, 1.5, (20000, 5 * c)).reshape(-1)).reshape(20000, 5 * c)
    assert np.max(samples @ y) <= sigma + 1e-12  # an upper bound over the set
    # and attained: the projection of a point far along y maximises y . u over the compact set
    far = admm_parts.projector(K)(1e7 * y)
    assert K.max_violation(far) <= 1e-12
    assert far @ y == pytest.approx(sigma, rel=1e-6, abs=1e-12)


def test_lowrank_woodbury_solve_is_exact_for_every_rho():
    rng = np.random.default_rng(1)
    B = rng.normal(size=(30, 60))
    Q = B.T @ B / 30  # rank 30 of 60
    solver = admm.make_gram_solver(Q, "lowrank", 1e-13)
    assert solver.rank == 30
    E = Q - solver.M @ solver.M.T
    assert np.linalg.eigvalsh(E).min() >= -1e-12 and np.abs(E).max() <= 1e-10
    v = rng.normal(size=60)
    for rho in (1e-6, 1e-3, 1.0, 1e3):
        exact = np.linalg.solve(2 * Q + rho * np.eye(60), v)
        np.testing.assert_allclose(solver.solve(v, rho), exact, rtol=1e-6,
                                   atol=1e-8 * np.abs(exact).max())
    assert solver.quad(v) == pytest.approx(v @ Q @ v, rel=1e-10)


def test_tv_split_woodbury_solve_is_exact_for_every_rho():
    rng = np.random.default_rng(4)
    B = rng.normal(size=(8, 60))
    F = B.T / 3  # A^T A = F F^T of rank 8
    diag = np.where(np.arange(60) % 3 == 0, 1e-3, 0.0)  # Tikhonov on s0 only
    D = sp.random(40, 60, density=0.1, random_state=5, format="csr")
    H = (D.T @ D).toarray()
    solver = admm_tv.TVSplitSolver(F, diag, D.T @ D)
    v = rng.normal(size=60)
    for rho in (1e-5, 1e-2, 10.0):
        exact = np.linalg.solve(2 * (F @ F.T + np.diag(diag)) + rho * (np.eye(60) + H), v)
        np.testing.assert_allclose(solver.solve(v, rho), exact, rtol=1e-8,
                                   atol=1e-10 * np.abs(exact).max())
    assert solver.factorisations == 3
    assert solver.quad(v) == pytest.approx(v @ (F @ F.T + np.diag(diag)) @ v, rel=1e-12)
    np.testing.assert_allclose(solver.gram_times(v), (F @ F.T + np.diag(diag)) @ v, rtol=1e-12)


@pytest.mark.parametrize("tv_factor", admm.TV_FACTORS)
def test_tv_factorisations_reach_the_certified_optimum(tv_factor):
    p = make_problem(forward.load_scene("glossy-close-tiny"), "linear", noise=1e-3, seed=2,
                     lam=1e-6, tv_weight=1e-3)
    ref = run(p, "clarabel", SolverOptions(tol=1e-10))
    res = run(p, "admm", SolverOptions(tol=1e-7, extra={"tv_factor": tv_factor}))
    assert res.status == "optimal", res.message
    assert res.info["factor"] == {"auto": "dense", "dense": "dense", "split": "split",
                                  "spectral": "lowrank"}[tv_factor]
    assert res.info["certified_gap"] <= 1e-7
    assert p.relative_gap(res.x, ref.objective) <= res.info["certified_gap"] + 1e-9


def test_anderson_solves_a_linear_fixed_point_fast():
    rng = np.random.default_rng(2)
    G = rng.normal(size=(20, 20))
    G = 0.95 * G / np.linalg.norm(G, 2)  # contraction, slow for plain iteration
    c = rng.normal(size=20)
    fixed = np.linalg.solve(np.eye(20) - G, c)
    acc = admm_parts.Anderson(20)
    s = np.zeros(20)
    for _ in range(25):
        s = acc.extrapolate(s, G @ s + c)
    assert np.linalg.norm(s - fixed) <= 1e-8 * np.linalg.norm(fixed)


def test_admm_matches_clarabel_on_the_thesis_scene_at_15_by_15():
    """The fast version of the thesis-scale check below: the thesis scene (its matt wall
    and geometry: the LTM that carries almost no image) regridded to 15 x 15 pixels over the
    same screen (675 unknowns, 20 x 20 patches). admm agrees with Clarabel to 1e-6 and is
    verified independently against the certified reference (measured: admm 2e-9 below
    Clarabel's objective, 0.1 s against 1 s)."""
    from forward.report import regridded_scene
    from polnlos_opt.bench.reference import certified_reference
    from polnlos_opt.problem.check import answer_verdict

    p = make_problem(regridded_scene(forward.load_scene("thesis"), 15, 15), "linear",
                     noise=0.01, seed=0)
    assert p.n == 675
    ref = run(p, "clarabel", SolverOptions(time_limit=120))
    res = run(p, "admm", SolverOptions(time_limit=60))
    assert res.status == "optimal", res.message
    assert abs(p.relative_gap(res.x, ref.objective)) <= 1e-6
    assert p.max_violation(res.x) <= 1e-8
    cert = certified_reference(p, time_limit=60, target=1e-7)
    v = answer_verdict(p, res.x, res.status, "mid", reference=cert)
    assert v["verified"], v["reason"]


@pytest.mark.slow
def test_admm_matches_clarabel_on_the_thesis_scene():
    p = make_problem(forward.load_scene("thesis"), "linear", noise=0.01, seed=0)
    ref = run(p, "clarabel", SolverOptions(time_limit=300))
    res = run(p, "admm", SolverOptions(time_limit=120))
    assert res.status == "optimal", res.message
    assert abs(p.relative_gap(res.x, ref.objective)) <= 1e-6
    assert p.max_violation(res.x) <= 1e-8


@pytest.mark.parametrize("factor", ["lowrank", "lowrank-panels"])
def test_a_truncated_factor_is_not_called_optimal(factor):
    """Residuals that converge to the truncated factor's own problem are not an optimum of the
    real one: status failed, naming rank_tol (before: ``optimal`` at certified gap 0.33)."""
    p, _ = tiny_problem("linear", "exact")
    res = run(p, "admm", SolverOptions(tol=1e-8, extra={"factor": factor, "rank_tol": 1e-4}))
    assert res.info["rank"] < p.n
    assert res.status == "failed" and "rank_tol" in res.message
    assert res.info["certified_gap"] > 1e-2
    exact = run(p, "admm", SolverOptions(tol=1e-8, extra={"factor": factor}))
    assert exact.status == "optimal" and exact.info["certified_gap"] <= 1e-6
