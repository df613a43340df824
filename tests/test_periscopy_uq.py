"""The posterior of a periscopy reconstruction (``polnlos periscopy --uq``): the truth's
coverage under the two scales, and the command on the small simulated capture of the real
format (tests/test_periscopy_cli.py): converged chains, the uncertainty map, coverage."""

from __future__ import annotations

import json

import numpy as np
import pytest

from polnlos_opt.cli.main import main
from polnlos_opt.reconstruct.periscopy_uq import truth_coverage

from test_periscopy_cli import capture_file  # noqa: F401 (the fixture)


def test_coverage_counts_the_scaled_truth_inside():
    t = np.array([0.0, 0.5, 1.0, 1.0])
    lo, hi = np.array([0.0, 0.9, 1.9, 2.5]), np.array([0.1, 1.1, 2.1, 3.0])
    cov = truth_coverage(lo, hi, 2.0 * t, t, photo_scale=2.0)
    assert cov["photo"]["coverage"] == 0.75 and cov["photo"]["inside"].tolist() == [
        True, True, True, False]
    assert cov["posterior_mean"]["scale"] == pytest.approx(2.0)
    assert truth_coverage(lo, hi, t, t, photo_scale=1.0)["posterior_mean"]["coverage"] == 0.25
    with pytest.raises(ValueError, match="shapes"):
        truth_coverage(lo, hi[:3], t, t, 1.0)


def test_uq_flag_writes_the_uncertainty_map(capture_file, tmp_path, capsys):  # noqa: F811
    out = tmp_path / "out"
    code = main(["periscopy", str(capture_file), "--occluder", "measured", "--no-select",
                 "--background", "constant", "--no-reference", "--tier", "low",
                 "--regulariser", "tv", "--channels", "g", "--uq", "--uq-time-limit", "120",
                 "--out", str(out), "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0, summary
    (post,) = summary["posterior"]
    assert post["channel"] == "g" and post["converged"] and post["rhat_max"] < 1.01
    assert post["ess_bulk_min"] >= 400 and post["sigma_source"] == "meta.noise_sigma"
    cov = post["coverage_90"]
    # the simulated wall's noise is the likelihood's: the intervals hold the truth near 90%
    assert 0.75 <= cov["photo"]["coverage"] <= 1.0, cov
    assert 0.75 <= cov["posterior_mean"]["coverage"] <= 1.0, cov
    arrays = np.load(out / "posterior.npz")
    assert arrays["std"].shape == (12, 16, 3)
    g = arrays["std"][:, :, 1]
    assert np.all(g > 0) and np.all(np.isnan(arrays["std"][:, :, 0]))
    assert np.all(arrays["lower"][:, :, 1] <= arrays["upper"][:, :, 1])
    assert (out / "posterior.png").stat().st_size > 0
