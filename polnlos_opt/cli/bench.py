"""``polnlos bench`` and ``polnlos report``: run a benchmark sweep, write its report.

``add_parsers(subparsers)`` registers both commands on the main CLI (``polnlos`` or
``python -m polnlos_opt.cli``). Bad input is one ``error: ...`` line on stderr and exit
status 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..bench import BenchmarkError, builtin_benchmarks, load_benchmark, run_benchmark, write_report


def cmd_bench(args) -> int:
    bench = load_benchmark(args.benchmark, allow_custom_backends=args.allow_custom_backends)
    out = Path(args.out) if args.out else Path("results") / f"bench-{bench.name}"
    if args.jobs is not None and args.jobs < 1:
        raise BenchmarkError(f"--jobs: must be >= 1, got {args.jobs}")
    if args.timing_mode and (args.dask or (args.jobs or 1) > 1):
        raise BenchmarkError("--timing-mode runs one worker at a time: drop --jobs/--dask")
    summary = run_benchmark(bench, out, jobs=args.jobs, dask=args.dask,
                            timing_mode=args.timing_mode, quiet=args.quiet)
    for key, why in summary.problem_errors.items():
        print(f"error: problem {key} not built: {why}", file=sys.stderr)
    print(summary.line())
    if not args.no_report:
        print(f"report: {write_report(out)}")
    return 1 if summary.problem_errors else 0


def cmd_report(args) -> int:
    print(f"report: {write_report(args.dir)}")
    return 0


def add_parsers(subparsers) -> None:
    """Register ``bench`` and ``report`` on an argparse subparsers object."""
    s = subparsers.add_parser("bench", help="run a benchmark sweep (resumable) and write its report",
                              description="Run every (problem, backend) of a benchmark in its own "
                                          "worker process with a hard time limit; rerunning resumes.")
    s.add_argument("benchmark", nargs="?", default="default",
                   help=f"built-in benchmark ({', '.join(builtin_benchmarks())}) or a TOML file "
                        f"(default: default)")
    s.add_argument("--out", default=None, help="output folder (default results/bench-<NAME>/)")
    s.add_argument("--jobs", type=int, default=None,
                   help="worker processes at once (default: number of CPUs)")
    s.add_argument("--dask", default=None, metavar="ADDRESS",
                   help="run the tasks on a dask.distributed scheduler (shared file system)")
    s.add_argument("--timing-mode", action="store_true",
                   help="one worker at a time with one BLAS thread, for clean timings")
    s.add_argument("--quiet", action="store_true", help="no progress bar (for logs)")
    s.add_argument("--no-report", action="store_true", help="skip writing the report at the end")
    s.add_argument("--allow-custom-backends", action="store_true",
                   help="allow backend tables with 'module' (runs that code in the workers)")
    s.set_defaults(func=cmd_bench)

    s = subparsers.add_parser("report", help="write report.md, report.html and charts of a "
                                             "benchmark output folder")
    s.add_argument("dir", help="benchmark output folder (holding results.csv)")
    s.set_defaults(func=cmd_report)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="polnlos", description=__doc__.splitlines()[0])
    add_parsers(p.add_subparsers(dest="command", required=True))
    return p

