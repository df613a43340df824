"""Proximal Langevin samplers (polnlos_opt.uq.langevin): exactness where the posterior is a
known Gaussian, the Stokes set and TV through their proximal maps, pilot-based refusal, the
backend interface and the CLI's uncertainty maps."""

import argparse
import json

import numpy as np
import pytest

import forward
from polnlos_opt import backends
from polnlos_opt.problem import Problem, tikhonov_weights
from polnlos_opt.solvers import SolverOptions
from polnlos_opt.uq import default_sampler, posterior_spec, run_uq
from polnlos_opt.uq.langevin import Kernel, diagnose, sample, skrock_stages, steps_needed
from polnlos_opt.uq.langevin_target import LangevinTarget
from polnlos_opt.cli.uq import add_parsers, cmd_uq


def gaussian_problem(seed=0, n=6, sigma=0.05):
    """One component per pixel, posterior std ~0.02 around 0.5: the box [0, 1] is > 20 std
    away, so pi_lam is the closed-form Gaussian N(mu, P^-1) to rounding."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(3 * n, n))
    x_true = np.full(n, 0.5)
    y = A @ x_true + sigma * rng.normal(size=3 * n)
    return Problem(A=A, y=y, n_components=1, I_max=1.0, rho_max=0.6, lam=1e-3,
                   tikhonov_diag=np.ones(n), x_true=x_true, meta={"noise_sigma": sigma})


def closed_form(problem, sigma):
    P = (problem.A.T @ problem.A + problem.lam * np.diag(problem.tikhonov_diag ** 2)) / sigma ** 2
    cov = np.linalg.inv(P)
    return cov @ problem.A.T @ problem.y / sigma ** 2, np.sqrt(np.diag(cov))


@pytest.mark.parametrize("sampler", ["mala", "skrock"])
def test_gaussian_posterior_mean_and_std(sampler):
    p = gaussian_problem()
    mu, sd = closed_form(p, 0.05)
    t = LangevinTarget(p)
    cs = sample(t, sampler, n_chains=8, n_steps=4000 if sampler == "mala" else 1500,
                time_limit=60, seed=1)
    F = cs.flat
    assert np.all(np.abs(F.mean(0) - mu) < 0.1 * sd)
    assert np.all(np.abs(F.std(0) / sd - 1) < (0.1 if sampler == "mala" else 0.12))
    if sampler == "mala":
        assert 0.3 < cs.acceptance < 0.85


def test_preconditioner_is_the_inverse_metric():
    p = gaussian_problem(n=5)
    t = LangevinTarget(p)
    rng = np.random.default_rng(0)
    G = rng.normal(size=(3, p.n))
    S = t.sqrt_precondition(np.eye(p.n))  # M^(1/2), symmetric
    M = S @ S.T
    assert np.allclose(S, S.T, atol=1e-12)
    assert np.allclose(M, np.eye(p.n) / t.delta + (t.V * (t.m - 1.0 / t.delta)) @ t.V.T,
                       atol=1e-12)
    # ||d||^2 in M^-1 agrees with the dense inverse
    assert np.allclose(t.metric_norm2(G), np.einsum("ij,jk,ik->i", G, np.linalg.inv(M), G))
    # drift = M grad log pi_lam: compare with a finite-difference gradient of the energy
    X = np.full((1, p.n), 0.5) + 0.01 * rng.normal(size=(1, p.n))
    MG, E = t.drift(X, with_energy=True)
    g = np.array([(t.drift(X + 1e-6 * e, True)[1] - t.drift(X - 1e-6 * e, True)[1])[0] / 2e-6
                  for e in np.eye(p.n)])
    assert np.allclose(MG[0], -M @ g, rtol=1e-5, atol=1e-6)


def test_wide_operator_gram_matches_the_dense_one():
    """A compressed problem's A (r x n, r < n) gives A^T A's eigenpairs without the n x n Gram."""
    rng = np.random.default_rng(3)
    n, r = 12, 5
    A = rng.normal(size=(r, n)) * np.logspace(0, -3, r)[:, None]
    p = Problem(A=A, y=rng.normal(size=r), n_components=1, I_max=1.0, rho_max=0.6, lam=1e-3,
                tikhonov_diag=np.ones(n), meta={"noise_sigma": 0.05})
    V, s = p.op.gram_eigen(1e-4)
    s_dense, V_dense = np.linalg.eigh(A.T @ A)
    keep = s_dense > 1e-4
    assert V.shape == (n, int(keep.sum())) and len(s) == V.shape[1] < r
    assert np.allclose(np.sort(s), np.sort(s_dense[keep]), rtol=1e-10)
    assert np.allclose(V @ np.diag(s) @ V.T, V_dense[:, keep] @ np.diag(s_dense[keep])
                       @ V_dense[:, keep].T, atol=1e-10)
    assert np.allclose(V.T @ V, np.eye(V.shape[1]), atol=1e-10)


def test_compressed_problem_gives_the_dense_posteriors_gram():
    """posterior_spec(operator="compressed"): the sampler's Gram comes from the k x n factor and
    matches the dense LTM's kept eigenvalues; the drift differs only by the dropped rank."""
    sc = forward.load_scene("tiny")
    pc = posterior_spec(scene=sc, operator="compressed").build()
    pd = posterior_spec(scene=sc, operator="dense").build()
    assert pc.compressed and pc.A.shape[0] < pc.n and not pd.compressed
    tc, td = LangevinTarget(pc), LangevinTarget(pd)
    assert tc.k == td.k and tc.sigma == td.sigma
    assert np.allclose(np.sort(tc.s), np.sort(td.s), rtol=1e-9)
    X = td.dispersed_starts(np.random.default_rng(0), 3)
    a, b = tc.drift(X)[0], td.drift(X)[0]
    assert np.abs(a - b).max() < 1e-2 * np.abs(b).max()


