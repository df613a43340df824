"""cone-gibbs: exactness against rejection sampling, its 1-D/ball kernels, CLI wiring
(default sampler, --out checked before sampling, progress lines) and bench_uq's code path."""

import argparse
import io
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from polnlos_opt.cli.uq import add_parsers, cmd_uq
from polnlos_opt.uq import build_posterior, default_sampler, run_uq
from polnlos_opt.uq.cone_gibbs import ConeGibbs, diagnose, sample_posterior
from polnlos_opt.uq.truncated import ball_min_lower, trunc_normal
from polnlos_opt.uq.progress import Progress
from test_uq import (against_rejection, box_truncated, ks_pvalues, rejection_sample,
                     truncated_problem)

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))


@pytest.mark.parametrize("constraints", ["exact", "thesis"])
def test_marginals_match_rejection_sampling(constraints):
    post, ref, cs, d, pvalues = against_rejection(sample_posterior, diagnose, constraints, 3000)
    assert np.all(post.target.feasible(cs.flat, tol=1e-12))
    assert pvalues.min() > 1e-3
    assert cs.info["fallback_fraction"] < 0.01


def test_tiled_scale_steps_match_rejection_sampling():
    """block_pixels=1: one scale step per pixel on a shifted tiling (the large-image path)."""
    post = build_posterior(truncated_problem())
    ref = rejection_sample(post.target, np.random.default_rng(12), 20000)
    cs = sample_posterior(post, 3000, n_chains=4, seed=4, block_pixels=1)
    d = diagnose(cs)
    assert d.reliable, d.reason
    assert cs.info["scale_blocks_per_iteration"] == 2.0 * cs.info["scale_steps"]
    assert ks_pvalues(cs.flat, ref, d.ess_bulk_min).min() > 1e-3
    with pytest.raises(ValueError, match="block_pixels"):
        ConeGibbs(post, block_pixels=0)


def test_scale_blocks_partition_the_image():
    from polnlos_opt.uq.cone_gibbs import _scale_blocks

    order, starts = _scale_blocks(30, 5, 6, 64)
    assert list(starts) == [0, 30] and sorted(order) == list(range(30))
    for seed in range(5):
        np.random.seed(seed)
        order, starts = _scale_blocks(900, 30, 30, 100)
        assert sorted(order) == list(range(900)) and np.all(np.diff(starts) <= 100)
        for a, b in zip(starts[:-1], starts[1:]):  # each block is one compact tile
            rows, cols = order[a:b] // 30, order[a:b] % 30
            assert rows.max() - rows.min() < 10 and cols.max() - cols.min() < 10


def test_one_component_model_matches_rejection_sampling():
    post = build_posterior(box_truncated())
    ref = rejection_sample(post.target, np.random.default_rng(3), 20000)
    cs = sample_posterior(post, 2000, n_chains=4, seed=5)
    d = diagnose(cs)
    assert d.reliable, d.reason
    assert ks_pvalues(cs.flat, ref, d.ess_bulk_min).min() > 1e-3


def test_truncated_normal_moments():
    from scipy.stats import truncnorm

    for m, s, lo, hi in [(0.0, 1.0, 0.5, 4.0), (3.0, 0.1, -1.0, 0.2), (0.0, 1.0, -0.3, 0.2),
                         (0.0, 1.0, -5.0, 5.0), (1.0, 2.0, 1.5, 1.6)]:
        z = np.array([trunc_normal(m, s, lo, hi) for _ in range(20000)])
        a, b = (lo - m) / s, (hi - m) / s
        assert np.all((z >= lo) & (z <= hi))
        ref_mean, ref_sd = truncnorm.mean(a, b, m, s), truncnorm.std(a, b, m, s)
        assert abs(z.mean() - ref_mean) < 5 * ref_sd / np.sqrt(len(z))
    assert trunc_normal(0.0, 1.0, 0.3, 0.3) == 0.3


def test_ball_bound_is_a_lower_bound():
    rng = np.random.default_rng(0)
    for _ in range(50):
        M = rng.normal(size=(2, 2))
        Q = M @ M.T + 0.1 * np.eye(2)
        qe, Ue = np.linalg.eigh(Q)
        m = rng.normal(size=2) * 3
        R = rng.uniform(0.1, 1.5)
        c_min, z_star = ball_min_lower(qe, np.ascontiguousarray(Ue), m, R)
        ang = np.linspace(0, 2 * np.pi, 4000)
        rad = np.sqrt(np.linspace(0, 1, 60))[:, None] * R
        Z = np.stack([(rad * np.cos(ang)).ravel(), (rad * np.sin(ang)).ravel()], 1)
        vals = np.einsum("ij,jk,ik->i", Z - m, Q, Z - m)
        assert c_min <= vals.min() + 1e-12
        assert c_min >= vals.min() - 1e-3 * max(vals.min(), 1)  # and tight


