"""Uncertainty quantification: posterior definition, exact HMC, emcee, calibration, CLI.

Validation against exact oracles: (a) far from every wall the posterior is the closed-form
Gaussian, (b) small truncated cases against rejection sampling (KS tests), (c) simulation-based
calibration: truth drawn from the prior, credible intervals cover at the nominal rate.
"""

import argparse
import json

import numpy as np
import pytest
from scipy.stats import ks_2samp

from polnlos_opt.problem import Problem, ProblemError, tikhonov_weights
from polnlos_opt.uq import build_posterior, posterior_spec, run_uq
from polnlos_opt.uq import emcee_sampler as es
from polnlos_opt.uq import plots
from polnlos_opt.uq.diagnostics import coverage, credible_interval
from polnlos_opt.uq.exact_hmc import (ExactHMC, _move, _quad_first_root, diagnose,
                                      sample_posterior)
from polnlos_opt.uq.posterior import estimate_sigma, noise_sigma
from polnlos_opt.cli.uq import add_parsers, cmd_uq


def rejection_sample(target, rng, size: int, max_draws: int = 10_000_000) -> np.ndarray:
    """Exact reference: draws of N(mean, cov) of ``target`` that are feasible (small n only)."""
    out, drawn = [], 0
    while sum(len(o) for o in out) < size:
        if drawn >= max_draws:
            raise RuntimeError(f"rejection_sample: acceptance too low ({drawn} draws)")
        X = target.sample_unconstrained(rng, 4096)
        drawn += 4096
        out.append(X[target.feasible(X, tol=0.0)])
    return np.concatenate(out)[:size]


def make_problem(L, c, x_true, *, m=None, sigma=0.1, lam=0.5, I_max=1.0, rho=0.6,
                 constraints="exact", seed=0, a_scale=1.0):
    rng = np.random.default_rng(seed)
    n = L * c
    A = a_scale * rng.normal(size=(m or 2 * n, n))
    x_true = np.asarray(x_true, float)
    y = A @ x_true + sigma * rng.normal(size=A.shape[0])
    return Problem(A=A, y=y, n_components=c, I_max=I_max, rho_max=rho, lam=lam,
                   tikhonov_diag=tikhonov_weights(L, c), constraints=constraints, x_true=x_true,
                   meta={"noise_sigma": sigma})


def truncated_problem(constraints="exact"):
    """2 pixels x (s0, s1, s2): the posterior is cut substantially by box and cone."""
    return make_problem(2, 3, [0.5, 0.1, -0.05, 0.3, 0.02, 0.03], m=12, sigma=0.15,
                        constraints=constraints)


def far_problem(pixels=2, c=3):
    """Walls > 30 posterior std away: the truncation is immaterial."""
    x = [50.0, 1.0, -1.0, 40.0, 2.0, 0.0] if c == 3 else [50.0, 40.0, 60.0, 45.0]
    n = c * pixels
    return make_problem(pixels, c, x[:n], m=2 * n, sigma=1.0, lam=1e-3, I_max=100.0, rho=0.9,
                        a_scale=3.0)


def box_truncated():
    """2 pixels, one unknown each (d = 2), one posterior piled against s0 >= 0."""
    return make_problem(2, 1, [0.02, 0.4], m=4, sigma=0.15, seed=2)


def one_pixel_truncated():
    """1 pixel (d = 3) cut by the cone and s0 >= 0: small enough for emcee in a unit test."""
    return make_problem(1, 3, [0.3, 0.1, -0.05], m=6, sigma=0.15, seed=1)


def moment_z_scores(samples, mean, cov, ess):
    """|mean error| and |cov error| in units of their Monte-Carlo standard errors."""
    sd = np.sqrt(np.diag(cov))
    z_mean = np.abs(samples.mean(0) - mean) / (sd / np.sqrt(ess))
    se_cov = np.sqrt((np.outer(sd ** 2, sd ** 2) + cov ** 2) / ess)
    z_cov = np.abs(np.cov(samples.T) - cov) / se_cov
    return z_mean.max(), z_cov.max()