def test_tv_prox_minimises_its_objective():
    p = posterior_spec(scene="tiny", model="intensity", noise=0.01).build()
    p.tv_weight = 1e-3
    t = LangevinTarget(p)
    rng = np.random.default_rng(0)
    V = rng.uniform(0, 1, (2, p.n))
    gamma = 0.05
    for _ in range(20):  # warm-started dual: repeated calls converge
        X = t.tv_prox(V, gamma)

    def obj(Z):
        return 0.5 * np.sum((Z - V) ** 2, axis=1) + gamma * t.tv_value(Z)
    assert np.all(obj(X) <= obj(V))
    for _ in range(5):
        assert np.all(obj(X) <= obj(X + 1e-3 * rng.normal(size=X.shape)) + 1e-9)


def test_skrock_on_the_tiny_scene_converges_with_feasible_draws():
    p = posterior_spec(scene="tiny", noise=0.01).build()
    assert default_sampler(p.n_components, p.n) == "cone-gibbs"
    assert default_sampler(3, 2700) == "skrock" and default_sampler(1, 64, tv=True) == "skrock"
    t = LangevinTarget(p)
    res = run_uq(t, "skrock", time_limit=60)
    d = res.diagnostics
    assert d.converged, d.reason
    assert np.max(t.problem.constraint_set.max_violation(res.chains.flat[-1])) <= 1e-12
    assert res.chains.info["pilot_tau"] > 0 and res.chains.info["stages"] >= 2
    assert d.coverage is not None and 0 < d.coverage[0.9] <= 1


def test_refused_before_the_run_from_its_own_pilot():
    p = posterior_spec(scene="tiny", noise=0.01).build()
    t = LangevinTarget(p)
    cs = sample(t, "mala", time_limit=2.0, n_chains=4)
    assert cs.info["refused"] and cs.chains.shape[1] == 0
    assert cs.info["projected_seconds"] > 2.0 and np.isfinite(cs.info["pilot_tau"])
    d = diagnose(cs, t, p.x_true, 2.0)
    assert not d.converged and "refused after a pilot" in d.reason and "projected" in d.reason


def test_step_rules():
    assert steps_needed(10, 16) >= 50 * 10 and steps_needed(10, 4) > steps_needed(10, 16)
    s = skrock_stages(0.5, 100.0)
    assert ((s - 0.5) ** 2 * (2 - 4 * 0.05 / 3) - 1.5) >= 1.5 * 0.5 * 100
    with pytest.raises(ValueError, match="sampler"):
        Kernel(LangevinTarget(gaussian_problem()), "hmc")


def test_backend_interface():
    p = posterior_spec(scene="tiny", model="intensity", noise=0.01).build()
    r = backends.run(p, "skrock", SolverOptions(time_limit=30))
    assert r.status == "optimal", r.message
    assert r.info["posterior_std"].shape == (p.n,) and np.all(r.info["lower_90"] <= r.x + 1e-12)
    nosigma = Problem(A=p.A, y=p.y, n_components=1, I_max=1.0, rho_max=0.6, lam=p.lam,
                      tikhonov_diag=tikhonov_weights(p.n, 1))
    assert backends.run(nosigma, "mala").status == "unsupported"


def _parser():
    parser = argparse.ArgumentParser()
    add_parsers(parser.add_subparsers())
    return parser


