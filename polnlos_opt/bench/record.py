"""The run record: one declaration of every column a benchmark writes, and its types.

:class:`RunRecord` (``results.csv``, one row per run), :class:`TraceRecord` (``traces.csv``,
one row per trace sample), :class:`ReferenceRecord` (``references.csv``, one row per
Clarabel reference) and :class:`PosteriorRecord` (``posteriors.csv``, one row per reference
posterior of a sampler scenario) are dataclasses; everything else is derived from their
fields:

* the CSV columns: the field names in declaration order (:func:`columns`; the order is the
  one earlier harness versions wrote, so their output folders still resume);
* the types of a cell: ``str``, ``float``, ``int``, ``bool`` (written ``true``/``false``) or
  ``dict`` (written as JSON); ``X | None`` is an empty cell when None (:func:`kinds`);
* reading a row back (:meth:`Record.from_row`: text to typed values, empty to None), the JSON
  form (:meth:`Record.to_json`: NaN and infinities as None) and the report's typed DataFrame
  (:func:`frame`).

Success (qpbenchmark) is :func:`polnlos_opt.problem.verdict.success_flags`: the backend's
status is ``optimal`` AND relative_gap <= tol AND max_violation <= tol at the tier's tol;
``success_low/mid/high`` give all three tiers. ``verdict*`` (:func:`run_verdicts`) adds
``unverifiable`` (a tier tighter than the reference's certified gap: never a success) and
``n/a`` (an unsupported run). A sampler's success and verdicts are the sampler rule instead
(:func:`.posterior_reference.sampler_verdicts`: converged on the harness's recheck of its
draws AND its errors against the reference posterior within the tier). Columns added after
the legacy ones come last.

Traces: a backend's ``Result.trace`` is a list of samples ``(seconds, objective,
max_violation, relative_error)`` (:data:`polnlos_opt.solvers.base.TRACE_FIELDS`, what
``Tracer.finish`` returns); a custom backend may give 3-tuples ``(seconds, objective,
max_violation)``.
:func:`trace_rows` is the one place that reads either form: relative_error is NaN for a
3-tuple, and relative_gap is computed from the objective with
:func:`~polnlos_opt.problem.verdict.relative_gap_value`.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from dataclasses import dataclass, field

from ..problem.verdict import relative_gap_value
from ..solvers.base import TRACE_FIELDS


class Record:
    """Shared behaviour of the record dataclasses (fields define columns and types)."""

    def row(self) -> dict:
        """Field name -> value (the Table writes the cells)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    @classmethod
    def from_row(cls, row: dict):
        """The record of a CSV row of text cells (missing or empty cells: None)."""
        return cls(**{c: parse_cell(row.get(c, ""), k) for c, k in kinds(cls).items()})


def col(doc: str, default=dataclasses.MISSING):
    """A record field with its documentation (``metadata["doc"]``: meaning and unit), the one
    place a column is described (:func:`column_docs`, the Parquet schema, the README)."""
    return field(default=default, metadata={"doc": doc})