# --- the posterior ---------------------------------------------------------------------------

def test_posterior_closed_form_and_log_density():
    p = make_problem(3, 1, [0.2, 0.5, 0.7], sigma=0.05, lam=0.3)
    post = build_posterior(p)
    assert post.sigma == 0.05 and post.sigma_source == "meta.noise_sigma"
    Q = p.A.T @ p.A + p.lam * np.eye(3)
    np.testing.assert_allclose(post.target.mean, np.linalg.solve(Q, p.A.T @ p.y), rtol=1e-10)
    np.testing.assert_allclose(post.target.cov, 0.05 ** 2 * np.linalg.inv(Q), rtol=1e-10)
    assert post.weak_components == 0
    X = np.array([[0.1, 0.2, 0.3], [0.9, 0.5, 0.05], [0.4, 0.4, 0.4]])
    diff = post.log_density(X) - np.array([-p.objective(x) / (2 * 0.05 ** 2) for x in X])
    np.testing.assert_allclose(diff, diff[0], atol=1e-8)
    assert np.all(np.isneginf(post.log_density(np.array([[-0.01, 0.5, 0.5], [0.5, 1.01, 0.5]]))))


@pytest.mark.parametrize("constraints", ["exact", "thesis"])
def test_feasibility_matches_problem_constraints(constraints):
    p = truncated_problem(constraints)
    post = build_posterior(p)
    rng = np.random.default_rng(3)
    X = rng.uniform([0, -0.7, -0.7] * 2, [1.1, 0.7, 0.7] * 2, size=(4000, 6))
    ours = post.target.feasible(X, tol=0.0)
    theirs = np.array([p.max_violation(x) == 0 for x in X])
    assert np.array_equal(ours, theirs)
    assert ours.sum() > 50 and (~ours).sum() > 50


def test_weak_prior_on_unpenalised_components():
    p = truncated_problem()
    post = build_posterior(p)
    assert post.weak_components == 4  # s1, s2 of both pixels (Gamma penalises s0 only)
    with pytest.raises(ProblemError, match="weak_prior_std"):
        build_posterior(p, weak_prior_std=-1.0)
    lam0 = make_problem(2, 3, np.zeros(6), m=3, lam=0.0)  # rank-deficient A, no Tikhonov
    with pytest.raises(ProblemError, match="not positive definite"):
        build_posterior(lam0, weak_prior_std=None)
    assert build_posterior(lam0).weak_components == 6


def test_sigma_sources():
    p = make_problem(4, 1, [0.3, 0.6, 0.5, 0.4], m=400, sigma=0.05, lam=1e-3)
    assert noise_sigma(p) == (0.05, "meta.noise_sigma")
    assert build_posterior(p, sigma=0.2).sigma == 0.2
    with pytest.raises(ProblemError, match="sigma"):
        build_posterior(p, sigma=0.0)
    p.meta = {}
    post = build_posterior(p)
    assert post.sigma_source.startswith("estimated")
    assert abs(post.sigma / 0.05 - 1) < 0.15
    assert abs(estimate_sigma(p, p.x_true) / 0.05 - 1) < 0.15


def test_posterior_problem_records_noise_sigma():
    p = posterior_spec(scene="tiny", model="known-angle", noise=0.02, seed=1,
                       data="model").build()
    y_clean = p.A @ p.x_true
    assert p.meta["noise_sigma"] == pytest.approx(0.02 * y_clean[0::3].max())
    q = posterior_spec(scene="tiny", model="known-angle", noise=0.02, seed=1).build()
    assert q.meta["data"] == "physics" and np.ptp(q.noise_std) == 0
    assert q.meta["noise_sigma"] == pytest.approx(q.noise_std[0])
    del p.meta["noise_sigma"]  # the relative meta["noise"] resolves through the named scene
    assert noise_sigma(p) == (pytest.approx(0.02 * y_clean[0::3].max()),
                              "meta.noise (relative, scene)")
    p.meta["scene_hash"] = "0" * 16  # a scene changed since: not trusted
    assert noise_sigma(p) is None
    with pytest.raises(ProblemError, match="noise"):
        posterior_spec(scene="tiny", model="known-angle", noise=0.0).build()


