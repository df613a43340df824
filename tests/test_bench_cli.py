"""``polnlos bench`` steered from the command line: backend and scenario selection, --list,
--force, --repeat (median and spread), the job count in benchmark.json, log lines instead of
a progress bar, the typed Parquet table, the folder lock taken before benchmark.json is
written, the report written under the lock, and a timed-out reference retried."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq
import pytest

from polnlos_opt.bench import (RESULT_COLUMNS, BenchmarkError, ReferenceRecord, RunRecord, Table,
                               benchmark_from_dict, expand, run_benchmark)
from polnlos_opt.bench.record import REFERENCE_COLUMNS, column_docs
from polnlos_opt.bench.sweep import (Progress, _lock_out_dir, reference_is_final, scenario_names,
                                     select_runs)
from polnlos_opt.bench.tables import DERIVED_COLUMNS, repeat_run_id, split_run_id
from polnlos_opt.cli.main import main

ROOT = Path(__file__).resolve().parents[1]


def small(name="small", backends=("admm", "clarabel")) -> dict:
    """Two scenarios (black level 0 and 0.07) of the tiny scene's intensity model: seconds."""
    return {"name": name, "time_limit": 5.0, "reference_time_limit": 60.0, "tier": "low",
            "backends": list(backends),
            "grid": {"scenes": ["tiny"], "models": ["intensity"], "images": ["smiley"],
                     "black_levels": [0.0, 0.07], "noise_levels": [0.01], "lams": [1e-4],
                     "constraints": ["exact"], "seeds": [0]}}


def toml(d: dict) -> str:
    def val(v):
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)

    top = [f"{k} = {val(v)}" for k, v in d.items() if k != "grid"]
    return "\n".join(top + ["[grid]"] + [f"{k} = {val(v)}" for k, v in d["grid"].items()]) + "\n"


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    """One sweep of S2 with admm only, twice (--repeat 2), through the CLI."""
    root = tmp_path_factory.mktemp("swept")
    f = root / "small.toml"
    f.write_text(toml(small()))
    out = root / "out"
    code = main(["bench", str(f), "--out", str(out), "--backends", "admm", "--scenarios", "S2",
                 "--repeat", "2", "--quiet"])
    assert code == 0
    return f, out


def test_selection_by_backend_and_scenario():
    b = benchmark_from_dict(small())
    problems, runs = expand(b)
    names = scenario_names(problems)
    assert len(names) == 2 and "bl=0.07" in names[1]
    assert {r.backend.label for r in select_runs(runs, problems, backends=["clarabel"])} == \
        {"clarabel"}
    assert {r.problem.scenario for r in select_runs(runs, problems, scenarios=["S2"])} == \
        {names[1]}
    assert len(select_runs(runs, problems, scenarios=["tiny|*"])) == len(runs)
    assert {r.problem.scenario for r in select_runs(runs, problems, scenarios=[names[0]])} == \
        {names[0]}
    for bad, flag in ((dict(backends=["ipopt"]), "--backends"), (dict(scenarios=["S3"]),
                      "--scenarios"), (dict(scenarios=["glossy*"]), "--scenarios")):
        with pytest.raises(BenchmarkError, match=flag):
            select_runs(runs, problems, **bad)


def test_list_shows_scenarios_and_backends(tmp_path, capsys):
    f = tmp_path / "small.toml"
    f.write_text(toml(small()))
    assert main(["bench", str(f), "--list"]) == 0
    out = capsys.readouterr().out
    assert "S1" in out and "S2" in out and "admm" in out and "clarabel" in out
    assert not (ROOT / "results" / "bench-small").exists()