@dataclass
class RunRecord(Record):
    """One row of ``results.csv``: a run's problem, backend, outcome, checks and machine."""

    run_id: str = col("id of the run: hash of problem, backend label and options, tier, time "
                      "limit and seed; repetition k >= 1 of --repeat N is '<hash>-r<k>'")
    attempt: str = col("random id of this attempt (a --rerun is a new attempt); trace "
                       "rows carry it")
    benchmark: str = col("benchmark name")
    scenario: str = col("scene label|model|bl=black level|noise=|lam=|constraints|image: "
                        "everything but the seed")
    problem_key: str = col("content hash of the problem (cache/problems/<key>.npz)")
    scene: str = col("scene label in the benchmark")
    scene_hash: str = col("Scene.content_hash() of the resolved scene")
    model: str = col("inversion model: full, linear, intensity or known-angle")
    image: str = col("test image on the hidden monitor")
    black_level: float = col("monitor black level, fraction of I_max")
    noise: float = col("extra Gaussian noise std, fraction of the peak s0 of y")
    lam: float = col("relative Tikhonov weight (stored weight: lam * ||A||_2^2)")
    constraints: str = col("constraint set: exact (Stokes cone) or thesis (clipped)")
    seed: int = col("noise seed")
    n: int = col("unknowns")
    m: int = col("measurements")
    n_components: int = col("Stokes components per pixel")
    image_rows: int = col("monitor rows, pixels")
    image_cols: int = col("monitor columns, pixels")
    backend: str = col("backend label (unique in the benchmark)")
    backend_name: str = col("registry name of the backend (polnlos_opt/backends.py)")
    options: dict = col("SolverOptions fields of the run (JSON text in Parquet)")
    tier: str = col("accuracy tier of the run: low 1e-3, mid 1e-6, high 1e-9")
    tier_tol: float = col("tolerance of the tier")
    time_limit: float = col("the backend's time limit, s")
    status: str = col("optimal, max_iter, time_limit, failed, crashed or unsupported")
    message: str = col("the backend's or the harness's message")
    killed: bool = col("killed by the harness (hard time limit or no progress)")
    exit_code: int | None = col("exit code of the worker process")
    reused_reference: bool = col("a default Clarabel run that is the reference solve itself")
    iterations: int | None = col("iterations the backend reports")
    seconds: float | None = col("wall time of backends.run, s")
    build_seconds: float | None = col("time to build the backend's model, s")
    solve_seconds: float | None = col("time in the backend's solve, s")
    objective: float | None = col("objective of the answer, problem units")
    f_ref: float | None = col("the certified reference objective (only an optimal reference "
                              "counts)")
    reference_status: str | None = col("status of the reference: optimal = certified within "
                                       "the low tier")
    relative_gap: float | None = col("(f - f_ref) / max(|f_ref|, GAP_FLOOR y^T y) "
                                          "(problem.verdict.relative_gap_value)")
    max_violation: float | None = col("largest constraint violation, relative to I_max")
    optimality: float | None = col("projected-gradient step in scaled units, 0 exactly at an "
                                         "optimum (problem.core)")
    relative_error: float | None = col("||s0 - s0*|| / ||s0*|| against the true image")
    psnr: float | None = col("PSNR of s0 against the true image, dB")
    success: bool = col("successful at the run's tier: status optimal, gap and violation "
                        "within the tier, tier verifiable (samplers: converged on the harness's "
                        "recheck of its draws AND mean and width errors against the reference "
                        "posterior within the sampler tier, bench.posterior_reference)")
    success_low: bool = col("success checked at the low tier (1e-3)")
    success_mid: bool = col("success checked at the mid tier (1e-6)")
    success_high: bool = col("success checked at the high tier (1e-9)")
    trace_points: int = col("rows of the run in traces.csv")
    x_path: str = col("the answer x (.npy) relative to the output folder, '' if not saved")
    blas_threads: int | None = col("BLAS threads the worker ran with")
    blas: str | None = col("BLAS library of the worker")
    threads: int = col("BLAS threads asked for per worker")
    worker_pid: int | None = col("process id of the worker")
    started_at: str = col("local time the run was recorded, YYYY-MM-DDTHH:MM:SS")
    host: str = col("machine name")
    machine: str = col("CPU architecture")
    cpu: str = col("CPU model")
    cpu_count: int | None = col("logical CPUs of the machine")
    python: str = col("Python version")
    numpy: str = col("numpy version")
    scipy: str = col("scipy version")
    casadi: str = col("casadi version ('' if not installed)")
    nlopt: str = col("nlopt version")
    clarabel: str = col("clarabel version")
    emcee: str = col("emcee version")
    git_commit: str = col("git HEAD of the code, '' outside a checkout")
    reference_certified_gap: float | None = col(
        "the reference's certified gap on the full objective (problem.certificate)", None)
    verdict: str = col("at the run's tier: success, failed, unverifiable (tier tighter than "
                       "the reference's certified gap) or n/a (unsupported: excluded from rates "
                       "and means)", "")
    verdict_low: str = col("verdict at the low tier", "")
    verdict_mid: str = col("verdict at the mid tier", "")
    verdict_high: str = col("verdict at the high tier", "")
    lower_bound: float | None = col("the reference's dual bound d <= f*, problem units", None)
    ess_per_second: float | None = col("samplers: bulk ESS of the worst unknown per second, 1/s",
                                       None)
    coverage_90: float | None = col("samplers: fraction of x_true inside the 90% highest-density "
                                    "intervals", None)
    rhat_max: float | None = col("samplers: largest R-hat", None)
    converged: bool | None = col("samplers: R-hat and bulk/tail ESS pass on the draws it "
                                 "returned, rechecked by the harness (never its own claim)", None)
    formulation: str = col("named formulation the backend ran (polnlos_opt.backends."
                           "FORMULATIONS; its default is the first)", "")
    regulariser: str = col("regulariser: tikhonov, tikhonov-all, tv or tv-s012 "
                           "(problem.regularisation)", "")
    weight_rule: str = col("how the weight was set: 'number', or the rule that chose it "
                           "(quasi-optimality, l-curve, discrepancy; oracle uses the truth)", "")
    weight: float | None = col("relative weight of the regulariser (lam for Tikhonov, tv_weight "
                               "for TV)", None)
    weight_rule_seconds: float | None = col("time of the weight rule (all its search solves), "
                                            "s, once per problem, outside the timed solves; 0 "
                                            "for a number", None)
    calibrated: bool | None = col("samplers: coverage of the truth within the binomial band of "
                                  "nominal at 50/90/95%", None)
    likelihood: str = col("samplers: the likelihood sampled ('per-entry camera noise, "
                          "whitened', or 'scalar ...' and why; polnlos_opt.uq.posterior)", "")
    mean_error: float | None = col("samplers: RMS over the unknowns of (posterior mean - the "
                                   "reference posterior's) / the reference's posterior std", None)
    width_error: float | None = col("samplers: RMS over the unknowns of the relative error of "
                                    "the 90% HPD interval widths against the reference's", None)
    reference_posterior: str = col("samplers: the reference posterior's status (converged, not "
                                   "converged, none; posteriors.csv says why)", "")
    reference_mc_error: float | None = col("samplers: the reference posterior's Monte Carlo error "
                                           "(the larger of its mean and width errors, same "
                                           "units)", None)
    convergence_check: str = col("samplers: the harness's recheck of the returned draws (R-hat, "
                                 "bulk and tail ESS), in words; converged is its verdict", "")