# --- exact HMC mechanics ----------------------------------------------------------------------

def test_quadratic_root_finder_against_dense_scan():
    rng = np.random.default_rng(5)
    t = np.linspace(0, np.pi, 40001)
    checked = 0
    for _ in range(200):
        A0, A1, B1, A2, B2 = rng.normal(size=5)
        q = A0 + A1 * np.cos(t) + B1 * np.sin(t) + A2 * np.cos(2 * t) + B2 * np.sin(2 * t)
        if q[0] <= 0:
            continue
        neg = np.flatnonzero(q < 0)
        expected = t[neg[0]] if neg.size else np.inf
        got = _quad_first_root(A0, A1, B1, A2, B2, np.pi)
        if np.isfinite(expected):
            assert got == pytest.approx(expected, abs=1e-4)
            checked += 1
        else:
            assert np.isinf(got) or q.min() < 1e-4
    assert checked > 20


@pytest.mark.parametrize("constraints", ["exact", "thesis"])
def test_trajectory_conserves_energy_and_stays_feasible(constraints):
    post = build_posterior(truncated_problem(constraints))
    hmc = ExactHMC(post.target)
    rng = np.random.default_rng(2)
    x = post.target.interior.copy()
    P, mu = post.target.precision, post.target.mean
    total = 0
    for _ in range(200):
        v = hmc.R @ rng.standard_normal(6)
        a, b = (x - mu).copy(), v.copy()
        e0 = a @ P @ a + b @ P @ b
        nb, finished = _move(hmc.mu, a, b, np.pi / 2, hmc.F.indptr, hmc.F.indices, hmc.F.data,
                             hmc.h0, hmc.G, hmc.Sigma, hmc.qi, hmc.qw, hmc.mMm, 10000)
        assert finished
        assert a @ P @ a + b @ P @ b == pytest.approx(e0, rel=1e-9)
        x = mu + a
        assert post.target.violation(x[None])[0] <= 1e-12
        total += nb
    assert total > 100  # walls were hit: the test exercised reflections


def test_hmc_flags_too_few_chains():
    cs = sample_posterior(build_posterior(far_problem()), 200, n_chains=2, seed=0)
    d = diagnose(cs)
    assert not d.reliable and "only 2 independent chains" in d.reason


@pytest.mark.parametrize("eps", [0.0, 1e-16, -1e-16])
def test_a_state_on_a_wall_moving_out_is_reflected_not_carried_through(eps):
    """The state a bounce leaves on (or, by rounding, just past) another wall, moving out:
    the kernel reflects it at once. Before, that wall's outward crossing (just behind the
    state) was taken for the next one a full arc later and the trajectory ran on outside
    (final x -0.57 here; 24 of 13,200 scale steps of ``polnlos uq --scene tiny``)."""
    import scipy.sparse as sp

    lb = 0.5  # the box [0.5, 1] of a N(0, 1), the state at its floor, velocity -1
    F = sp.csr_matrix(np.array([[1.0], [-1.0]]))
    mu, Sigma = np.zeros(1), np.eye(1)
    h0 = F @ mu + np.array([-lb, 1.0])
    G = np.ascontiguousarray((F @ Sigma).T)
    a, b = np.array([lb * (1 + eps)]), np.array([-1.0])
    nb, finished = _move(mu, a, b, 1.0, F.indptr, F.indices, F.data, h0, G, Sigma,
                         np.zeros((0, 1), np.int64), np.zeros(1), np.zeros(0), 1000)
    assert finished and nb >= 1
    assert lb - 1e-12 <= mu[0] + a[0] <= 1.0 + 1e-12


