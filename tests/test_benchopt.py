"""The benchopt benchmark (benchmarks/benchopt) against the harness on the same problem.

One module-scoped run of ``benchopt run benchmarks/benchopt -d tiny -s admm -s clarabel``
(offline, in this environment, caches and HOME in a temporary folder) and one ``polnlos
bench`` of the same grid point with the same two backends (``--benchopt-out``); the tests
check benchopt's table, that both ran the same problem and agree on the final objective to
1e-6 relative, and the converter both ways. The outside solver's projection is checked
against the project's exact one.
"""

import importlib.util
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from helpers import grid_toml

pytest.importorskip("benchopt")
pd = pytest.importorskip("pandas")

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks" / "benchopt"
BENCHOPT = Path(sys.executable).with_name("benchopt")


def harness_toml(name: str, backends: str, scene: str = '"tiny"', model: str = "linear") -> str:
    """A one-problem benchmark of ``backends`` (a TOML list) at benchopt's dataset point."""
    return (f'name = "{name}"\ntime_limit = 15.0\nreference_time_limit = 300.0\ntier = "mid"\n'
            f'threads = 1\ncamera_noise = true\nbackends = {backends}\n\n'
            + grid_toml(scene, model))


HARNESS_TOML = harness_toml("benchopt-tiny-check", '["admm", "clarabel"]')


