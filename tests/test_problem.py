"""The problem layer: projections, checks, validation, export/import round trip."""

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.optimize import minimize

import forward
from polnlos_opt import solvers
from polnlos_opt.problem.constraints import StokesCone, ThesisConstraints, project_triangle
from polnlos_opt.problem import Problem, ProblemError, tikhonov_weights
from polnlos_opt.problem.io import load_problem, save_problem
from polnlos_opt.problem.assemble import make_problem

RNG = np.random.default_rng(0)


def brute_force_projection(point, member_constraints):
    """Nearest point of a convex set {g(z) <= 0} by SLSQP from several starts."""
    best = None
    for start in (np.zeros_like(point) + 0.1, point, np.abs(point)):
        res = minimize(lambda z: np.sum((z - point) ** 2), start, jac=lambda z: 2 * (z - point),
                       constraints=[{"type": "ineq", "fun": member_constraints}], method="SLSQP",
                       options={"ftol": 1e-14, "maxiter": 500})
        if best is None or res.fun < best.fun:
            best = res
    return best.x


@pytest.mark.parametrize("c", [3, 4])
def test_cone_projection_matches_brute_force(c):
    cone = StokesCone(c, I_max=1.0, rho_max=0.6)
    pts = RNG.normal(0, 1.2, size=(25, c))

    def g(z):
        return np.array([z[0], 1.0 - z[0], 0.36 * z[0] ** 2 - z[1:] @ z[1:]])

    samples = cone.project(RNG.normal(0, 1, size=(4000, c)).ravel()).reshape(-1, c)
    for p in pts:
        proj = cone.project(p)
        ref = brute_force_projection(p, g)
        assert cone.max_violation(proj) <= 1e-12
        # never farther than the brute-force answer (which SLSQP leaves slightly infeasible)
        assert np.linalg.norm(proj - p) <= np.linalg.norm(ref - p) + 1e-4
        # variational inequality of a projection onto a convex set: (p - P p).(z - P p) <= 0
        assert np.max((samples - proj) @ (p - proj)) <= 1e-10


def test_cone_projection_known_formula():
    """Away from the box, projection onto {|s| <= rho t} has the textbook closed form."""
    rho = 0.6
    cone = StokesCone(3, I_max=100.0, rho_max=rho)
    for _ in range(50):
        t, s = RNG.uniform(0.5, 2), RNG.normal(0, 3, 2)
        r = np.linalg.norm(s)
        if r <= rho * t or rho * r <= -t:
            continue
        beta = (t + rho * r) / (1 + rho ** 2)
        expected = np.concatenate([[beta], rho * beta * s / r])
        np.testing.assert_allclose(cone.project(np.concatenate([[t], s])), expected, atol=1e-12)


@pytest.mark.parametrize("cls", [StokesCone, ThesisConstraints])
@pytest.mark.parametrize("c", [1, 3, 4])
def test_projection_idempotent_nonexpansive_feasible(cls, c):
    K = cls(c, I_max=2.0, rho_max=0.6)
    x = RNG.normal(0, 2, size=40 * c)
    z = RNG.normal(0, 2, size=40 * c)
    px, pz = K.project(x), K.project(z)
    np.testing.assert_allclose(K.project(px), px, atol=1e-10)
    assert np.linalg.norm(px - pz) <= np.linalg.norm(x - z) + 1e-10
    assert K.max_violation(px) <= 1e-10
    assert K.max_violation(x) > 0


def test_thesis_projection_matches_brute_force():
    K = ThesisConstraints(3, I_max=1.0, rho_max=0.6)

    def g(z):
        return np.array([z[0], 1 - z[0], 0.6 * z[0] - abs(z[1]), z[0] - np.linalg.norm(z[1:])])

    for p in RNG.normal(0, 1.0, size=(15, 3)):
        np.testing.assert_allclose(K.project(p), brute_force_projection(p, g), atol=2e-5)


def test_thesis_set_is_looser_than_cone_in_s2():
    """Our reading of eq 3.12: s2 is bounded by DoP <= 1, not by rho."""
    x = np.array([1.0, 0.0, 0.9])
    assert ThesisConstraints(3, 1.0, 0.6).max_violation(x) == 0
    assert StokesCone(3, 1.0, 0.6).max_violation(x) > 0
    clipped = ThesisConstraints(3, 1.0, 0.6).clip(np.array([2.0, 1.0, 3.0]))
    np.testing.assert_allclose(clipped, [1.0, 0.6, 0.8])


