"""The run record: one declaration gives the CSV columns, the cell types, the report's
DataFrame and the JSON; traces of 3 or 4 values are read in one place."""

from __future__ import annotations

import math

import pytest

from polnlos_opt.bench import record
from polnlos_opt.bench.record import ReferenceRecord, RunRecord, TraceRecord
from polnlos_opt.bench.tables import Table, cell

#: the columns earlier harness versions wrote: their output folders must still resume
LEGACY_RESULT_COLUMNS = [
    "run_id", "attempt", "benchmark", "scenario", "problem_key", "scene", "scene_hash", "model",
    "image", "black_level", "noise", "lam", "constraints", "seed", "n", "m", "n_components",
    "image_rows", "image_cols", "backend", "backend_name", "options", "tier", "tier_tol",
    "time_limit", "status", "message", "killed", "exit_code", "reused_reference", "iterations",
    "seconds", "build_seconds", "solve_seconds", "objective", "f_ref", "reference_status",
    "relative_gap", "max_violation", "optimality", "relative_error", "psnr", "success",
    "success_low", "success_mid", "success_high", "trace_points", "x_path", "blas_threads", "blas",
    "threads", "worker_pid", "started_at", "host", "machine", "cpu", "cpu_count", "python",
    "numpy", "scipy", "casadi", "nlopt", "clarabel", "emcee", "git_commit"]


def test_columns_are_the_record_fields_in_the_legacy_order():
    n = len(LEGACY_RESULT_COLUMNS)
    assert record.RESULT_COLUMNS[:n] == LEGACY_RESULT_COLUMNS
    assert record.RESULT_COLUMNS[n:] == ["reference_certified_gap", "verdict", "verdict_low",
                                         "verdict_mid", "verdict_high", "lower_bound",
                                         "ess_per_second", "coverage_90", "rhat_max", "converged",
                                         "formulation", "regulariser", "weight_rule", "weight",
                                         "weight_rule_seconds", "calibrated", "likelihood",
                                         "mean_error", "width_error", "reference_posterior",
                                         "reference_mc_error", "convergence_check"]
    assert record.TRACE_COLUMNS == ["run_id", "attempt", "backend", "problem_key", "k", "seconds",
                                    "objective", "max_violation", "relative_gap", "relative_error"]
    assert record.REFERENCE_COLUMNS == ["problem_key", "scenario", "status", "objective",
                                        "seconds", "max_violation", "optimality", "iterations",
                                        "message", "x_path", "finished_at", "certified_gap",
                                        "bound", "source", "clarabel_status",
                                        "clarabel_objective", "certify_seconds"]
    kinds = record.kinds(RunRecord)
    assert kinds["exit_code"] is int and kinds["seconds"] is float and kinds["killed"] is bool
    assert kinds["options"] is dict and kinds["status"] is str
    assert set(record.OUTCOME_FIELDS) <= set(record.RESULT_COLUMNS)


def test_machine_metadata_fills_exactly_the_machine_columns():
    from polnlos_opt.bench.metadata import run_metadata

    meta = run_metadata()
    assert set(meta) == set(LEGACY_RESULT_COLUMNS[LEGACY_RESULT_COLUMNS.index("host"):])


def test_verdicts_never_call_an_unverifiable_tier_a_success():
    v = record.run_verdicts("optimal", 1e-12, 0.0, 5e-8)
    assert v == {"low": "success", "mid": "success", "high": "unverifiable"}
    assert record.run_verdicts("optimal", 1e-12, 0.0, None) == {t: "unverifiable" for t in v}
    assert record.run_verdicts("max_iter", 0.0, 0.0, 1e-12) == {t: "failed" for t in v}
    assert record.run_verdicts("unsupported", None, None, 1e-12) == {t: "n/a" for t in v}


def test_a_record_survives_the_table_and_json(tmp_path):
    values = {c: None for c in record.RESULT_COLUMNS}
    values.update(run_id="r1", attempt="a1", benchmark="b", scenario="s | x", status="optimal",
                  message="two\nlines", options={"tol": 1e-4, "extra": {}}, seed=3, n=64,
                  seconds=0.25, relative_gap=float("nan"), psnr=float("inf"), killed=False,
                  success=True, success_low=True, success_mid=False, success_high=False,
                  x_path="", tier="low", git_commit="")
    rec = RunRecord(**values)
    t = Table(tmp_path / "results.csv", record.RESULT_COLUMNS)
    t.repair()
    t.append([rec.row()])
    back = RunRecord.from_row(t.read()[0])
    assert back.options == rec.options and back.seed == 3 and back.n == 64
    assert back.seconds == 0.25 and math.isnan(back.relative_gap) and back.psnr == math.inf
    assert back.killed is False and back.success is True and back.exit_code is None
    assert back.message == "two | lines" and back.x_path == "" and back.objective is None
    df = record.frame(t.read(), RunRecord)
    assert df["seconds"].dtype.kind == "f" and df["success"].dtype == bool
    assert df["n"].iloc[0] == 64 and df["options"].iloc[0] == {"tol": 1e-4, "extra": {}}
    assert math.isnan(df["objective"].iloc[0]) and df["status"].iloc[0] == "optimal"


def test_reference_record_round_trip():
    ref = ReferenceRecord(problem_key="k", scenario="s", status="optimal", objective=1.5,
                          seconds=0.1, max_violation=0.0, optimality=1e-12, iterations=12,
                          message="", x_path=None, finished_at="now")
    back = ReferenceRecord.from_row({c: cell(v) for c, v in ref.row().items()})
    assert back == ReferenceRecord(**{**ref.row(), "x_path": ""})


def test_traces_of_three_and_four_values_are_normalised_once():
    f_ref, yty = 2.0, 10.0
    rows = record.trace_rows([(0.1, 3.0, 1e-3, 0.5), (0.2, 2.5, 0.0)], f_ref, yty)
    assert [r["k"] for r in rows] == [0, 1]
    # (3 - 2) / max(|2|, GAP_FLOOR 10) = 0.5, written out (not computed by the code under test)
    assert rows[0] == {"k": 0, "seconds": 0.1, "objective": 3.0, "max_violation": 1e-3,
                       "relative_gap": 0.5, "relative_error": 0.5}
    assert math.isnan(rows[1]["relative_error"]) and rows[1]["relative_gap"] == 0.25
    assert all(math.isnan(r["relative_gap"]) for r in record.trace_rows([(0, 1.0, 0.0)], None, 1.0))
    TraceRecord(run_id="r", attempt="a", backend="b", problem_key="p", **rows[1])
    with pytest.raises(ValueError, match="trace sample 0"):
        record.trace_rows([(0.1, 3.0)], f_ref, yty)
    assert record.regap_trace(rows, 2.5, yty)[1]["relative_gap"] == 0.0
