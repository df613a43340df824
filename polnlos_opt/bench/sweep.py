"""The sweep: every run of a benchmark, isolated, timed, checked, recorded, resumable.

Pipeline (:func:`run_benchmark`): the grid expands to problems and runs (:mod:`.grid`). Per
LTM one *prepare* task builds the LTM and every problem on it (:mod:`.cache`). Per problem
one *reference* task runs Clarabel at 1e-10 (unless the problem is too large for it), then
certifies and polishes (:mod:`.reference`): f_ref is the objective of the best point with a
certified gap on the full objective, whichever backend found it; only a certified reference
(status ``optimal``: certified gap within the low tier) counts, and a tier tighter than its
certified gap is ``unverifiable``, never a success. Then every *run* task solves the
problem with one backend. Every task runs in its own worker process (:mod:`.isolation`),
on local threads or dask (:mod:`.executors`); the parent alone appends the records
(:mod:`.record`) to the crash-safe tables (:mod:`.tables`).

(A default-settings Clarabel run reuses the reference solve when that finished within the
run's time limit: :func:`reuses_reference`.)

Success (qpbenchmark, :func:`polnlos_opt.problem.verdict.success_flags`): the backend's
status is ``optimal`` AND relative_gap <= tol AND max_violation <= tol at the tier's tol, and
the tier is verifiable (:func:`.record.run_verdicts`); ``unsupported`` runs are ``n/a``.
Rerunning skips run ids already in ``results.csv``; one sweep at a time writes a folder
(an exclusive lock, released by the kernel if the sweep is killed).
"""

from __future__ import annotations

import json
import math
import os
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from ..problem.verdict import TIERS, relative_gap_value
from .cache import cached_problem_info
from .executors import DaskExecutor, LocalExecutor
from .grid import ProblemSpec, RunSpec, expand
from .isolation import hard_limit, kill_live_workers
from .metadata import run_metadata
from .record import (OUTCOME_FIELDS, ReferenceRecord, RunRecord, TraceRecord, regap_trace,
                     run_verdicts)
from .spec import Benchmark, BenchmarkError
from .tables import atomic_write, open_tables

PREPARE_TIME_LIMIT = 3600.0  #: s for building one LTM and its problems


@dataclass
class SweepSummary:
    """What one :func:`run_benchmark` call did."""

    out: Path
    total: int
    skipped: int  #: already in results.csv
    done: int  #: written by this call
    failures: int  #: of those, not successful at their tier
    problem_errors: dict  #: problem key -> why it could not be built
    seconds: float

    def line(self) -> str:
        """One line for the terminal."""
        return (f"{self.done} runs written ({self.failures} not successful), {self.skipped} already "
                f"done, {len(self.problem_errors)} problem(s) not built, {self.seconds:.1f} s -> "
                f"{self.out}")


def _check_out_dir(out: Path, bench: Benchmark) -> None:
    """Refuse a folder of another benchmark; write benchmark.json and benchmark.toml."""
    out.mkdir(parents=True, exist_ok=True)
    meta = out / "benchmark.json"
    if meta.exists():
        prev = json.loads(meta.read_text())
        if prev.get("name") != bench.name:
            raise BenchmarkError(f"--out {out}: holds results of benchmark {prev.get('name')!r}, "
                                 f"not {bench.name!r}; use another folder")
    tmp = out / "benchmark.json.tmp"
    problems, _ = expand(bench)
    tmp.write_text(json.dumps({"name": bench.name, "description": bench.description,
                               "time_limit": bench.time_limit, "tiers": bench.tiers,
                               "threads": bench.threads,
                               "backends": [b.label for b in bench.backends],
                               "scenarios": list(dict.fromkeys(p.scenario for p in problems.values()))},
                              indent=1))
    os.replace(tmp, meta)
    (out / "benchmark.toml").write_text(bench.source)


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


