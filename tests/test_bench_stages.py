"""polnlos bench scaling --stages: per-stage rows, fitted exponents, files and report blocks."""

from __future__ import annotations

import pytest

from polnlos_opt.bench.stages import (growth_exponents, measure_size, read_stages, report_blocks,
                                      stage_names, write_stages)


def _rows():
    rows = []
    for N in (16, 32, 64):
        n = 3 * N * N
        rows.append({"size": N, "n": n, "m": 2 * n, "rank": 100, "subdivide": "2x2",
                     "status": "ok", "data_s": 1e-6 * n ** 1.5, "data_peak_gb": 0.2,
                     "compression_s": 2e-7 * n ** 2, "compression_peak_gb": 1e-5 * n,
                     "admm_s": 0.5, "admm_peak_gb": 1e-5 * n, "admm_status": "optimal",
                     "admm_certified_gap": 9e-7})
    rows.append({"size": 128, "status": "failed", "message": "out of memory"})
    return rows


def test_growth_exponents_recover_the_powers():
    rows = _rows()
    assert stage_names(rows) == ["data", "compression", "admm"]
    e = growth_exponents(rows)
    assert e["data"] == pytest.approx(1.5) and e["compression"] == pytest.approx(2.0)
    assert e["admm"] == pytest.approx(0.0, abs=1e-12)
    assert growth_exponents(rows, "_peak_gb")["compression"] == pytest.approx(1.0)


def test_write_stages_files_and_report_blocks(tmp_path):
    written = write_stages(_rows(), tmp_path, note="test", chart=False)
    assert {p.name for p in written} == {"stages.csv", "stages.md"}
    md = (tmp_path / "stages.md").read_text()
    assert "| compression | 2 | 1 |" in md and "failed: out of memory" in md
    back = read_stages(tmp_path)
    assert back[0]["n"] == 768 and back[-1]["status"] == "failed"
    blocks = report_blocks(tmp_path, tmp_path / "figures")
    assert [b[0] for b in blocks] == ["p", "table", "table"]
    assert blocks[1][1][1][:3] == ["16", "768", "100"]
    assert report_blocks(tmp_path / "none", tmp_path / "figures") == []


@pytest.mark.slow
def test_stage_chart_into_the_report_figures(tmp_path):
    written = write_stages(_rows(), tmp_path)
    assert {p.name for p in written} >= {"stages.png", "stages.svg"}
    blocks = report_blocks(tmp_path, tmp_path / "figures")
    assert blocks[-1][0] == "img" and (tmp_path / "figures" / "stages.png").exists()


@pytest.mark.slow
def test_measure_size_runs_every_stage_at_8():
    row = measure_size(8, backends=("admm", "clarabel"), backends_max=8, dense_max=8)
    assert row["status"] == "ok" and row["n"] == 192
    for s in ("build", "data", "compression", "admm", "clarabel"):
        assert row[f"{s}_s"] > 0 and row[f"{s}_peak_gb"] > 0
    assert row["admm_status"] == "optimal" and row["admm_certified_gap"] <= 1e-5
    # the independent certificates (problem.check), admm's own claim kept apart
    assert row["certify_s"] > 0 and row["admm_full_certified_gap"] >= row["admm_certified_gap"]
    assert "admm_own_gap" in row
    assert abs(row["clarabel_relative_gap"]) < 1e-4


def test_run_stages_keeps_other_sizes(tmp_path, monkeypatch):
    import subprocess

    import polnlos_opt.bench.stages as st

    write_stages(_rows()[:2], tmp_path, chart=False)

    class Done:
        returncode, stderr = 1, "RuntimeError: no memory"
        stdout = ""

    monkeypatch.setattr(subprocess, "run", lambda *a, **k: Done())
    monkeypatch.setattr(st, "write_stages", lambda rows, out, **k: write_stages(
        rows, out, chart=False, **{kk: v for kk, v in k.items() if kk != "chart"}))
    rows = st.run_stages([32, 128], tmp_path, quiet=True)
    assert [(r["size"], r["status"]) for r in rows] == [(16, "ok"), (32, "failed"),
                                                        (128, "failed")]
    back = read_stages(tmp_path)
    assert [r["size"] for r in back] == [16, 32, 128]
    assert back[0]["status"] == "ok" and back[1]["message"] == "RuntimeError: no memory"
