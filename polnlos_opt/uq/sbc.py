"""Simulation-based calibration (Talts et al. 2018) of a sampler on a posterior's own model.

A replicate draws x_true from the posterior's prior *including its truncation* (the Tikhonov
Gaussian on the penalised components, the weak Gaussian on the others, restricted to the
Stokes set: :func:`prior_draw`), simulates y = A x_true + sigma e with the posterior's own A
and sigma, and samples the posterior of that y. With exact, independent posterior draws the
rank of x_true among S draws is uniform on {0, ..., S}, so the equal-tailed interval between
the j-th and the (S + 1 - j)-th order statistics holds x_true with probability exactly
(S + 1 - 2 j) / (S + 1) (:func:`rank_coverage`). Rank statistics need about independent
draws: chains are thinned to well over their integrated autocorrelation time first. Coverage
of highest-density intervals from a short autocorrelated chain is biased low by the finite
sample (a shortest window of few effective draws is too short), which is not a property of
the posterior.
"""

from __future__ import annotations

import numpy as np

from .posterior import Posterior, prior_precision


def prior_draw(rng: np.random.Generator, post: Posterior) -> np.ndarray:
    """One x (n,) from the posterior's prior restricted to its Stokes set. The prior precision
    is diagonal, so pixels are independent: per pixel, rejection from the bounding box
    [0, I_max] x [-I_max, I_max]^(c-1) (uniform proposal, kept if inside the set and with
    probability exp(-x^T diag(prec) x / 2) <= 1)."""
    p = post.problem
    c, L, I = p.n_components, p.n // p.n_components, p.I_max
    prec = prior_precision(p, post.sigma, post.weak_prior_std)
    x = np.empty(p.n)
    lo = np.array([0.0] + [-I] * (c - 1))
    hi = np.array([I] + [I] * (c - 1))
    for l in range(L):
        sl = slice(l * c, (l + 1) * c)
        while True:
            z = rng.uniform(lo, hi)
            if not post.target.feasible(_embed(z, l, c, p.n), tol=0.0)[0]:
                continue
            if np.log(rng.uniform()) < -0.5 * np.sum(prec[sl] * z ** 2):
                x[sl] = z
                break
    return x


def _embed(z, l, c, n):
    """(1, n): z at pixel l, zero (feasible) at every other pixel, so that the set's own
    feasibility check decides for pixel l alone."""
    x = np.zeros((1, n))
    x[0, l * c:(l + 1) * c] = z
    return x


def rank_coverage(draws: np.ndarray, truth: np.ndarray, levels) -> dict:
    """Fraction of unknowns whose truth lies in the equal-tailed order-statistic interval of
    nominal level ``lv`` (draws (S, n), about independent; truth (n,)). Needs
    (1 - lv) (S + 1) / 2 to be an integer j >= 1 for every level (S = 79: 50/90/95%):
    the interval is [X_(j), X_(S+1-j)], i.e. j <= rank <= S - j, probability exactly lv."""
    draws = np.asarray(draws, float)
    S = draws.shape[0]
    ranks = np.sum(draws < np.asarray(truth, float)[None, :], axis=0)
    out = {}
    for lv in levels:
        j = (1.0 - lv) * (S + 1) / 2.0
        if abs(j - round(j)) > 1e-9 or round(j) < 1:
            raise ValueError(f"draws: {S} draws cannot give an exact {lv:g} interval "
                             f"((1 - level)(S + 1)/2 must be a whole number >= 1)")
        j = int(round(j))
        out[float(lv)] = float(np.mean((ranks >= j) & (ranks <= S - j)))
    return out


def ranks(draws: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Rank of each unknown's truth among its draws (n,), in {0, ..., S}."""
    return np.sum(np.asarray(draws, float) < np.asarray(truth, float)[None, :], axis=0)
