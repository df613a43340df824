"""Richardson-Romberg extrapolation over the Moreau-Yosida width (polnlos_opt.uq.extrapolate):
the combination, the coupling of its two runs, its bias against a closed-form posterior
pressed against a wall, and ``polnlos uq --extrapolate``."""

import argparse
import json

import numpy as np
import pytest
from scipy import stats

from polnlos_opt.cli.uq import add_parsers, cmd_uq
from polnlos_opt.problem import Problem
from polnlos_opt.uq.extrapolate import combine, extrapolated_run, summaries
from polnlos_opt.uq.langevin import sample
from polnlos_opt.uq.langevin_target import LangevinTarget


def wall_problem(n=16, sigma=0.05, mu=0.0):
    """n independent unknowns, likelihood N(mu, sigma^2) each, on the box [0, 1]: with
    mu = 0 the posterior is a half-normal pressed against the wall at 0 (closed form)."""
    return Problem(A=np.eye(n), y=np.full(n, mu), n_components=1, I_max=1.0, rho_max=0.6,
                   lam=1e-8, tikhonov_diag=np.ones(n), x_true=np.full(n, 0.05),
                   meta={"noise_sigma": sigma})


def test_combine_removes_a_linear_bias_and_stays_admissible():
    truth = {"mean": np.array([0.2, 0.5]), "std": np.array([0.1, 0.05]),
             (0.9, "lower"): np.array([0.0, 0.4]), (0.9, "upper"): np.array([0.4, 0.6])}
    slope = {"mean": np.array([0.3, -0.2]), "std": np.array([0.4, 0.1]),
             (0.9, "lower"): np.array([-0.5, 0.2]), (0.9, "upper"): np.array([0.6, -0.3])}
    w = 0.03
    at = {c: {k: truth[k] + slope[k] * c * w for k in truth} for c in (1, 2)}
    out = combine(at[1], at[2], 2.0, (np.zeros(2), np.ones(2)))
    for k in truth:
        assert np.allclose(out[k], truth[k]), k
    # admissible: bounds clipped to the box, a crossed interval collapsed, std >= 0
    fine = {"mean": np.array([0.01]), "std": np.array([0.01]),
            (0.9, "lower"): np.array([0.02]), (0.9, "upper"): np.array([0.5])}
    coarse = {"mean": np.array([0.05]), "std": np.array([0.05]),
              (0.9, "lower"): np.array([0.0]), (0.9, "upper"): np.array([1.2])}
    out = combine(fine, coarse, 2.0, (np.zeros(1), np.ones(1)))
    assert out["mean"][0] == 0.0 and out["std"][0] == 0.0
    assert out[(0.9, "lower")][0] == out[(0.9, "upper")][0] == pytest.approx(0.02)
    with pytest.raises(ValueError, match="factor"):
        combine(fine, coarse, 1.0, (None, None))


def test_the_two_runs_are_coupled():
    """Same seed, steps and thinning at two MY widths: the chains track each other far more
    closely than an independent run does (the combination's Monte Carlo error stays small)."""
    p = wall_problem(mu=0.5)
    runs = [sample(LangevinTarget(p, my_width=w), "skrock", n_chains=4, seed=s, n_steps=300,
                   thin=3, time_limit=30) for w, s in ((0.03, 1), (0.06, 1), (0.03, 2))]
    a, b, other = (r.chains for r in runs)
    assert a.shape == b.shape == other.shape
    sd = a.std()
    assert np.mean(np.abs(a - b)) < 0.05 * sd
    assert np.mean(np.abs(a - other)) > 0.5 * sd


