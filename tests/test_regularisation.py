"""Regularisers by name and weight rules (issue 21): the vocabulary, the rule on a tiny scene,
the CLI flags and their bad values, and a benchmark file with a regulariser axis."""

import json

import numpy as np
import pandas as pd
import pytest

import forward
from polnlos_opt.bench.grid import expand
from polnlos_opt.bench.spec import BenchmarkError, benchmark_from_dict
from polnlos_opt.bench.sweep import run_benchmark
from polnlos_opt.cli.main import main
from polnlos_opt.problem.assemble import make_problem
from polnlos_opt.problem.io import load_problem, save_problem
from polnlos_opt.problem.regularisation import (DEFAULT_RULE, choose_weight, parse_weight,
                                                problem_arguments)
from polnlos_opt.problem.weights import reweighted
from polnlos_opt.problem.spec import ProblemSpec
from polnlos_opt.solvers.weight_search import WeightSearch


def test_weights_are_numbers_or_rules():
    assert parse_weight("1e-5") == 1e-5 and parse_weight(0) == 0.0
    assert parse_weight("l-curve") == "l-curve" and DEFAULT_RULE == "quasi-optimality"
    for bad in ("-1", -1.0, "nan", float("inf"), "foo", True, None):
        with pytest.raises(ValueError, match="weight"):
            parse_weight(bad)
    assert problem_arguments("tv-s012", 1e-5)["tv_components"] == ("s0", "s1", "s2")
    assert problem_arguments("tikhonov-all", 1e-3) == {"lam": 1e-3, "tikhonov": "identity",
                                                       "tv_weight": 0.0}


def test_default_rule_is_near_the_oracle_on_the_tiny_scene():
    """The polnlos solve default (tiny scene, smiley, 1% noise, Tikhonov): quasi-optimality,
    which never sees the truth, picks a weight within a factor 2 of the oracle's."""
    p = make_problem(forward.load_scene("tiny"), image="smiley", noise=0.01, seed=0, lam=1e-3)
    search = WeightSearch("lam")
    rule = choose_weight(p, "lam", "quasi-optimality", search)
    oracle = choose_weight(p, "lam", "oracle", search)
    assert oracle.uses_truth and not rule.uses_truth and rule.interior
    assert oracle.weight / 2 <= rule.weight <= 2 * oracle.weight
    err = reweighted(p, "lam", rule.weight).relative_error(rule.x)
    assert err <= 1.05 * min(oracle.errors)
    assert len(rule.criterion) == len(rule.weights) <= 13 and search.statuses() == ["optimal"]


def test_oracle_needs_a_truth_and_discrepancy_a_noise_level():
    scene = forward.load_scene("tiny")
    p = make_problem(scene, image="bar", noise=0.0, camera_noise=False, lam=1e-4)
    with pytest.raises(ValueError, match="noise std"):
        choose_weight(p, "lam", "discrepancy", WeightSearch("lam"))
    blind = reweighted(p, "lam", 1e-4)
    blind.x_true = None
    with pytest.raises(ValueError, match="ground truth"):
        choose_weight(blind, "lam", "oracle", WeightSearch("lam"))


def test_tv_rule_records_its_choice_in_the_problem():
    spec = ProblemSpec("glossy-close-tiny", model="linear", image="bar", noise=1e-3,
                       regulariser="tv", weight="l-curve", weight_grid=(1e-6, 1e-4, 3))
    with pytest.raises(ValueError, match="search"):
        spec.build()  # the problem layer runs no solver: a rule needs the search
    p = spec.build(search=WeightSearch)
    rule = p.meta["weight_rule_curve"]
    assert p.has_tv and p.meta["regulariser"] == "tv" and p.meta["weight_rule"] == "l-curve"
    assert p.meta["tv_relative"] == rule["weight"] == 1e-5 and p.meta["weight_rule_seconds"] > 0
    assert rule["criterion"][0] is None  # the L-curve has no curvature at an end


