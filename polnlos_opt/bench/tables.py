"""Crash-safe output: append-only CSV tables and atomic file writes.

Tables in the output folder (CSV, one record per line, appended with one write + fsync by
the parent only, so a kill at any moment loses nothing written; a torn last line is cut on
the next start): ``results.csv`` (one row per run, with versions, machine, threads, git
commit, seed, scene hash), ``traces.csv`` (rows tagged with the run's ``attempt``; the
report keeps only attempts that have a results row), ``references.csv``. Their columns are
the fields of the records in :mod:`.record`.

For other tools (written at the end of every sweep, atomically): ``results.parquet``, the
typed table of the runs (the last row of each run id; the columns of
:class:`.record.RunRecord` with Parquet types and each column's description in the schema,
plus :data:`DERIVED_COLUMNS`), loading in one line: ``pd.read_parquet("results.parquet")``;
and ``timings.csv``, the median and spread of ``seconds`` over the repetitions of each run
(``--repeat N``, :func:`timing_summary`).
"""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path

from ..outputs import atomic_write
from .cache import read_json_or_none
from .record import (POSTERIOR_COLUMNS, REFERENCE_COLUMNS, RESULT_COLUMNS, TRACE_COLUMNS, RunRecord,
                     column_docs, kinds)
from .spec import BenchmarkError


