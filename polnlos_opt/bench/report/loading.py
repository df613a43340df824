"""Reading a benchmark output folder back: the three tables as typed DataFrames.

The column types come from the records of :mod:`polnlos_opt.bench.record` (:func:`frame`).
"""

from __future__ import annotations

from pathlib import Path

from ..record import (REFERENCE_COLUMNS, RESULT_COLUMNS, TRACE_COLUMNS, ReferenceRecord, RunRecord,
                      TraceRecord, frame)
from ..tables import Table


class ReportError(ValueError):
    """The folder holds no benchmark results; the message says what is missing."""


def load_results(out: str | Path):
    """(results, traces, references) DataFrames; traces only of attempts with a results row,
    the last row of a run id (and of a reference's problem) kept."""
    out = Path(out)
    if not (out / "results.csv").exists():
        raise ReportError(f"{out}: no results.csv (not a benchmark output folder?)")
    res = frame(Table(out / "results.csv", RESULT_COLUMNS).read(), RunRecord)
    res = res.drop_duplicates("run_id", keep="last").reset_index(drop=True)
    tr = frame(Table(out / "traces.csv", TRACE_COLUMNS).read(), TraceRecord)
    keep = set(zip(res["run_id"], res["attempt"]))
    tr = tr[[(a, b) in keep for a, b in zip(tr["run_id"], tr["attempt"])]].reset_index(drop=True)
    refs = frame(Table(out / "references.csv", REFERENCE_COLUMNS).read(), ReferenceRecord)
    refs = refs.drop_duplicates("problem_key", keep="last")
    return res, tr, refs