@dataclass
class PosteriorRecord(Record):
    """One row of ``posteriors.csv``: the reference posterior of a sampler scenario
    (:func:`.posterior_reference.reference_posterior`) and its own diagnostics."""

    problem_key: str
    scenario: str
    status: str  #: converged, not converged, none (no exact sampler for it) or failed
    reason: str
    sampler: str
    n: int | None
    chains: int | None
    draws: int | None  #: per chain
    rhat_max: float | None
    ess_bulk_min: float | None
    ess_tail_min: float | None
    mc_error_mean: float | None  #: RMS over unknowns of sd / sqrt(bulk ESS), posterior stds
    mc_error_width: float | None  #: RMS relative Monte Carlo error of the 90% interval widths
    mc_error: float | None  #: the larger of the two
    seconds: float | None
    likelihood: str
    finished_at: str


@dataclass
class TraceRecord(Record):
    """One row of ``traces.csv``: a sample of a run's path (see :func:`trace_rows`)."""

    run_id: str
    attempt: str
    backend: str
    problem_key: str
    k: int
    seconds: float  #: since the start of the backend's solve
    objective: float
    max_violation: float
    relative_gap: float
    relative_error: float


@dataclass
class ReferenceRecord(Record):
    """One row of ``references.csv``: the certified reference of a problem (objective and
    status of the best-certified point; Clarabel's own answer in clarabel_*)."""

    problem_key: str
    scenario: str
    status: str
    objective: float | None
    seconds: float | None
    max_violation: float | None
    optimality: float | None
    iterations: int | None
    message: str
    x_path: str | None
    finished_at: str
    certified_gap: float | None = None  #: (f(x_ref) - d) / f(x_ref), d <= f* a dual bound
    bound: float | None = None  #: d, problem units
    source: str = ""  #: which backends produced x_ref (e.g. clarabel+admm+polish)
    clarabel_status: str = ""
    clarabel_objective: float | None = None
    certify_seconds: float | None = None


#: the fields of a worker's outcome (its result dict) copied into a RunRecord as they are
OUTCOME_FIELDS = ("status", "message", "exit_code", "iterations", "seconds", "build_seconds",
                  "solve_seconds", "objective", "relative_gap", "max_violation", "optimality",
                  "relative_error", "psnr", "blas_threads", "blas", "worker_pid",
                  "ess_per_second", "coverage_90", "rhat_max", "converged", "calibrated",
                  "likelihood", "mean_error", "width_error", "convergence_check")


