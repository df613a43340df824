"""Crash-safe output: append-only CSV tables and atomic file writes.

Tables in the output folder (CSV, one record per line, appended with one write + fsync by
the parent only, so a kill at any moment loses nothing written; a torn last line is cut on
the next start): ``results.csv`` (one row per run, with versions, machine, threads, git
commit, seed, scene hash), ``traces.csv`` (rows tagged with the run's ``attempt``; the
report keeps only attempts that have a results row), ``references.csv``. Their columns are
the fields of the records in :mod:`.record`.
"""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path

from .record import REFERENCE_COLUMNS, RESULT_COLUMNS, TRACE_COLUMNS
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
    """The three tables of an output folder: ``results``, ``traces``, ``references``."""
    out = Path(out)
    return {"results": Table(out / "results.csv", RESULT_COLUMNS),
            "traces": Table(out / "traces.csv", TRACE_COLUMNS),
            "references": Table(out / "references.csv", REFERENCE_COLUMNS)}


def atomic_write(path: Path, text: str) -> None:
    """Write ``path`` through a temporary file and a rename (never a half-written file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
