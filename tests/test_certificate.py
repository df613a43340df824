"""The certificate on the full objective: a valid dual bound, tight after the polish, and
the certified reference agreeing with independent solves to its stated certified gap."""

from __future__ import annotations

import numpy as np
import pytest

import forward
from polnlos_opt import backends
from polnlos_opt.bench.reference import CERTIFIED_TARGET, certified_reference
from polnlos_opt.problem import Problem
from polnlos_opt.problem.assemble import make_problem
from polnlos_opt.problem.certificate import certify, pixel_support_terms, polish
from polnlos_opt.problem.verdict import tier_verdicts


def random_cone_problem(n_pixels=64, m=300, noise=1e-3, seed=0, lam=1e-6):
    """An independent linear-model problem: random A, truth in the exact cone with black
    pixels (s0 = 0), small residual (f* / y^T y ~ 1e-6)."""
    rng = np.random.default_rng(seed)
    c, rho = 3, 0.8
    X = np.zeros((n_pixels, c))
    lit = rng.random(n_pixels) < 0.6
    X[lit, 0] = rng.uniform(0.2, 1.0, lit.sum())
    ang = rng.uniform(0, 2 * np.pi, n_pixels)
    X[:, 1], X[:, 2] = (rho * X[:, 0] * rng.random(n_pixels) * np.cos(ang),
                        rho * X[:, 0] * rng.random(n_pixels) * np.sin(ang))
    x_true = X.ravel()
    A = np.abs(rng.normal(size=(m, n_pixels * c))) @ np.diag(rng.uniform(0.5, 1.5, n_pixels * c))
    y = A @ x_true
    y = y + noise * np.abs(y).max() * rng.normal(size=m)
    d = np.zeros((n_pixels, c))
    d[:, 0] = 1.0
    return Problem(A=A, y=y, n_components=c, I_max=1.0, rho_max=rho, lam=lam,
                   tikhonov_diag=d.ravel(), x_true=x_true)


@pytest.fixture(scope="module")
def tiny_low_noise():
    """The tiny scene's linear model with almost no noise: f* << y^T y."""
    return make_problem(forward.load_scene("tiny"), "linear", noise=1e-6, seed=1, lam=1e-6,
                        camera_noise=False, data="model")


def test_bound_is_below_every_feasible_objective(tiny_low_noise):
    p = tiny_low_noise
    rng = np.random.default_rng(3)
    x_ref = certified_reference(p, time_limit=60)["x"]
    for _ in range(5):
        x = p.project(rng.uniform(-0.2, 1.2, p.n) * p.I_max)
        dual = p.project(rng.uniform(0, 1, p.n) * p.I_max)
        cert = certify(p, x, dual)
        assert cert.bound <= p.objective(x_ref) * (1 + 1e-12)
        assert cert.support >= -1e-15 and cert.bregman >= 0
        assert np.isclose(cert.objective, p.objective(x), rtol=1e-12)


def test_support_terms_vanish_at_a_kkt_point():
    p = random_cone_problem(n_pixels=4, m=40)
    sc = p.scaled
    u = np.zeros(p.n)  # apex everywhere: -g in the polar cone makes every term 0
    g = np.tile([1.0, 0.3, -0.2], 4)
    assert np.allclose(pixel_support_terms(sc.constraints, g, u), 0.0)
    g_out = np.tile([-1.0, 0.0, 0.0], 4)  # pushes s0 up: sigma = t_max * 1 per pixel
    assert np.allclose(pixel_support_terms(sc.constraints, g_out, u), 1.0)


def test_low_residual_scene_reaches_the_certified_target(tiny_low_noise):
    p = tiny_low_noise
    ref = certified_reference(p, time_limit=60)
    assert ref["objective"] < 1e-4 * float(p.y @ p.y)  # f* << y^T y
    assert ref["status"] == "optimal" and ref["certified_gap"] <= CERTIFIED_TARGET
    # Clarabel alone does not reach it: its gap leaves y^T y out
    clar = next(c for c in ref["candidates"] if c["source"] == "clarabel")
    assert clar["certified_gap"] > ref["certified_gap"]
    # an independent solve (admm from zero, no warm start) agrees to the certificate
    ind = backends.run(p, "admm", backends.SolverOptions(tol=1e-13, max_iter=30000,
                                                         time_limit=60))
    f_ind = p.objective(p.project(ind.x))
    assert f_ind >= ref["bound"]
    assert ref["objective"] - f_ind <= ref["certified_gap"] * ref["objective"] + 1e-300


