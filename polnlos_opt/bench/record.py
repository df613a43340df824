"""The run record: one declaration of every column a benchmark writes, and its types.

:class:`RunRecord` (``results.csv``, one row per run), :class:`TraceRecord` (``traces.csv``,
one row per trace sample) and :class:`ReferenceRecord` (``references.csv``, one row per
Clarabel reference) are dataclasses; everything else is derived from their fields:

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
``n/a`` (an unsupported run). Columns added after the legacy ones come last.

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
import math
import types
import typing
from dataclasses import dataclass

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

    def to_json(self) -> dict:
        """JSON-safe mapping (NaN and infinities as None)."""
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in self.row().items()}


@dataclass
class RunRecord(Record):
    """One row of ``results.csv``: a run's problem, backend, outcome, checks and machine."""

    run_id: str
    attempt: str  #: random id of this attempt; trace rows carry it
    benchmark: str
    scenario: str
    problem_key: str
    scene: str  #: scene label
    scene_hash: str  #: Scene.content_hash()
    model: str
    image: str
    black_level: float
    noise: float
    lam: float  #: relative Tikhonov weight
    constraints: str
    seed: int
    n: int  #: unknowns
    m: int  #: measurements
    n_components: int
    image_rows: int
    image_cols: int
    backend: str  #: label
    backend_name: str  #: registry name
    options: dict  #: SolverOptions fields
    tier: str
    tier_tol: float
    time_limit: float  #: s
    status: str
    message: str
    killed: bool  #: by the harness (hard time limit or no progress)
    exit_code: int | None
    reused_reference: bool
    iterations: int | None
    seconds: float | None  #: wall time of backends.run, s
    build_seconds: float | None
    solve_seconds: float | None
    objective: float | None
    f_ref: float | None  #: the reference objective (only an optimal reference counts)
    reference_status: str | None
    relative_gap: float | None
    max_violation: float | None  #: relative to I_max
    optimality: float | None
    relative_error: float | None  #: ||s0 - s0*|| / ||s0*||
    psnr: float | None  #: dB
    success: bool  #: at the run's tier
    success_low: bool
    success_mid: bool
    success_high: bool
    trace_points: int
    x_path: str  #: relative to the output folder, "" if not saved
    blas_threads: int | None
    blas: str | None
    threads: int
    worker_pid: int | None
    started_at: str
    host: str
    machine: str
    cpu: str
    cpu_count: int | None
    python: str
    numpy: str
    scipy: str
    casadi: str
    nlopt: str
    clarabel: str
    emcee: str
    git_commit: str
    #: the reference's certified gap on the full objective (:mod:`..problem.certificate`)
    reference_certified_gap: float | None = None
    #: at the run's tier: success, failed, unverifiable (tier tighter than the reference's
    #: certified gap) or n/a (unsupported: excluded from rates and means)
    verdict: str = ""
    verdict_low: str = ""
    verdict_mid: str = ""
    verdict_high: str = ""
    lower_bound: float | None = None  #: the reference's dual bound d <= f*, problem units
    #: samplers only (what they estimate, :mod:`polnlos_opt.uq.diagnostics`): bulk ESS per
    #: second of the worst unknown, the 90% highest-density intervals' coverage of x_true,
    #: the largest R-hat and whether every convergence check passed
    ess_per_second: float | None = None
    coverage_90: float | None = None
    rhat_max: float | None = None
    converged: bool | None = None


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
                  "ess_per_second", "coverage_90", "rhat_max", "converged")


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


def columns(cls) -> list[str]:
    """The CSV columns of a record class, in declaration order."""
    return [f.name for f in dataclasses.fields(cls)]


RESULT_COLUMNS = columns(RunRecord)
TRACE_COLUMNS = columns(TraceRecord)
REFERENCE_COLUMNS = columns(ReferenceRecord)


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
