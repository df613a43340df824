"""The compressed LTM (forward.compress) and the compressed problem against the dense ones."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from forward import build_ltm, load_scene
from forward.compress import compress_ltm, compression_memory, stream_products
from forward.memory import InsufficientMemoryError
from polnlos_opt.problem.assemble import make_problem
from polnlos_opt.problem.certificate import certify, full_problem_bound
from polnlos_opt.problem.core import Problem, ProblemError
from polnlos_opt.problem.io import load_problem, save_problem
from polnlos_opt.solvers import run
from polnlos_opt.solvers.base import SolverOptions


def _scene(rows=8, patches=11):
    return load_scene("glossy-close").with_changes(
        monitor={"rows": rows, "cols": rows, "pixel_pitch": 0.3 / rows},
        camera={"patches": (patches, patches)})


@pytest.fixture(scope="module")
def scene():
    return _scene()


@pytest.fixture(scope="module")
def dense_A(scene):
    return build_ltm(scene, "linear").dense()


@pytest.mark.parametrize("method", ["single-pass", "two-pass"])
def test_factors_orthonormal_and_bound_holds(scene, dense_A, method):
    s = np.linalg.svd(dense_A, compute_uv=False)
    c = compress_ltm(scene, "linear", sketch_size=150, method=method, rank_tol=1e-2)
    k = c.rank
    assert k == np.count_nonzero(c.sketch_singular_values > 1e-2 * c.sketch_singular_values[0])
    assert np.allclose(c.U.T @ c.U, np.eye(k), atol=1e-10)
    assert np.allclose(c.Vt @ c.Vt.T, np.eye(k), atol=1e-8)
    err = np.linalg.norm(dense_A - c.U @ c.factor, 2)
    assert err >= s[k] * (1 - 1e-9)  # no rank-k matrix is closer than sigma_{k+1}
    assert err <= c.error_bound  # the a-posteriori bound (probability 1 - 1e-10)
    assert c.error_estimate <= np.linalg.norm(dense_A - c.U @ c.factor) * 3
    assert c.info["rank_resolved"]


def test_two_pass_full_sketch_is_exact_and_power_iterations_run(scene, dense_A):
    c = compress_ltm(scene, "linear", sketch_size=10_000, method="two-pass", rank_tol=1e-7,
                     power_iterations=1)
    s = np.linalg.svd(dense_A, compute_uv=False)
    assert c.rank == s.size
    assert np.linalg.norm(c.U @ c.factor - dense_A, 2) <= 1e-7 * s[0]
    assert c.info["passes"] == 4


def test_extra_products_and_stream_products_are_exact(scene, dense_A):
    rng = np.random.default_rng(1)
    X = rng.standard_normal((dense_A.shape[1], 2))
    Yv = rng.standard_normal((dense_A.shape[0], 1))
    c = compress_ltm(scene, "linear", sketch_size=40, extra_vectors=X, chunk_bytes=50_000)
    assert np.allclose(c.products, dense_A @ X, rtol=1e-12, atol=1e-14)
    out = stream_products(scene, "linear", X, Y=Yv, chunk_bytes=50_000)
    assert np.allclose(out["AX"], dense_A @ X, rtol=1e-12, atol=1e-14)
    assert np.allclose(out["AtY"], dense_A.T @ Yv, rtol=1e-12, atol=1e-14)


def test_bad_options_refused(scene):
    with pytest.raises(ValueError, match="method"):
        compress_ltm(scene, method="three-pass")
    with pytest.raises(ValueError, match="power_iterations"):
        compress_ltm(scene, power_iterations=1)
    with pytest.raises(ValueError, match="rank: 500 exceeds"):
        compress_ltm(scene, rank=500, sketch_size=100)
    with pytest.raises(ValueError, match="rank_tol"):
        compress_ltm(scene, rank_tol=2.0)


def test_too_large_refused_up_front_with_estimate():
    big = _scene(rows=1000, patches=1000)
    est = compression_memory(big, "linear", 2000)
    assert est["total_bytes"] > 1e11
    with pytest.raises(InsufficientMemoryError, match="would need about .* available memory"):
        compress_ltm(big, "linear")
    with pytest.raises(InsufficientMemoryError, match="compressed linear problem .* available"):
        make_problem(big, "linear", operator="compressed")


def _pair(scene, rank_tol):
    kw = dict(lam=1e-5, noise=1e-3, camera_noise=False, seed=3)
    dense = make_problem(scene, "linear", **kw)
    comp = make_problem(scene, "linear", operator="compressed",
                        compression={"rank_tol": rank_tol, "sketch_size": 192}, **kw)
    return dense, comp


def test_compressed_objective_is_the_compressed_ltm_objective(scene):
    dense, comp = _pair(scene, 1e-2)
    c = comp.meta["compression"]
    assert comp.A.shape == (c["rank"], dense.n) and c["rank"] < dense.n
    assert comp.ls_offset > 0
    # the one objective: ||S V^T x - U^T y||^2 + offset = ||U S V^T x - y||^2, full y^T y
    assert comp.yty == pytest.approx(float(dense.y @ dense.y), rel=1e-12)
    assert comp.meta["model_mismatch"] == pytest.approx(dense.meta["model_mismatch"], rel=1e-10)
    rng = np.random.default_rng(0)
    x = comp.project(rng.uniform(0, 1, dense.n))
    f_full = dense.objective(x)
    f_comp = comp.objective(x)
    bound = full_problem_bound(comp, x, 0.0)
    assert abs(f_full - f_comp) <= bound["objective_change_bound"]
    cert = certify(comp, x)
    assert cert.objective == pytest.approx(f_comp, rel=1e-12)  # offset inside the certificate


def test_compressed_answer_matches_dense_and_certificates(scene):
    dense, comp = _pair(scene, 1e-7)
    assert comp.meta["compression"]["rank"] >= 0.98 * dense.n  # almost nothing truncated
    opts = SolverOptions(tol=1e-9, max_iter=20000)
    x_d = run(dense, "clarabel", opts).x
    for backend in ("clarabel", "admm"):
        r = run(comp, backend, opts)
        assert r.status == "optimal"
        assert dense.objective(r.x) == pytest.approx(dense.objective(x_d), rel=1e-6)
        assert comp.objective(r.x) == pytest.approx(dense.objective(r.x), rel=1e-8)
    # truncated: the compressed answer is still close on the full objective, and the
    # compressed admm (F = A^T exactly, Woodbury on the diagonal: A never squared) agrees with Clarabel on the compressed problem
    dense, comp = _pair(scene, 1e-2)
    assert comp.m < comp.n
    r_a = run(comp, "admm", opts)
    r_c = run(comp, "clarabel", opts)
    assert r_a.info["factor"] == "lowrank-wide" and r_a.info["rank"] == comp.m
    assert comp.relative_gap(r_a.x, comp.objective(r_c.x)) < 1e-5
    assert dense.relative_gap(r_a.x, dense.objective(x_d)) < 1e-2


def test_problem_file_round_trip_keeps_offset(scene, tmp_path):
    _, comp = _pair(scene, 1e-2)
    for ext in ("npz", "mat"):
        path = save_problem(comp, tmp_path / f"p.{ext}")
        back = load_problem(path)
        assert back.ls_offset == comp.ls_offset
        assert back.compressed and back.meta["compression"]["rank"] == comp.m
        x = comp.project(np.full(comp.n, 0.3))
        assert back.objective(x) == pytest.approx(comp.objective(x), rel=1e-14)


def test_negative_offset_refused(scene):
    _, comp = _pair(scene, 1e-2)
    with pytest.raises(ProblemError, match="ls_offset"):
        dataclasses.replace(comp, ls_offset=-1.0)
    with pytest.raises(ProblemError, match="ls_offset"):
        Problem(A=np.eye(3), y=np.ones(3), n_components=1, I_max=1.0, rho_max=1.0, lam=0.0,
                tikhonov_diag=np.ones(3), ls_offset=float("nan"))


def test_auto_operator_and_unknown_option(scene):
    p = make_problem(scene, "linear", lam=1e-5, operator="auto")
    assert not p.compressed
    with pytest.raises(ProblemError, match="compression: unknown option"):
        make_problem(scene, "linear", operator="compressed", compression={"rnak": 3})
    with pytest.raises(ProblemError, match="operator"):
        make_problem(scene, "linear", operator="sparse")


def test_cli_solve_and_export_compressed(tmp_path, capsys):
    """A compressed problem is judged on the full problem: at rank-tol 1e-3 (rank 24 of 192)
    the answer is verified on the compressed objective but its full-problem certificate is
    far above the mid tier: unverifiable, exit 1; the file (no scene, no full data) has only
    the norm bound, said so."""
    import json

    from polnlos_opt.cli.main import main

    argv = ["--scene", "tiny", "--noise", "1e-3", "--lam", "1e-5", "--operator", "compressed",
            "--rank-tol", "1e-3"]
    code = main(["solve", "--backend", "admm", "--no-reference", "--json", *argv])
    out = json.loads(capsys.readouterr().out)
    assert out["operator"] == "compressed" and code == 1 and out["verdict"] == "unverifiable"
    assert out["compressed_verdict"]["result"] == "success"
    assert out["compressed_verdict"]["certified_gap"] <= 1e-6
    full = out["full_certificate"]
    assert full["kind"] == "partial dual" and full["passes"] == 1
    assert out["certified_gap"] == full["full_gap"] == full["certified_gap"] > 1e-5
    assert "unverifiable on the full problem at the mid tier" in out["verdict_reason"]
    comp = out["compression"]
    assert comp["rank"] < comp["n"] and comp["error_bound"] > 0 and comp["warning"] is None
    assert comp["full_gap_bound"] == full["full_gap"] and comp["norm_bound"] > full["full_gap"]
    path = tmp_path / "p.npz"
    assert main(["export-problem", "--output", str(path), "--json", *argv]) == 0
    capsys.readouterr()
    back = load_problem(path)
    assert back.compressed and back.ls_offset > 0
    assert main(["solve", "--problem", str(path), "--backend", "clarabel", "--json"]) == 1
    again = json.loads(capsys.readouterr().out)
    assert again["objective"] == pytest.approx(out["objective"], rel=1e-5)
    assert again["verdict"] == "unverifiable" and "no full-problem certificate" in \
        again["verdict_reason"] and again["full_certificate"]["norm_bound"] > 1


def test_cli_solve_compressed_verified_on_the_full_problem(capsys):
    """The default rank rule on the tiny scene: the full-problem certificate is within the
    low tier, so exit 0 and verified on the full problem."""
    import json

    from polnlos_opt.cli.main import main

    code = main(["solve", "--backend", "admm", "--no-reference", "--json", "--scene", "tiny",
                 "--noise", "1e-3", "--lam", "1e-5", "--operator", "compressed", "--tier", "low"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["verified"] and out["certified_gap"] <= 1e-3
    assert "verified on the full problem at the low tier" in out["verdict_reason"]


def test_full_certificate_bounds_the_true_full_gap(scene, dense_A):
    """certify_full's bound d <= F* on the full problem (its optimum from the dense A), so its
    certified gap is never below the true one; it is the partial dual (never looser than
    the Frank-Wolfe bound on the full problem), from one streaming pass."""
    from polnlos_opt.bench.reference import certified_reference
    from polnlos_opt.problem.full_certificate import certify_full

    _, comp = _pair(scene, 1e-2)
    full = Problem(A=dense_A, y=comp.full_data, n_components=comp.n_components, I_max=comp.I_max,
                   rho_max=comp.rho_max, lam=comp.lam, tikhonov_diag=comp.tikhonov_diag,
                   constraints=comp.constraints, a_norm_given=comp.a_norm)
    ref = certified_reference(full, time_limit=60)
    assert ref["certified_gap"] < 1e-9
    f_star = ref["objective"]
    x_c = run(comp, "admm", SolverOptions(tol=1e-10, max_iter=20000)).x
    for x in (x_c, comp.project(np.full(comp.n, 0.3))):
        c = certify_full(comp, x, scene)
        assert c.objective == pytest.approx(full.objective(x), rel=1e-10)
        assert c.bound <= f_star * (1 + 1e-10) and c.kind == "partial dual" and c.passes == 1
        true_gap = (c.objective - f_star) / c.objective
        assert c.certified_gap >= true_gap * (1 - 1e-8)
        assert c.certified_gap <= certify(full, x).certified_gap * (1 + 1e-9)  # <= Frank-Wolfe
    assert certify_full(comp, x_c, scene).certified_gap < 0.6 * certify(full, x_c).certified_gap


def test_cli_rank_against_grid(capsys):
    import json

    from polnlos_opt.cli.main import main

    assert main(["ltm", "--scene", "glossy-close", "--no-spectrum", "--rank-vs-grid", "6,9",
                 "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    rows = rep["rank_against_grid"]
    assert [r["grid"] for r in rows] == [[6, 6], [9, 9]]
    assert rows[0]["n"] == 6 * 6 * 3 and rows[1]["patches"] == [12, 12]
    assert rows[0]["effective_rank"]["0.01"] <= rows[0]["effective_rank"]["0.001"] <= rows[0]["n"]


def test_truncated_problem_is_the_lower_rank_compression(scene):
    from polnlos_opt.problem.assemble import truncate_problem

    kw = dict(lam=1e-5, seed=3, noise=1e-3, camera_noise=False)
    big = make_problem(scene, "linear", operator="compressed",
                       compression={"rank": 120, "sketch_size": 180, "keep": True}, **kw)
    direct = make_problem(scene, "linear", operator="compressed",
                          compression={"rank": 60, "sketch_size": 180}, **kw)
    cut = truncate_problem(big, 60)
    assert cut.A.shape == direct.A.shape == (60, scene.monitor.n_pixels * 3)
    np.testing.assert_allclose(cut.A, direct.A, rtol=1e-10, atol=1e-12 * abs(direct.A).max())
    np.testing.assert_allclose(cut.y, direct.y, rtol=1e-10, atol=1e-12 * abs(direct.y).max())
    assert cut.ls_offset == pytest.approx(direct.ls_offset, rel=1e-9)
    c_cut, c_dir = cut.meta["compression"], direct.meta["compression"]
    assert c_cut["error_bound"] == pytest.approx(c_dir["error_bound"], rel=1e-8)
    assert c_cut["rank"] == 60 and c_cut["truncated_from"] == 120
    with pytest.raises(ProblemError, match="keeps no factors"):
        truncate_problem(direct, 10)


def test_wide_admm_certificate_holds_independently(scene):
    _, comp = _pair(scene, 1e-2)
    r = run(comp, "admm", SolverOptions(tol=1e-7, max_iter=20000))
    assert r.info["factor"] == "lowrank-wide" and r.status == "optimal"
    # admm's own certified gap (its dual point recomputed exactly from x~) is a true bound:
    # Clarabel's answer to 1e-10 is not better than admm's by more than it
    ref = run(comp, "clarabel", SolverOptions(tol=1e-10, max_iter=20000))
    f_a, f_c = comp.objective(r.x), comp.objective(ref.x)
    assert (f_a - f_c) / f_a <= r.info["certified_gap"] + 1e-9


def test_solve_memory_of_a_wide_problem_has_no_n_by_n():
    from polnlos_opt.problem.memory import backend_bytes, solve_bytes

    m, n = 1800, 49152  # a 128 x 128 compressed problem: Q would be 19 GB
    assert backend_bytes("admm", m, n) < 8 * m * n + 8 * 4 * m * m + 2**30
    assert solve_bytes(m, n, "admm", reference=False) < 8 * n * n / 10
    assert backend_bytes("admm", n, m) > 8 * m * m  # a tall problem still factors A^T A


def test_auto_sketch_takes_a_second_pass_when_the_first_is_too_small(scene, monkeypatch):
    import forward.compress as fc
    import forward.compress_auto as fca
    from polnlos_opt.problem.assemble import default_rank_tol

    monkeypatch.setattr(fca, "AUTO_FIRST_SKETCH", 40)
    c = fc.compress_ltm(scene, "linear", sketch_size="auto", rank_tol=1e-4, method="single-pass")
    first, second = c.info["sketches"]
    assert first["sketch_size"] == 40 and first["rank"] == 40  # unresolved
    assert second["sketch_size"] >= min(192, 1.5 * c.rank) and c.info["sketch_size"] == second[
        "sketch_size"]
    s = c.sketch_singular_values
    assert c.rank == np.count_nonzero(s > 1e-4 * s[0])
    # resolved at once: one pass
    c1 = fc.compress_ltm(scene, "linear", sketch_size="auto", rank_tol=0.3, method="single-pass")
    assert len(c1.info["sketches"]) == 1 and 1.5 * c1.rank <= 40
    assert fca.auto_sketch_size(np.logspace(0, -4, 100), 1e-3, 10**6) == int(np.ceil(1.1 * 1.5 * 75))
    assert fca.auto_sketch_size(np.logspace(0, -4, 100), 1e-1, 10**6) is None
    # the default rule: a tenth of the objective tolerance under the measured law
    assert default_rank_tol(1e-6) == pytest.approx(np.sqrt(1e-7 / 60.0))
    with pytest.raises(ProblemError, match="objective_tol"):
        default_rank_tol(0.0)


def test_full_bound_uses_the_tikhonov_bound_on_the_minimiser(scene):
    dense, comp = _pair(scene, 1e-2)
    x_d = run(dense, "clarabel", SolverOptions(tol=1e-9, max_iter=20000)).x
    r = run(comp, "admm", SolverOptions(tol=1e-7, max_iter=20000))
    from polnlos_opt.problem.certificate import _minimiser_norm_bound
    from polnlos_opt.problem.check import own_certified_gap

    b = full_problem_bound(comp, r.x, own_certified_gap(comp, r.x))  # the independent gap

    R = b["minimiser_norm_bound"]
    assert np.linalg.norm(x_d) <= R <= comp.meta["compression"]["x_norm_max"]
    # the regulariser's bound itself holds for the full minimiser (and for a heavier weight
    # it is the tighter one)
    assert np.linalg.norm(x_d) <= _minimiser_norm_bound(dense, dense.objective(x_d) * 1.000001)
    heavy = dataclasses.replace(comp, lam=comp.lam * 1e3)
    f = dense.objective(x_d)
    assert _minimiser_norm_bound(heavy, f) == pytest.approx(_minimiser_norm_bound(comp, f) / 10 ** 1.5)
    # the bound holds: the full objective at x_c is within it of the full optimum
    assert (dense.objective(r.x) - dense.objective(x_d)) / dense.objective(x_d) \
        <= b["full_gap_bound"]



def test_absolute_floor_and_noise_floor_set_the_rank(scene, dense_A):
    """rank_atol keeps S_i > max(rank_tol S_1, rank_atol); a problem's noise_floor keeps
    the directions of likelihood precision S_i^2 / sigma^2 above it (sigma the data's)."""
    s = np.linalg.svd(dense_A, compute_uv=False)
    atol = 0.5 * (s[9] + s[10])
    c = compress_ltm(scene, "linear", sketch_size=150, rank_tol=1e-6, rank_atol=atol)
    assert c.rank == 10 and c.info["rank_atol"] == atol
    with pytest.raises(ValueError, match="rank_atol"):
        compress_ltm(scene, "linear", sketch_size=50, rank_atol=-1.0)
    for data in ("physics", "model"):
        p = make_problem(scene, "linear", noise=0.01, camera_noise=False, data=data,
                         operator="compressed", compression={"noise_floor": 1e2})
        sigma = p.meta["noise_sigma"]
        kept = np.count_nonzero(s > np.sqrt(1e2) * sigma)
        assert p.A.shape[0] == kept, data
        assert p.meta["compression"]["noise_floor"] == 1e2
    with pytest.raises(ProblemError, match="noise_floor"):
        make_problem(scene, "linear", noise=0.01, operator="compressed",
                     compression={"noise_floor": -1})


def test_auto_two_pass_matches_the_dense_svd_and_sizes_its_sketch(scene, dense_A, monkeypatch):
    """The automatic two-pass range finder (forward.compress_auto): factors orthonormal, the
    rank the dense SVD has at rank_tol, the a-posteriori bound above the true error, the
    basis only k + OVERSAMPLING_COLUMNS wide; a first sketch too small for the rank (the
    saturation table patched low) is followed by larger passes."""
    import forward.compress_auto as fca

    A = dense_A
    s_true = np.linalg.svd(A, compute_uv=False)
    tol = 1e-3
    c = compress_ltm(scene, "linear", sketch_size="auto", rank_tol=tol)
    assert c.info["method"] == "two-pass" and len(c.info["sketches"]) == 1
    k_true = int(np.count_nonzero(s_true > tol * s_true[0]))
    assert abs(c.rank - k_true) <= 1
    np.testing.assert_allclose(c.S, s_true[:c.rank], rtol=1e-6)
    U, Vt = c.U, c.Vt
    np.testing.assert_allclose(U.T @ U, np.eye(c.rank), atol=1e-8)
    np.testing.assert_allclose(Vt @ Vt.T, np.eye(c.rank), atol=1e-8)
    err = np.linalg.norm(A - U @ (c.S[:, None] * Vt), 2)
    assert err <= c.error_bound and err <= 3 * s_true[c.rank]
    assert c.info["basis_size"] <= c.rank + fca.OVERSAMPLING_COLUMNS
    # the rank is counted on A P: the sketch W = Psi A counts fewer (154 of 168 here)
    sv = c.sketch_singular_values
    assert np.count_nonzero(sv > tol * sv[0]) < k_true
    monkeypatch.setattr(fca, "SATURATION", ((1e-3, 10), (4.1e-5, 12)))
    c2 = compress_ltm(scene, "linear", sketch_size="auto", rank_tol=tol)
    sizes = [s["sketch_size"] for s in c2.info["sketches"]]
    assert len(sizes) >= 2 and sizes[0] < k_true <= sizes[-1] and sizes == sorted(sizes)
    assert abs(c2.rank - k_true) <= 1 and c2.info["rank_resolved"]


def test_the_compression_warning_reaches_the_user(monkeypatch, capsys):
    """A sketch capped by memory lowers the rank with a warning: solve prints it (and
    --json carries it) beside the verdict (before, it stayed in meta)."""
    import json

    import forward.compress_auto as fca
    from polnlos_opt.cli.main import main

    limit = fca.auto_limit  # the memory holds a 30-column sketch only
    monkeypatch.setattr(fca, "auto_limit", lambda *a: (30, limit(*a)[1]))
    argv = ["solve", "--backend", "admm", "--no-reference", "--scene", "tiny", "--noise",
            "1e-3", "--lam", "1e-5", "--operator", "compressed"]
    main(argv + ["--json"])
    out = json.loads(capsys.readouterr().out)
    assert "the sketch was capped" in out["compression"]["warning"]
    assert any(w.startswith("compression: the sketch was capped") for w in out["model_warnings"])
    main(argv)
    assert "warning: compression: the sketch was capped" in capsys.readouterr().out


def test_a_given_rank_needs_no_rank_tol():
    """compression={"rank": k} (rank_tol None) keeps exactly k columns, resolved."""
    from polnlos_opt.problem.spec import ProblemSpec
    p = ProblemSpec(scene="tiny", operator="compressed", compression={"rank": 40}).build()
    info = p.meta["compression"]
    assert (info["rank"], info["rank_tol"], info["rank_resolved"]) == (40, None, True)
    assert p.op.shape == (40, 192)
