"""The worker side of a task: prepare (LTM and problems), solve (a run or a reference) or
posterior (the reference posterior of a sampler scenario).

A worker starts its own session, writes stdout and stderr to the task's log, pins BLAS
threads (environment and threadpoolctl) and reports events to the parent as JSON messages:
``started`` just before the timed region, ``solved`` right after and ``done`` with its
result (the *outcome* dict); while a run solves, each trace sample its backend takes is
also sent as a ``trace`` event (:func:`polnlos_opt.solvers.base.set_trace_sink`), so a run
the parent kills at its hard limit keeps the path it had drawn. Only ``backends.run`` is timed (``seconds``; the backend's own
build/solve split is kept); metrics (:meth:`Problem.evaluate`, traces) are computed after
it. A watchdog thread exits the worker when its parent dies.

Entry points: :func:`worker_body` (the forkserver's process target) and
``python -m polnlos_opt.bench.worker --worker FD`` (task JSON on stdin, events on FD; the
subprocess isolation of :mod:`.isolation`).
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import sys
import threading
import time
from functools import partial
from pathlib import Path

import numpy as np

from .. import backends
from ..outputs import save_arrays
from ..solvers.base import set_trace_sink
from .cache import load_cached_problem, load_or_build_ltm, save_cached_problem
from .record import trace_rows
from .reference import CLARABEL_MAX_N, certified_reference
from .spec import BenchmarkError

METRICS_TIMEOUT = 600.0  #: s for a worker's metrics after the solve (then it is killed)
#: thread-count variables of the BLAS / OpenMP libraries, set to the task's threads
THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS",
              "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS", "NUMBA_NUM_THREADS",
              "RAYON_NUM_THREADS")


def pin_threads(n: int | None) -> tuple[int, str]:
    """Limit BLAS/OpenMP pools to n threads (None or 0: leave the library default);
    returns (max threads seen, "lib:threads ...")."""
    from threadpoolctl import threadpool_info, threadpool_limits

    if n:
        threadpool_limits(n)
    info = threadpool_info()
    desc = " ".join(f"{i.get('internal_api')}:{i.get('num_threads')}" for i in info)
    return max([int(i.get("num_threads", 0)) for i in info] or [0]), desc


def _register_custom(label: str, module: str) -> None:
    if module.endswith(".py"):
        modname = f"polnlos_bench_custom_{hashlib.sha1(module.encode()).hexdigest()[:10]}"
        if modname not in sys.modules:
            spec = importlib.util.spec_from_file_location(modname, module)
            mod = importlib.util.module_from_spec(spec)
            sys.modules[modname] = mod
            spec.loader.exec_module(mod)
        module = modname
    backends.register(label, module)


def prepare(task: dict, send) -> dict:
    """Build (or load) the LTM once and every listed problem on it (each a
    :class:`~polnlos_opt.problem.spec.ProblemSpec`); a problem whose weight is a rule has it
    evaluated here (admm search solves, each capped at ``task["rule_time_limit"]``), outside
    every timed solve, its time in the problem's meta.

    Returns ``{"problems": {key: problem_info}, "errors": {key: why}}``.
    """
    import forward
    from ..problem.spec import ProblemSpec
    from ..solvers.weight_search import WeightSearch

    send({"event": "started"})
    search = partial(WeightSearch, time_limit=float(task.get("rule_time_limit", 30.0)))
    ltm_path = Path(task["ltm_path"])
    out = {"problems": {}, "errors": {}}
    ltm = None
    for pt in task["problems"]:
        try:
            spec = ProblemSpec.from_dict(pt["spec"])
            scene = spec.resolved_scene
            if scene.content_hash() != pt["scene_hash"]:
                raise BenchmarkError(f"scene {task['scene_label']}: content changed since the "
                                     f"sweep started")
            if ltm is None:
                ltm = load_or_build_ltm(scene, spec.resolved_model, spec.frames, ltm_path)
            p = spec.build(ltm=ltm, search=search)
            out["problems"][pt["key"]] = save_cached_problem(p, Path(pt["path"]))
        except (forward.SceneError, ValueError, MemoryError, OSError) as e:
            out["errors"][pt["key"]] = f"{type(e).__name__}: {e}"
    return out


def solve(task: dict, send) -> dict:
    """One timed solve (a run, or the reference), then its metrics outside the timed region.

    Returns the outcome: status, message, iterations, seconds (of ``backends.run``),
    build/solve seconds, and for a finite x objective, max_violation, optimality,
    relative_error, psnr, relative_gap (against ``task["f_ref"]``, NaN without it), x_path;
    always yty (= y^T y) and the trace rows (:func:`.record.trace_rows`).
    """
    problem = load_cached_problem(Path(task["problem_path"]))
    try:
        if task.get("module"):
            _register_custom(task["backend_name"], task["module"])
        backends.backend_module(task["backend_name"])
    except Exception as e:  # an unfinished or broken backend is a recorded status
        send({"event": "started"})
        return {"status": "failed", "message": f"backend import failed: {type(e).__name__}: {e}",
                "seconds": 0.0}
    options = backends.SolverOptions(**task["options"])
    is_reference = task.get("kind") == "reference"
    if is_reference and problem.n > CLARABEL_MAX_N:
        send({"event": "started"})
        send({"event": "solved", "seconds": 0.0})
        out = {"status": "unsupported", "seconds": 0.0, "iterations": 0,
               "message": f"clarabel not tried: n = {problem.n} > {CLARABEL_MAX_N} (cost ~ n^3)",
               "yty": problem.yty, "trace": []}
        out["certificate"] = _certify_reference(problem, task, None, 0.0)
        return out
    f_ref = task.get("f_ref")
    streaming = [0.0]  #: seconds spent streaming samples: not the backend's time
    if not is_reference:
        _stream_trace(problem, f_ref, send, streaming)
    send({"event": "started"})
    t0 = time.perf_counter()
    try:
        res = backends.run(problem, task["backend_name"], options)
    finally:
        set_trace_sink(None)
    seconds = time.perf_counter() - t0 - streaming[0]
    send({"event": "solved", "seconds": seconds})
    out = {"status": res.status, "message": res.message, "iterations": int(res.iterations),
           "seconds": seconds, "build_seconds": float(res.build_seconds),
           "solve_seconds": max(float(res.solve_seconds) - streaming[0], 0.0),
           "formulation": res.formulation}
    if np.all(np.isfinite(res.x)):
        ev = problem.evaluate(res.x, f_ref)
        out.update({k: ev[k] for k in ("objective", "max_violation", "optimality", "relative_error",
                                       "psnr")},
                   relative_gap=ev["relative_gap"] if ev["relative_gap"] is not None else float("nan"))
        if task.get("x_path"):
            out["x_path"] = str(save_arrays(task["x_path"], res.x))
    info = res.info if isinstance(res.info, dict) else {}
    if isinstance(info.get("diagnostics"), dict) or "chains" in info:
        out.update(_judge_sampler(problem, res, task))  # a sampler: its draws checked here
        _save_uncertainty(task, info)
    out["yty"] = problem.yty
    out["trace"] = trace_rows(res.trace, f_ref, out["yty"])
    if is_reference:
        x_clar = res.x if np.all(np.isfinite(res.x)) else None
        out["certificate"] = _certify_reference(problem, task, x_clar, seconds,
                                                res.info.get("tv_dual"))
    return out


def _judge_sampler(problem, res, task: dict) -> dict:
    """A sampler run judged from the draws it returned (``info["chains"]``, and emcee's
    ``ess_chains``), never from its own diagnostics: the recheck of R-hat and ESS, the
    coverage of the truth, and the errors against the reference posterior of
    ``task["posterior_path"]`` (:mod:`.posterior_reference`)."""
    from .posterior_reference import judge_draws, load_reference_arrays

    chk = judge_draws(problem, res.info.get("chains"), res.info.get("ess_chains"),
                      load_reference_arrays(task.get("posterior_path")))
    seconds = float(res.solve_seconds)
    return {"converged": bool(chk["converged"]), "rhat_max": chk["rhat_max"],
            "ess_per_second": chk["ess_bulk_min"] / seconds if seconds > 0 else float("nan"),
            "coverage_90": chk.get("coverage_90"), "calibrated": chk.get("calibrated"),
            "likelihood": str(res.info.get("likelihood", "")),
            "mean_error": chk.get("mean_error"), "width_error": chk.get("width_error"),
            "convergence_check": chk["reason"]}


def posterior(task: dict, send) -> dict:
    """The reference posterior of the task's problem
    (:func:`.posterior_reference.reference_posterior`): arrays saved to ``task["out_path"]``
    (.npz, atomically), the summary returned."""
    from .posterior_reference import reference_posterior, save_reference

    problem = load_cached_problem(Path(task["problem_path"]))
    send({"event": "started"})
    summary, arrays = reference_posterior(problem, time_limit=float(task["time_limit"]),
                                          seed=int(task.get("seed", 0)))
    send({"event": "solved", "seconds": summary.get("seconds", 0.0)})
    if arrays and summary["status"] == "converged":
        summary["path"] = str(save_reference(Path(task["out_path"]), arrays))
    return {"status": "optimal" if summary["status"] == "converged" else "failed",
            "posterior": summary, "seconds": summary.get("seconds", 0.0)}


def _save_uncertainty(task: dict, info: dict) -> None:
    """A sampler's per-unknown std and 90% interval beside its x (``<x_path>.uq.npz``), for
    the report's uncertainty maps."""
    if not task.get("x_path") or "posterior_std" not in info:
        return
    save_arrays(Path(task["x_path"]).with_suffix(".uq.npz"),
                {k: np.asarray(info[k]) for k in ("posterior_std", "lower_90", "upper_90")
                 if k in info})