def test_default_sampler_and_unknown_options():
    assert default_sampler(3) == "cone-gibbs" and default_sampler(1) == "exact-hmc"
    post = build_posterior(truncated_problem())
    res = run_uq(post, n_samples=300, seed=0)
    assert res.diagnostics.sampler == "cone-gibbs" and res.chains.chains.shape == (4, 300, 6)
    with pytest.raises(ValueError, match="sweeps"):
        ConeGibbs(post, sweeps=0)


def test_time_limit_cuts_to_common_length():
    post = build_posterior(truncated_problem())
    cs = sample_posterior(post, 10 ** 7, n_chains=4, seed=0, time_limit=0.3)
    assert cs.info["time_limited"] and cs.chains.shape[1] < 10 ** 7
    assert "stopped at the time limit" in diagnose(cs).reason


def test_progress_lines_when_not_a_terminal():
    buf = io.StringIO()
    bar = Progress(100, "cone-gibbs", delay=0.0, every=0.0, stream=buf)
    bar.update(10, "5 bounces/it")
    bar.close("the 1 s budget ended after 10 of 100 draws per chain")
    text = buf.getvalue().splitlines()
    assert text[0].startswith("cone-gibbs: 10/100 draws") and "5 bounces/it" in text[0]
    assert text[-1] == "cone-gibbs: the 1 s budget ended after 10 of 100 draws per chain"
    quiet = io.StringIO()
    Progress(100, "x", stream=quiet).update(100)  # short runs show nothing
    assert quiet.getvalue() == ""


def _parser():
    parser = argparse.ArgumentParser(prog="polnlos")
    add_parsers(parser.add_subparsers(dest="command", required=True))
    return parser


def test_out_is_checked_before_sampling(tmp_path, monkeypatch):
    import polnlos_opt.uq as uq

    def never(*a, **k):
        raise AssertionError("sampling started before --out was checked")

    monkeypatch.setattr(uq, "run_uq", never)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    from polnlos_opt.cli.main import CLIError

    for out in (blocker, blocker / "sub"):  # the CLI prints either as one error: line, exit 2
        with pytest.raises((ValueError, CLIError), match="--out"):
            cmd_uq(_parser().parse_args(["uq", "--out", str(out)]))
    fresh = tmp_path / "a" / "b"
    with pytest.raises(AssertionError, match="before --out"):
        cmd_uq(_parser().parse_args(["uq", "--out", str(fresh)]))
    assert fresh.is_dir() and not any(fresh.iterdir())


def test_cli_default_is_cone_gibbs_on_the_linear_model(capsys):
    args = _parser().parse_args(["uq", "--scene", "tiny", "--samples", "200", "--json"])
    code = cmd_uq(args)
    out = json.loads(capsys.readouterr().out)
    assert out["sampler"] == "cone-gibbs" and out["model"] == "linear" and out["unknowns"] == 192
    assert code == (0 if out["converged"] else 1)
    assert out["info"]["bounces_per_iteration"] < 2000  # exact HMC: about 9500


def test_cli_budget_line(capsys):
    args = _parser().parse_args(["uq", "--scene", "tiny", "--model", "known-angle",
                                 "--time-limit", "0.05", "--json"])
    assert cmd_uq(args) == 1
    err = capsys.readouterr().err
    assert "budget ended before the sampler converged" in err


def test_bench_uq_tiny_variant(tmp_path):
    import bench_uq

    rows, sbc_out, _ = bench_uq.main(["--quick", "--models", "known-angle", "--sbc", "2",
                                      "--hmc-time", "5",
                                      "--emcee-time", "2", "--out", str(tmp_path)])
    assert [r["sampler"] for r in rows] == ["cone-gibbs", "exact-hmc", "emcee"]
    assert rows[0]["converged"] and rows[2]["reason"].startswith("refused")
    assert set(sbc_out["levels"]) == {"0.5", "0.9", "0.95"}
    assert {"rank", "hpd"} <= set(sbc_out["levels"]["0.9"]) and sbc_out["ranks"] == 79
    text = (tmp_path / "bench_uq.md").read_text()
    assert "| tiny 8x8 known-angle | known-angle | 64 | cone-gibbs | True |" in text
    assert "## SBC" in text and (tmp_path / "bench_uq.csv").exists()
