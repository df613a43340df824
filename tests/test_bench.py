"""Benchmark harness: end to end on ``quick``, resume after SIGKILL, hard time limits and
crashes, bad benchmark files, dask, and the report's statistics."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

from polnlos_opt import backends
from polnlos_opt.bench import (BENCH_DIR, RESULT_COLUMNS, TRACE_COLUMNS, BenchmarkError, Table,
                               benchmark_from_dict, execute_task, expand, load_benchmark,
                               run_benchmark)
from polnlos_opt.bench.cache import load_cached_problem
from polnlos_opt.bench.posterior_reference import sampler_verdicts
from polnlos_opt.bench.report import (fitted_slope, load_results, pareto_front,
                                      performance_profile, shifted_geometric_mean)
from polnlos_opt.cli.main import build_parser
from polnlos_opt.cli.main import main as cli_main
from polnlos_opt.problem.verdict import TIERS, success_flags

ROOT = Path(__file__).resolve().parents[1]

TEST_BACKENDS = '''
"""Backends that misbehave on purpose (harness tests)."""
import ctypes, os, time
import numpy as np
from polnlos_opt.solvers.base import Result

NAME = "misbehaving"

def supports_named(problem, name):
    return True, ""

def solve_named(problem, options, name):
    if name == "sleeper":
        time.sleep(600)
    if name == "exiter":
        os._exit(3)
    if name == "segfault":
        ctypes.string_at(0)
    if name == "napper":
        time.sleep(0.4)
    # the projection of 0 is feasible but far from optimal
    return Result(backend=name, x=problem.project(np.zeros(problem.n)), status="optimal",
                  trace=[(0.01, problem.objective(problem.project(np.zeros(problem.n))), 0.0)],
                  message="claims optimal")
'''


def tiny_benchmark(name, backends, *, models=("intensity",), seeds=(0,), time_limit=5.0,
                   black_levels=(0.0,)) -> dict:
    return {"name": name, "time_limit": time_limit, "reference_time_limit": 60.0, "tier": "low",
            "backends": list(backends),
            "grid": {"scenes": ["tiny"], "models": list(models), "images": ["smiley"],
                     "black_levels": list(black_levels), "noise_levels": [0.01], "lams": [1e-4],
                     "constraints": ["exact"], "seeds": list(seeds)}}


def toml_text(d: dict) -> str:
    def val(v):
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {val(x)}" for k, x in v.items()) + " }"
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)

    top = [f"{k} = {val(v)}" for k, v in d.items() if k != "grid"]
    grid = [f"{k} = {val(v)}" for k, v in d.get("grid", {}).items()]
    return "\n".join(top + (["[grid]"] + grid if "grid" in d else [])) + "\n"


@pytest.fixture(scope="module")
def backend_file(tmp_path_factory) -> str:
    p = tmp_path_factory.mktemp("backends") / "misbehaving.py"
    p.write_text(TEST_BACKENDS)
    return str(p)


def custom(name, path, **kw):
    return {"name": name, "module": path, **kw}


# --- end to end on the built-in quick benchmark --------------------------------------------
def test_quick_end_to_end(tmp_path):
    out = tmp_path / "quick"
    assert cli_main(["bench", "quick", "--out", str(out), "--quiet", "--jobs", "2"]) == 0
    b = load_benchmark("quick")
    problems, runs = expand(b)
    res, traces, refs = load_results(out)
    assert sorted(res["run_id"]) == sorted(r.run_id for r in runs)
    assert len(Table(out / "results.csv", RESULT_COLUMNS).read()) == len(runs)
    assert set(res["backend"]) == set(backends.BACKENDS)
    assert len(refs) == len(problems) and (refs["status"] == "optimal").all()
    assert set(res["status"]) <= set(backends.STATUSES)
    # metadata recorded on every row
    for col in ("numpy", "scipy", "clarabel", "scene_hash", "git_commit", "host"):
        assert res[col].astype(str).str.len().gt(0).all() or col == "git_commit"
    assert (res["blas_threads"].dropna() == 1).all()
    # success flags agree with the independent check, recomputed from the table ...
    for _, r in res.iterrows():
        if r["backend_name"] in backends.SAMPLER_BACKENDS:  # judged on its draws, not its gap
            verdicts = sampler_verdicts(r["status"], r["converged"], r["mean_error"],
                                        r["width_error"], r["reference_posterior"],
                                        r["reference_mc_error"])
            flags = {t: v == "success" for t, v in verdicts.items()}
            assert not r["success"] or (r["status"] == "optimal" and r["converged"])
        else:
            flags = success_flags(r["status"], r["relative_gap"], r["max_violation"])
            flags = {t: f and r["reference_certified_gap"] <= TIERS[t] for t, f in flags.items()}
            assert not r["success"] or (r["status"] == "optimal" and r["relative_gap"] <= 1e-3
                                        and r["max_violation"] <= 1e-3)
        assert r["success"] == flags[r["tier"]]
        assert (r["success_low"], r["success_mid"], r["success_high"]) == \
            (flags["low"], flags["mid"], flags["high"])
    # ... and from the saved x, the cached problem and the reference objective
    checked = 0
    for _, r in res[res["x_path"].astype(str).str.len() > 0].iterrows():
        p = load_cached_problem(out / "cache" / "problems" / f"{r['problem_key']}.npz")
        ev = p.evaluate(np.load(out / r["x_path"]), r["f_ref"])
        assert math.isclose(ev["relative_gap"], r["relative_gap"], rel_tol=1e-9, abs_tol=1e-15)
        assert math.isclose(ev["max_violation"], r["max_violation"], rel_tol=1e-9, abs_tol=1e-15)
        checked += 1
    assert checked >= len(problems)
    # every reference carries a certified gap on the full objective, <= 1e-10, and no run
    # beats it by more than that certificate
    assert (refs["certified_gap"] <= 1e-10).all() and (refs["bound"] <= refs["objective"]).all()
    assert (res["reference_certified_gap"] <= 1e-10).all()
    assert (res["relative_gap"].dropna() >= -res["reference_certified_gap"].max() - 1e-12).all()
    # Clarabel solves every problem close to (not exactly at) the certified optimum
    clar = res[res["backend"] == "clarabel"]
    assert clar["success"].all() and (clar["relative_gap"].abs() < 1e-7).all()
    # verdicts: success exactly when the tier is verifiable and the check passes
    for _, r in res.iterrows():
        assert r["verdict"] == r[f"verdict_{r['tier']}"]
        assert r["success"] == (r["verdict"] == "success")
        assert (r["verdict"] == "n/a") == (r["status"] == "unsupported")
    # report and charts
    md = (out / "report.md").read_text()
    assert "Performance profile" in md and "shifted geometric mean" in md
    # the report opens with the verdict; unsupported runs are n/a, not failures
    assert md.index("## Verdict") < md.index("## Scenarios")
    verdict = md[md.index("## Verdict"):md.index("## Scenarios")]
    assert verdict.count("tier low") == len(problems) and "faster than" in verdict
    unsupported = res[res["status"] == "unsupported"]
    if len(unsupported):
        assert "n/a (unsupported, not counted)" in verdict
        from polnlos_opt.bench.report.statistics import backend_table
        bt = backend_table(res)
        for name in set(unsupported["backend"]):
            row = bt[bt["backend"] == name].iloc[0]
            assert row["n/a"] == (res["backend"] == name).sum() - row["runs"]
    for stem in ("profile", "reconstructions", "scaling", "accuracy-S1", "convergence-S1",
                 "failure-map-linear", "failure-map-intensity"):
        for ext in ("png", "svg"):
            assert (out / "figures" / f"{stem}.{ext}").stat().st_size > 1000
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 8 and "src='figures" not in html
    # rerun: every run is already done, nothing is added
    before = (out / "results.csv").read_bytes()
    s = run_benchmark(b, out, jobs=2, quiet=True)
    assert s.done == 0 and s.skipped == len(runs)
    assert (out / "results.csv").read_bytes() == before


# --- misbehaving backends ------------------------------------------------------------------
def test_time_limit_crash_and_false_claims_are_recorded(tmp_path, backend_file):
    broken = tmp_path / "broken.py"
    broken.write_text("this is not python (\n")
    d = tiny_benchmark("misbehaving", [
        custom("sleeper", backend_file, time_limit=0.5), custom("exiter", backend_file),
        custom("segfault", backend_file), custom("liar", backend_file),
        custom("broken", str(broken)), "clarabel"])
    b = benchmark_from_dict(d, allow_custom_backends=True)
    t0 = time.monotonic()
    s = run_benchmark(b, tmp_path / "out", jobs=2, quiet=True)
    assert s.done == 6 and time.monotonic() - t0 < 60
    res, traces, _ = load_results(tmp_path / "out")
    by = {r["backend"]: r for _, r in res.iterrows()}
    assert by["sleeper"]["status"] == "time_limit" and by["sleeper"]["killed"]
    assert 0.5 <= by["sleeper"]["seconds"] < 10
    assert by["exiter"]["status"] == "crashed" and "exit code 3" in by["exiter"]["message"]
    assert by["segfault"]["status"] == "crashed" and "SIGSEGV" in by["segfault"]["message"]
    assert by["liar"]["status"] == "optimal" and not by["liar"]["success"]
    assert by["liar"]["relative_gap"] > 1e-3
    assert by["broken"]["status"] == "failed" and "import failed" in by["broken"]["message"]
    assert by["clarabel"]["success"]
    assert not any(by[k]["success"] for k in ("sleeper", "exiter", "segfault", "broken"))
    assert set(traces["backend"]) >= {"liar", "clarabel"}

    # the subprocess isolation (used inside daemonic dask workers) behaves the same
    problem_path = tmp_path / "out" / "cache" / "problems" / f"{by['liar']['problem_key']}.npz"
    base = {"kind": "run", "problem_path": str(problem_path), "module": backend_file,
            "options": {"tol": 1e-4, "max_iter": 100, "time_limit": 0.3, "trace": True,
                        "verbose": False, "extra": {}}, "f_ref": None, "time_limit": 0.3,
            "hard_limit": 1.0, "x_path": None, "threads": 1}
    for name, status in (("sleeper", "time_limit"), ("exiter", "crashed"), ("liar", "optimal")):
        r = execute_task({**base, "id": name, "backend_name": name,
                          "log_path": str(tmp_path / f"{name}.log")}, isolation="subprocess")
        assert r["status"] == status, r


# --- resume after SIGKILL ------------------------------------------------------------------
def test_resume_after_sigkill_runs_each_run_once(tmp_path, backend_file):
    d = tiny_benchmark("resume", [custom("napper", backend_file), "clarabel"],
                       seeds=(0, 1, 2, 3, 4))
    f = tmp_path / "resume.toml"
    f.write_text(toml_text(d))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "polnlos_opt.cli", "bench", str(f), "--out", str(out),
           "--jobs", "1", "--quiet", "--no-report", "--allow-custom-backends"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    table = Table(out / "results.csv", RESULT_COLUMNS)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        if len(table.read()) >= 3:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the sweep finished before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    n_before = len(table.read())
    assert 3 <= n_before < 10
    b = benchmark_from_dict(tomllib.loads(f.read_text()), allow_custom_backends=True)
    s = run_benchmark(b, out, timing_mode=True, quiet=True)
    assert s.skipped == n_before and s.done == 10 - n_before
    rows = table.read()
    ids = [r["run_id"] for r in rows]
    assert len(ids) == len(set(ids)) == 10
    assert set(ids) == {r.run_id for r in expand(b)[1]}
    new = [r for r in rows[n_before:]]
    assert all(r["threads"] == "1" and r["blas_threads"] == "1" for r in new)
    # every line of every table is a complete record
    for name, cols in (("results.csv", RESULT_COLUMNS), ("traces.csv", TRACE_COLUMNS)):
        lines = (out / name).read_text().splitlines()
        assert len(Table(out / name, cols).read()) == len(lines) - 1


# --- bad benchmark files -------------------------------------------------------------------
BAD = [
    (lambda d: d.update(backends=["nosuch"]), "unknown backend 'nosuch'"),
    (lambda d: d.update(colour="red"), r"unknown key\(s\) \['colour'\]"),
    (lambda d: d["grid"].update(speed=1), r"grid: unknown key\(s\) \['speed'\]"),
    (lambda d: d.update(backends=[{"name": "admm", "rho": 1}]), r"backends\[0\]: unknown key"),
    (lambda d: d["grid"].update(seeds=[]), "grid.seeds: empty list"),
    (lambda d: d.update(backends=[]), "backends: empty list"),
    (lambda d: d.update(time_limit=-1.0), "time_limit: must be > 0, got -1.0"),
    (lambda d: d.update(backends=[{"name": "x", "module": "m.py"}]), "allowed only with"),
    (lambda d: d.update(tier="ultra"), "tier: each must be one of"),
    (lambda d: d["grid"].update(models=["colour"]), "grid.models: unknown model 'colour'"),
    (lambda d: d["grid"].update(black_levels=[1.5]), r"grid.black_levels: each must be in \[0, 1\)"),
    (lambda d: d["grid"].update(scenes=[{"scene": "tiny", "monitor": {"rows": 0}}]),
     r"grid.scenes\[0\]: monitor.rows"),
    (lambda d: d["grid"].update(scenes=["nowhere"]), r"grid.scenes\[0\]: scene: no built-in"),
    (lambda d: d["grid"].pop("lams"), "grid.lams: missing"),
]


@pytest.mark.parametrize("edit,message", BAD, ids=[m for _, m in BAD])
def test_bad_benchmark_is_rejected_before_anything_runs(tmp_path, edit, message, capsys):
    d = tiny_benchmark("bad", ["clarabel"])
    edit(d)
    with pytest.raises(BenchmarkError, match=message):
        benchmark_from_dict(d)
    f = tmp_path / "bad.toml"
    f.write_text(toml_text(d))
    assert cli_main(["bench", str(f), "--out", str(tmp_path / "out")]) == 2
    assert "error:" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_bad_files_and_cli_defaults(tmp_path, capsys):
    f = tmp_path / "x.toml"
    f.write_text("name = [unclosed\n")
    with pytest.raises(BenchmarkError, match="not valid TOML"):
        load_benchmark(f)
    with pytest.raises(BenchmarkError, match="no built-in benchmark or file named 'nope'"):
        load_benchmark("nope")
    f.write_text('name = "b"\n[grid]\nbackends = ["clarabel"]\n')
    with pytest.raises(BenchmarkError, match="top-level key; write it before the"):
        load_benchmark(f)
    assert cli_main(["report", str(tmp_path)]) == 2
    assert "no results.csv" in capsys.readouterr().err
    args = build_parser().parse_args(["bench"])
    assert args.benchmark == "default" and args.out is None and not args.timing_mode
    for name in ("default", "quick", "scaling"):
        b = load_benchmark(name)
        assert len(expand(b)[1]) > 0 and set(b.backends[i].name for i in range(len(b.backends))) \
            == set(backends.BACKENDS)
    default = load_benchmark("default")
    assert {s.resolve(0.0).monitor.rows for s in default.scenes} == {30, 3, 20}
    assert default.black_levels == [0.0, 0.07] and default.models == ["linear", "intensity"]
    assert default.seeds == [0]
    assert {s.label for s in default.scenes} == {"thesis-32", "glossy-close", "tiny-3x3",
                                                "glossy-close-tv"}
    tv = {p.scene.label for p in expand(default)[0].values() if p.regulariser == "tv"}
    assert tv == {"glossy-close-tv"}  # total variation where the image carries it
    emcee = next(b for b in default.backends if b.name == "emcee")
    assert emcee.scenes == ("tiny-3x3",)  # the sampler is scheduled where it can run
    _, runs = expand(default)
    assert {r.problem.scene.label for r in runs if r.backend.name == "emcee"} == {"tiny-3x3"}
    assert max(r.problem.scene.resolve(0.0).monitor.n_pixels * 3 for r in runs
               if r.backend.name == "emcee") <= 32
    scaling = load_benchmark("scaling")
    sizes = sorted({s.resolve(0.0).monitor.rows for s in scaling.scenes})
    assert {10, 20, 30, 50} <= set(sizes)


def test_another_benchmark_in_the_same_folder_is_refused(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "benchmark.json").write_text('{"name": "other"}')
    with pytest.raises(BenchmarkError, match="holds results of benchmark 'other'"):
        run_benchmark(benchmark_from_dict(tiny_benchmark("mine", ["clarabel"])), out, quiet=True)


# --- dask -----------------------------------------------------------------------------------
def test_dask_local_cluster_runs_quick(tmp_path):
    distributed = pytest.importorskip("distributed")
    d = tomllib.loads((Path(BENCH_DIR) / "quick.toml").read_text())
    d["backends"] = ["clarabel", "scipy"]
    d["grid"]["models"] = ["intensity"]
    b = benchmark_from_dict(d)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster:
        s = run_benchmark(b, tmp_path / "out", dask=cluster.scheduler_address, quiet=True)
    assert s.done == len(expand(b)[1]) == 4
    res, _, _ = load_results(tmp_path / "out")
    assert res[res["backend"] == "clarabel"]["success"].all()


# --- pieces ---------------------------------------------------------------------------------
def test_table_cuts_a_torn_last_line(tmp_path):
    t = Table(tmp_path / "t.csv", ["a", "b"])
    t.repair()
    t.append([{"a": 1, "b": "x, y\nz"}, {"a": 2.5, "b": None}])
    with open(t.path, "ab") as f:
        f.write(b"3,half")
    assert [r["a"] for r in t.read()] == ["1", "2.5"]
    t.repair()
    t.append([{"a": 4, "b": True}])
    rows = t.read()
    assert [r["a"] for r in rows] == ["1", "2.5", "4"] and rows[0]["b"] == "x, y | z"
    assert rows[2]["b"] == "true"
    with pytest.raises(BenchmarkError, match="other columns"):
        Table(t.path, ["a", "c"]).repair()


def test_success_needs_claim_gap_and_feasibility():
    assert success_flags("optimal", 5e-4, 1e-7) == {"low": True, "mid": False, "high": False}
    assert success_flags("optimal", -1.0, 0.0)["high"]
    assert not any(success_flags("max_iter", 0.0, 0.0).values())
    assert not any(success_flags("optimal", 0.0, 2e-3).values())
    assert not any(success_flags("optimal", float("nan"), 0.0).values())


def test_statistics():
    assert shifted_geometric_mean([1.0, 1.0]) == pytest.approx(1.0)
    assert shifted_geometric_mean([0.0, 90.0]) == pytest.approx(math.sqrt(10 * 100) - 10)
    assert pareto_front([(1, 5), (2, 1), (3, 3), (0.5, 9), (2, 0.5)]) == [3, 0, 4]
    assert fitted_slope([10, 100, 1000], [1, 100, 1e4]) == pytest.approx(2.0)
    assert math.isnan(fitted_slope([10, 10], [1, 2]))
    import pandas as pd

    res = pd.DataFrame({"scenario": ["a"] * 3 + ["b"] * 3, "seed": 0, "tier": "low",
                        "backend": ["x", "y", "z"] * 2,
                        "seconds": [1.0, 2.0, 4.0, 3.0, 1.0, 9.0],
                        "success": [True, True, False, True, True, True]})
    taus, prof, n = performance_profile(res)
    assert n == 2
    at = lambda b, t: prof[b][np.searchsorted(taus, t, side="right") - 1]  # noqa: E731
    assert at("x", 1.0) == 0.5 and at("x", 2.9) == 0.5 and at("x", 3.05) == 1.0
    assert at("y", 1.0) == 0.5 and at("y", 1.95) == 0.5 and at("y", 2.05) == 1.0
    assert at("z", 8.9) == 0.0 and at("z", 9.1) == 0.5 and prof["z"][-1] == 0.5


def test_backend_scheduling_filter(tmp_path):
    """A backend table's scenes / models restrict where it runs; unknown names are refused."""
    text = ('name = "f"\ntime_limit = 5.0\nbackends = ["admm", { name = "clarabel", '
            'models = ["intensity"] }]\n[grid]\nscenes = ["tiny"]\nmodels = ["linear", '
            '"intensity"]\nimages = ["smiley"]\nblack_levels = [0.0]\nnoise_levels = [0.01]\n'
            'lams = [1e-4]\nconstraints = ["exact"]\nseeds = [0]\n')
    f = tmp_path / "f.toml"
    f.write_text(text)
    _, runs = expand(load_benchmark(f))
    pairs = {(r.backend.label, r.problem.model) for r in runs}
    assert pairs == {("admm", "linear"), ("admm", "intensity"), ("clarabel", "intensity")}
    f.write_text(text.replace('models = ["intensity"]', 'scenes = ["thesis"]'))
    with pytest.raises(BenchmarkError, match=r"backends\[clarabel\]\.scenes"):
        load_benchmark(f)


def test_profile_counts_unsupported_runs_as_na_not_unsolved():
    import pandas as pd

    from polnlos_opt.bench.report.statistics import performance_profile

    rows = []
    for scen in ("S1", "S2"):
        rows.append(dict(scenario=scen, seed=0, tier="mid", backend="a", backend_name="admm",
                         status="optimal", success=True, seconds=1.0))
        rows.append(dict(scenario=scen, seed=0, tier="mid", backend="s", backend_name="scipy",
                         status="optimal" if scen == "S1" else "unsupported",
                         success=scen == "S1", seconds=2.0))
        rows.append(dict(scenario=scen, seed=0, tier="mid", backend="e", backend_name="emcee",
                         status="optimal", success=False, seconds=5.0))
    taus, prof, n = performance_profile(pd.DataFrame(rows))
    assert set(prof) == {"a", "s"}  # the sampler is judged elsewhere
    assert prof["a"][0] == 1.0
    assert prof["s"][-1] == 1.0  # solved every instance it supports