def test_triangle_projection_vertices():
    t, r = project_triangle(np.array([-1.0, 5.0, 0.5]), np.array([0.0, 5.0, 0.1]), 1.0, 0.5)
    np.testing.assert_allclose(t, [0.0, 1.0, 0.5])
    np.testing.assert_allclose(r, [0.0, 0.5, 0.1])


@pytest.fixture(scope="module")
def tiny_problem():
    return make_problem(forward.load_scene("tiny"), "linear", noise=0.01, seed=3)


def test_optimality_zero_at_reference_positive_away(tiny_problem):
    p = tiny_problem
    res = solvers.run(p, "clarabel")
    assert res.status == "optimal"
    at_opt = p.optimality(res.x)
    away = p.optimality(p.project(res.x + 0.05 * p.I_max * RNG.normal(size=p.n)))
    assert at_opt < 1e-5
    assert away > 100 * at_opt
    assert p.relative_gap(res.x, res.objective) == 0.0
    assert p.relative_gap(p.project(res.x * 0.5), res.objective) > 0


def test_objective_and_gradient_consistent(tiny_problem):
    p = tiny_problem
    x = p.project(RNG.uniform(0, 1, p.n))
    g = p.gradient(x)
    e = RNG.normal(size=p.n)
    h = 1e-6
    fd = (p.objective(x + h * e) - p.objective(x - h * e)) / (2 * h)
    assert fd == pytest.approx(g @ e, rel=1e-5)
    sc = p.scaled
    u = p.to_scaled(x)
    assert p.objective(x) == pytest.approx(p.alpha ** 2 * sc.objective(u), rel=1e-10)
    assert np.linalg.norm(sc.A, 2) == pytest.approx(1.0, rel=1e-8)


def _kw(p, **over):
    kw = dict(A=p.A, y=p.y, n_components=p.n_components, I_max=p.I_max, rho_max=p.rho_max,
              lam=p.lam, tikhonov_diag=p.tikhonov_diag, constraints=p.constraints)
    kw.update(over)
    return kw


@pytest.mark.parametrize("override, field", [
    (dict(y="nan"), "y"), (dict(y="short"), "y"), (dict(I_max=0.0), "I_max"),
    (dict(I_max=-1.0), "I_max"), (dict(rho_max=0.0), "rho_max"), (dict(rho_max=1.5), "rho_max"),
    (dict(lam=-1.0), "lam"), (dict(A="zeros"), "A"), (dict(A="empty"), "A"),
    (dict(constraints="fancy"), "constraints"), (dict(n_components=2), "n_components"),
    (dict(tikhonov_diag="short"), "tikhonov_diag"), (dict(A="inf"), "A"),
])
def test_bad_problems_rejected_with_named_field(tiny_problem, override, field):
    p = tiny_problem
    kw = _kw(p)
    for k, v in override.items():
        if v == "nan":
            y = p.y.copy()
            y[5] = np.nan
            kw[k] = y
        elif v == "short":
            kw[k] = getattr(p, k)[:-1]
        elif v == "zeros":
            kw[k] = np.zeros_like(p.A)
        elif v == "empty":
            kw[k] = np.zeros((0, 0))
        elif v == "inf":
            A = p.A.copy()
            A[0, 0] = np.inf
            kw[k] = A
        else:
            kw[k] = v
    with pytest.raises(ProblemError, match=field):
        Problem(**kw)


def test_run_rejects_nothing_silently_on_bad_x(tiny_problem):
    with pytest.raises(ProblemError, match="x"):
        tiny_problem.objective(np.ones(3))


@pytest.mark.parametrize("suffix", [".npz", ".mat"])
def test_export_import_round_trip_same_answer(tiny_problem, tmp_path, suffix):
    p = tiny_problem
    path = save_problem(p, tmp_path / f"P{suffix}")
    q = load_problem(path)
    np.testing.assert_array_equal(q.A, p.A)
    np.testing.assert_array_equal(q.y, p.y)
    assert (q.lam, q.I_max, q.rho_max, q.constraints) == (p.lam, p.I_max, p.rho_max, p.constraints)
    assert q.image_shape == p.image_shape
    r1, r2 = solvers.run(p, "clarabel"), solvers.run(q, "clarabel")
    np.testing.assert_allclose(r1.x, r2.x, atol=1e-9)
    assert r2.objective == pytest.approx(q.objective(r2.x))


def test_sparse_problem_file_round_trip(tiny_problem, tmp_path):
    p = tiny_problem
    sparse = Problem(**_kw(p, A=sp.csr_matrix(p.A)))
    q = load_problem(save_problem(sparse, tmp_path / "S.npz"))
    assert sp.issparse(q.A)
    np.testing.assert_allclose(q.A.toarray(), p.A)
    assert q.objective(p.project(np.ones(p.n))) == pytest.approx(p.objective(p.project(np.ones(p.n))))