def _env(tmp: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("BENCHOPT_", "POLNLOS_"))}
    env.update(BENCHOPT_CACHE=str(tmp / "benchopt-cache"), HOME=str(tmp / "home"),
               MPLCONFIGDIR=str(tmp / "mpl"), OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    (tmp / "home").mkdir(exist_ok=True)
    return env


def run_both(tmp: Path, dataset: str, solvers: tuple, toml_text: str, *harness_args: str,
             harness_codes=(0,)):
    """``benchopt run`` of ``dataset`` with ``solvers`` (its table in tmp/run.parquet) and one
    ``polnlos bench`` of ``toml_text`` (tmp/harness), both offline in ``tmp``; (benchopt's
    table, the harness's results)."""
    env = _env(tmp)
    out = tmp / "run.parquet"
    cmd = [str(BENCHOPT), "run", str(BENCH), "-d", dataset,
           *(a for s in solvers for a in ("-s", s)), "--no-plot", "--output", str(out)]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    toml = tmp / "harness.toml"
    toml.write_text(toml_text)
    harness = tmp / "harness"
    cmd = [sys.executable, "-m", "polnlos_opt.cli", "bench", str(toml), "--out", str(harness),
           "--jobs", "1", "--no-report", "--quiet", *harness_args]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode in harness_codes, done.stdout[-2000:] + done.stderr[-2000:]
    return pd.read_parquet(out), pd.read_parquet(harness / "results.parquet")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """(benchopt's table, the harness's results, the harness's benchopt table, tmp)."""
    tmp = tmp_path_factory.mktemp("benchopt")
    bo, harness = run_both(tmp, "tiny", ("admm", "clarabel"), HARNESS_TOML,
                           "--benchopt-out", str(tmp / "converted"))
    converted = tmp / "converted" / "polnlos-bench-harness.parquet"
    return bo, harness, pd.read_parquet(converted), tmp


def test_benchopt_table(runs):
    df, _, _, tmp = runs
    assert set(df["solver_name"]) == {"admm[tol=1e-07]", "clarabel[tol=1e-07]"}
    assert set(df["dataset_name"]) == {
        "tiny[black_level=0.0,lam=1e-05,model=linear,noise=0.001,seed=0]"}
    for col in ("stop_val", "time", "objective_value", "objective_relative_gap",
                "objective_max_violation", "objective_relative_error", "objective_psnr",
                "objective_tier", "objective_tier_level", "objective_reference_certified_gap",
                "p_solver_tol", "p_dataset_black_level", "p_dataset_model", "p_dataset_noise",
                "p_dataset_seed", "p_dataset_lam"):
        assert col in df.columns, col
    for solver, curve in df.groupby("solver_name"):
        assert len(curve) >= 3, solver  # a curve, not a point
        if curve["sampling_strategy"].iloc[0] == "Iteration":  # one run: its clock
            assert np.all(np.diff(curve["time"].to_numpy()) >= 0)
        last = curve.iloc[-1]
        assert last["objective_tier"] in ("mid", "high"), (solver, last["objective_relative_gap"])
        assert last["objective_max_violation"] <= 1e-9
        assert last["objective_reference_certified_gap"] <= 1e-9
    admm = df[df["solver_name"] == "admm[tol=1e-07]"]
    assert admm["sampling_strategy"].iloc[0] == "Iteration"  # benchopt's label of callbacks
    assert admm["objective_relative_gap"].iloc[0] > 1.0  # the start, 0, is far from optimal
    clarabel = df[df["solver_name"] == "clarabel[tol=1e-07]"]
    assert clarabel["sampling_strategy"].iloc[0] == "Tolerance"
    assert list(clarabel["stop_val"])[:3] == [1.0, 0.1, 0.01]
    assert not (tmp / "home" / ".config" / "benchopt.yml").exists()


def test_same_problem_same_answer(runs):
    df, res, _, _ = runs
    assert set(df["objective_problem_key"]) == set(res["problem_key"])  # one problem
    for backend in ("admm", "clarabel"):
        ours = res[res["backend"] == backend].iloc[-1]
        theirs = df[df["solver_name"] == f"{backend}[tol=1e-07]"].iloc[-1]
        assert ours["status"] == "optimal" and ours["verdict"] == "success"
        assert abs(theirs["objective_value"] - ours["objective"]) <= 1e-6 * abs(ours["objective"])
        assert math.isclose(theirs["objective_reference_value"], ours["f_ref"], rel_tol=1e-9)


def test_converter_both_ways(runs):
    from polnlos_opt.bench.benchopt_table import BENCHOPT_PREFIX, HARNESS_PREFIX, from_benchopt

    df, res, converted, _ = runs
    # the harness's runs in benchopt's table: the dataset named as benchopt names it
    assert set(converted["dataset_name"]) == set(df["dataset_name"])
    assert set(converted["solver_name"]) == {HARNESS_PREFIX + "admm[tol=1e-07]",
                                             HARNESS_PREFIX + "clarabel[tol=1e-07]"}
    for backend in ("admm", "clarabel"):
        last = converted[converted["solver_name"].str.contains(f":{backend}\\[")].iloc[-1]
        ours = res[res["backend"] == backend].iloc[-1]
        assert last["objective_value"] == ours["objective"]
        assert last["time"] == ours["seconds"]
    # and back: the runs they were
    back, traces = from_benchopt(converted)
    by_id = {r["run_id"]: r for r in back}
    for _, r in res.iterrows():
        b = by_id[r["run_id"]]
        for field in ("backend", "status", "objective", "seconds", "relative_gap", "verdict",
                      "problem_key", "scenario"):
            assert b[field] == r[field], field
        assert sum(t["run_id"] == r["run_id"] for t in traces) == r["trace_points"]
    # benchopt's curves as runs of our record, judged by their checks
    runs_b, _ = from_benchopt(df)
    assert {r["backend"] for r in runs_b} == {BENCHOPT_PREFIX + "admm[tol=1e-07]",
                                              BENCHOPT_PREFIX + "clarabel[tol=1e-07]"}
    assert all(r["verdict"] == "success" and r["success"] for r in runs_b)
    assert {r["problem_key"] for r in runs_b} == set(res["problem_key"])


def test_report_holds_both(runs, tmp_path):
    import shutil

    _, _, _, tmp = runs
    folder = tmp_path / "both"
    shutil.copytree(tmp / "harness", folder)
    cmd = [sys.executable, "-m", "polnlos_opt.cli", "report", str(folder), "--add-benchopt",
           str(tmp / "run.parquet")]
    done = subprocess.run(cmd, env=_env(tmp), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    report = (folder / "report.md").read_text()
    assert "benchopt:admm[tol=1e-07]" in report and "| admm |" in report.replace("`", "")


def _fista_module():
    spec = importlib.util.spec_from_file_location("fista_cone", BENCH / "solvers" / "fista_cone.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("c", [1, 3, 4])
def test_outside_projection_is_exact(c):
    """fista-cone's own projection (numpy only) equals the project's exact one."""
    from polnlos_opt.problem.constraints import make_constraints

    mod = _fista_module()
    rng = np.random.default_rng(c)
    x = rng.normal(scale=1.5, size=500 * c)
    ours = make_constraints("exact", c, 2.0, 0.6).project(x)
    np.testing.assert_allclose(mod.project_stokes(x, c, 2.0, 0.6), ours, atol=1e-12)


def test_outside_solver_imports_nothing_of_ours():
    import ast

    tree = ast.parse((BENCH / "solvers" / "fista_cone.py").read_text())
    names = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    names |= {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert {n.split(".")[0] for n in names} <= {"numpy", "benchopt"}


def _periscopy_run(tmp: Path, capture) -> tuple:
    env = _env(tmp)
    env["POLNLOS_PERISCOPY"] = str(capture)
    env["POLNLOS_BENCHOPT_CACHE"] = str(tmp / "polnlos-cache")
    out = tmp / "real.parquet"
    cmd = [str(BENCHOPT), "run", str(BENCH), "-d", "periscopy", "-s", "admm", "-s", "clarabel",
           "--no-plot", "--no-html", "-n", "20", "--output", str(out)]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    return done, out


def test_the_real_photograph_is_skipped_saying_why_without_its_file(tmp_path):
    done, out = _periscopy_run(tmp_path, tmp_path / "absent" / "chair_test.mat")
    text = done.stdout + done.stderr
    assert "skip" in text and "no such file" in text and "POLNLOS_PERISCOPY" in text, text[-2000:]
    assert "Traceback" not in text and not out.exists()


def test_the_real_photograph_as_a_dataset(tmp_path):
    from forward.periscopy import default_capture_path

    capture = default_capture_path()
    if not capture.is_file():
        pytest.skip(f"the periscopy capture is absent ({capture}; see results/periscopy.md)")
    done, out = _periscopy_run(tmp_path, capture)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    df = pd.read_parquet(out)
    last = df.groupby("solver_name").tail(1).set_index("solver_name")
    # the benchmark's problem key for the g channel's Tikhonov problem, judged as the harness
    assert set(last["objective_problem_key"]) == {"106a6e36034556f0"}
    assert set(last["objective_scenario"]) == {
        "periscopy-g|intensity|bl=0|noise=0|lam=nan|exact|capture|tikhonov:quasi-optimality"}
    assert last.loc["clarabel[tol=1e-07]", "objective_tier"] in ("mid", "high")
    assert (last["objective_relative_gap"].abs() < 1e-5).all()
    assert (last["objective_max_violation"] <= 1e-9).all()
