"""Samplers in the benchopt benchmark: a ``run_once`` sampler judged against the reference
posterior as the harness judges it.

One ``benchopt run benchmarks/benchopt -d "tiny-3x3[model=intensity]" -s exact-hmc -s admm``
(9 unknowns) beside one ``polnlos bench`` of the same grid point with exact-hmc: the same
problem key, the same posterior mean (the sampler's draws are seeded: the same x), both
converged and verified at the mid tier; an optimiser's point carries no sampler check; the
sampler row through the converter keeps the harness's sampler verdict.
"""

import math

import pytest

pytest.importorskip("benchopt")
pd = pytest.importorskip("pandas")

from helpers import TINY_3X3  # noqa: E402
from test_benchopt import harness_toml, run_both  # noqa: E402

#: test_benchopt's one-problem benchmark at the sampler scene's grid point, with exact-hmc
HARNESS_TOML = harness_toml("benchopt-sampler-check", '[{ name = "exact-hmc", time_limit = 45.0 }]',
                            TINY_3X3, "intensity")


@pytest.fixture(scope="module")
def sampled(tmp_path_factory):
    """(benchopt's table, the harness's results, tmp)."""
    tmp = tmp_path_factory.mktemp("benchopt-samplers")
    return (*run_both(tmp, "tiny-3x3[model=intensity]", ("exact-hmc", "admm"), HARNESS_TOML,
                      harness_codes=(0, 1)), tmp)


def test_sampler_point_judged_against_the_reference_posterior(sampled):
    df, _, _ = sampled
    row = df[df["solver_name"] == "exact-hmc"]
    assert len(row) == 1 and row["sampling_strategy"].iloc[0] == "Run_once"
    row = row.iloc[0]
    assert row["objective_claimed_status"] == "optimal"
    assert row["objective_converged"] == 1.0
    assert 0 < row["objective_reference_mc_error"] < 0.05  # the mid tier verifiable
    assert row["objective_mean_error"] <= 0.1 and row["objective_width_error"] <= 0.1
    assert row["objective_tier"] in ("mid", "high")
    # an optimiser's point beside it carries no sampler check
    opt = df[df["solver_name"].str.startswith("admm")]
    assert (opt["objective_claimed_status"] == "").all()
    assert opt["objective_mean_error"].isna().all()


def test_same_problem_same_posterior_mean_as_the_harness(sampled):
    df, res, _ = sampled
    run = res[res["backend"] == "exact-hmc"].iloc[-1]
    row = df[df["solver_name"] == "exact-hmc"].iloc[0]
    assert row["objective_problem_key"] == run["problem_key"]
    assert math.isclose(row["objective_value"], run["objective"], rel_tol=1e-6)
    assert bool(run["converged"]) and run["verdict_mid"] == "success"
    assert run["mean_error"] <= 0.1 and row["objective_mean_error"] <= 0.1


def test_sampler_curve_through_the_converter(sampled, tmp_path):
    from polnlos_opt.bench.benchopt_table import from_benchopt

    df, _, _ = sampled
    runs, _ = from_benchopt(df[df["solver_name"] == "exact-hmc"], "mid")
    (run,) = runs
    assert run["backend"] == "benchopt:exact-hmc" and run["status"] == "optimal"
    assert run["converged"] is True and run["reference_posterior"] == "converged"
    assert run["verdict_mid"] == "success" and run["success_mid"] is True
    assert run["verdict_high"] in ("success", "unverifiable", "failed")
    # the same row claiming no convergence fails every tier (the harness's sampler rule)
    bad = df[df["solver_name"] == "exact-hmc"].assign(objective_claimed_status="time_limit")
    (run,) = from_benchopt(bad, "mid")[0]
    assert run["verdict_low"] == "failed" and not run["success"]


def test_tightest_tier():
    from polnlos_opt.bench.benchopt_table import tier_reached, tightest_tier

    assert tightest_tier({"low": "success", "mid": "success", "high": "unverifiable"}) == "mid"
    assert tightest_tier({"low": "failed", "mid": "failed", "high": "failed"}) == "none"
    assert tier_reached(1e-7, 0.0, 1e-10) == "mid"
    assert tier_reached(1e-7, 0.0, 1e-5) == "low"  # mid passes, but the reference cannot say
    assert tier_reached(1e-7, 0.0, math.nan) == "unverifiable"
    assert tier_reached(1e-2, 0.0, 1e-10) == "none"
    assert tier_reached(1e-10, 1e-4, 1e-12) == "low"  # the violation decides

