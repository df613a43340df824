"""IPOPT/CasADi backend against the Clarabel reference on the tiny scene (seeded)."""

import numpy as np
import pytest

import forward
from polnlos_opt import solvers
from polnlos_opt.problem.assemble import make_problem
from polnlos_opt.solvers import SolverOptions, ipopt_casadi
from polnlos_opt.solvers.lowrank import pivoted_cholesky

GAP_TOL = 1e-6  # |f_ipopt - f_clarabel| / f_clarabel at the default tol = 1e-8
VIOLATION_TOL = 1e-8


@pytest.fixture(scope="module")
def tiny():
    return forward.load_scene("tiny")


@pytest.fixture(scope="module")
def problems(tiny):
    cache = {}

    def get(model, constraints, seed=0):
        key = (model, constraints, seed)
        if key not in cache:
            p = make_problem(tiny, model, noise=0.01, seed=seed, constraints=constraints)
            cache[key] = (p, solvers.run(p, "clarabel"))
        return cache[key]

    return get


@pytest.fixture(scope="module")
def default_runs(problems):
    """ipopt with default options, one run per (model, constraints), shared by the tests."""
    cache = {}

    def get(model, constraints):
        if (model, constraints) not in cache:
            cache[model, constraints] = solvers.run(problems(model, constraints)[0], "ipopt")
        return cache[model, constraints]

    return get


def assert_matches_reference(p, res, ref):
    assert ref.status == "optimal"
    assert res.status == "optimal", res.message
    assert np.all(np.isfinite(res.x))
    assert abs(p.relative_gap(res.x, ref.objective)) <= GAP_TOL
    assert p.max_violation(res.x) <= VIOLATION_TOL
    assert res.objective == pytest.approx(p.objective(res.x), rel=1e-12)


@pytest.mark.parametrize("constraints", ["exact", "thesis"])
@pytest.mark.parametrize("model", ["linear", "intensity", "known-angle", "full"])
def test_agrees_with_clarabel(problems, default_runs, model, constraints):
    p, ref = problems(model, constraints)
    res = default_runs(model, constraints)
    assert_matches_reference(p, res, ref)
    assert res.iterations > 0 and res.solve_seconds > 0


def test_squared_cone_iterate_is_projected(problems):
    """Squared rows leave ~sqrt(constr_viol_tol) cone violations at apex pixels: x is projected."""
    p, _ = problems("linear", "exact")
    res = solvers.run(p, "ipopt:dense-squared")
    assert res.formulation == "dense-squared" and res.info["cone_form"] == "squared"
    assert res.info["ipopt_max_violation"] > 10 * VIOLATION_TOL
    assert 0 < res.info["projection_shift"] < 1e-4
    assert p.max_violation(res.x) <= VIOLATION_TOL


@pytest.mark.parametrize("model, constraints, formulation", [
    ("full", "exact", "factor-squared"),
    ("linear", "exact", "dense-perspective"),
    ("linear", "thesis", "factor-perspective"),
])
def test_other_formulations_agree(problems, model, constraints, formulation, monkeypatch):
    """Every formulation agrees with Clarabel; a factor formulation runs its low-rank factor
    (the tiny scene's rank exceeds FACTOR_MAX_SHARE n, where the default falls back to the
    dense Hessian and says so: the share is lifted here, so the factor checks always run)."""
    p, ref = problems(model, constraints)
    if formulation.startswith("factor"):
        dense = solvers.run(p, "ipopt", SolverOptions(formulation=formulation))
        assert dense.info["hessian_form"].startswith("dense (factor rank > 0.25 n")
        monkeypatch.setattr(ipopt_casadi, "FACTOR_MAX_SHARE", 1.0)
    res = solvers.run(p, "ipopt", SolverOptions(formulation=formulation))
    assert_matches_reference(p, res, ref)
    info = res.info
    assert res.formulation == info["formulation"] == formulation
    if formulation.endswith("perspective"):  # IPOPT keeps these iterates feasible
        assert info["ipopt_max_violation"] <= VIOLATION_TOL
    assert info["hessian_form"] == ("factor" if formulation.startswith("factor") else "dense")
    if formulation.startswith("factor"):
        r = info["structure"][-1]
        assert 0 < info["rank"] <= r <= p.n
        assert r % ipopt_casadi.RANK_BUCKET == 0 or r == p.n
        assert info["remainder_trace"] <= info["trace_tol"]
        # the truncation follows the tolerance: its bound on the objective change is below it
        assert info["truncation_bound_rel"] <= SolverOptions().tol


