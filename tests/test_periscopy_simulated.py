"""experiments/periscopy_simulated.py (issue 29, item 8) on the small simulated capture of
the real geometry: the residual-structure numbers mean what they say, and the experiment
writes its report with known-truth reconstructions (seconds)."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "experiments"))
import periscopy_simulated as ps  # noqa: E402

from polnlos_opt.problem.capture import capture_system  # noqa: E402


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    cap = ps.quick_capture(tmp_path_factory.mktemp("sim"))
    return cap, dataclasses.replace(ps.MODEL, samples=2)


def test_white_noise_residual_is_one_noise_and_uncorrelated(small):
    cap, model = small
    system = capture_system(cap, model, cap.occluder_ll)
    rng = np.random.default_rng(3)
    meas = np.stack([2e6 * system.A @ cap.truth_unknowns(c) + 5e4 + rng.normal(0, 300, system.A.shape[0])
                     for c in range(3)])
    row = ps.residual_structure("white", dataclasses.replace(cap, measurements=meas), system)
    # Immerkaer's estimate of the noise on a smooth photo is the noise itself: ratio near 1
    assert all(0.85 < v < 1.15 for v in row["noise_ratio"]), row["noise_ratio"]
    assert all(v <= 1 for v in row["correlation_length"]), row["correlation_length"]
    assert all(abs(sum(s) - 1) < 1e-9 for s in row["spectrum"])
    assert all(v < 0.2 for v in row["low_share"])  # white: power spread over all 10 bins


def test_experiment_writes_known_truth_reconstructions(tmp_path):
    assert ps.main(["--quick", "--images", "mushroom,smiley", "--channels", "g",
                    "--regularisers", "tikhonov", "--out", str(tmp_path)]) == 0
    text = (tmp_path / "periscopy-simulated-quick.md").read_text()
    assert "| simulated: smiley |" in text and "| smiley | measured" in text
    rows = [line for line in text.splitlines() if line.startswith("| mushroom | measured")]
    assert len(rows) == 1
    correlation = float(rows[0].split("|")[8])
    assert correlation > 0.6, rows  # the known truth is recovered on the simulated wall
    assert (tmp_path / "periscopy-simulated-quick.png").stat().st_size > 0
