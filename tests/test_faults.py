"""Lost files and lost machines (issue 16): truncated caches, dying dask workers, a killed
scheduler, a scheduler without workers. Each shows nothing lost (every row written before
the fault is still there, unchanged), nothing mixed (one row per run, of this benchmark)
and the sweep resumable."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from polnlos_opt.bench import RESULT_COLUMNS, Table, benchmark_from_dict, expand, run_benchmark
from polnlos_opt.bench.cache import cached_problem_info, load_cached_problem, read_json_or_none
from polnlos_opt.bench.executors import (LOST_WORKER, DaskExecutor, DaskNoWorkers, _DaskTask,
                                         retry_on_resume)

ROOT = Path(__file__).resolve().parents[1]

#: a backend that kills the process that started it (the dask worker) while FLAG exists,
#: and one that naps, so a sweep is still running when its scheduler is killed
FAULTY_BACKENDS = '''
import os, signal, time
import numpy as np
from polnlos_opt.solvers.base import Result

NAME = "faulty"
FLAG = os.environ.get("POLNLOS_TEST_KILL_FLAG", "")

def supports_named(problem, name):
    return True, ""

def solve_named(problem, options, name):
    if name == "killer" and FLAG and os.path.exists(FLAG):
        os.kill(os.getppid(), signal.SIGKILL)
        time.sleep(30)
    if name == "napper":
        time.sleep(1.5)
    x = problem.project(np.zeros(problem.n))
    return Result(backend=name, x=x, status="optimal", message="projected zero",
                  trace=[(0.01, problem.objective(x), 0.0)])
'''


def small_benchmark(name, backends, seeds=(0, 1)) -> dict:
    return {"name": name, "time_limit": 20.0, "reference_time_limit": 60.0, "tier": "low",
            "save_x": False, "backends": list(backends),
            "grid": {"scenes": ["tiny"], "models": ["intensity"], "images": ["smiley"],
                     "black_levels": [0.0], "noise_levels": [0.01], "lams": [1e-4],
                     "constraints": ["exact"], "seeds": list(seeds)}}


def rows(out: Path) -> list[dict]:
    return Table(out / "results.csv", RESULT_COLUMNS).read()


def assert_nothing_lost_or_mixed(out: Path, bench, before: list[dict]) -> list[dict]:
    """Every run of ``bench`` has its row, earlier rows are unchanged, no run is mixed in."""
    now = rows(out)
    ids = [r["run_id"] for r in now]
    assert sorted(set(ids)) == sorted(r.run_id for r in expand(bench)[1])
    assert {r["benchmark"] for r in now} == {bench.name}
    by_id = {r["run_id"]: r for r in now}
    for r in before:  # nothing rewritten: same attempt, same objective, bit for bit
        assert by_id[r["run_id"]]["attempt"] == r["attempt"]
        assert by_id[r["run_id"]]["objective"] == r["objective"]
    lines = (out / "results.csv").read_text().splitlines()
    assert len(lines) - 1 == len(now)  # every line a complete record
    return now


# --- truncated caches ------------------------------------------------------------------------
def test_truncated_and_corrupt_caches_are_rebuilt(tmp_path):
    bench = benchmark_from_dict(small_benchmark("faults-cache", ["clarabel", "scipy"]))
    out = tmp_path / "out"
    first = run_benchmark(bench, out, jobs=1, quiet=True, backends=["clarabel"])
    assert first.done == 2 and not first.problem_errors
    before = rows(out)
    problems = sorted((out / "cache" / "problems").glob("*.npz"))
    ltms = sorted((out / "cache" / "ltm").glob("*.npz"))
    assert len(problems) == 2 and len(ltms) == 1
    problems[0].write_bytes(problems[0].read_bytes()[:1000])  # truncated
    raw = bytearray(problems[1].read_bytes())  # one bit flipped in the data of y
    raw[raw.find(b"y.npy") + 150] ^= 0x01
    problems[1].write_bytes(bytes(raw))
    ltms[0].write_bytes(ltms[0].read_bytes()[:5000])
    assert cached_problem_info(problems[0]) is None and cached_problem_info(problems[1]) is None
    second = run_benchmark(bench, out, jobs=1, quiet=True)
    assert not second.problem_errors and second.done == 2 and second.skipped == 2
    now = assert_nothing_lost_or_mixed(out, bench, before)
    assert all(r["status"] == "optimal" for r in now)
    for p in problems:  # rebuilt, readable, the same problem
        assert cached_problem_info(p) is not None
        assert load_cached_problem(p).n == int(before[0]["n"])


@pytest.mark.slow
def test_torn_reference_outcome_is_recomputed_not_a_traceback(tmp_path):
    bench = benchmark_from_dict(small_benchmark("faults-ref", ["clarabel", "scipy"], seeds=(0,)))
    out = tmp_path / "out"
    run_benchmark(bench, out, jobs=1, quiet=True, backends=["clarabel"])
    before = rows(out)
    for ref in (out / "cache" / "references").glob("*.json"):
        ref.write_text(ref.read_text()[:40])
    second = run_benchmark(bench, out, jobs=1, quiet=True)
    assert second.done == 1 and not second.problem_errors
    assert_nothing_lost_or_mixed(out, bench, before)


def test_torn_reference_outcome_reads_as_missing(tmp_path):
    p = tmp_path / "ref.json"
    p.write_text('{"status": "optimal", "objective": 1.')
    assert read_json_or_none(p) is None
    p.write_bytes(b"\xff\xfe")
    assert read_json_or_none(p) is None
    p.write_text('{"status": "optimal"}')
    assert read_json_or_none(p) == {"status": "optimal"}


# --- dask --------------------------------------------------------------------------------------
def test_scheduler_without_workers_fails_fast_with_a_message():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=0, processes=False, dashboard_address=":0") as c:
        t0 = time.monotonic()
        with pytest.raises(DaskNoWorkers, match="no worker joined the scheduler within 1 s"):
            DaskExecutor(c.scheduler_address, timeout=1.0)
        assert time.monotonic() - t0 < 15


def test_workers_leaving_mid_sweep_end_the_wait_with_a_message():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, processes=False, threads_per_worker=1,
                                  dashboard_address=":0") as c:
        ex = DaskExecutor(c.scheduler_address, timeout=1.0)
        task = _DaskTask(ex.client.submit(time.sleep, 60, pure=False))
        c.scale(0)
        t0 = time.monotonic()
        with pytest.raises(DaskNoWorkers, match="no worker for 1 s"):
            while time.monotonic() - t0 < 30:
                ex.wait({task})
        assert time.monotonic() - t0 < 30


def test_lost_worker_rows_are_marked_for_retry():
    assert retry_on_resume({"message": f"{LOST_WORKER}: KilledWorker: ..."})
    assert not retry_on_resume({"message": "worker died during solving (exit code 3)"})
    assert not retry_on_resume({"message": None})


@pytest.mark.slow
def test_killed_workers_are_recorded_then_retried_on_resume(tmp_path, monkeypatch):
    distributed = pytest.importorskip("distributed")
    import dask

    module = tmp_path / "faulty.py"
    module.write_text(FAULTY_BACKENDS)
    flag = tmp_path / "kill.flag"
    flag.write_text("kill")
    monkeypatch.setenv("POLNLOS_TEST_KILL_FLAG", str(flag))
    d = small_benchmark("faults-killed", ["clarabel"], seeds=(0,))
    d["backends"] = ["clarabel", {"name": "killer", "module": str(module)}]
    bench = benchmark_from_dict(d, allow_custom_backends=True)
    out = tmp_path / "out"
    with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
        with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                      dashboard_address=":0") as c:
            run_benchmark(bench, out, dask=c.scheduler_address, quiet=True)
            first = rows(out)
            killed = [r for r in first if r["backend"] == "killer"]
            assert len(first) == 2 and len(killed) == 1
            assert killed[0]["status"] == "failed" and retry_on_resume(killed[0])
            assert "KilledWorker" in killed[0]["message"]
            flag.unlink()
            run_benchmark(bench, out, dask=c.scheduler_address, quiet=True)
    now = {r["run_id"]: r for r in rows(out)}
    assert now[killed[0]["run_id"]]["status"] == "optimal"  # retried, not final
    good = next(r for r in first if r["backend"] == "clarabel")
    assert now[good["run_id"]]["attempt"] == good["attempt"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_killed_scheduler_is_one_error_line_and_resumable(tmp_path):
    pytest.importorskip("distributed")
    module = tmp_path / "faulty.py"
    module.write_text(FAULTY_BACKENDS)
    bench_file = tmp_path / "b.toml"
    d = small_benchmark("faults-scheduler", [], seeds=(0, 1, 2, 3))
    from test_fuzz_toml import toml_dumps  # the suite's TOML writer

    d["backends"] = [{"name": "napper", "module": str(module)}]
    bench_file.write_text(toml_dumps(d))
    bench = benchmark_from_dict(d, allow_custom_backends=True)
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    dask_bin = Path(sys.executable).parent / "dask"
    procs = []
    try:
        sched = subprocess.Popen([str(dask_bin), "scheduler", "--host", "127.0.0.1", "--port",
                                  str(port), "--no-dashboard"], stdout=subprocess.DEVNULL,
                                 stderr=subprocess.DEVNULL, start_new_session=True)
        procs.append(sched)
        time.sleep(3)
        procs.append(subprocess.Popen([str(dask_bin), "worker", address, "--nthreads", "1",
                                       "--no-dashboard"], stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL, start_new_session=True))
        out = tmp_path / "out"
        cli = subprocess.Popen([sys.executable, "-m", "polnlos_opt.cli", "bench", str(bench_file),
                                "--dask", address, "--out", str(out), "--quiet",
                                "--allow-custom-backends", "--no-report"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 120 and not (out / "results.csv").exists() or \
                len(rows(out)) < 1:
            time.sleep(0.2)
        os.killpg(sched.pid, signal.SIGKILL)
        _, err = cli.communicate(timeout=120)
    finally:
        for p in procs:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait()
    lines = err.strip().splitlines()
    assert cli.returncode == 2 and "Traceback" not in err, err[-3000:]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "lost the scheduler" in lines[0]
    before = rows(out)
    assert 1 <= len(before) < 4
    resumed = run_benchmark(bench, out, jobs=1, quiet=True)
    assert resumed.skipped == len(before) and resumed.done == 4 - len(before)
    assert_nothing_lost_or_mixed(out, bench, before)