def test_cli_samples_a_tv_posterior(capsys):
    """``uq --regulariser tv``: a TV prior beside the Tikhonov one, by the default Langevin
    sampler, the prior named in the output."""
    args = _parser().parse_args(["uq", "--scene", "tiny", "--model", "intensity",
                                 "--regulariser", "tv", "--weight", "1e-3", "--samples", "50",
                                 "--chains", "4", "--json"])
    code = cmd_uq(args)
    out = json.loads(capsys.readouterr().out)
    assert out["sampler"] == "skrock" and out["prior"] == "tikhonov + tv"
    # 4 chains of 50 steps (kept as 150 thinned-in draws) are far from converged on this
    # posterior (R-hat ~1.6, bulk ESS ~120): the run says so, with the failed checks, and
    # exits 1
    assert out["n_draws"] > 0 and out["ess_bulk_min"] < 400 and out["rhat_max"] > 1.01
    assert not out["converged"] and code == 1
    assert "R-hat" in out["reason"] and "ESS bulk" in out["reason"]


def test_cli_maps_and_refusal(tmp_path, capsys):
    args = _parser().parse_args(["uq", "--scene", "tiny", "--model", "intensity", "--sampler",
                                 "skrock", "--json", "--out", str(tmp_path)])
    code = cmd_uq(args)
    out = json.loads(capsys.readouterr().out)
    assert out["converged"] and code == 0 and out["n_chains"] == 16, out["reason"]
    assert out["calibration"]["checked"] and "Moreau-Yosida" in out["info"]["bias"]
    assert (tmp_path / "posterior_maps.png").exists()
    summary = np.load(tmp_path / "posterior_summary.npz")
    assert set(summary) >= {"mean", "std", "lower_90"}
    # what it estimates, against exact HMC on the same posterior: the mean within the
    # Moreau-Yosida bias (a few tenths of a posterior std), the std within 25%
    from polnlos_opt.uq import build_posterior
    from polnlos_opt.uq.exact_hmc import sample_posterior

    p = posterior_spec(scene="tiny", model="intensity", weight=out["weight"]).build()
    exact = sample_posterior(build_posterior(p), 1000, n_chains=4, seed=5).flat
    z = (summary["mean"] - exact.mean(0)) / exact.std(0)
    assert np.sqrt(np.mean(z ** 2)) < 0.5, np.sqrt(np.mean(z ** 2))
    assert np.median(np.abs(summary["std"] / exact.std(0) - 1)) < 0.25
    args = _parser().parse_args(["uq", "--scene", "tiny", "--sampler", "mala",
                                 "--time-limit", "1", "--json"])
    assert cmd_uq(args) == 1
    out = json.loads(capsys.readouterr().out)
    assert "refused after a pilot" in out["reason"]
    assert "truth is known" in out["calibration"]["meaning"]


def test_run_extended_when_its_own_tau_asks_for_more(monkeypatch):
    """Extend-and-recheck: when the chains fail R-hat or bulk ESS after the projected steps
    (here forced by projecting a tenth of them), they continue by what their own tau asks;
    with no budget left the run says so in its reasons."""
    from polnlos_opt.uq import langevin

    p = gaussian_problem()
    t = LangevinTarget(p)
    monkeypatch.setattr(langevin, "SAFETY", 0.1)
    monkeypatch.setattr(langevin, "MAX_EXTENSIONS", 4)
    cs = sample(t, "skrock", n_chains=8, time_limit=60, seed=2)
    ext = cs.info["extensions"]
    assert ext and ext[0]["steps"] > 0 and not cs.info["time_limited"]
    assert cs.info["steps_kept"] > cs.info["projected_steps"]
    d = diagnose(cs, t, p.x_true)
    assert d.reliable, d.reasons
    cs.info["extensions"] = [{"tau": 50.0, "steps": 0, "needs": 9000, "reason": "no budget left"}]
    assert "asks for about 9000 steps per chain, beyond the budget" in diagnose(cs, t).reason


def test_recheck_values_are_the_diagnostics_own():
    """The recheck's R-hat and bulk ESS, reused by the diagnostics, equal a fresh computation."""
    from polnlos_opt.uq.diagnostics import ess, rhat

    p = gaussian_problem()
    t = LangevinTarget(p)
    cs = sample(t, "skrock", n_chains=8, time_limit=60, seed=4)
    c = cs.info["checked"]
    raw = cs.info["raw_chains"]
    assert c["rows"] == raw.shape[1]
    assert c["rhat_max"] == np.nanmax(rhat(raw)) and c["ess_bulk_min"] == np.nanmin(ess(raw))
    d = diagnose(cs, t)
    assert d.rhat_max == c["rhat_max"] and d.ess_bulk_min == c["ess_bulk_min"]
