"""SBC helpers: the prior draw is the posterior's prior (truncation included), rank coverage
is exactly nominal for exact independent draws."""

import numpy as np
import pytest
from scipy.stats import ks_2samp

from polnlos_opt.problem import Problem, tikhonov_weights
from polnlos_opt.uq import build_posterior
from polnlos_opt.uq.cone_gibbs import sample_posterior
from polnlos_opt.uq.posterior import prior_precision
from polnlos_opt.uq.sbc import prior_draw, rank_coverage, ranks


def uninformative(constraints="exact", L=1):
    """A with negligible columns: the posterior is the prior (the sampler draws it exactly)."""
    rng = np.random.default_rng(0)
    c = 3
    A = 1e-9 * rng.normal(size=(4 * L, c * L))
    return Problem(A=A, y=np.zeros(4 * L), n_components=c, I_max=1.0, rho_max=0.6, lam=0.3,
                   tikhonov_diag=tikhonov_weights(L, c), constraints=constraints,
                   meta={"noise_sigma": 1.0})


@pytest.mark.parametrize("constraints", ["exact", "thesis"])
def test_prior_draw_is_the_posteriors_truncated_prior(constraints):
    post = build_posterior(uninformative(constraints))
    prec = prior_precision(post.problem, post.sigma, post.weak_prior_std)
    assert np.allclose(np.diag(post.target.precision), prec, rtol=1e-6)
    rng = np.random.default_rng(1)
    X = np.array([prior_draw(rng, post) for _ in range(3000)])
    assert np.all(post.target.feasible(X, tol=0.0))
    cs = sample_posterior(post, 3000, n_chains=2, seed=3)
    thinned = cs.flat[::4]
    for i in range(3):
        assert ks_2samp(X[:, i], thinned[:, i]).pvalue > 1e-3


def test_rank_coverage_is_nominal_for_independent_draws():
    rng = np.random.default_rng(0)
    n = 20000
    truth = rng.normal(size=n)
    draws = rng.normal(size=(79, n))
    cov = rank_coverage(draws, truth, (0.5, 0.9, 0.95))
    for lv, v in cov.items():
        assert abs(v - lv) < 4 * np.sqrt(lv * (1 - lv) / n)
    assert set(np.unique(ranks(draws, truth))) == set(range(80))
    narrow = rank_coverage(0.5 * draws, truth, (0.9,))  # an overconfident posterior is caught
    assert narrow[0.9] < 0.8
    with pytest.raises(ValueError, match="draws"):
        rank_coverage(draws[:50], truth, (0.95,))