def _stream_trace(problem, f_ref, send, spent: list) -> None:
    """Install a trace sink that sends each sample as a ``trace`` event (a trace row),
    adding the seconds it takes to ``spent[0]`` (subtracted from the run's time)."""
    yty = problem.yty

    def sink(seconds: float, u) -> None:
        t = time.perf_counter()
        x = problem.from_scaled(u)
        if np.all(np.isfinite(x)):
            sample = (seconds, problem.objective(x), problem.max_violation(x),
                      problem.relative_error(x))
            send({"event": "trace", "row": trace_rows([sample], f_ref, yty)[0]})
        spent[0] += time.perf_counter() - t

    set_trace_sink(sink)


def _certify_reference(problem, task: dict, clarabel_x, clarabel_seconds: float,
                       clarabel_tv_dual=None) -> dict:
    """The certified reference (:func:`.reference.certified_reference`) as JSON fields; its
    x is saved next to the task's x_path as ``<key>.certified.npy``."""
    limit = min(float(task.get("certify_time_limit", task["time_limit"])),
                0.8 * METRICS_TIMEOUT)
    ref = certified_reference(problem, time_limit=limit, clarabel_x=clarabel_x,
                              clarabel_seconds=clarabel_seconds, clarabel_tv_dual=clarabel_tv_dual)
    x = ref.pop("x")
    if x is not None and task.get("x_path"):
        ref["x_path"] = str(save_arrays(Path(task["x_path"]).with_suffix(".certified.npy"), x))
    return ref