def test_hmc_rejects_bad_input():
    post = build_posterior(truncated_problem())
    with pytest.raises(ValueError, match="feasible"):
        ExactHMC(post.target).sample(10, n_chains=1, x0=np.full((1, 6), -1.0))
    with pytest.raises(ValueError, match="trajectory"):
        ExactHMC(post.target, trajectory="long")


# --- (a) unconstrained: closed form ------------------------------------------------------------

@pytest.mark.parametrize("trajectory", ["fixed", "random"])
def test_a_hmc_matches_closed_form_far_from_walls(trajectory):
    post = build_posterior(far_problem())
    cs = sample_posterior(post, 1000, n_chains=4, seed=1, trajectory=trajectory)
    d = diagnose(cs)
    assert cs.info["bounces_per_iteration"] == 0
    assert d.reliable, d.reason
    zm, zc = moment_z_scores(cs.flat, post.target.mean, post.target.cov,
                             d.ess_bulk_min)
    assert zm < 4.5 and zc < 5.0


@pytest.mark.parametrize("pixels, c", [(2, 1), pytest.param(2, 3, marks=pytest.mark.slow)])
def test_a_emcee_matches_closed_form_far_from_walls(pixels, c):
    """emcee against the closed form (walls immaterial); 2 x 1 is the default suite's fast
    version (converged in about 11 s at load 4), 2 x 3 runs with the slow tests."""
    post = build_posterior(far_problem(pixels, c))
    run = es.sample(post, es.EmceeSettings(seed=3, time_limit=120))
    d = run.diagnostics
    assert d.reliable, d.reason
    assert 0.2 < d.acceptance < 0.9 and d.n_over_tau > 50 and d.rhat_max < 1.01
    zm, zc = moment_z_scores(run.chains.flat, post.target.mean, post.target.cov,
                             d.ess_bulk_min)
    assert zm < 4.5 and zc < 5.0


# --- (b) small truncated cases: rejection sampling ---------------------------------------------