class Table:
    """An append-only CSV table: one record per line, each append one write + fsync."""

    def __init__(self, path: Path, columns: list[str]):
        self.path = Path(path)
        self.columns = columns

    def repair(self) -> None:
        """Create with a header, or cut a torn last line (a write cut short by a kill)."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if not self.path.exists() or self.path.stat().st_size == 0:
            self._write(self._format([self.columns]))
            return
        data = self.path.read_bytes()
        header = data.split(b"\n", 1)[0].decode()
        if next(csv.reader([header])) != self.columns:
            raise BenchmarkError(f"{self.path}: written with other columns (another version of the "
                                 f"harness); use a new output folder")
        if not data.endswith(b"\n"):
            with open(self.path, "r+b") as f:
                f.truncate(data.rfind(b"\n") + 1)

    def _format(self, rows) -> bytes:
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerows(rows)
        return buf.getvalue().encode()

    def _write(self, data: bytes) -> None:
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
            os.fsync(fd)
        finally:
            os.close(fd)

    def append(self, records: list[dict]) -> None:
        """Append records (column -> value; missing columns are empty) in one write."""
        if records:
            self._write(self._format([[cell(r.get(c)) for c in self.columns] for r in records]))

    def read(self) -> list[dict]:
        """Every complete record as column -> text (a torn last line is skipped)."""
        if not self.path.exists():
            return []
        text = self.path.read_text()
        if not text.endswith("\n"):
            text = text[: text.rfind("\n") + 1]
        rows = list(csv.DictReader(io.StringIO(text)))
        return [r for r in rows if None not in r and len(r) == len(self.columns)]


def cell(v) -> str:
    """The CSV text of a value: None empty, bools true/false, floats exactly (repr), dicts
    and lists as JSON, newlines as " | " (one record per line)."""
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (dict, list)):
        return json.dumps(v, sort_keys=True, default=str)
    return " | ".join(str(v).splitlines())


def open_tables(out: Path) -> dict:
    """The tables of an output folder: ``results``, ``traces``, ``references``,
    ``posteriors`` (the samplers' reference posteriors)."""
    out = Path(out)
    return {"results": Table(out / "results.csv", RESULT_COLUMNS),
            "traces": Table(out / "traces.csv", TRACE_COLUMNS),
            "references": Table(out / "references.csv", REFERENCE_COLUMNS),
            "posteriors": Table(out / "posteriors.csv", POSTERIOR_COLUMNS)}


#: columns results.parquet adds to RunRecord's (derived from run_id): (name, type, meaning)
DERIVED_COLUMNS = [
    ("run_group", "string", "run_id of repetition 0 (run_id without '-r<k>'): group by it to "
                            "aggregate the repetitions of --repeat N"),
    ("repeat", "Int64", "repetition of the run, 0 to N-1 under --repeat N (0 without it)"),
    ("jobs", "Int64", "runs executing at once in the sweep that wrote the row (from "
                      "benchmark.json's sweeps; empty for rows older than that record)"),
]
#: the suffix of repetition k >= 1 of a run id
REPEAT_SUFFIX = "-r"


def repeat_run_id(run_id: str, k: int) -> str:
    """The run id of repetition ``k`` (0: the run id itself) of ``run_id``."""
    return run_id if k == 0 else f"{run_id}{REPEAT_SUFFIX}{k}"


def split_run_id(run_id: str) -> tuple[str, int]:
    """(run_group, repeat) of a run id (:func:`repeat_run_id` inverted)."""
    base, sep, k = run_id.rpartition(REPEAT_SUFFIX)
    if sep and k.isdigit():
        return base, int(k)
    return run_id, 0


def runs_frame(rows: list[dict], sweeps: list | None = None):
    """The results rows (text cells, :meth:`Table.read`) as a typed DataFrame: the last row of
    each run id, RunRecord's columns with pandas nullable types (string, float64, Int64,
    boolean; dict columns as JSON text), then :data:`DERIVED_COLUMNS`; ``sweeps`` is
    benchmark.json's list of sweeps ({started_at, jobs, ...}), the source of ``jobs``."""
    import bisect

    import pandas as pd

    df = pd.DataFrame(rows, columns=RESULT_COLUMNS).drop_duplicates("run_id", keep="last")
    out = {}
    for c, kind in kinds(RunRecord).items():
        v = df[c]
        if kind is float:
            out[c] = pd.to_numeric(v, errors="coerce").astype("float64")
        elif kind is int:
            out[c] = pd.to_numeric(v, errors="coerce").round().astype("Int64")
        elif kind is bool:
            out[c] = v.map({"true": True, "false": False}).astype("boolean")
        else:
            out[c] = v.astype("string")
    frame = pd.DataFrame(out).reset_index(drop=True)
    groups = [split_run_id(r) for r in frame["run_id"]]
    frame["run_group"] = pd.array([g for g, _ in groups], dtype="string")
    frame["repeat"] = pd.array([k for _, k in groups], dtype="Int64")
    marks = sorted((str(w.get("started_at", "")), w.get("jobs")) for w in sweeps or []
                   if isinstance(w, dict) and isinstance(w.get("jobs"), int))
    starts = [m for m, _ in marks]

    def jobs_of(t):
        i = bisect.bisect_right(starts, str(t)) - 1
        return marks[i][1] if i >= 0 else None

    frame["jobs"] = pd.array([jobs_of(t) for t in frame["started_at"]], dtype="Int64")
    return frame


def sweeps_of(out: Path) -> list:
    """benchmark.json's list of sweeps of an output folder ([] without a readable one)."""
    meta = read_json_or_none(Path(out) / "benchmark.json")
    sweeps = meta.get("sweeps") if isinstance(meta, dict) else None
    return sweeps if isinstance(sweeps, list) else []


def write_parquet(out: Path, runs=None) -> Path:
    """Write ``results.parquet`` of an output folder (temp file + rename): ``runs``
    (:func:`runs_frame`), by default read from its ``results.csv``; each column's description
    is in the Parquet schema's field metadata."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    out = Path(out)
    df = runs if runs is not None else runs_frame(
        Table(out / "results.csv", RESULT_COLUMNS).read(), sweeps_of(out))
    table = pa.Table.from_pandas(df, preserve_index=False)
    docs = {name: doc for name, _, doc in column_docs(RunRecord) + DERIVED_COLUMNS}
    schema = pa.schema([f.with_metadata({"description": docs[f.name]}) for f in table.schema],
                       metadata=table.schema.metadata)
    path = out / "results.parquet"
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    pq.write_table(pa.Table.from_arrays(table.columns, schema=schema), tmp)
    os.replace(tmp, path)
    return path


#: the columns of timings.csv
TIMING_COLUMNS = ["run_group", "scenario", "backend", "tier", "repeats", "seconds_median",
                  "seconds_min", "seconds_max", "seconds_iqr", "status"]


def timing_summary(runs):
    """Per run (``run_group`` of :func:`runs_frame`): scenario, backend, tier, the number of
    repetitions, the median, min, max and interquartile range of ``seconds`` (s) and the
    statuses seen (comma-separated)."""
    import pandas as pd

    rows = []
    for group, g in runs.groupby("run_group", sort=False):
        t = g["seconds"].dropna().astype(float)
        q = t.quantile([0.25, 0.5, 0.75]) if len(t) else None
        first = g.iloc[0]
        rows.append([group, first["scenario"], first["backend"], first["tier"], len(g),
                     *((q[0.5], t.min(), t.max(), q[0.75] - q[0.25]) if q is not None
                       else (float("nan"),) * 4),
                     ",".join(sorted(set(g["status"].astype(str))))])
    return pd.DataFrame(rows, columns=TIMING_COLUMNS)


def write_timings(out: Path, runs) -> Path:
    """Write ``timings.csv`` (:func:`timing_summary` of ``runs``) atomically."""
    path = Path(out) / "timings.csv"
    atomic_write(path, timing_summary(runs).to_csv(index=False, float_format="%.6g"))
    return path
