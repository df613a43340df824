"""The sweep: every run of a benchmark, isolated, timed, checked, recorded, resumable.

Pipeline (:func:`run_benchmark`): the grid expands to problems and runs (:mod:`.grid`). Per
LTM one *prepare* task builds the LTM and every problem on it (:mod:`.cache`). Per problem
one *reference* task runs Clarabel at 1e-10 (unless the problem is too large for it), then
certifies and polishes (:mod:`.reference`): f_ref is the objective of the best point with a
certified gap on the full objective, whichever backend found it; only a certified reference
(status ``optimal``: certified gap within the low tier) counts, and a tier tighter than its
certified gap is ``unverifiable``, never a success. A problem with sampler runs also gets
one *posterior* task: its reference posterior from an exact sampler run long
(:mod:`.posterior_reference`, cached in ``cache/posteriors`` and ``posteriors.csv``), which
its sampler runs wait for and are judged against. Then every *run* task solves the
problem with one backend. Every task runs in its own worker process (:mod:`.isolation`),
on local threads or dask (:mod:`.executors`); the parent alone appends the records
(:mod:`.record`) to the crash-safe tables (:mod:`.tables`).

(A default-settings Clarabel run reuses the reference solve when that finished within the
run's time limit: :func:`reuses_reference`; not with ``--repeat`` > 1, where every repetition
is timed afresh.)

Success and verdicts: :mod:`.record` (qpbenchmark's rule; ``unsupported`` runs are ``n/a``).
Rerunning skips run ids already in ``results.csv`` (``force``: reruns them), except rows of
tasks lost with their dask workers (:func:`.executors.retry_on_resume`); a reference
that hit its time limit is not final: the next sweep computes it again and, once it is
certified, reruns the runs that were judged without it. One sweep at a time writes a folder:
an exclusive lock (released by the kernel if the sweep is killed) is taken before
benchmark.json is read or written, and held until results.parquet, timings.csv and the
report are written.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

from .cache import cached_problem_info, read_json_or_none
from .executors import DaskExecutor, LocalExecutor, retry_on_resume
from .grid import expand
from .isolation import hard_limit, kill_live_workers
from .metadata import run_metadata
from .posterior_reference import is_sampler, posterior_path, posterior_record
from .progress import Progress
from .record import PosteriorRecord, ReferenceRecord
from .spec import Benchmark, BenchmarkError
from .sweep_tasks import (as_float, prepare_task, problem_size, record_run, reference_objective,
                          reference_options, reference_record, reused_outcome, reuses_reference)
from .tables import (atomic_write, open_tables, repeat_run_id, runs_frame, sweeps_of,
                     write_parquet, write_timings)

@dataclass
class SweepSummary:
    """What one :func:`run_benchmark` call did."""

    out: Path
    total: int  #: runs selected (repetitions included)
    skipped: int  #: already in results.csv
    done: int  #: written by this call
    failures: int  #: of those, not successful at their tier
    problem_errors: dict  #: problem key -> why it could not be built
    seconds: float
    jobs: int = 1  #: runs executing at once
    report: Path | None = None  #: report.md, when the sweep wrote the report
    report_error: str = ""  #: why the report was not written

    def line(self) -> str:
        """One line for the terminal."""
        return (f"{self.done} runs written ({self.failures} not successful), {self.skipped} already "
                f"done, {len(self.problem_errors)} problem(s) not built, {self.seconds:.1f} s "
                f"with {self.jobs} job(s) -> {self.out}")


def scenario_names(problems: dict) -> list[str]:
    """The scenarios of a grid in order; ``S1`` is the first (the report's numbering)."""
    return list(dict.fromkeys(p.scenario for p in problems.values()))


def select_runs(runs: list, problems: dict, *, backends=None, scenarios=None) -> list:
    """The runs of the chosen backends (labels or registry names) and scenarios (``S3``,
    a scenario name, or a shell pattern such as ``thesis-32|*`` or ``*intensity*``); None
    keeps all. BenchmarkError naming the flag and the choices for a selector matching
    nothing."""
    import fnmatch

    if backends:
        labels = list(dict.fromkeys(r.backend.label for r in runs))
        names = set(r.backend.name for r in runs)
        for b in backends:
            if b not in labels and b not in names:
                raise BenchmarkError(f"--backends: {b!r} is not a backend of this benchmark; "
                                     f"choose from {', '.join(labels)}")
        runs = [r for r in runs if r.backend.label in backends or r.backend.name in backends]
    if scenarios:
        names = scenario_names(problems)
        keep = set()
        for sel in scenarios:
            if sel[:1] in "Ss" and sel[1:].isdigit():
                k = int(sel[1:])
                if not 1 <= k <= len(names):
                    raise BenchmarkError(f"--scenarios: {sel!r}: this benchmark has S1 to "
                                         f"S{len(names)} (polnlos bench NAME --list)")
                keep.add(names[k - 1])
                continue
            hit = [n for n in names if n == sel or fnmatch.fnmatchcase(n, sel)]
            if not hit:
                raise BenchmarkError(f"--scenarios: {sel!r} matches no scenario of this benchmark "
                                     f"(polnlos bench NAME --list shows them)")
            keep.update(hit)
        runs = [r for r in runs if r.problem.scenario in keep]
    return runs


def _read_benchmark_json(path: Path) -> dict:
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise BenchmarkError(f"{path}: not a readable benchmark.json ({e}); move the folder "
                             f"away or use another --out") from None
    if not isinstance(meta, dict):
        raise BenchmarkError(f"{path}: not a benchmark.json (expected a JSON object)")
    return meta


def _write_benchmark_json(out: Path, bench: Benchmark, problems: dict, sweep: dict) -> None:
    """Refuse a folder of another benchmark; write benchmark.json and benchmark.toml.

    Called with the folder's lock held (:func:`_lock_out_dir`), so two sweeps never both pass
    the name check. ``sweep`` describes this sweep (jobs, repeat, timing_mode, executor,
    selection); the keys ``jobs``, ``repeat`` and ``timing_mode`` are the latest sweep's,
    ``sweeps`` the history of every sweep into the folder."""
    meta = out / "benchmark.json"
    history = []
    if meta.exists():
        prev = _read_benchmark_json(meta)
        if prev.get("name") != bench.name:
            raise BenchmarkError(f"--out {out}: holds results of benchmark {prev.get('name')!r}, "
                                 f"not {bench.name!r}; use another folder")
        history = prev.get("sweeps") if isinstance(prev.get("sweeps"), list) else []
    data = {"name": bench.name, "description": bench.description,
            "time_limit": bench.time_limit, "tiers": bench.tiers, "threads": bench.threads,
            "backends": [b.label for b in bench.backends], "scenarios": scenario_names(problems),
            "jobs": sweep["jobs"], "repeat": sweep["repeat"], "timing_mode": sweep["timing_mode"],
            "executor": sweep["executor"], "sweeps": history + [sweep]}
    atomic_write(meta, json.dumps(data, indent=1))
    atomic_write(out / "benchmark.toml", bench.source)


def _lock_out_dir(out: Path) -> int:
    """An exclusive lock on ``out`` for one sweep (released by the kernel if killed)."""
    import fcntl

    fd = os.open(out / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise BenchmarkError(f"--out {out}: another sweep is writing to this folder") from None
    return fd


def prepare_out_dir(out: str | Path, flag: str = "--out") -> Path:
    """The output folder, created and checked writable before anything runs (every
    command's ``--out`` check: BenchmarkError naming ``flag`` and the folder)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise BenchmarkError(f"{flag} {out}: exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise BenchmarkError(f"{flag} {out}: cannot create the folder ({e.strerror or e})") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise BenchmarkError(f"{flag} {out}: the folder is not writable")
    return out.resolve()


def reference_is_final(ref: ReferenceRecord, time_limit: float) -> bool:
    """Whether a recorded reference is kept on resume: a certified one is; one that hit its
    time limit (Clarabel's status time_limit, killed by the harness, or the certification
    using >= 90% of ``time_limit``) or was lost with its dask workers
    (:func:`.executors.retry_on_resume`) is retried by the next sweep; a quick failure is
    kept."""
    if retry_on_resume({"message": ref.message}):  # lost with its dask workers
        return False
    if ref.status == "optimal":
        return True
    spent = (ref.seconds or 0.0) + (ref.certify_seconds or 0.0)
    timed_out = (ref.clarabel_status == "time_limit" or "killed" in (ref.message or "")
                 or spent >= 0.9 * time_limit)
    return not timed_out


def run_benchmark(bench: Benchmark, out: str | Path, *, jobs: int | None = None,
                  dask: str | None = None, timing_mode: bool = False,
                  quiet: bool = False, backends: list | None = None,
                  scenarios: list | None = None, force: bool = False, repeat: int = 1,
                  report: bool = False) -> SweepSummary:
    """Run (or resume) the sweep into ``out``; see the module docstring.

    ``backends`` / ``scenarios`` select runs (:func:`select_runs`); ``force`` reruns the
    selected runs even when results.csv has them (a new attempt; the report keeps the last);
    ``repeat`` runs each selected run N times (run ids :func:`.tables.repeat_run_id`; median
    and spread in timings.csv). ``jobs`` defaults to 1 with ``timing_mode`` or ``repeat`` > 1,
    else to the number of CPUs. ``report`` writes the report before the folder's lock is
    released. results.parquet and timings.csv are written at the end of every sweep.
    """
    import dataclasses
    import multiprocessing as mp

    if mp.parent_process() is not None:
        raise BenchmarkError("run_benchmark: called while a worker process starts (the caller's "
                             "script re-ran on import); guard it with if __name__ == '__main__':")
    t_begin = time.monotonic()
    if jobs is not None and jobs < 1:
        raise BenchmarkError(f"--jobs: must be >= 1, got {jobs}")
    if not isinstance(repeat, int) or isinstance(repeat, bool) or repeat < 1:
        raise BenchmarkError(f"--repeat: must be an integer >= 1, got {repeat!r}")
    problems, runs = expand(bench)
    runs = select_runs(runs, problems, backends=backends, scenarios=scenarios)
    runs = [dataclasses.replace(r, run_id=repeat_run_id(r.run_id, k))
            for r in runs for k in range(repeat)]
    out = prepare_out_dir(out)
    lock = _lock_out_dir(out)
    try:
        return _sweep(bench, out, problems, runs, jobs=jobs, dask=dask, timing_mode=timing_mode,
                      quiet=quiet, force=force, repeat=repeat, report=report, t_begin=t_begin,
                      selection={"backends": list(backends or []),
                                 "scenarios": list(scenarios or [])})
    finally:
        os.close(lock)


def _sweep(bench, out, problems, runs, *, jobs, dask, timing_mode, quiet, force, repeat, report,
           t_begin, selection) -> SweepSummary:
    """:func:`run_benchmark` with the folder's lock held."""
    if timing_mode:
        jobs, threads = 1, 1
    else:
        threads = bench.threads
    if jobs is None:
        jobs = 1 if repeat > 1 else (os.cpu_count() or 1)
    executor = DaskExecutor(dask) if dask else LocalExecutor(jobs)
    try:
        _write_benchmark_json(out, bench, problems, {
            "started_at": time.strftime("%Y-%m-%dT%H:%M:%S"), "jobs": executor.jobs,
            "repeat": repeat, "timing_mode": timing_mode, "force": force,
            "executor": "dask" if dask else "local", "threads": threads, **selection})
        tbl = open_tables(out)
        for t in tbl.values():
            t.repair()
    except BaseException:
        executor.close(cancel=True)
        raise
    finished = {}  # run id -> reference status of its last row, if that row is final
    for r in tbl["results"].read():
        if retry_on_resume(r):  # lost with its dask workers: run again
            finished.pop(r["run_id"], None)
        else:
            finished[r["run_id"]] = r["reference_status"]
    all_refs = {r["problem_key"]: ReferenceRecord.from_row(r) for r in tbl["references"].read()}
    refs = {k: v for k, v in all_refs.items()
            if reference_is_final(v, bench.reference_time_limit)}
    retried = set(all_refs) - set(refs)  # their reference is computed again
    posts = {r["problem_key"]: PosteriorRecord.from_row(r) for r in tbl["posteriors"].read()
             if r["status"] != "failed"}  # a failed (killed, crashed) one is computed again
    todo = [r for r in runs if force or r.run_id not in finished]
    # runs judged without a certified reference are rerun once its retry certifies it
    rejudge = {} if force else {k: [r for r in runs if r.problem.key == k
                                    and finished.get(r.run_id, "optimal") != "optimal"]
                                for k in retried}
    meta = run_metadata()

    ppath = {k: out / "cache" / "problems" / f"{k}.npz" for k in problems}
    needed = {r.problem.key for r in todo} | {k for k, v in rejudge.items() if v}
    info = {k: v for k in needed if (v := cached_problem_info(ppath[k])) is not None}
    runs_of = {}
    for r in todo:
        runs_of.setdefault(r.problem.key, []).append(r)
    errors, pending, ready = {}, {}, set()
    sampled = {r.problem.key for r in todo if is_sampler(r)}  #: problems that need a posterior
    waiting = {}  #: problem key -> sampler runs waiting for its reference posterior
    progress = Progress(len(todo), bench.name, quiet=quiet)

    def submit(task, run=None):
        task.setdefault("threads", threads)
        pending[executor.submit(task)] = (task, run)

    def submit_problem_task(kind, key, limit, log, **fields):
        """A reference or posterior task of problem ``key``: its own time limit and log."""
        submit({"kind": kind, "id": key, "problem_path": str(ppath[key]), "time_limit": limit,
                "hard_limit": hard_limit(limit), "log_path": str(out / "logs" / f"{log}-{key}.log"),
                "scenario": problems[key].scenario, **fields})

    def submit_reference(key):
        limit = bench.reference_time_limit
        submit_problem_task("reference", key, limit, "ref", backend_name="clarabel", module=None,
                            options=reference_options(limit), certify_time_limit=limit,
                            x_path=str(out / "cache" / "references" / f"{key}.npy"))

    def submit_posterior(key):
        submit_problem_task("posterior", key, bench.posterior_time_limit, "posterior",
                            out_path=str(out / "cache" / "posteriors" / f"{key}.npz"))

    def submit_runs(key, only=None):
        ref = refs[key]
        f_ref = reference_objective(ref)
        ref_json = out / "cache" / "references" / f"{key}.json"
        full_ref = read_json_or_none(ref_json)
        again = rejudge.get(key, []) if f_ref is not None and only is None else []
        if again:
            progress.total += len(again)
        # the longest runs (by time limit) first: a short run last leaves no core idle
        todo = (runs_of.get(key, []) + again) if only is None else only
        for r in sorted(todo, key=lambda r: -r.options["time_limit"]):
            if is_sampler(r) and key not in posts:  # judged against the reference posterior
                waiting.setdefault(key, []).append(r)
                continue
            if repeat == 1 and reuses_reference(r, full_ref):  # repeats are all timed afresh
                ok = record_run(tbl, r, reused_outcome(full_ref, f_ref), ref, info[key], bench, meta,
                                threads, posts.get(key))
                progress.run_done(r, full_ref.get("status", "?"), full_ref.get("seconds"), ok)
                continue
            submit({"kind": "run", "id": r.run_id, "problem_path": str(ppath[key]),
                    "backend_name": r.backend.label if r.backend.module else r.backend.name,
                    "module": r.backend.module, "options": r.options, "f_ref": f_ref,
                    "time_limit": r.options["time_limit"],
                    "hard_limit": hard_limit(r.options["time_limit"]),
                    "x_path": str(out / "x" / f"{r.run_id}.npy") if bench.save_x else None,
                    "posterior_path": posterior_path(out, posts.get(key)),
                    "log_path": str(out / "logs" / f"{r.run_id}.log")}, r)

    def problem_ready(key):
        ready.add(key)
        progress.problems(len(ready), len(needed))
        if key in sampled and key not in posts:
            submit_posterior(key)
        if key in refs:
            submit_runs(key)
        else:
            submit_reference(key)

    groups = {}
    for key in sorted(needed):
        if key in info:
            problem_ready(key)
        else:
            # a regulariser's problems (their rules solve for long) prepare on their own
            groups.setdefault((problems[key].ltm_key, problems[key].regulariser),
                              []).append(problems[key])
    # the largest problems first: their references (minutes) and runs set the sweep's tail
    for group in sorted(groups.values(), key=lambda g: -problem_size(g[0])):
        submit(prepare_task(group, out, threads=max(1, (os.cpu_count() or 1) // executor.jobs),
                            rule_time_limit=bench.time_limit))

    def cached_record(task, res):
        """A reference's or posterior's record of the worker's answer, its JSON cached and its
        row written (cache/references or cache/posteriors, the table of that name)."""
        kind = task["kind"] + "s"
        rec = (posterior_record if kind == "posteriors" else reference_record)(task, res)
        atomic_write(out / "cache" / kind / f"{task['id']}.json", json.dumps(res, default=float))
        tbl[kind].append([rec.row()])
        return rec

    def fail_problem(key, why):
        errors[key] = why
        progress.skipped(len(runs_of.get(key, [])), f"problem {key} not built: {why}")

    try:
        while pending:
            done, _ = executor.wait(set(pending))
            progress.heartbeat(len(pending))
            for fut in done:
                task, run = pending.pop(fut)
                try:
                    res = fut.result()
                except Exception as e:  # a harness bug or a lost dask worker: recorded, go on
                    res = {"status": "failed", "killed": False,
                           "message": f"harness: {type(e).__name__}: {e}"}
                if task["kind"] == "prepare":
                    for ps in task["problems"]:
                        k = ps["key"]
                        if k in res.get("problems", {}):
                            info[k] = res["problems"][k]
                            problem_ready(k)
                        else:
                            fail_problem(k, res.get("errors", {}).get(k) or res.get("message", "?"))
                elif task["kind"] == "posterior":
                    rec = posts[task["id"]] = cached_record(task, res)
                    progress.reference_done(f"{rec.scenario} (posterior)", rec.status,
                                            as_float(rec.seconds))
                    if task["id"] in refs:
                        submit_runs(task["id"], only=waiting.pop(task["id"], []))
                elif task["kind"] == "reference":
                    rec = refs[task["id"]] = cached_record(task, res)
                    progress.reference_done(rec.scenario, rec.status, as_float(rec.seconds)
                                            + as_float(rec.certify_seconds or 0.0))
                    submit_runs(task["id"])
                else:
                    ok = record_run(tbl, run, res, refs[run.problem.key], info[run.problem.key],
                                    bench, meta, threads, posts.get(run.problem.key))
                    progress.run_done(run, res.get("status", "failed"), res.get("seconds"), ok)
    except KeyboardInterrupt:
        executor.close(cancel=True)
        kill_live_workers()
        raise
    finally:
        progress.close()
    executor.close()
    summary = SweepSummary(out=out, total=len(runs), skipped=len(runs) - len(todo),
                           done=progress.recorded, failures=progress.failures, problem_errors=errors,
                           seconds=time.monotonic() - t_begin, jobs=executor.jobs)
    if tbl["results"].read():
        runs_table = runs_frame(tbl["results"].read(), sweeps_of(out))
        write_parquet(out, runs_table)
        write_timings(out, runs_table)
    if report:
        from .report import ReportError, write_report

        try:
            summary.report = write_report(out)
        except ReportError as e:
            summary.report_error = str(e)
    summary.seconds = time.monotonic() - t_begin
    return summary
