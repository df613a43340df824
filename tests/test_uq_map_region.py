"""MAP-based approximate credible regions (polnlos_opt.uq.map_region, Pereyra 2017): the
threshold, the region's local intervals against closed forms and brute force on U, the
certificate gate, one definition of U with the samplers' target, and `polnlos uq
--sampler map-region`."""

import argparse
import json
import math

import numpy as np
import pytest
from scipy import stats

from polnlos_opt.problem import Problem
from polnlos_opt.uq import map_region as mr
from polnlos_opt.uq import posterior_spec
from polnlos_opt.uq.langevin_target import LangevinTarget
from polnlos_opt.cli.uq import add_parsers, cmd_uq


def gaussian_problem(n=20, sigma=0.05, seed=0):
    """One component per pixel, posterior std ~0.01 around 0.5: the box [0, 1] lies far
    outside every local interval, so U is the closed-form Gaussian's along every line."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(3 * n, n))
    x_true = np.full(n, 0.5)
    y = A @ x_true + sigma * rng.normal(size=3 * n)
    return Problem(A=A, y=y, n_components=1, I_max=1.0, rho_max=0.6, lam=1e-3,
                   tikhonov_diag=np.ones(n), image_shape=(4, n // 4), x_true=x_true,
                   meta={"noise_sigma": sigma})


def test_threshold_formula_and_validity():
    assert mr.tau_alpha(0.1, 100) == pytest.approx(math.sqrt(16 * math.log(30) / 100))
    assert mr.threshold(5.0, 0.1, 100) == pytest.approx(5.0 + 100 * mr.tau_alpha(0.1, 100) + 100)
    assert mr.tau_alpha(0.5, 100) < mr.tau_alpha(0.1, 100) < mr.tau_alpha(0.05, 100)
    with pytest.raises(ValueError, match="4 exp"):
        mr.tau_alpha(0.1, 9)  # 4 exp(-3) = 0.199 > 0.1
    for bad in (0.0, 1.0, -0.1):
        with pytest.raises(ValueError, match="alpha"):
            mr.tau_alpha(bad, 100)


def test_exact_gaussian_intervals_and_conservative_threshold():
    p = gaussian_problem()
    sigma, n = 0.05, p.n
    P = (p.A.T @ p.A + p.lam * np.eye(n)) / sigma ** 2
    mu = np.linalg.solve(P, p.A.T @ p.y / sigma ** 2)
    reg = mr.map_region(p)
    assert reg.certified, reg.reason
    assert np.allclose(reg.x_map, mu, atol=1e-8)
    for lev in (0.5, 0.9, 0.95):
        lo, hi = reg.bounds(lev)
        margin = n * mr.tau_alpha(1 - lev, n) + n
        half = np.sqrt(2 * margin / np.diag(P))  # U - U* = (x - mu)_i^2 P_ii / 2 along e_i
        assert np.allclose(lo, mu - half, atol=1e-9) and np.allclose(hi, mu + half, atol=1e-9)
        # conservative: the exact HPD threshold chi2_n(lev) / 2 is below Pereyra's margin,
        # i.e. the approximate region holds more than lev of the posterior
        assert stats.chi2.ppf(lev, n) / 2 < margin
        assert stats.chi2.cdf(2 * margin, n) >= lev
    assert reg.coverage[0.9] == 1.0


def test_region_contains_map_and_shrinks_as_alpha_grows():
    p = posterior_spec(scene="tiny", weight=1e-4, noise=0.01).build()
    reg = mr.map_region(p)
    assert reg.certified, reg.reason
    s0 = reg.x_map[0::3]
    prev = None
    for lev in (0.95, 0.9, 0.5):  # alpha 0.05, 0.1, 0.5
        lo, hi = reg.bounds(lev)
        assert np.all(lo <= s0 + 1e-12) and np.all(s0 <= hi + 1e-12)
        assert np.all(lo >= 0) and np.all(hi <= p.I_max)
        if prev is not None:
            assert np.all(lo >= prev[0] - 1e-12) and np.all(hi <= prev[1] + 1e-12)
            assert np.median(hi - lo) < np.median(prev[1] - prev[0])
        prev = (lo, hi)
    assert reg.info["endpoint_check"]["max_mismatch"] < 1e-9
    post = mr.posterior_problem(p, reg.sigma)
    u = mr.neg_log_posterior(post, reg.sigma, reg.x_map)
    assert u <= reg.levels[0.5]["gamma"] and reg.levels[0.5]["u_map"] == pytest.approx(u)


@pytest.mark.parametrize("tv", [0.0, 1e-4])
def test_superpixel_intervals_against_brute_force_on_U(tv):
    p = posterior_spec(scene="tiny", model="intensity", regulariser="tv" if tv else "tikhonov",
                       weight=tv or 1e-4, lam=1e-6 if tv else None).build()
    reg = mr.map_region(p, superpixel=2, levels=(0.9,))
    assert reg.certified, reg.reason
    post = mr.posterior_problem(p, reg.sigma)
    labels = mr.superpixel_labels(p, 2)
    loc = mr.LocalIntervals(post, reg.sigma, reg.x_map, labels)
    lo, hi = reg.bounds(0.9)
    gamma = reg.levels[0.9]["gamma"]
    grid = np.linspace(0, p.I_max, 401)
    for j in (0, 5, 10):
        pix = np.flatnonzero(labels == j)[0]
        u = np.array([mr.neg_log_posterior(post, reg.sigma, loc.point(j, xi)) for xi in grid])
        inside = grid[u <= gamma]
        if inside.size == 0:
            assert np.isnan(lo[pix])
            continue
        step = grid[1] - grid[0]
        assert abs(inside.min() - lo[pix]) <= step and abs(inside.max() - hi[pix]) <= step


def test_U_is_the_samplers_posterior():
    """U differences equal the Langevin target's energy differences at feasible points (the
    MY terms vanish there; full Gram, no eigenvalue floor)."""
    p = posterior_spec(scene="tiny", weight=1e-4, noise=0.01).build()
    sigma = p.meta["noise_sigma"]
    s, V = np.linalg.eigh(p.A.T @ p.A)
    t = LangevinTarget(p, gram=(V, s))
    rng = np.random.default_rng(1)
    X = t.dispersed_starts(rng, 3)
    _, E = t.drift(X, with_energy=True)
    post = mr.posterior_problem(p, sigma)
    U = np.array([mr.neg_log_posterior(post, sigma, x) for x in X])
    assert np.allclose(np.diff(U), np.diff(E), rtol=1e-9, atol=1e-6 * np.abs(U).max())


def test_uncertified_map_gives_no_region(monkeypatch):
    p = posterior_spec(scene="tiny", model="intensity", weight=1e-4, noise=0.01).build()
    monkeypatch.setattr(mr, "GAP_SHARE", -1.0)  # no certificate can pass
    reg = mr.map_region(p)
    assert not reg.certified and "not certified" in reg.reason and not reg.levels
    assert reg.summary()["coverage"] is None


def _parser():
    parser = argparse.ArgumentParser()
    add_parsers(parser.add_subparsers())
    return parser


def test_cli_map_region_outputs_and_bad_input(tmp_path, capsys):
    args = _parser().parse_args(["uq", "--scene", "tiny", "--model", "intensity", "--sampler",
                                 "map-region", "--lam", "1e-4", "--json", "--out", str(tmp_path)])
    assert cmd_uq(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["method"] == mr.LABEL and out["converged"] is None and out["certified"]
    assert out["sampler"] == "map-region" and out["coverage_90"] is not None
    assert "conservative" in out["calibration"]["meaning"]
    assert (tmp_path / "posterior_maps.png").exists() and (tmp_path / "coverage.md").exists()
    z = np.load(tmp_path / "posterior_summary.npz")
    assert {"map", "s0_lower_90", "s0_upper_90", "method"} <= set(z)
    assert str(z["method"]) == mr.LABEL
    args = _parser().parse_args(["uq", "--scene", "tiny", "--model", "intensity", "--sampler",
                                 "map-region", "--regulariser", "tv", "--weight", "1e-4"])
    assert cmd_uq(args) == 0
    assert "Pereyra 2017" in capsys.readouterr().out
    with pytest.raises(ValueError, match="--regulariser tv"):
        cmd_uq(_parser().parse_args(["uq", "--scene", "tiny", "--sampler", "cone-gibbs",
                                     "--regulariser", "tv", "--weight", "1e-4"]))
    with pytest.raises(SystemExit):
        _parser().parse_args(["uq", "--sampler", "map-region", "--superpixel", "0"])
    with pytest.raises(ValueError, match="--superpixel"):
        cmd_uq(_parser().parse_args(["uq", "--scene", "tiny", "--superpixel", "2"]))
