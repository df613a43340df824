"""The sweep's tasks and records (:mod:`.sweep`): a prepare task per LTM, the reference
solve's options and its reuse by a default Clarabel run, the records of references and runs
(results.csv and traces.csv rows with their verdicts)."""

from __future__ import annotations

import math
import os
import time
import uuid
from pathlib import Path

from ..problem.verdict import TIERS, relative_gap_value
from .grid import GridProblem, RunSpec
from .posterior_reference import is_sampler, sampler_verdicts
from .record import (OUTCOME_FIELDS, PosteriorRecord, ReferenceRecord, RunRecord, TraceRecord,
                     as_float, regap_trace, run_verdicts)
from .spec import Benchmark

PREPARE_TIME_LIMIT = 3600.0  #: s for building one LTM and its problems


def problem_size(gp: GridProblem) -> float:
    """m x n of a grid problem's LTM (0 when its scene does not resolve: it fails later)."""
    from ..problem.memory import problem_shape

    try:
        m, n = problem_shape(gp.spec.resolved_scene, gp.spec.resolved_model)
    except (ValueError, OSError):  # a bad scene is reported by its prepare task, not here
        return 0.0
    return float(m) * float(n)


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


def prepare_task(group: list[GridProblem], out: Path, threads: int = 1,
                 rule_time_limit: float = 30.0) -> dict:
    """The prepare task of problems sharing one ``ltm_key``: LTM and problem files in ``out``
    (weight rules: each search solve capped at ``rule_time_limit`` s)."""
    sc, ltm_key = group[0].scene, group[0].ltm_key
    task_id = ltm_key + (f"-{group[0].regulariser}" if group[0].regulariser else "")
    return {"kind": "prepare", "id": task_id, "rule_time_limit": rule_time_limit,
            "scene_label": sc.label,
            "ltm_path": str(out / "cache" / "ltm" / f"{ltm_key}.npz"),
            "problems": [{**ps.task_fields(),
                          "path": str(out / "cache" / "problems" / f"{ps.key}.npz")}
                         for ps in group],
            "hard_limit": PREPARE_TIME_LIMIT, "time_limit": PREPARE_TIME_LIMIT,
            "log_path": str(out / "logs" / f"prepare-{task_id}.log"), "threads": threads}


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
            and math.isfinite(as_float(ref.get("seconds"))) and ref["seconds"] <= o["time_limit"])


def reused_outcome(ref: dict, f_ref) -> dict:
    """The reference's outcome as a run's outcome (gaps against the reference itself)."""
    res = dict(ref)
    yty = as_float(ref.get("yty"))
    res["relative_gap"] = relative_gap_value(as_float(ref.get("objective")), f_ref, yty)
    res["trace"] = regap_trace(ref.get("trace", []), f_ref, yty)
    res["reused_reference"] = True
    res["message"] = f"{ref.get('message', '')} (the reference solve, reused)"
    return res


def record_run(tbl: dict, r: RunSpec, res: dict, ref: ReferenceRecord, info: dict,
               bench: Benchmark, meta: dict, threads: int,
               posterior: PosteriorRecord | None = None) -> bool:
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
    post = posterior if is_sampler(r) else None
    if is_sampler(r):  # converged (rechecked) AND within the tier against the posterior
        verdicts = sampler_verdicts(status, res.get("converged"), res.get("mean_error"),
                                    res.get("width_error"), post.status if post else "",
                                    post.mc_error if post else None)
    else:
        verdicts = run_verdicts(status, as_float(res.get("relative_gap")),
                                as_float(res.get("max_violation")), cert_gap)
    flags = {t: v == "success" for t, v in verdicts.items()}
    trace = res.get("trace", [])
    tbl["traces"].append([TraceRecord(run_id=r.run_id, attempt=attempt, backend=r.backend.label,
                                      problem_key=ps.key, **t).row() for t in trace])
    outcome = {c: res.get(c) for c in OUTCOME_FIELDS}
    outcome.update(status=status, message=res.get("message", ""))
    rec = RunRecord(
        run_id=r.run_id, attempt=attempt, benchmark=bench.name, scenario=ps.scenario,
        problem_key=ps.key, scene=ps.scene.label, scene_hash=ps.scene_hash, model=ps.model,
        image=ps.image, black_level=ps.black_level, noise=ps.noise,
        lam=ps.lam if math.isfinite(ps.lam) else info.get("weight"),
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
        lower_bound=ref.bound if f_ref is not None else None,
        formulation=r.backend.formulation,
        reference_posterior=(post.status if post else "none") if is_sampler(r) else "",
        reference_mc_error=post.mc_error if post else None)
    tbl["results"].append([rec.row()])
    return flags[r.tier]