def test_repeat_selection_and_metadata(swept):
    f, out = swept
    rows = Table(out / "results.csv", RESULT_COLUMNS).read()
    assert len(rows) == 2 and {r["backend"] for r in rows} == {"admm"}
    assert {r["scenario"] for r in rows} == {scenario_names(expand(benchmark_from_dict(small()))[0])[1]}
    groups = {split_run_id(r["run_id"]) for r in rows}
    assert len({g for g, _ in groups}) == 1 and {k for _, k in groups} == {0, 1}
    meta = json.loads((out / "benchmark.json").read_text())
    assert meta["jobs"] == 1 and meta["repeat"] == 2 and meta["timing_mode"] is False
    assert meta["sweeps"][-1]["backends"] == ["admm"] and meta["sweeps"][-1]["scenarios"] == ["S2"]
    timings = pd.read_csv(out / "timings.csv")
    assert len(timings) == 1 and timings["repeats"].iloc[0] == 2
    secs = sorted(float(r["seconds"]) for r in rows)
    assert timings["seconds_min"].iloc[0] == pytest.approx(secs[0], rel=1e-5)
    assert timings["seconds_max"].iloc[0] == pytest.approx(secs[1], rel=1e-5)
    assert timings["seconds_median"].iloc[0] == pytest.approx(sum(secs) / 2, rel=1e-5)
    assert (out / "report.md").exists() and not list(out.glob("*.tmp"))


def test_parquet_is_typed_and_documented(swept):
    _, out = swept
    df = pd.read_parquet(out / "results.parquet")
    docs = column_docs(RunRecord)
    assert list(df.columns) == [c for c, _, _ in docs] + [c for c, _, _ in DERIVED_COLUMNS]
    assert str(df["seconds"].dtype) == "float64" and str(df["iterations"].dtype) == "Int64"
    assert str(df["success"].dtype) == "boolean" and str(df["backend"].dtype) == "string"
    assert json.loads(df["options"].iloc[0])["time_limit"] == 5.0
    assert sorted(df["repeat"]) == [0, 1] and list(df["jobs"]) == [1, 1]
    schema = pq.read_schema(out / "results.parquet")
    for name, _, doc in docs + DERIVED_COLUMNS:
        assert doc and schema.field(name).metadata[b"description"].decode() == doc


def test_rerun_skips_force_reruns(swept, capsys):
    f, out = swept
    args = ["bench", str(f), "--out", str(out), "--backends", "admm", "--scenarios", "S2",
            "--repeat", "2", "--quiet", "--no-report"]
    assert main(args) == 0
    assert "0 runs written" in capsys.readouterr().out
    assert main(args + ["--force"]) == 0
    assert "2 runs written" in capsys.readouterr().out
    rows = Table(out / "results.csv", RESULT_COLUMNS).read()
    assert len(rows) == 4 and len({r["attempt"] for r in rows}) == 4
    assert len(pd.read_parquet(out / "results.parquet")) == 2  # the last row of each run id
    assert [s["force"] for s in json.loads((out / "benchmark.json").read_text())["sweeps"]] == \
        [False, False, True]


def test_jobs_above_one_prints_a_note_and_is_recorded(tmp_path, capsys):
    f = tmp_path / "small.toml"
    f.write_text(toml(small()))
    out = tmp_path / "out"
    assert main(["bench", str(f), "--out", str(out), "--backends", "clarabel", "--jobs", "2",
                 "--quiet", "--no-report"]) == 0
    err = capsys.readouterr().err
    assert "note: 2 runs at once" in err and "--jobs 1" in err
    assert json.loads((out / "benchmark.json").read_text())["jobs"] == 2
    assert list(pd.read_parquet(out / "results.parquet")["jobs"]) == [2, 2]