def run_benchmark(bench: Benchmark, out: str | Path, *, jobs: int | None = None,
                  dask: str | None = None, timing_mode: bool = False,
                  quiet: bool = False) -> SweepSummary:
    """Run (or resume) the sweep into ``out``; see the module docstring."""
    from tqdm import tqdm

    import multiprocessing as mp

    if mp.parent_process() is not None:
        raise BenchmarkError("run_benchmark: called while a worker process starts (the caller's "
                             "script re-ran on import); guard it with if __name__ == '__main__':")
    t_begin = time.monotonic()
    out = Path(out).resolve()
    problems, runs = expand(bench)
    _check_out_dir(out, bench)
    lock = _lock_out_dir(out)
    tbl = open_tables(out)
    for t in tbl.values():
        t.repair()
    finished = {r["run_id"] for r in tbl["results"].read()}
    refs = {r["problem_key"]: ReferenceRecord.from_row(r) for r in tbl["references"].read()}
    todo = [r for r in runs if r.run_id not in finished]
    meta = run_metadata()
    if timing_mode:
        jobs, threads = 1, 1
    else:
        threads = bench.threads
    if jobs is not None and jobs < 1:
        raise BenchmarkError(f"--jobs: must be >= 1, got {jobs}")
    executor = DaskExecutor(dask) if dask else LocalExecutor(jobs or os.cpu_count() or 1)

    ppath = {k: out / "cache" / "problems" / f"{k}.npz" for k in problems}
    needed = {r.problem.key for r in todo}
    info = {k: v for k in needed if (v := cached_problem_info(ppath[k])) is not None}
    runs_of = {}
    for r in todo:
        runs_of.setdefault(r.problem.key, []).append(r)
    errors, pending, ready = {}, {}, set()
    n_done = n_fail = 0
    bar = tqdm(total=len(todo), unit="run", disable=quiet, desc=f"bench {bench.name}",
               smoothing=0.05)

    def submit(task, run=None):
        task.setdefault("threads", threads)
        pending[executor.submit(task)] = (task, run)

    def submit_reference(key):
        ps = problems[key]
        submit({"kind": "reference", "id": key, "problem_path": str(ppath[key]),
                "backend_name": "clarabel", "module": None,
                "options": reference_options(bench.reference_time_limit),
                "time_limit": bench.reference_time_limit,
                "certify_time_limit": bench.reference_time_limit,
                "hard_limit": hard_limit(bench.reference_time_limit),
                "x_path": str(out / "cache" / "references" / f"{key}.npy"),
                "log_path": str(out / "logs" / f"ref-{key}.log"), "scenario": ps.scenario})

    def submit_runs(key):
        nonlocal n_done, n_fail
        ref = refs[key]
        f_ref = reference_objective(ref)
        ref_json = out / "cache" / "references" / f"{key}.json"
        full_ref = json.loads(ref_json.read_text()) if ref_json.exists() else None
        for r in runs_of.get(key, []):
            if reuses_reference(r, full_ref):
                ok = record_run(tbl, r, _reused(full_ref, f_ref), ref, info[key], bench, meta,
                                threads)
                n_done += 1
                n_fail += not ok
                bar.update(1)
                continue
            submit({"kind": "run", "id": r.run_id, "problem_path": str(ppath[key]),
                    "backend_name": r.backend.label if r.backend.module else r.backend.name,
                    "module": r.backend.module, "options": r.options, "f_ref": f_ref,
                    "time_limit": r.options["time_limit"],
                    "hard_limit": hard_limit(r.options["time_limit"]),
                    "x_path": str(out / "x" / f"{r.run_id}.npy") if bench.save_x else None,
                    "log_path": str(out / "logs" / f"{r.run_id}.log")}, r)

    def problem_ready(key):
        ready.add(key)
        bar.set_description_str(f"bench {bench.name} (problems {len(ready)}/{len(needed)})")
        if key in refs:
            submit_runs(key)
        else:
            submit_reference(key)

    groups = {}
    for key in sorted(needed):
        if key in info:
            problem_ready(key)
        else:
            groups.setdefault(problems[key].ltm_key, []).append(problems[key])
    for group in groups.values():
        submit(prepare_task(group, out, threads=max(1, (os.cpu_count() or 1) // executor.jobs)))

    def fail_problem(key, why):
        errors[key] = why
        bar.update(len(runs_of.get(key, [])))

    try:
        while pending:
            done, _ = executor.wait(set(pending))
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
                elif task["kind"] == "reference":
                    rec = reference_record(task, res)
                    atomic_write(out / "cache" / "references" / f"{task['id']}.json",
                                 json.dumps(res, default=float))
                    tbl["references"].append([rec.row()])
                    refs[task["id"]] = rec
                    submit_runs(task["id"])
                else:
                    ok = record_run(tbl, run, res, refs[run.problem.key], info[run.problem.key],
                                    bench, meta, threads)
                    n_done += 1
                    n_fail += not ok
                    bar.update(1)
                    bar.set_postfix(failures=n_fail, refresh=False)
    except KeyboardInterrupt:
        executor.close(cancel=True)
        kill_live_workers()
        raise
    finally:
        bar.close()
    executor.close()
    os.close(lock)
    return SweepSummary(out=out, total=len(runs), skipped=len(runs) - len(todo), done=n_done,
                        failures=n_fail, problem_errors=errors, seconds=time.monotonic() - t_begin)


def reference_record(task: dict, res: dict) -> ReferenceRecord:
    """The references.csv row of a reference task's outcome: the certified point's objective
    and status (:func:`.reference.certified_reference`), Clarabel's own in clarabel_*."""
    cert = res.get("certificate") or {}
    return ReferenceRecord(
        problem_key=task["id"], scenario=task["scenario"],
        status=cert.get("status", "failed"), objective=cert.get("objective"),
        seconds=res.get("seconds"), max_violation=cert.get("max_violation"),
        optimality=res.get("optimality"), iterations=res.get("iterations"),
        message=res.get("message"), x_path=cert.get("x_path") or res.get("x_path"),
        finished_at=time.strftime("%Y-%m-%dT%H:%M:%S"),
        certified_gap=cert.get("certified_gap"), bound=cert.get("bound"),
        source=cert.get("source", ""), clarabel_status=res.get("status", ""),
        clarabel_objective=res.get("objective"), certify_seconds=cert.get("seconds"))


def reference_objective(ref: ReferenceRecord):
    """f_ref: the reference's objective when it is certified (status optimal), else None."""
    if ref.status == "optimal" and ref.objective is not None and math.isfinite(ref.objective):
        return ref.objective
    return None


def prepare_task(group: list[ProblemSpec], out: Path, threads: int = 1) -> dict:
    """The prepare task of problems sharing one ``ltm_key``: LTM and problem files in ``out``."""
    sc, ltm_key = group[0].scene, group[0].ltm_key
    return {"kind": "prepare", "id": ltm_key,
            "scene": {"label": sc.label, "base": sc.base, "overrides": sc.overrides},
            "ltm_path": str(out / "cache" / "ltm" / f"{ltm_key}.npz"),
            "problems": [{**ps.task_fields(), "scene_hash": ps.scene_hash,
                          "path": str(out / "cache" / "problems" / f"{ps.key}.npz")}
                         for ps in group],
            "hard_limit": PREPARE_TIME_LIMIT, "time_limit": PREPARE_TIME_LIMIT,
            "log_path": str(out / "logs" / f"prepare-{ltm_key}.log"), "threads": threads}


def reference_options(time_limit: float) -> dict:
    """SolverOptions fields of the reference solve: Clarabel at REFERENCE_TOL, traced."""
    from ..solvers.clarabel_solver import REFERENCE_TOL

    return {"tol": REFERENCE_TOL, "max_iter": 20000, "trace": True, "verbose": False,
            "extra": {}, "time_limit": time_limit}


def reuses_reference(r: RunSpec, ref: dict | None) -> bool:
    """A default-settings Clarabel run is the reference solve itself when that finished within
    the run's time limit: the solver sees the same settings (Clarabel's tolerance is
    min(REFERENCE_TOL, tol) and its iteration cap is below both max_iter), so it is not
    solved twice."""
    o, ro = r.options, reference_options(r.options["time_limit"])
    return (ref is not None and r.backend.name == "clarabel" and r.backend.module is None
            and not o["extra"] and o["trace"] == ro["trace"]
            and o["max_iter"] >= ro["max_iter"] and o["tol"] >= ro["tol"]
            and not ref.get("killed") and ref.get("status") in ("optimal", "failed", "max_iter")
            and math.isfinite(_float(ref.get("seconds"))) and ref["seconds"] <= o["time_limit"])


def _reused(ref: dict, f_ref) -> dict:
    """The reference's outcome as a run's outcome (gaps against the reference itself)."""
    res = dict(ref)
    yty = _float(ref.get("yty"))
    res["relative_gap"] = relative_gap_value(_float(ref.get("objective")), f_ref, yty)
    res["trace"] = regap_trace(ref.get("trace", []), f_ref, yty)
    res["reused_reference"] = True
    res["message"] = f"{ref.get('message', '')} (the reference solve, reused)"
    return res


def _float(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def record_run(tbl: dict, r: RunSpec, res: dict, ref: ReferenceRecord, info: dict,
               bench: Benchmark, meta: dict, threads: int) -> bool:
    """Append the run's trace rows, then its results row; True if successful at its tier.

    ``res`` is the worker's outcome (:func:`.worker.solve` or :func:`.isolation.execute_task`),
    ``info`` the problem's sizes (:func:`.cache.problem_info`), ``meta`` the machine
    (:func:`.metadata.run_metadata`).
    """
    ps = r.problem
    attempt = uuid.uuid4().hex[:12]
    status = res.get("status", "failed")
    f_ref = reference_objective(ref)
    cert_gap = ref.certified_gap if f_ref is not None else None
    verdicts = run_verdicts(status, _float(res.get("relative_gap")),
                            _float(res.get("max_violation")), cert_gap)
    flags = {t: v == "success" for t, v in verdicts.items()}
    trace = res.get("trace", [])
    tbl["traces"].append([TraceRecord(run_id=r.run_id, attempt=attempt, backend=r.backend.label,
                                      problem_key=ps.key, **t).row() for t in trace])
    outcome = {c: res.get(c) for c in OUTCOME_FIELDS}
    outcome.update(status=status, message=res.get("message", ""))
    rec = RunRecord(
        run_id=r.run_id, attempt=attempt, benchmark=bench.name, scenario=ps.scenario,
        problem_key=ps.key, scene=ps.scene.label, scene_hash=ps.scene_hash, model=ps.model,
        image=ps.image, black_level=ps.black_level, noise=ps.noise, lam=ps.lam,
        constraints=ps.constraints, seed=r.seed, **info, backend=r.backend.label,
        backend_name=r.backend.name, options=r.options, tier=r.tier, tier_tol=TIERS[r.tier],
        time_limit=r.options["time_limit"], **outcome, killed=bool(res.get("killed", False)),
        reused_reference=bool(res.get("reused_reference", False)),
        f_ref=f_ref,
        reference_status=ref.status, success=flags[r.tier], success_low=flags["low"],
        success_mid=flags["mid"], success_high=flags["high"], trace_points=len(trace),
        x_path=os.path.relpath(res["x_path"], tbl["results"].path.parent)
        if res.get("x_path") else "", threads=threads,
        started_at=time.strftime("%Y-%m-%dT%H:%M:%S"), **meta,
        reference_certified_gap=cert_gap, verdict=verdicts[r.tier],
        verdict_low=verdicts["low"], verdict_mid=verdicts["mid"], verdict_high=verdicts["high"],
        lower_bound=ref.bound if f_ref is not None else None)
    tbl["results"].append([rec.row()])
    return flags[r.tier]