def test_factor_truncation_follows_the_tolerance(problems):
    """A looser tol truncates the factor more (lower rank), its bound still below the tol."""
    from polnlos_opt.solvers import lowrank

    p, ref = problems("linear", "exact")
    sc = p.scaled
    u = p.to_scaled(ref.x)
    ranks = {}
    for tol in (1e-3, 1e-10):
        W, remainder = lowrank.capped_factor(sc, lowrank.trace_tolerance(sc, u, tol), 1.0)
        bound = lowrank.truncation_bound(remainder, sc, u)["truncation_bound_rel"]
        assert bound <= tol
        # the bound holds: f_hat(u) - f_W(u) = u^T E u <= trace(E) ||u||^2
        f_w = float(np.sum((W @ u) ** 2) + sc.lam * np.sum((sc.d * u) ** 2)
                    - 2 * sc.Aty @ u + sc.yty)
        # (>= 0 up to the rounding of the two sums: the data moved by 1e-16 once the
        # fine-grid simulation summed in the kernel, and an exact 0 came out as -9e-16)
        assert -1e-12 * abs(f_w) <= sc.objective(u) - f_w <= remainder * float(u @ u) \
            * (1 + 1e-9) + 1e-15
        ranks[tol] = W.shape[0]
    assert ranks[1e-3] < ranks[1e-10]


def test_time_limit_counts_the_build(problems, monkeypatch):
    """A build that uses up the budget stops before IPOPT with time_limit (no harness kill)."""
    p, _ = problems("linear", "exact")
    real = ipopt_casadi.capped_factor

    def slow_factor(*args):
        import time
        time.sleep(0.3)
        return real(*args)

    monkeypatch.setattr(ipopt_casadi, "capped_factor", slow_factor)
    res = solvers.run(p, "ipopt:factor-perspective", SolverOptions(time_limit=0.2))
    assert res.status == "time_limit" and "not started" in res.message
    assert np.all(np.isfinite(res.x)) and p.max_violation(res.x) <= VIOLATION_TOL


def test_pivoted_cholesky_reproduces_low_rank_gram():
    rng = np.random.default_rng(3)
    B = rng.normal(size=(7, 30))
    G = B.T @ B
    W, remainder = pivoted_cholesky(G, 1e-12)
    assert W.shape == (7, 30)
    assert remainder <= 1e-12
    np.testing.assert_allclose(W.T @ W, G, atol=1e-12)
    W3, remainder3 = pivoted_cholesky(G, 0.5 * np.trace(G))
    assert W3.shape[0] < 7 and remainder3 <= 0.5 * np.trace(G)
    assert remainder3 == pytest.approx(np.trace(G - W3.T @ W3), rel=1e-9)


def test_cached_solver_is_reused_for_new_data(problems):
    ipopt_casadi.clear_cache()
    p1, ref1 = problems("linear", "exact", seed=0)
    p2, ref2 = problems("linear", "exact", seed=1)
    assert not np.allclose(p1.y, p2.y)
    first = solvers.run(p1, "ipopt")
    second = solvers.run(p2, "ipopt")
    assert not first.info["cache_hit"] and second.info["cache_hit"]
    assert second.info["structure"] == first.info["structure"]
    assert second.build_seconds < 0.5 * first.build_seconds
    # the reused solver really received the second problem's data
    assert_matches_reference(p2, second, ref2)
    assert abs(p2.relative_gap(first.x, ref2.objective)) > 1e3 * GAP_TOL


def test_new_options_build_a_new_solver_on_the_same_model(problems, default_runs):
    p, ref = problems("known-angle", "thesis")
    default_runs("known-angle", "thesis")
    res = solvers.run(p, "ipopt", SolverOptions(tol=1e-9))
    assert not res.info["cache_hit"]
    assert_matches_reference(p, res, ref)
    again = solvers.run(p, "ipopt", SolverOptions(tol=1e-9))
    assert again.info["cache_hit"]


