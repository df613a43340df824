"""The first-order TV backends and what they share (issue 33): the certificate at a dual point
(problem.certificate.certify_at), the active-set Newton polish and its dual repair
(solvers/tv_polish.py), admm's and pdhg's stopping on the verdict's certificate, the weight
search's sharing, the reference that takes a certified answer, admm's float32 increments on a
wide A. Small problems only."""

import numpy as np
import pytest

import forward
from polnlos_opt import backends
from polnlos_opt.bench.reference import certified_reference
from polnlos_opt.problem import Problem, tikhonov_weights
from polnlos_opt.problem.assemble import make_problem
from polnlos_opt.problem.certificate import certify, certify_at
from polnlos_opt.problem.weights import reweighted
from polnlos_opt.solvers import SolverOptions
from polnlos_opt.solvers.admm_linalg import WideFactorSolver
from polnlos_opt.solvers.tv_polish import certified_gap, polish_tv, repair_dual
from polnlos_opt.problem.spec import ProblemSpec
from polnlos_opt.solvers.weight_search import WeightSearch


@pytest.fixture(scope="module")
def glossy_tv():
    """glossy-close-tiny (4 x 4 monitor) TV problem at black level 0: a black region."""
    scene = forward.load_scene("glossy-close-tiny").with_changes(monitor={"black_level": 0.0})
    return make_problem(scene, "linear", noise=1e-3, seed=1, lam=1e-7, tv_weight=1e-4)


@pytest.fixture(scope="module")
def reference(glossy_tv):
    return backends.run(glossy_tv, "clarabel", SolverOptions(tol=1e-10))


def test_certify_at_is_a_valid_bound_for_any_dual_point(glossy_tv, reference):
    p = glossy_tv
    f_star = reference.objective
    rng = np.random.default_rng(0)
    x = p.project(reference.x + 1e-3 * p.I_max * rng.standard_normal(p.n))
    for v in (x, reference.x, x + 0.1 * p.I_max * rng.standard_normal(p.n)):
        for tv_dual in (None, reference.info["tv_dual"], rng.standard_normal(p.scaled.tv_op.shape[0])):
            c = certify_at(p, x, v, tv_dual)
            assert c.bound <= f_star * (1 + 1e-9), (c.bound, f_star)
            assert c.certified_gap >= 0 and c.objective == pytest.approx(p.objective(x), rel=1e-12)
    # at v = x it is the bound certify() evaluates with the same TV dual
    d = reference.info["tv_dual"]
    assert certify_at(p, x, x, d).bound == pytest.approx(certify(p, x, tv_dual=d).bound, rel=1e-9) \
        or certify_at(p, x, x, d).bound <= certify(p, x, tv_dual=d).bound


@pytest.mark.parametrize("name", ["admm", "pdhg"])
def test_first_order_tv_backends_stop_on_the_verdicts_certificate(name, glossy_tv, reference):
    p = glossy_tv
    res = backends.run(p, name, SolverOptions(tol=1e-7, time_limit=30))
    assert res.status == "optimal", res.message
    # the certificate it claims is the one recomputed independently from what it returns
    v = res.info["dual_point"] if res.info["dual_point"] is not None else res.x
    c = certify_at(p, res.x, v, res.info["tv_dual"])
    assert c.certified_gap <= 1e-7
    assert res.info["certified_gap"] == pytest.approx(c.certified_gap, rel=1e-6, abs=1e-15)
    assert p.relative_gap(res.x, reference.objective) <= c.certified_gap + 1e-12
    assert p.max_violation(res.x) <= 1e-15


def test_polish_converges_from_an_admm_iterate_and_never_worsens(glossy_tv):
    p = glossy_tv
    sc = p.scaled
    r = backends.run(p, "admm", SolverOptions(tol=1e-12, max_iter=150, extra={"polish": False}))
    u, dual = p.to_scaled(r.x), r.info["tv_dual"]
    start = certified_gap(sc, u, dual)[0]
    res = polish_tv(sc, u, dual, target=1e-10)
    assert res.gap <= start
    assert res.gap <= 1e-8, res.history
    assert sc.constraints.max_violation(res.u) <= 1e-15
    assert res.gap == pytest.approx(certified_gap(sc, res.u, res.p)[0], rel=1e-3, abs=1e-10)


def test_dual_repair_certifies_a_flat_black_region():
    """Two dark pixels held at the apex of their cones by data that push s0 down: the TV dual
    between them is free; a bad choice leaves a support term, the repair removes it."""
    P, c = 2, 3
    A = np.eye(P * c)
    y = np.zeros(P * c)
    y[0], y[3] = -1.0, -0.2  # the data push both s0 below 0
    p = Problem(A=A, y=y, n_components=c, I_max=1.0, rho_max=0.6, lam=0.0,
                tikhonov_diag=tikhonov_weights(P, c, "s0"), image_shape=(1, 2), tv_weight=0.5)
    sc = p.scaled
    u = np.zeros(P * c)  # the optimum: both at the apex
    n_rows = sc.tv_op.shape[0]
    bad = np.full(n_rows, 0.0)
    bad[1] = sc.tv_weight  # a dual that pushes the second pixel up
    g_bad = certified_gap(sc, u, bad)[0]
    fixed = repair_dual(sc, u, bad)
    assert certified_gap(sc, u, fixed)[0] <= min(g_bad, 1e-12)


