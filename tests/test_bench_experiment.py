"""Smoke run of experiments/bench_solvers.py on the tiny scene, through the harness's
isolation runner."""

from __future__ import annotations

import csv
import importlib
import subprocess
import sys
from pathlib import Path

import pytest

EXP = Path(__file__).resolve().parent.parent / "experiments"


@pytest.fixture(autouse=True)
def experiments_on_path(monkeypatch):
    monkeypatch.syspath_prepend(str(EXP))


def test_help():
    out = subprocess.run([sys.executable, str(EXP / "bench_solvers.py"), "--help"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and "--time-limit" in out.stdout


@pytest.mark.parametrize("isolate", [True, False], ids=["isolated", "in-process"])
def test_tiny_smoke(tmp_path, isolate):
    mod = importlib.import_module("bench_solvers")
    out = tmp_path / "bench_solvers.csv"
    argv = ["--scene", "tiny", "--backends", "admm", "clarabel", "--time-limit", "10",
            "--out", str(out)] + ([] if isolate else ["--no-isolate"])
    assert mod.main(argv) == 0
    with open(out) as f:
        rows = {r["backend"]: r for r in csv.DictReader(f)}
    assert list(rows) == ["clarabel", "admm"]
    clar = rows["clarabel"]
    assert clar["status"] == "optimal" and abs(float(clar["final_gap"])) < 1e-12
    assert float(clar["t_gap_1e-4"]) >= 0 and float(clar["max_violation"]) <= 1e-8
    assert rows["admm"]["status"] in ("optimal", "max_iter", "time_limit")
    assert float(rows["admm"]["rel_image_error"]) < 1.0
    md = out.with_suffix(".md").read_text()
    assert "Target ratios" in md and "admm_t1e-6_over_clarabel" in md