def test_extrapolation_removes_most_of_the_wall_bias():
    """Half-normal posteriors (std 0.3 I_max) against the wall, MY width 0.03: one run's
    projected mean is about 11% low (the MY leak, an atom at the wall after projection: mass
    r / (1 + r), r = sqrt(lam / (lam + sd^2)), first order in sqrt(lam) / sd; plus a 2% step
    bias), the extrapolation about 4% (the step bias, which it does not remove)."""
    sd = 0.3
    p = wall_problem(sigma=sd)
    exact = {"mean": sd * np.sqrt(2 / np.pi), "upper": sd * stats.norm.ppf(0.95)}
    ex = extrapolated_run(p, "skrock", n_chains=4, seed=0, time_limit=30, n_steps=800)
    assert ex.converged and ex.info["combined"] and ex.widths == (0.03, 0.06)
    one = summaries(ex.runs[0].chains.flat, (np.zeros(p.n), np.ones(p.n)))
    err_one = np.mean(one["mean"]) / exact["mean"] - 1
    err_rr = np.mean(ex.mean) / exact["mean"] - 1
    assert err_one < -0.08 and abs(err_rr) < abs(err_one) / 2, (err_one, err_rr)
    up_one = abs(np.mean(one[(0.9, "upper")]) / exact["upper"] - 1)
    up_rr = abs(np.mean(ex.intervals[0.9][1]) / exact["upper"] - 1)
    assert up_rr < up_one, (up_one, up_rr)
    assert np.all(ex.intervals[0.9][0] == 0.0)  # one-sided at the wall, as the exact one
    assert set(ex.coverage) == {0.5, 0.9, 0.95}


def _parser():
    parser = argparse.ArgumentParser()
    add_parsers(parser.add_subparsers())
    return parser


def _cli(*extra):
    return _parser().parse_args(["uq", "--scene", "tiny", "--model", "intensity", "--sampler",
                                 "skrock", "--extrapolate", "--samples", "60", "--chains", "4",
                                 "--lam", "1e-3", "--json", *extra])


def test_cli_extrapolate(capsys):
    code = cmd_uq(_cli())
    out = json.loads(capsys.readouterr().out)
    assert out["sampler"] == "skrock (extrapolated)"
    # 60 steps per chain: neither coupled run converges (R-hat ~1.06, tail ESS ~130); the
    # combined run is not converged, names each run's failed checks and exits 1
    assert not out["converged"] and code == 1
    assert "MY width 0.03:" in out["reason"] and "MY width 0.06:" in out["reason"]
    assert "R-hat" in out["reason"]
    assert out["info"]["widths"] == [0.03, 0.06] and len(out["info"]["runs"]) == 2
    assert "Richardson-Romberg" in out["interval"] and out["coverage_90"] is not None
    assert out["likelihood"].startswith("scalar")  # the samplers' likelihood rule, recorded
    args = _parser().parse_args(["uq", "--scene", "tiny", "--sampler", "cone-gibbs",
                                 "--extrapolate"])
    with pytest.raises(ValueError, match="--extrapolate: only the unadjusted samplers"):
        cmd_uq(args)


@pytest.mark.slow
def test_cli_extrapolate_writes_the_maps(tmp_path, capsys):
    cmd_uq(_cli("--out", str(tmp_path)))
    capsys.readouterr()
    summary = np.load(tmp_path / "posterior_summary.npz")
    assert summary["mean"].shape == (64,) and np.all(summary["lower_90"] <= summary["upper_90"])
    assert "Richardson-Romberg" in str(summary["method"])
    assert (tmp_path / "posterior_maps.png").exists() and (tmp_path / "trace.png").exists()


def test_weight_rule_file_takes_a_refused_runs_nans(tmp_path):
    """A refused sampler's summary carries NaN (ESS, tau): weight_rule.json writes them as
    null (it raised 'Out of range float values' after the whole run before)."""
    from polnlos_opt.cli.output import write_rule

    rule = {"rule": "discrepancy", "weights": [1e-4, 1e-3], "criterion": [0.5, None],
            "weight": 1e-4, "kind": "lam", "uses_truth": False, "label": "discrepancy",
            "criterion_name": "residual / expected"}
    paths = write_rule(tmp_path, {"rule": rule, "regulariser": "tikhonov",
                                  "ess_bulk_min": float("nan"), "tau": np.float64("nan")})
    out = json.loads((tmp_path / "weight_rule.json").read_text())
    assert out["ess_bulk_min"] is None and out["tau"] is None and len(paths) == 2