def test_unreadable_problem_file(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_text("not a zip")
    with pytest.raises(ProblemError, match="unreadable"):
        load_problem(bad)
    with pytest.raises(ProblemError, match="does not exist"):
        load_problem(tmp_path / "none.npz")


def test_tikhonov_weights_thesis_gamma():
    d = tikhonov_weights(3, 3, "s0")
    np.testing.assert_array_equal(d, [1, 0, 0, 1, 0, 0, 1, 0, 0])
    assert np.all(tikhonov_weights(2, 4, "identity") == 1)
    with pytest.raises(ProblemError, match="tikhonov"):
        tikhonov_weights(2, 3, "tv")


def test_clarabel_reports_limits(tiny_problem):
    res = solvers.run(tiny_problem, "clarabel", solvers.SolverOptions(max_iter=2))
    assert res.status == "max_iter"
    assert np.all(np.isfinite(res.x))


def test_unknown_backend_is_clear():
    with pytest.raises(ValueError, match="unknown"):
        solvers.backend_module("gurobi")


def test_make_problem_checks_the_ltm_frames():
    scene = forward.load_scene("tiny")
    ltm = forward.build_ltm(scene, "linear", frames="thesis")
    with pytest.raises(ProblemError, match="frames"):
        make_problem(scene, "linear", ltm=ltm)
    p = make_problem(scene, "linear", ltm=ltm, frames="thesis", camera_noise=False)
    assert p.meta["frames"] == "thesis"


def test_model_data_path_is_the_old_inverse_crime_and_physics_is_the_default():
    scene = forward.load_scene("tiny")
    old = make_problem(scene, "linear", data="model", camera_noise=False)
    np.testing.assert_array_equal(old.y, old.A @ old.x_true)
    assert old.meta["model_mismatch"] == 0.0
    new = make_problem(scene, "linear", camera_noise=False)
    assert new.meta["data"] == "physics" and new.meta["simulation"]["subdivide"] == 2
    assert 0 < new.meta["model_mismatch"] < 0.5
    assert np.linalg.norm(new.y - old.y) > 0


def test_intensity_data_see_the_polarised_part_of_the_monitor():
    """A camera without polariser sees M00 s0 + M01 s1 + M02 s2: the intensity model's data
    differ from the (0, 0)-only prediction when the monitor is polarised."""
    scene = forward.load_scene("tiny")
    p = make_problem(scene, "intensity", camera_noise=False, subdivide=1)
    q = make_problem(scene.with_changes(monitor={"polarisation_degree": 0.0}), "intensity",
                     camera_noise=False, subdivide=1)
    assert p.meta["model_mismatch"] > 1e-3
    assert q.meta["model_mismatch"] < 1e-12


def test_precomputed_norm_is_passed_explicitly():
    p = make_problem(forward.load_scene("tiny"), "known-angle", camera_noise=False)
    assert p.a_norm_given == pytest.approx(np.linalg.norm(p.A, 2), rel=1e-9)
    with pytest.raises(ProblemError, match="a_norm"):
        Problem(A=p.A, y=p.y, n_components=1, I_max=1.0, rho_max=0.6, lam=0.0,
                tikhonov_diag=np.ones(p.n), a_norm_given=-1.0)


@pytest.mark.parametrize("c", [3, 4])
def test_cone_projection_kernel_equals_the_closed_form(c):
    """Large inputs take the numba kernel; it returns the numpy closed form to the bit, NaN
    rows stay NaN, zero polarisation stays zero."""
    from polnlos_opt.problem.constraints import KERNEL_MIN_PIXELS, StokesCone, project_triangle

    rng = np.random.default_rng(c)
    X = rng.normal(0.3, 0.5, size=(KERNEL_MIN_PIXELS + 7, c))
    X[::5] *= 1e-3
    X[3, 1:] = 0.0
    X[4, 0] = 2.0
    cs = StokesCone(c, 1.0, 0.6)
    got = cs.project(X.ravel()).reshape(X.shape)
    r = np.linalg.norm(X[:, 1:], axis=1)
    t, rn = project_triangle(X[:, 0], r, 1.0, 0.6)
    want = np.column_stack([t, X[:, 1:] * np.where(r > 0, rn / np.maximum(r, 1e-300), 0)[:, None]])
    assert np.array_equal(got, want)
    assert np.allclose(cs.project(got.ravel()), got.ravel(), rtol=0, atol=1e-15)  # idempotent
    X[7, 2] = np.nan
    assert np.all(np.isnan(cs.project(X.ravel()).reshape(X.shape)[7]))