def _run(capsys, argv):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize("argv, flag", [
    (["solve", "--regulariser", "foo"], "--regulariser"),
    (["solve", "--weight", "-1"], "--weight"),
    (["solve", "--weight", "nan"], "--weight"),
    (["solve", "--weight", "quasi"], "--weight"),
    (["solve", "--weight-grid", "1e-3,1e-5,4"], "--weight-grid"),
    (["uq", "--weight", "-1"], "--weight"),
    (["uq", "--regulariser", "tikhonov-all"], "--regulariser"),
    (["uq", "--regulariser", "tv", "--weight", "1e-3", "--backend", "cone-gibbs"], "--backend"),
    (["export-problem", "--regulariser", "tv2", "--output", "P.npz"], "--regulariser"),
])
def test_bad_regulariser_flags_are_one_error_line(capsys, argv, flag):
    code, out, err = _run(capsys, argv)
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith("error:") and flag in err, err


def test_oracle_without_a_truth_and_conflicting_weights_are_refused(capsys, tmp_path):
    p = make_problem(forward.load_scene("tiny"), noise=0.01, lam=1e-4)
    p.x_true = None
    save_problem(p, tmp_path / "P.npz")
    code, _, err = _run(capsys, ["solve", "--problem", str(tmp_path / "P.npz"), "--weight",
                                 "oracle"])
    assert code == 2 and err.count("\n") == 1 and "ground truth" in err, err
    code, _, err = _run(capsys, ["solve", "--lam", "1e-5", "--weight", "1e-4"])
    assert code == 2 and "--lam" in err and err.count("\n") == 1, err
    code, _, err = _run(capsys, ["solve", "--scene", "tiny", "--model", "intensity",
                                 "--regulariser", "tv-s012", "--weight", "1e-5"])
    assert code == 2 and "tv_components" in err and err.count("\n") == 1, err


def test_solve_with_tv_at_a_number_and_the_default_rule(capsys, tmp_path):
    code, out, _ = _run(capsys, ["solve", "--scene", "glossy-close-tiny", "--regulariser", "tv",
                                 "--weight", "1e-5", "--backend", "admm", "--json",
                                 "--no-reference"])
    d = json.loads(out)
    assert d["regulariser"] == "tv" and d["weight_rule"] == "number" and d["weight"] == 1e-5
    assert d["rule"] is None and d["status"] == "optimal"
    code, out, _ = _run(capsys, ["solve", "--backend", "admm", "--json", "--no-reference",
                                 "--out", str(tmp_path)])
    d = json.loads(out)
    assert d["weight_rule"] == DEFAULT_RULE and d["rule"]["weight"] == d["weight"]
    assert 3 <= len(d["rule"]["weights"]) <= 13 and not d["rule"]["uses_truth"]
    assert (tmp_path / "weight_rule.png").stat().st_size > 0
    saved = json.loads((tmp_path / "weight_rule.json").read_text())
    assert saved["rule"]["weight"] == d["weight"]
    code, out, _ = _run(capsys, ["solve", "--weight", "oracle", "--weight-grid", "1e-6,1e-4,3",
                                 "--backend", "admm", "--no-reference"])
    assert "oracle (uses the ground truth)" in out and "<- chosen" in out


def test_export_problem_writes_the_chosen_weight(capsys, tmp_path):
    code, out, _ = _run(capsys, ["export-problem", "--scene", "tiny", "--regulariser", "tv",
                                 "--weight", "l-curve", "--weight-grid", "1e-6,1e-4,3",
                                 "--output", str(tmp_path / "P.npz"), "--json"])
    d = json.loads(out)
    q = load_problem(tmp_path / "P.npz")
    assert code == 0 and q.has_tv and d["weight_rule"] == "l-curve"
    assert q.meta["tv_relative"] == pytest.approx(d["weight"])
    assert all(p.endswith((".json", ".png")) for p in d["rule_files"])


BENCH = {"name": "tv-axis", "time_limit": 10.0, "reference_time_limit": 60.0, "tier": "mid",
         "backends": ["admm", "scipy"],
         "grid": {"scenes": ["glossy-close-tiny"], "models": ["linear"], "images": ["bar"],
                  "black_levels": [0.0], "noise_levels": [0.001], "lams": [1e-5],
                  "constraints": ["exact"], "seeds": [0],
                  "regularisers": ["tikhonov", {"name": "tv", "weights": ["l-curve", 1e-5]}]}}