def run_verdicts(status: str, gap, violation, certified_gap) -> dict:
    """Tier -> "success" / "failed" / "unverifiable" / "n/a" (status ``unsupported``)."""
    from ..problem.verdict import tier_verdicts

    if status == "unsupported":
        return {t: "n/a" for t in ("low", "mid", "high")}
    return tier_verdicts(status, gap, violation, certified_gap)


def kinds(cls) -> dict:
    """Column -> cell type (str, float, int, bool or dict) of a record class."""
    out = {}
    for name, tp in typing.get_type_hints(cls).items():
        if isinstance(tp, types.UnionType) or typing.get_origin(tp) is typing.Union:
            tp = next(a for a in typing.get_args(tp) if a is not type(None))
        out[name] = tp
    return out


def column_docs(cls) -> list[tuple[str, str, str]]:
    """(column, type, meaning and unit) of every field of a record class, in column order;
    the type is the Parquet one (string, float64, Int64, boolean; dict as JSON string)."""
    names = {str: "string", float: "float64", int: "Int64", bool: "boolean", dict: "string (JSON)"}
    k = kinds(cls)
    return [(f.name, names[k[f.name]], f.metadata.get("doc", "")) for f in dataclasses.fields(cls)]


def columns(cls) -> list[str]:
    """The CSV columns of a record class, in declaration order."""
    return [f.name for f in dataclasses.fields(cls)]


RESULT_COLUMNS = columns(RunRecord)
TRACE_COLUMNS = columns(TraceRecord)
REFERENCE_COLUMNS = columns(ReferenceRecord)
POSTERIOR_COLUMNS = columns(PosteriorRecord)


def as_float(v) -> float:
    """``float(v)``, NaN for None or a value that is not a number."""
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def parse_cell(text: str, kind):
    """A cell's text as ``kind`` (the inverse of :func:`.tables.cell`); "" is None, except
    for ``str`` cells; unparsable numbers are NaN."""
    if kind is str:
        return text
    if text == "" or text is None:
        return None
    if kind is bool:
        return text.lower() == "true"
    if kind is dict:
        return json.loads(text)
    try:
        return kind(text) if kind is float else int(float(text))
    except (TypeError, ValueError, OverflowError):
        return float("nan")


def frame(rows: list[dict], cls):
    """The rows (text cells, as :meth:`.tables.Table.read` gives) as a typed pandas DataFrame:
    numeric columns as floats (empty: NaN), bool columns as bool, dict columns parsed."""
    import pandas as pd

    cols = columns(cls)
    df = pd.DataFrame(rows, columns=cols)
    for c, kind in kinds(cls).items():
        if kind in (float, int):
            df[c] = pd.to_numeric(df[c], errors="coerce")
        elif kind is bool:
            df[c] = df[c].astype(str).str.lower() == "true"
        elif kind is dict:
            df[c] = [json.loads(v) if isinstance(v, str) and v else {} for v in df[c]]
    return df


def trace_rows(samples, f_ref, yty: float) -> list[dict]:
    """A backend's trace as TraceRecord fields (without run ids): samples are
    ``(seconds, objective, max_violation[, relative_error])``; see the module docstring."""
    rows = []
    for k, s in enumerate(samples or []):
        if len(s) not in (len(TRACE_FIELDS) - 1, len(TRACE_FIELDS)):
            raise ValueError(f"trace sample {k}: expected {TRACE_FIELDS} (relative_error "
                             f"optional), got {len(s)} values")
        objective = float(s[1])
        error = float(s[3]) if len(s) == len(TRACE_FIELDS) else float("nan")
        rows.append({"k": k, "seconds": float(s[0]), "objective": objective,
                     "max_violation": float(s[2]),
                     "relative_gap": relative_gap_value(objective, f_ref, yty),
                     "relative_error": error})
    return rows


def regap_trace(rows: list[dict], f_ref, yty: float) -> list[dict]:
    """Trace rows with relative_gap recomputed against ``f_ref`` (a reused reference)."""
    return [{**t, "relative_gap": relative_gap_value(t["objective"], f_ref, yty)} for t in rows]