def test_weight_search_shares_q_and_the_tv_factorisation():
    base = make_problem(forward.load_scene("glossy-close-tiny").with_changes(
        monitor={"black_level": 0.0}), "linear", noise=1e-3, seed=1, lam=1e-7, tv_weight=1e-4)
    search = WeightSearch("tv_weight", tol=1e-4)
    copies = [reweighted(base, "tv_weight", w) for w in (1e-4, 1e-5)]
    xs = [search(q) for q in copies]
    assert all(np.all(np.isfinite(x)) for x in xs)
    assert copies[0].scaled.gram is copies[1].scaled.gram  # Q formed once for the search
    final = reweighted(base, "tv_weight", 1e-5)
    extra = search.start_of(final, "pdhg")
    assert final.scaled.gram is copies[0].scaled.gram and extra["reuse_factor"]
    np.testing.assert_array_equal(extra["x0"], xs[1])  # the final solve starts at its weight
    assert search.statuses() == ["optimal"]


def test_tikhonov_search_factorises_a_t_a_once():
    calls = []
    import polnlos_opt.solvers.admm as admm_mod
    import polnlos_opt.solvers.admm_linalg as L

    orig = L.data_factor
    def counting(sc, *a, **k):
        calls.append("_admm_data_factor" in sc.__dict__ and bool(sc.__dict__["_admm_data_factor"]))
        return orig(sc, *a, **k)

    searches = []
    spec = ProblemSpec("tiny", model="linear", noise=1e-2, seed=0, regulariser="tikhonov",
                       weight="quasi-optimality", weight_grid=(1e-6, 1e-3, 4))
    admm_mod.data_factor = counting
    try:
        p = spec.build(search=lambda kind: searches.append(WeightSearch(kind)) or searches[-1])
    finally:
        admm_mod.data_factor = orig
    assert len(searches) == 1 and len(searches[0].memo) == len(calls) >= 3
    assert calls[0] is False and all(calls[1:])  # computed once, then reused by every copy
    extra = searches[0].start_of(p)
    assert p.scaled.__dict__["_admm_data_factor"] and "x0" in extra and "rho0" in extra


def test_reference_takes_a_certified_answer_and_skips_clarabel(glossy_tv, monkeypatch):
    p = glossy_tv
    res = backends.run(p, "admm", SolverOptions(tol=1e-9, time_limit=30))
    assert res.status == "optimal"
    import polnlos_opt.backends as B

    ran = []
    real = B.run
    monkeypatch.setattr(B, "run", lambda *a, **k: ran.append(a[1]) or real(*a, **k))
    ref = certified_reference(p, target=1e-7, known=[{
        "source": "admm (the answer)", "x": res.x, "tv_dual": res.info["tv_dual"],
        "dual_point": res.info["dual_point"]}])
    assert ref["source"] == "admm (the answer)" and ref["certified_gap"] <= 1e-7
    assert ran == []  # no Clarabel, no admm
    # a poor known point does not stand in for the reference
    ref2 = certified_reference(p, target=1e-7, known=[{"source": "zero", "x": np.zeros(p.n)}])
    assert ref2["source"] != "zero" and "clarabel" in ran


def test_wide_solver_float32_increments_track_float64():
    rng = np.random.default_rng(3)
    k, n = 40, 300
    F = np.asfortranarray(rng.standard_normal((n, k)) * np.logspace(0, -3, k))
    diag = np.where(np.arange(n) % 3 == 0, 1e-4, 0.0)
    exact = WideFactorSolver(F, np.arange(n), diag)
    mixed = WideFactorSolver(F, np.arange(n), diag)
    mixed.single = True
    v = rng.standard_normal(n)
    for step in range(35):
        v = v + 0.5 ** step * rng.standard_normal(n)  # converging right-hand sides
        a, b = exact.solve(v, 1e-3), mixed.solve(v, 1e-3)
        assert np.linalg.norm(a - b) <= 1e-5 * np.linalg.norm(a), step
    assert np.linalg.norm(a - b) <= 1e-9 * np.linalg.norm(a)  # the increments shrank


def test_quasi_optimality_stops_once_settled_with_the_full_curves_choice():
    """The quasi-optimality walk (largest weight down) stops at its choice's lower neighbour:
    the same weight as the rule on the full grid, fewer solves."""
    from polnlos_opt.problem.regularisation import choose_weight
    from polnlos_opt.problem.weights import quasi_optimal_weight, weight_curve

    p = make_problem(forward.load_scene("tiny"), image="smiley", noise=0.01, seed=0, lam=1e-3)
    search = WeightSearch("lam")
    rule = choose_weight(p, "lam", "quasi-optimality", search)
    full = quasi_optimal_weight("lam", weight_curve(p, "lam", search, np.logspace(-9, -3, 13)),
                                interior=True, relative=True)
    assert rule.weight == full.weight and rule.interior
    assert len(rule.weights) < 13 and rule.weights == sorted(rule.weights)
    assert rule.weights[-1] == pytest.approx(1e-3) and rule.weights[0] < rule.weight