def _parent_watchdog(parent: int) -> None:
    """Exit when the parent dies (a SIGKILLed runner leaves no orphan solver running long)."""
    while True:
        time.sleep(0.5)
        if os.getppid() != parent:
            os._exit(70)


def worker_body(task: dict, conn) -> None:
    """Everything a worker does: own session, log, pinned threads, the task, ``done``."""
    try:
        os.setsid()
    except OSError:
        pass  # already a session leader (subprocess isolation)
    log = os.open(task["log_path"], os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(log, 1)
    os.dup2(log, 2)
    os.close(log)
    n_threads = task.get("threads", 1)
    if n_threads:
        for k in THREAD_ENV:
            os.environ[k] = str(n_threads)

    def send(msg):
        conn.send_bytes(json.dumps(msg, default=float).encode())

    threading.Thread(target=_parent_watchdog, args=(os.getppid(),), daemon=True).start()
    threads, blas = pin_threads(int(n_threads) if n_threads else None)
    try:
        out = {"prepare": prepare, "posterior": posterior}.get(task["kind"], solve)(task, send)
    except Exception as e:  # harness trouble inside the worker: reported, never a hang
        out = {"status": "failed", "message": f"worker error: {type(e).__name__}: {e}"}
    out.update(blas_threads=threads, blas=blas, worker_pid=os.getpid())
    send({"event": "done", "result": out})
    conn.close()
    sys.stdout.flush()
    sys.stderr.flush()


def worker_main(fd: int) -> int:
    """Entry of ``python -m polnlos_opt.bench.worker --worker FD``: task JSON on stdin,
    events on FD."""
    from multiprocessing.connection import Connection

    task = json.loads(sys.stdin.read())
    worker_body(task, Connection(fd, readable=False))
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--worker":
        sys.exit(worker_main(int(sys.argv[2])))
    print("usage: python -m polnlos_opt.bench.worker --worker FD (internal; use `polnlos bench`)",
          file=sys.stderr)
    sys.exit(2)