def test_max_iter_is_reported_with_finite_x(problems, default_runs):
    p, _ = problems("linear", "exact")
    default_runs("linear", "exact")
    res = solvers.run(p, "ipopt", SolverOptions(max_iter=2))
    assert res.status == "max_iter" and "max_iter reached" in res.message
    assert res.iterations == 2
    assert res.info["cache_hit"]  # budgets are enforced by the callback, not by a rebuild
    assert np.all(np.isfinite(res.x)) and np.isfinite(res.objective)
    assert p.max_violation(res.x) <= VIOLATION_TOL


def test_ipopts_own_limits_map_to_statuses(problems):
    p, _ = problems("intensity", "exact")
    res = solvers.run(p, "ipopt", SolverOptions(extra={"max_iter": 3}))
    assert res.info["ipopt_status"] == "Maximum_Iterations_Exceeded"
    assert res.status == "max_iter" and res.iterations == 3
    res = solvers.run(p, "ipopt", SolverOptions(extra={"max_wall_time": 1e-6}))
    assert res.info["ipopt_status"] == "Maximum_WallTime_Exceeded"
    assert res.status == "time_limit"


def test_tiny_time_limit_is_reported(problems):
    p, _ = problems("full", "exact")
    res = solvers.run(p, "ipopt", SolverOptions(time_limit=1e-3))
    assert res.status == "time_limit", res.message
    assert "time_limit reached" in res.message
    assert np.all(np.isfinite(res.x))


def test_acceptable_level_is_not_optimal(problems):
    p, _ = problems("linear", "exact")
    loose = {f"acceptable_{k}": 1e10 for k in ("tol", "dual_inf_tol", "constr_viol_tol",
                                                "compl_inf_tol", "obj_change_tol")}
    res = solvers.run(p, "ipopt", SolverOptions(extra={"acceptable_iter": 1, **loose}))
    assert res.info["ipopt_status"] == "Solved_To_Acceptable_Level"
    assert res.status == "failed"
    assert np.all(np.isfinite(res.x))


def test_start_point_x0_is_used(problems):
    """One iteration from the reference solution lands far closer than from the default start."""
    p, ref = problems("linear", "exact")
    # squared rows: the perspective form moves a start on the cone's apex inside first
    cold = solvers.run(p, "ipopt:dense-squared", SolverOptions(max_iter=1))
    warm = solvers.run(p, "ipopt:dense-squared", SolverOptions(max_iter=1, extra={"x0": ref.x}))
    assert p.relative_gap(warm.x, ref.objective) < 1e-2 * p.relative_gap(cold.x, ref.objective)


def test_trace_is_sampled_and_ends_at_the_result(problems, default_runs):
    p, _ = problems("linear", "exact")
    res = default_runs("linear", "exact")
    times = [s[0] for s in res.trace]
    assert len(res.trace) >= 5
    assert times == sorted(times)
    assert res.trace[-1][1] == pytest.approx(res.objective, rel=1e-12)
    assert res.trace[0][1] > res.trace[-1][1]
    quiet = solvers.run(p, "ipopt", SolverOptions(trace=False, max_iter=3))
    assert quiet.trace == []


def test_unknown_formulation_is_refused_naming_the_choices(problems):
    p, _ = problems("linear", "exact")
    for call in (lambda: solvers.run(p, "ipopt", SolverOptions(formulation="sparse")),
                 lambda: solvers.run(p, "ipopt:sparse")):
        with pytest.raises(ValueError, match="factor-perspective"):
            call()


@pytest.mark.parametrize("extra, word", [({"x0": np.zeros(3)}, "x0"),
                                         ({"rank_tol": -1.0}, "rank_tol")])
def test_bad_extra_options_fail_with_a_clear_message(problems, extra, word):
    p, _ = problems("linear", "exact")
    res = solvers.run(p, "ipopt", SolverOptions(extra=extra))
    assert res.status == "failed"
    assert word in res.message