def test_log_lines_instead_of_a_bar_when_not_a_terminal(tmp_path):
    f = tmp_path / "small.toml"
    f.write_text(toml(small()))
    r = subprocess.run([sys.executable, "-m", "polnlos_opt.cli", "bench", str(f), "--out",
                        str(tmp_path / "out"), "--jobs", "1", "--no-report"], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    logged = [x for x in r.stderr.splitlines() if " bench small " in x]
    assert all(len(x) < 200 for x in logged)
    refs = [x for x in logged if "reference of tiny|intensity" in x]
    lines = [x for x in logged if x not in refs]
    assert len(refs) == 2 and all(": optimal" in x for x in refs)
    assert [x.split(" bench small ")[1].split(":")[0] for x in lines] == ["1/4", "2/4", "3/4", "4/4"]
    assert "\r" not in r.stderr and "it/s" not in r.stderr


def test_progress_uses_a_bar_only_on_a_terminal():
    class Tty(io.StringIO):
        def isatty(self):
            return True

    assert Progress(3, "x", stream=io.StringIO()).bar is None
    tty = Progress(3, "x", stream=Tty())
    assert tty.bar is not None
    tty.close()
    quiet = io.StringIO()
    p = Progress(3, "x", quiet=True, stream=quiet)
    p.skipped(3, "why")
    assert quiet.getvalue() == ""
    log = io.StringIO()
    p = Progress(3, "x", stream=log)
    p.heartbeat(2)
    assert log.getvalue() == ""
    p.last_line -= Progress.HEARTBEAT
    p.heartbeat(2)
    assert "still running: 2 task(s)" in log.getvalue() and log.getvalue().count("\n") == 1


def test_lock_is_taken_before_benchmark_json_is_written(tmp_path):
    out = tmp_path / "fresh"
    out.mkdir()
    lock = _lock_out_dir(out)  # another sweep holds the fresh folder
    try:
        with pytest.raises(BenchmarkError, match="another sweep is writing"):
            run_benchmark(benchmark_from_dict(small("second")), out, quiet=True)
        assert not (out / "benchmark.json").exists() and not (out / "results.csv").exists()
    finally:
        import os
        os.close(lock)


def test_corrupt_benchmark_json_is_named(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "benchmark.json").write_bytes(b"\xff\xfe{not json")
    with pytest.raises(BenchmarkError, match="benchmark.json"):
        run_benchmark(benchmark_from_dict(small()), out, quiet=True)


@pytest.mark.slow
def test_two_benchmarks_racing_for_one_fresh_folder_never_mix(tmp_path):
    out = tmp_path / "out"
    procs = []
    for name in ("first", "second"):
        f = tmp_path / f"{name}.toml"
        f.write_text(toml(small(name, backends=("clarabel",))))
        procs.append(subprocess.Popen([sys.executable, "-m", "polnlos_opt.cli", "bench", str(f),
                                       "--out", str(out), "--jobs", "1", "--quiet", "--no-report"],
                                      cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                      text=True))
    results = [(p.wait(timeout=300), p.stderr.read()) for p in procs]
    codes = sorted(c for c, _ in results)
    assert codes == [0, 2], results
    err = next(e for c, e in results if c == 2)
    assert err.startswith("error: --out") and "Traceback" not in err
    rows = Table(out / "results.csv", RESULT_COLUMNS).read()
    name = json.loads((out / "benchmark.json").read_text())["name"]
    assert rows and {r["benchmark"] for r in rows} == {name}


def _ref(**kw) -> ReferenceRecord:
    base = dict(problem_key="k", scenario="s", status="failed", objective=None, seconds=1.0,
                max_violation=None, optimality=None, iterations=None, message="", x_path=None,
                finished_at="", clarabel_status="failed", certify_seconds=0.5)
    return ReferenceRecord(**{**base, **kw})


def test_reference_finality():
    assert reference_is_final(_ref(status="optimal", objective=1.0), 60.0)
    assert reference_is_final(_ref(), 60.0)  # a quick failure stays failed
    assert not reference_is_final(_ref(clarabel_status="time_limit"), 60.0)
    assert not reference_is_final(_ref(message="killed by the harness after 62 s"), 60.0)
    assert not reference_is_final(_ref(seconds=30.0, certify_seconds=25.0), 60.0)
    from polnlos_opt.bench.executors import LOST_WORKER
    assert not reference_is_final(_ref(status="optimal", objective=1.0,
                                       message=f"{LOST_WORKER}: KilledWorker"), 60.0)


def test_timed_out_reference_is_retried_and_its_runs_rejudged(tmp_path):
    b = benchmark_from_dict(small(backends=("admm",)))
    out = tmp_path / "out"
    s = run_benchmark(b, out, jobs=1, quiet=True, scenarios=["S1"])
    assert s.done == 1
    refs = Table(out / "references.csv", REFERENCE_COLUMNS)
    good = ReferenceRecord.from_row(refs.read()[-1])
    assert good.status == "optimal"
    # as if that reference had hit its time limit: not certified, runs judged without it
    timed_out = _ref(problem_key=good.problem_key, scenario=good.scenario,
                     clarabel_status="time_limit", message="time limit reached")
    refs.append([timed_out.row()])
    results = Table(out / "results.csv", RESULT_COLUMNS)
    results.append([{**results.read()[-1], "reference_status": "failed", "f_ref": ""}])
    s = run_benchmark(b, out, jobs=1, quiet=True, scenarios=["S1"])
    assert s.done == 1  # the run judged against the timed-out reference is rerun
    rows = refs.read()
    assert len(rows) == 3 and ReferenceRecord.from_row(rows[-1]).status == "optimal"
    res = results.read()
    assert len(res) == 3 and res[-1]["reference_status"] == "optimal"
    # a certified reference is final: nothing more on the next sweep
    assert run_benchmark(b, out, jobs=1, quiet=True, scenarios=["S1"]).done == 0
    assert len(refs.read()) == 3


def test_repeat_run_ids_round_trip():
    assert repeat_run_id("abc", 0) == "abc" and split_run_id("abc") == ("abc", 0)
    assert split_run_id(repeat_run_id("abc", 3)) == ("abc", 3)


def columns_markdown() -> str:
    """The Markdown table of results.parquet's columns (name, type, meaning and unit), as the
    README shows it: generated from RunRecord and DERIVED_COLUMNS."""
    from polnlos_opt.bench.record import RunRecord, column_docs
    from polnlos_opt.bench.tables import DERIVED_COLUMNS

    lines = ["| column | type | meaning |", "|---|---|---|"]
    for name, kind, doc in column_docs(RunRecord) + DERIVED_COLUMNS:
        lines.append(f"| `{name}` | {kind} | {doc.replace('|', chr(92) + '|')} |")
    return "\n".join(lines)


def test_readme_leads_to_the_output_and_documents_every_column():
    text = (ROOT / "README.md").read_text()
    first_block = text.split("```sh\n", 1)[1].split("```", 1)[0].splitlines()
    assert first_block[0].startswith("make run") and first_block[1].startswith("make test")
    for needed in ("Python >= 3.11", ".venv/bin/polnlos", "source .venv/bin/activate",
                   "results/bench-default/report.html", 'pd.read_parquet("results/bench-default/'
                   'results.parquet")', "--backends admm,clarabel", "--scenarios S1,S3",
                   "--force", "--repeat 5"):
        assert needed in text, needed
    assert columns_markdown() in text


def test_report_is_written_while_the_lock_is_held(tmp_path, monkeypatch):
    import fcntl
    import os

    import polnlos_opt.bench.report as report

    seen = {}

    def probe(out):
        fd = os.open(Path(out) / ".lock", os.O_RDWR)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            seen["locked"] = False
        except BlockingIOError:
            seen["locked"] = True
        finally:
            os.close(fd)
        return Path(out) / "report.md"

    monkeypatch.setattr(report, "write_report", probe)
    s = run_benchmark(benchmark_from_dict(small(backends=("clarabel",))), tmp_path / "out",
                      jobs=1, quiet=True, scenarios=["S1"], report=True)
    assert seen == {"locked": True} and s.report == tmp_path.resolve() / "out" / "report.md"
    lock = _lock_out_dir(tmp_path / "out")  # released once run_benchmark returned
    os.close(lock)

