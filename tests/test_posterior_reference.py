"""The reference posterior keeps sampling while it has not converged and budget remains, and
a sampler stopped by its time limit is judged by its draws (the limit is a note, not a
failure)."""
from __future__ import annotations

import numpy as np

from polnlos_opt.bench import posterior_reference as pr
from polnlos_opt.uq import build_posterior
from polnlos_opt.uq.cone_gibbs import diagnose, sample_posterior
from test_uq import truncated_problem


def test_an_unconverged_reference_is_extended_within_its_budget(monkeypatch):
    p = truncated_problem()
    # a pilot that promises far more ESS per draw than the chains give: the main run is
    # planned too short to converge, so only the extensions can make it converge
    monkeypatch.setattr(pr, "PILOT_DRAWS", 40)
    summary, arrays = pr.reference_posterior(p, time_limit=30.0, target_ess=5.0)
    assert summary["extensions"] >= 1
    assert summary["status"] == "converged", summary["reason"]
    assert summary["ess_bulk_min"] >= 400 and summary["rhat_max"] < 1.01
    assert arrays["mean"].shape == (p.n,)


def test_a_reference_without_budget_is_not_extended(monkeypatch):
    monkeypatch.setattr(pr, "PILOT_DRAWS", 40)
    summary, _ = pr.reference_posterior(truncated_problem(), time_limit=1.0, target_ess=5.0)
    assert summary["extensions"] == 0 and summary["status"] == "not converged"


def test_a_time_limited_run_is_judged_by_its_draws():
    post = build_posterior(truncated_problem())
    cs = sample_posterior(post, 10 ** 7, n_chains=4, seed=0, warmup=50, time_limit=3.0)
    assert cs.info["time_limited"]
    d = diagnose(cs)
    assert "stopped at the time limit" in d.reason and d.notes == ["stopped at the time limit"]
    assert d.reliable == (d.rhat_max < 1.01 and min(d.ess_bulk_min, d.ess_tail_min) >= 400)
    assert d.reliable, d.reason  # 3 s of this 6-unknown posterior is thousands of ESS
    short = diagnose(sample_posterior(post, 10 ** 7, n_chains=4, seed=0, warmup=50,
                                      time_limit=0.002))
    assert not short.reliable and short.reasons  # too few draws: a failure in its own words
    assert np.isfinite(d.ess_bulk_min)


def test_the_reference_budget_is_the_benchmarks():
    import pytest

    from polnlos_opt.bench.spec import BenchmarkError, benchmark_from_dict, load_benchmark

    assert load_benchmark("default").posterior_time_limit == pr.POSTERIOR_TIME_LIMIT
    grid = {"scenes": ["tiny"], "models": ["intensity"], "images": ["smiley"],
            "black_levels": [0.0], "noise_levels": [0.01], "lams": [1e-4],
            "constraints": ["exact"], "seeds": [0]}
    base = {"name": "b", "grid": grid, "backends": ["cone-gibbs"]}
    assert benchmark_from_dict({**base, "posterior_time_limit": 12.5}).posterior_time_limit == 12.5
    for bad in (-1.0, 0.0, "long", 1e9):
        with pytest.raises(BenchmarkError, match="posterior_time_limit"):
            benchmark_from_dict({**base, "posterior_time_limit": bad})
