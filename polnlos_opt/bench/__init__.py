"""Benchmark harness: scenario sweeps of every backend, isolated, timed, checked, resumable.

One module per room: :mod:`.spec` (the TOML description and its validation), :mod:`.grid`
(problems and runs), :mod:`.record` (the run record: columns, types, traces), :mod:`.tables`
(crash-safe CSV tables), :mod:`.cache` (LTM and problem cache), :mod:`.metadata` (machine,
versions, git commit), :mod:`.worker` (what a worker process does), :mod:`.isolation`
(worker processes with hard deadlines), :mod:`.executors` (local threads, dask),
:mod:`.sweep` (the sweep and its recording) and :mod:`.report` (statistics, charts,
report.md / report.html).
"""

from .executors import DaskExecutor, LocalExecutor
from .grid import GridProblem, RunSpec, expand
from .isolation import execute_task, hard_limit
from .record import (REFERENCE_COLUMNS, RESULT_COLUMNS, TRACE_COLUMNS, ReferenceRecord, RunRecord,
                     TraceRecord)
from .report import ReportError, load_results, write_report
from .spec import (BENCH_DIR, BackendSpec, Benchmark, BenchmarkError, SceneSpec,
                   benchmark_from_dict, builtin_benchmarks, load_benchmark)
from .sweep import SweepSummary, run_benchmark
from .tables import Table

__all__ = ["BENCH_DIR", "BackendSpec", "Benchmark", "BenchmarkError", "DaskExecutor",
           "LocalExecutor", "GridProblem", "REFERENCE_COLUMNS", "RESULT_COLUMNS", "ReferenceRecord",
           "ReportError", "RunRecord", "RunSpec", "SceneSpec", "SweepSummary", "TRACE_COLUMNS",
           "Table", "TraceRecord", "benchmark_from_dict", "builtin_benchmarks", "execute_task",
           "expand", "hard_limit", "load_benchmark", "load_results", "run_benchmark",
           "write_report"]
