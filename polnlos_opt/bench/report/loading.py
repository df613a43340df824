"""Reading a benchmark output folder back: the three tables as typed DataFrames.

The column types come from the records of :mod:`polnlos_opt.bench.record` (:func:`frame`).
:func:`group_repeats` folds the repetitions of ``bench --repeat N`` into one row per run;
:func:`load_metadata` reads ``benchmark.json``.
"""

from __future__ import annotations

import json
from pathlib import Path

from ..record import PosteriorRecord, ReferenceRecord, RunRecord, TraceRecord, frame
from ..tables import open_tables, split_run_id, timing_summary


class ReportError(ValueError):
    """The folder holds no benchmark results, or a file of it is unreadable; the message
    names the folder or file and says what is wrong."""


def load_results(out: str | Path):
    """(results, traces, references) DataFrames; traces only of attempts with a results row,
    the last row of a run id (and of a reference's problem) kept."""
    out = Path(out)
    if not (out / "results.csv").exists():
        raise ReportError(f"{out}: no results.csv (not a benchmark output folder?)")
    tables = open_tables(out)
    res = frame(tables["results"].read(), RunRecord)
    res = res.drop_duplicates("run_id", keep="last").reset_index(drop=True)
    tr = frame(tables["traces"].read(), TraceRecord)
    keep = set(zip(res["run_id"], res["attempt"]))
    tr = tr[[(a, b) in keep for a, b in zip(tr["run_id"], tr["attempt"])]].reset_index(drop=True)
    refs = frame(tables["references"].read(), ReferenceRecord)
    refs = refs.drop_duplicates("problem_key", keep="last")
    return res, tr, refs


def load_posteriors(out: str | Path):
    """The reference posteriors (``posteriors.csv``, the last row per problem) as a typed
    DataFrame; empty for a folder without sampler runs (or from before the table)."""
    rows = open_tables(out)["posteriors"].read()  # [] without the file
    return frame(rows, PosteriorRecord).drop_duplicates("problem_key", keep="last")


#: what to do about a corrupt benchmark.json (the report reads results.csv without it)
FIX_HINT = ("restore it, or move it away to write the report without it (the order of "
            "scenarios and backends and the job count are then unknown)")


def load_metadata(out: str | Path) -> dict:
    """``benchmark.json`` of the folder as a dict ({} when the folder has none, as folders
    from before it did); ReportError naming the file when it is not UTF-8 JSON holding an
    object."""
    path = Path(out) / "benchmark.json"
    if not path.exists():
        return {}
    try:
        meta = json.loads(path.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as e:
        raise ReportError(f"{path}: not UTF-8 text (byte {e.start}); the file is corrupt: "
                          f"{FIX_HINT}") from None
    except json.JSONDecodeError as e:
        raise ReportError(f"{path}: not valid JSON ({e.msg} at line {e.lineno} column "
                          f"{e.colno}); the file is corrupt: {FIX_HINT}") from None
    except OSError as e:
        raise ReportError(f"{path}: cannot be read ({e.strerror or e})") from None
    if not isinstance(meta, dict):
        raise ReportError(f"{path}: expected a JSON object, got {type(meta).__name__}: "
                          f"{FIX_HINT}")
    return meta


def group_repeats(res, tr):
    """(runs, traces, timings): one row per run of ``res`` whatever ``--repeat`` was.

    The repetitions of a run (run ids ``<id>-r<k>``, grouped by ``run_group``) are folded
    into the row of its first repetition (its answer, status and checks: runs are
    deterministic, and repetitions whose statuses differ are listed in ``repeat_statuses``),
    whose ``seconds`` becomes the median over the repetitions, with ``run_group`` (the run id of
    repetition 0, tables.split_run_id), ``repeats`` (1 without --repeat), ``seconds_min`` /
    ``seconds_max`` / ``seconds_iqr`` (fastest, slowest, interquartile range, s) and
    ``repeat_statuses`` (comma-separated); traces are kept of the kept rows only. ``timings`` is
    :func:`polnlos_opt.bench.tables.timing_summary` (median, min, max, IQR per run)."""
    groups = [split_run_id(str(r)) for r in res["run_id"]]
    res = res.assign(run_group=[g for g, _ in groups], _repeat=[k for _, k in groups])
    timings = timing_summary(res)
    first = (res.sort_values("_repeat", kind="stable").drop_duplicates("run_group")
             .sort_index())
    t = timings.set_index("run_group")
    g = first["run_group"]
    runs = first.assign(
        seconds=g.map(t["seconds_median"]).to_numpy(float),
        repeats=g.map(t["repeats"]).to_numpy(int),
        seconds_min=g.map(t["seconds_min"]).to_numpy(float),
        seconds_max=g.map(t["seconds_max"]).to_numpy(float),
        seconds_iqr=g.map(t["seconds_iqr"]).to_numpy(float),
        repeat_statuses=g.map(t["status"]).to_numpy(object),
    ).drop(columns="_repeat").reset_index(drop=True)
    keep = set(zip(runs["run_id"], runs["attempt"]))
    tr = tr[[(a, b) in keep for a, b in zip(tr["run_id"], tr["attempt"])]].reset_index(drop=True)
    return runs, tr, timings