@pytest.mark.parametrize("seed", [0, 1])
def test_independent_problem_agrees_to_the_certificate(seed):
    p = random_cone_problem(seed=seed)
    ref = certified_reference(p, time_limit=60)
    assert ref["objective"] < 1e-3 * float(p.y @ p.y)
    assert ref["certified_gap"] <= CERTIFIED_TARGET
    for backend in ("clarabel", "admm"):
        res = backends.run(p, backend, backends.SolverOptions(tol=1e-12, max_iter=30000,
                                                              time_limit=60))
        x = p.project(res.x)
        assert p.objective(x) >= ref["bound"]
        assert ref["objective"] - p.objective(x) <= ref["certified_gap"] * ref["objective"]
        # and its own certificate, after the polish, bounds the same optimum
        _, cert = polish(p, x)
        assert cert.bound <= ref["objective"] * (1 + 1e-13)


def test_tier_verdicts():
    assert tier_verdicts("optimal", 1e-11, 0.0, 1e-10) == {"low": "success", "mid": "success",
                                                          "high": "success"}
    assert tier_verdicts("optimal", 1e-11, 0.0, 1e-8)["high"] == "unverifiable"
    assert tier_verdicts("optimal", 1e-4, 0.0, 1e-12) == {"low": "success", "mid": "failed",
                                                         "high": "failed"}
    assert set(tier_verdicts("optimal", 0.0, 0.0, float("nan")).values()) == {"unverifiable"}


def test_partial_dual_bound_is_valid_and_never_looser_than_frank_wolfe():
    """The partial dual at 2 (A x - y) bounds f* from below (checked against Clarabel's
    certified optimum) and is at least the Frank-Wolfe bound, for the exact cone with
    Tikhonov on s0 or on every component, and for one unknown per pixel."""
    import forward
    from polnlos_opt.bench.reference import certified_reference
    from polnlos_opt.problem.assemble import make_problem
    from polnlos_opt.problem.certificate import certify
    from polnlos_opt.problem.check import partial_dual_bound

    scene = forward.load_scene("tiny")
    for model, tik in (("linear", "s0"), ("linear", "identity"), ("intensity", "s0")):
        p = make_problem(scene, model, noise=1e-3, lam=1e-4, seed=0, tikhonov=tik)
        ref = certified_reference(p, time_limit=60)  # f* within its certified 1e-10
        assert ref["certified_gap"] < 1e-9
        f_star = ref["objective"]
        rng = np.random.default_rng(1)
        for x in (p.project(rng.uniform(0, 1, p.n)), p.project(np.full(p.n, 0.2))):
            d = partial_dual_bound(p, x)
            assert d <= f_star
            assert d >= certify(p, x).bound - 1e-12 * abs(d)



def test_reference_second_round_is_short_once_past_the_high_tier(monkeypatch):
    """A first admm + polish round that certifies past the high tier (1e-9) but short of the
    target (here 1e-16, out of reach) is followed by a short admm round (FIRST_ROUND_ITER),
    not the full box (measured 33 s on thesis-32 linear, for the same gap)."""
    from polnlos_opt.bench import reference as R

    calls = []
    run = backends.run

    def recording(problem, name, options):
        calls.append((name, options.max_iter))
        return run(problem, name, options)

    monkeypatch.setattr(backends, "run", recording)
    ref = R.certified_reference(random_cone_problem(seed=0), time_limit=60, target=1e-16)
    assert R.SHORT_ROUND_BELOW == 1e-9 and ref["certified_gap"] <= R.SHORT_ROUND_BELOW
    assert [c for c in calls if c[0] == "admm"] == [("admm", R.FIRST_ROUND_ITER)] * 2