def test_benchmark_regulariser_axis_is_validated():
    b = benchmark_from_dict(BENCH)
    problems, runs = expand(b)
    names = sorted({p.scenario for p in problems.values()})
    assert len(problems) == 3 and len(runs) == 6
    assert any(n.endswith("|tv:l-curve") for n in names) and any(n.endswith("|tv:1e-05") for n in names)
    plain = benchmark_from_dict({**BENCH, "grid": {k: v for k, v in BENCH["grid"].items()
                                                   if k != "regularisers"}})
    assert {r.run_id for r in expand(plain)[1]} <= {r.run_id for r in runs}  # keys unchanged
    gridded = benchmark_from_dict({**BENCH, "grid": {**BENCH["grid"], "regularisers": [
        {"name": "tv", "weights": ["l-curve"], "weight_grid": [1e-6, 1e-4, 5]}]}})
    (ps,) = expand(gridded)[0].values()
    assert ps.spec.weight_grid == (1e-6, 1e-4, 5)
    assert ps.task_fields()["spec"]["weight_grid"] == [1e-6, 1e-4, 5]
    for reg, match in (("foo", "unknown regulariser"), ({"name": "tv", "weights": [-1.0]}, "weights"),
                       ({"name": "tv", "weights": ["1e-5"]}, "neither a number nor a rule"),
                       ({"name": "tv", "weights": []}, "empty"),
                       ({"name": "tv", "scenes": ["nosuch"]}, "scenes"),
                       ({"name": "tv", "weight": [1e-5]}, "unknown key"),
                       ({"name": "tv", "weight_grid": [1e-4, 1e-6, 4]}, "weight_grid"),
                       ({"name": "tv", "weight_grid": [1e-6, 1e-4, 2.5]}, "weight_grid")):
        bad = {**BENCH, "grid": {**BENCH["grid"], "regularisers": [reg]}}
        with pytest.raises(BenchmarkError, match=match):
            benchmark_from_dict(bad)


def test_benchmark_runs_tv_with_a_rule_and_records_it(tmp_path):
    bench = benchmark_from_dict({**BENCH, "grid": {**BENCH["grid"], "regularisers": [
        {"name": "tv", "weights": ["l-curve"]}]}})
    summary = run_benchmark(bench, tmp_path / "out", jobs=1, quiet=True)
    assert summary.done == 2 and not summary.problem_errors
    df = pd.read_parquet(tmp_path / "out" / "results.parquet")
    assert set(df["regulariser"]) == {"tv"} and set(df["weight_rule"]) == {"l-curve"}
    assert (df["weight_rule_seconds"] > 0).all() and np.isfinite(df["weight"]).all()
    by = df.set_index("backend")
    assert by.loc["scipy", "verdict"] == "n/a" and by.loc["scipy", "status"] == "unsupported"
    assert by.loc["admm", "reference_status"] == "optimal"
    assert by.loc["admm", "reference_certified_gap"] <= 1e-6  # the mid tier is verifiable


def test_subdivided_ltm_is_the_simulation_discretisation():
    """The LTM integrated over 2 x 2 sub-pixels and sub-patches reproduces the 2 x 2-finer
    simulation exactly (its discretisation), and cuts the mismatch against finer data."""
    from forward.fine_ltm import build_subdivided_ltm

    scene = forward.load_scene("glossy-close-tiny")
    fine = build_subdivided_ltm(scene, "linear", 2)
    assert fine.shape == forward.build_ltm(scene, "linear").shape
    same = make_problem(scene, "linear", ltm=fine, subdivide=2, camera_noise=False, lam=1e-4)
    assert same.meta["model_mismatch"] < 1e-12 and same.meta["ltm_subdivide"] == 2
    finer = make_problem(scene, "linear", subdivide=4, camera_noise=False, lam=1e-4)
    ours = make_problem(scene, "linear", ltm_subdivide=2, subdivide=4, camera_noise=False,
                        lam=1e-4)
    assert ours.meta["model_mismatch"] < 0.5 * finer.meta["model_mismatch"]
    with pytest.raises(ValueError, match="ltm_subdivide"):
        build_subdivided_ltm(scene, "linear", 0)