def ks_pvalues(samples, reference, ess):
    step = max(1, int(len(samples) // max(ess, 1)))
    return np.array([ks_2samp(samples[::step, i], reference[:, i]).pvalue
                     for i in range(samples.shape[1])])


def against_rejection(sample, diagnose, constraints: str, draws: int):
    """(posterior, exact rejection draws, chains, diagnostics, KS p-values) of ``sample`` on
    the truncated test posterior; the diagnostics must say the chains converged."""
    post = build_posterior(truncated_problem(constraints))
    ref = rejection_sample(post.target, np.random.default_rng(11), 20000)
    cs = sample(post, draws, n_chains=4, seed=2)
    d = diagnose(cs)
    assert d.reliable, d.reason
    return post, ref, cs, d, ks_pvalues(cs.flat, ref, d.ess_bulk_min)


@pytest.mark.parametrize("constraints", ["exact", "thesis"])
def test_b_hmc_marginals_match_rejection_sampling(constraints):
    post, ref, cs, d, pvalues = against_rejection(sample_posterior, diagnose, constraints, 1500)
    assert cs.info["bounces_per_iteration"] > 0.5 and cs.info["escapes"] == 0
    assert pvalues.min() > 1e-3
    # the truncation matters: the unconstrained Gaussian would fail the same test
    unc = post.target.sample_unconstrained(np.random.default_rng(0), 6000)
    assert ks_pvalues(unc, ref, 6000).min() < 1e-6


@pytest.mark.parametrize("case, param", [
    ("box", "reject"),
    ("one pixel", "reject"),  # the default suite's emcee-vs-exact case on the cone (~20 s)
    pytest.param("one pixel", "transform", marks=pytest.mark.slow),
    pytest.param("two pixels", "reject", marks=pytest.mark.slow),
    pytest.param("two pixels thesis", "reject", marks=pytest.mark.slow)])
def test_b_emcee_marginals_match_rejection_sampling(case, param):
    problem = {"box": box_truncated, "one pixel": one_pixel_truncated,
               "two pixels": truncated_problem,
               "two pixels thesis": lambda: truncated_problem("thesis")}[case]()
    post = build_posterior(problem)
    ref = rejection_sample(post.target, np.random.default_rng(12), 20000)
    unc = post.target.sample_unconstrained(np.random.default_rng(0), 6000)
    assert ks_pvalues(unc, ref, 6000).min() < 1e-6  # the truncation matters
    run = es.sample(post, es.EmceeSettings(seed=4, time_limit=200, param=param))
    d = run.diagnostics
    assert d.reliable, d.reason
    assert np.all(post.target.feasible(run.chains.flat, tol=0.0))
    assert ks_pvalues(run.chains.flat, ref, d.ess_bulk_min).min() > 1e-3


def test_feasible_map_roundtrip_and_jacobian():
    post = build_posterior(make_problem(1, 3, [0.5, 0.1, 0.0]))
    fmap = es.FeasibleMap(post)
    rng = np.random.default_rng(0)
    Z = rng.normal(size=(50, 3))
    X, logj = fmap.forward(Z)
    assert np.all(post.target.feasible(X, tol=0.0))
    np.testing.assert_allclose(fmap.inverse(X), Z, atol=1e-8)
    h = 1e-6
    for z, lj in zip(Z[:10], logj[:10]):
        J = np.column_stack([(fmap.forward(z + h * e)[0][0] - fmap.forward(z - h * e)[0][0]) / (2 * h)
                             for e in np.eye(3)])
        assert lj == pytest.approx(np.log(abs(np.linalg.det(J))), abs=1e-6)


# --- (c) simulation-based calibration ---------------------------------------------------------

def draw_from_prior(rng, lam, sigma, I_max, rho, weak_std):
    """One pixel (s0, s1, s2) from the truncated prior, by rejection from the bounding box."""
    while True:
        x = rng.uniform([0, -rho * I_max, -rho * I_max], [I_max, rho * I_max, rho * I_max])
        if np.hypot(x[1], x[2]) > rho * x[0]:
            continue
        log_p = (-lam * x[0] ** 2 / (2 * sigma ** 2)
                 - (x[1] ** 2 + x[2] ** 2) / (2 * (weak_std * I_max) ** 2))
        if np.log(rng.uniform()) < log_p:
            return x


def test_c_simulation_based_calibration():
    rng = np.random.default_rng(21)
    sigma, lam, levels = 0.1, 0.04, (0.5, 0.9, 0.95)
    A = 0.3 * rng.normal(size=(4, 3)) + 0.3 * np.eye(4, 3)
    per_rep = []
    for r in range(120):
        x = draw_from_prior(rng, lam, sigma, 1.0, 0.6, 10.0)
        y = A @ x + sigma * rng.normal(size=4)
        p = Problem(A=A, y=y, n_components=3, I_max=1.0, rho_max=0.6, lam=lam,
                    tikhonov_diag=tikhonov_weights(1, 3), x_true=x)
        post = build_posterior(p, sigma=sigma)
        cs = sample_posterior(post, 400, n_chains=1, seed=r, warmup=20)
        per_rep.append([coverage(cs.flat, x, levels)[lv] for lv in levels])
    per_rep = np.array(per_rep)
    cov_hat = per_rep.mean(0)
    se = np.maximum(per_rep.std(0, ddof=1) / np.sqrt(len(per_rep)),
                    np.sqrt(np.array(levels) * (1 - np.array(levels)) / (3 * len(per_rep))))
    assert np.all(np.abs(cov_hat - levels) < 4 * se + 0.01), (cov_hat, se)


# --- emcee: refusal and flags -----------------------------------------------------------------

def test_emcee_refuses_high_dimension_with_advice():
    p = make_problem(es.MAX_DIM + 1, 1, np.full(es.MAX_DIM + 1, 0.5), sigma=0.1, lam=0.1)
    ok, why = es.supports(p)
    assert not ok and "known-angle" in why and "region of interest" in why
    run = es.sample(build_posterior(p))
    d = run.diagnostics
    assert not d.reliable and d.reason.startswith("refused") and "coarser monitor grid" in d.reason
    assert "--backend exact-hmc" in d.reason  # one unknown per pixel
    assert run.chains.chains.shape[1] == 0
    res = es.solve(p, es.SolverOptions())
    assert res.status == "unsupported" and "converged=False" in res.message


def test_emcee_flags_short_runs():
    post = build_posterior(truncated_problem())
    run = es.sample(post, es.EmceeSettings(time_limit=0.5, first_chunk=50))
    d = run.diagnostics
    assert not d.reliable
    assert "run longer" in d.reason and "time_limit budget" in d.reason
    forced = es.sample(post, es.EmceeSettings(time_limit=0.5, first_chunk=50, max_dim=4, force=True))
    assert not forced.diagnostics.reliable and "forced past the limit" in forced.diagnostics.reason


def test_a_emcee_solve_matches_closed_form_far_from_walls():
    """(a) for emcee through the solver interface: posterior mean and std (full covariance:
    the slow test above)."""
    p = far_problem(2, 1)
    res = es.solve(p, es.SolverOptions(time_limit=100, extra={"seed": 1}))
    assert res.backend == "emcee" and res.x.shape == (2,)
    assert res.status == "optimal", res.message
    d = res.info["diagnostics"]
    assert d["converged"] and d["n_over_tau"] > 50
    post = build_posterior(p)
    sd = np.sqrt(np.diag(post.target.cov))
    ess = d["ess_bulk_min"]
    assert np.all(np.abs(res.x - post.target.mean) < 4.5 * sd / np.sqrt(ess))
    assert np.all(np.abs(res.info["posterior_std"] / sd - 1) < 4.5 / np.sqrt(2 * ess))


# --- outputs and CLI --------------------------------------------------------------------------

def test_plots_and_coverage_table(tmp_path):
    p = truncated_problem()
    p.image_shape = (1, 2)
    post = build_posterior(p)
    cs = sample_posterior(post, 200, n_chains=2, seed=0)
    plots.posterior_maps(cs.flat, p, path=tmp_path / "maps.png")
    plots.corner_plot(cs.flat, [0, 1, 3], truth=p.x_true, path=tmp_path / "corner.png")
    plots.trace_plot(cs.chains, [0, 3], path=tmp_path / "trace.png")
    for name in ("maps.png", "corner.png", "trace.png"):
        assert (tmp_path / name).stat().st_size > 1000
    text = plots.coverage_table([{"label": "hmc", "coverage": {0.5: 0.5, 0.9: 0.875, 0.95: 1.0},
                                  "n": 8}], path=tmp_path / "cov.md")
    assert "| hmc | 8 | 0.500 ± 0.177 | 0.875 ± 0.106 | 1.000 ± 0.077 |" in text
    lo, hi = credible_interval(cs.flat, 0.9)
    assert np.all(lo < hi)


def _parser():
    parser = argparse.ArgumentParser(prog="polnlos")
    add_parsers(parser.add_subparsers(dest="command", required=True))
    return parser


def test_cli_exact_hmc_json_and_outputs(tmp_path, capsys):
    args = _parser().parse_args(["uq", "--scene", "tiny", "--model", "known-angle", "--sampler",
                                 "exact-hmc", "--samples", "300", "--seed", "1", "--noise", "0.01",
                                 "--json", "--out", str(tmp_path)])
    code = cmd_uq(args)
    out = json.loads(capsys.readouterr().out)
    for key in ("ess_per_second", "acceptance", "tau", "rhat_max", "coverage_90", "converged",
                "reason", "calibrated", "calibration", "interval"):
        assert key in out
    assert "reliable" not in out and "highest-density" in out["interval"]
    assert out["unknowns"] == 64 and out["acceptance"] == 1.0
    # exact HMC on this posterior converges in 4 x 300 draws; what it estimates matches a
    # long independent run (the mean within 5 Monte Carlo errors in every unknown)
    assert out["converged"] and code == 0, out["reason"]
    assert out["rhat_max"] < 1.01 and out["ess_bulk_min"] >= 400
    summary = np.load(tmp_path / "posterior_summary.npz")
    p = posterior_spec(scene="tiny", model="known-angle", noise=0.01, seed=1,
                       weight=out["weight"]).build()
    long = sample_posterior(build_posterior(p), 3000, n_chains=4, seed=9)
    mcse = long.flat.std(0) * np.sqrt(1 / out["ess_bulk_min"] + 1 / 4000)
    assert np.all(np.abs(summary["mean"] - long.flat.mean(0)) <= 5 * mcse)
    cal = out["calibration"]
    assert cal["calibrated"] == (not any(r["low"] for r in cal["levels"].values()))
    if not cal["calibrated"]:
        assert "not a sampler failure" in cal["meaning"]
    assert out["ess_per_second"] > 0 and 0 <= out["coverage_90"] <= 1
    for name in ("summary.json", "posterior_maps.png", "corner.png", "trace.png", "coverage.md",
                 "posterior_summary.npz"):
        assert (tmp_path / name).exists()


def test_cli_emcee_refusal_text(capsys):
    args = _parser().parse_args(["uq", "--scene", "tiny", "--model", "linear", "--sampler", "emcee"])
    assert cmd_uq(args) == 1
    text = capsys.readouterr().out
    assert "converged       false (refused: dimension 192 > " in text
    assert "use --backend cone-gibbs" in text  # the polarised model's sampler
    assert "did the sampler converge?" in text and "do the intervals contain the truth?" in text


def test_cli_bad_input(capsys):
    with pytest.raises(ValueError, match="--noise"):  # noise-free data: refused before any work
        cmd_uq(_parser().parse_args(["uq", "--noise", "0"]))
    with pytest.raises(SystemExit):  # refused by the flag's type
        _parser().parse_args(["uq", "--noise", "-1"])
    assert "--noise" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        _parser().parse_args(["uq", "--sampler", "metropolis"])


def test_run_uq_unknown_sampler():
    with pytest.raises(ValueError, match="sampler"):
        run_uq(build_posterior(truncated_problem()), "gibbs")


def test_highest_density_interval_reaches_the_bound():
    """A truth on the wall (s0 = 0) is inside the one-sided interval, never an equal-tailed one."""
    rng = np.random.default_rng(0)
    samples = np.abs(rng.normal(size=(4000, 3)))  # half-normal: mass piled at the bound 0
    lo, hi = credible_interval(samples, 0.9, lower=np.zeros(3))
    assert np.all(lo == 0.0) and np.allclose(hi, 1.645, atol=0.1)
    truth = np.zeros(3)
    assert coverage(samples, truth, (0.9,), lower=np.zeros(3))[0.9] == 1.0
    assert coverage(samples, truth, (0.9,))[0.9] == 0.0  # no bound given: not covered
    centred = rng.normal(size=(4000, 2))  # symmetric: the shortest interval is central
    lo, hi = credible_interval(centred, 0.9)
    assert np.allclose(lo, -1.645, atol=0.2) and np.allclose(hi, 1.645, atol=0.2)


def test_calibration_is_a_separate_answer():
    from polnlos_opt.uq.diagnostics import calibration

    low = calibration({0.9: 0.4}, 64)
    assert low["calibrated"] is False and "prior" in low["meaning"]
    assert calibration({0.9: 0.9}, 64)["calibrated"] is True
    assert calibration(None, 64)["calibrated"] is None
