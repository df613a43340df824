"""``polnlos bench`` and ``polnlos report``: run a benchmark sweep, write its report.

``add_parsers(subparsers)`` registers both commands on the main CLI (``polnlos`` or
``python -m polnlos_opt.cli``). Bad input is one ``error: ...`` line on stderr and exit
status 2.
"""

from __future__ import annotations


import dataclasses
import os
import sys
from pathlib import Path

from .jsonio import print_json

BENCH_EPILOG = """examples:
  polnlos bench                                  # the default benchmark -> results/bench-default/
  polnlos bench quick --list                     # its scenarios (S1, S2, ...) and backends
  polnlos bench quick --backends admm,clarabel --scenarios S1,S3
  polnlos bench default --scenarios 'glossy-close|*' --rerun     # rerun those runs
  polnlos bench scaling --backends admm --repeat 5 --jobs 1      # median and spread of 5 runs
  polnlos bench scaling --stages --sizes 16,32,64,128            # per-stage cost, compressed path
  polnlos bench FILE.toml --out out/ --timing-mode

Output folder: results.csv (crash-safe journal, one row per run), traces.csv, references.csv,
results.parquet (typed; pandas.read_parquet), timings.csv (median and spread over --repeat),
benchmark.json (benchmark, jobs, repeat, sweeps), report.md and report.html. Rerunning the
same command resumes: runs already in results.csv are skipped (unless --rerun)."""


def _names(text: str) -> list[str]:
    """A comma-separated list ("admm,clarabel") as its non-empty items."""
    return [t.strip() for t in text.split(",") if t.strip()]


def cmd_bench(args) -> int:
    from ..bench import BenchmarkError, expand, load_benchmark, run_benchmark
    from ..bench.sweep import prepare_out_dir, select_runs

    if args.stages:
        return cmd_bench_stages(args)

    bench = load_benchmark(args.benchmark, allow_custom_backends=args.allow_custom_backends)
    if args.list:
        return list_benchmark(bench, args.json)
    if args.timing_mode and (args.dask or (args.jobs or 1) > 1):
        raise BenchmarkError("--timing-mode runs one worker at a time: drop --jobs/--dask")
    problems, runs = expand(bench)
    if not select_runs(runs, problems, backends=args.backends, scenarios=args.scenarios):
        raise BenchmarkError("--backends/--scenarios: no run of the benchmark has both "
                             "(polnlos bench NAME --list)")
    out = Path(args.out) if args.out else Path("results") / f"bench-{bench.name}"
    prepare_out_dir(out)
    if args.benchopt_out:
        _writable_dest(args.benchopt_out)
    jobs = args.jobs
    if jobs is None and not args.dask:
        jobs = 1 if (args.timing_mode or args.repeat > 1) else (os.cpu_count() or 1)
    if not args.dask and jobs > 1:
        print(f"note: {jobs} runs at once (--jobs {jobs}): their times are of concurrent runs "
              f"sharing {os.cpu_count()} CPUs; for timings use --jobs 1 or --timing-mode",
              file=sys.stderr)
    summary = run_benchmark(bench, out, jobs=jobs, dask=args.dask, timing_mode=args.timing_mode,
                            quiet=args.quiet, backends=args.backends, scenarios=args.scenarios,
                            force=args.rerun, repeat=args.repeat, report=not args.no_report)
    for key, why in summary.problem_errors.items():
        print(f"error: problem {key} not built: {why}", file=sys.stderr)
    if summary.report_error:
        print(f"error: report not written: {summary.report_error}", file=sys.stderr)
    if args.benchopt_out:
        from ..bench.benchopt_table import write_benchopt

        print(f"benchopt table: {write_benchopt(out, args.benchopt_out)}",
              file=sys.stderr if args.json else sys.stdout)
    if args.json:
        print_json({f.name: getattr(summary, f.name) for f in dataclasses.fields(summary)}
                   | {"html": summary.report and summary.report.with_suffix(".html")})
        return 1 if summary.problem_errors else 0
    print(summary.line())
    if summary.report is not None:
        print(f"report: {summary.report.with_suffix('.html')} (and report.md)")
    return 1 if summary.problem_errors else 0


def _writable_dest(dest: str) -> None:
    """--benchopt-out: a .parquet file or a folder, created and writable before any work."""
    from ..bench import BenchmarkError

    folder = Path(dest).parent if Path(dest).suffix == ".parquet" else Path(dest)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise BenchmarkError(f"--benchopt-out: cannot create {folder} ({e.strerror or e})") from None
    if not os.access(folder, os.W_OK):
        raise BenchmarkError(f"--benchopt-out: {folder} is not writable")


def cmd_bench_stages(args) -> int:
    """``polnlos bench scaling --stages``: per-stage time and peak memory of the compressed
    path at each ``--sizes`` N (:mod:`polnlos_opt.bench.stages`), into the output folder."""
    from ..bench import BenchmarkError
    from ..bench.stages import run_stages

    if args.benchmark != "scaling":
        raise BenchmarkError("--stages: only with the scaling benchmark (polnlos bench scaling "
                             "--stages)")
    out = Path(args.out) if args.out else Path("results") / "bench-scaling"
    out.mkdir(parents=True, exist_ok=True)
    backends = args.backends or ["admm", "clarabel", "ipopt", "nlopt-mma"]
    # the compression's dense products: one BLAS thread with --timing-mode, else two (the
    # stages run one size at a time; on 2 shared cores run them when nothing else is heavy)
    rows = run_stages(args.sizes, out, quiet=args.quiet, backends=backends,
                      blas_threads=1 if args.timing_mode else 2)
    print(f"stages: {out / 'stages.md'} (and stages.csv, stages.png)")
    if (out / "results.csv").exists():
        from ..bench import write_report

        print(f"report: {write_report(out)}")
    return 0 if all(r.get("status") == "ok" for r in rows if r.get("size") in args.sizes) else 1


def list_benchmark(bench, as_json: bool = False) -> int:
    """Print a benchmark's scenarios (S1, ...: the selectors of --scenarios) and backends
    (``as_json``: one JSON line)."""
    from ..bench import expand
    from ..bench.sweep import scenario_names

    problems, runs = expand(bench)
    scenarios = [(f"S{i + 1}", name, sum(r.problem.scenario == name for r in runs))
                 for i, name in enumerate(scenario_names(problems))]
    backends = [(b, sum(r.backend.label == b.label for r in runs)) for b in bench.backends]
    if as_json:
        print_json({"benchmark": bench.name, "runs": len(runs), "problems": len(problems),
                    "scenarios": [{"id": s, "name": name, "runs": n} for s, name, n in scenarios],
                    "backends": [{"label": b.label, "name": b.name,
                                  "formulation": b.formulation, "runs": n}
                                 for b, n in backends]})
        return 0
    print(f"benchmark {bench.name}: {len(runs)} runs, {len(problems)} problems")
    print("scenarios (--scenarios S1,S3 or a pattern such as 'tiny|*'):")
    for s, name, n in scenarios:
        print(f"  {s:<4s} {name}  ({n} runs)")
    print("backends (--backends a,b):")
    for b, n in backends:
        extra = f" (registry name {b.name})" if b.name != b.label.partition(":")[0] else ""
        form = f" [formulation {b.formulation}]" if b.formulation else ""
        print(f"  {b.label}{extra}{form}  ({n} runs)")
    return 0


def cmd_report(args) -> int:
    from ..bench import write_report

    for path in args.add_benchopt or []:
        from ..bench.benchopt_table import add_benchopt

        n = add_benchopt(path, args.dir)
        print(f"{n} benchopt run(s) from {path} added to {args.dir}",
              file=sys.stderr if args.json else sys.stdout)
    path = write_report(args.dir)
    if args.json:
        print_json({"report": path, "html": path.with_suffix(".html"),
                    "figures": path.parent / "figures"})
    else:
        print(f"report: {path}")
    return 0


def add_parsers(subparsers) -> None:
    """Register ``bench`` and ``report`` on an argparse subparsers object."""
    from ..bench.spec import builtin_benchmarks
    from .common import COUNT, AliasAction, command, grid_sizes

    s = command(subparsers, "bench",
                "run a benchmark sweep (resumable) and write its report",
                "Run every (problem, backend) of a benchmark in its own worker process with a "
                "hard time limit, check every answer against a certified reference, write the "
                "report; rerunning resumes.",
                BENCH_EPILOG,
                cmd_bench,
                json_help="one line of JSON on stdout: the sweep's summary (runs written, "
                          "skipped, not successful, problems not built, seconds, report files); "
                          "with --list the scenarios and backends")
    s.add_argument("benchmark", nargs="?", default="default", metavar="NAME|FILE.toml",
                   help=f"built-in benchmark ({', '.join(builtin_benchmarks())}) or a TOML file "
                        f"(default: default)")
    s.add_argument("--out", default=None, metavar="DIR",
                   help="output folder (default: results/bench-NAME/)")
    s.add_argument("--list", action="store_true",
                   help="print the benchmark's scenarios (S1, S2, ...) and backends, run nothing")
    s.add_argument("--backends", type=_names, default=None, metavar="A,B",
                   help="run only these backends (labels or registry names, comma-separated; "
                        "default: all of the benchmark)")
    s.add_argument("--scenarios", type=_names, default=None, metavar="S1,S3",
                   help="run only these scenarios: S<k> as numbered by --list and the report, a "
                        "scenario name, or a shell pattern such as 'thesis-32|*' (default: all)")
    s.add_argument("--rerun", action="store_true",
                   help="rerun the selected runs even when results.csv has them (new rows; the "
                        "report keeps the last)")
    s.add_argument("--force", dest="rerun", action=AliasAction, nargs=0, const=True,
                   canonical="--rerun", help="alias of --rerun")
    s.add_argument("--repeat", type=COUNT, default=1, metavar="N",
                   help="run every selected run N times; timings.csv and results.parquet give "
                        "the median and spread (implies --jobs 1 unless given)")
    s.add_argument("--jobs", type=COUNT, default=None, metavar="N",
                   help="worker processes at once (default: 1 with --timing-mode or --repeat > 1, "
                        "else the number of CPUs, with a note that timings are concurrent)")
    s.add_argument("--dask", default=None, metavar="ADDRESS",
                   help="run the tasks on a dask.distributed scheduler (shared file system)")
    s.add_argument("--timing-mode", action="store_true",
                   help="one worker at a time with one BLAS thread, for clean timings")
    s.add_argument("--quiet", action="store_true",
                   help="no progress output (otherwise a bar on a terminal, one line per "
                        "finished run in a log)")
    s.add_argument("--no-report", action="store_true", help="skip writing the report at the end")
    s.add_argument("--stages", action="store_true",
                   help="scaling only: per-stage time and peak memory (build, data, compression, "
                        "each backend) of the compressed path for glossy-close at --sizes "
                        "monitors, fitted exponents and a log-log chart (stages.md, .csv, .png)")
    s.add_argument("--sizes", type=grid_sizes(), default=[16, 32, 64, 96, 128], metavar="N,N",
                   help="monitor sizes N (N x N pixels) of --stages (default 16,32,64,96,128)")
    s.add_argument("--allow-custom-backends", action="store_true",
                   help="allow backend tables with 'module' (runs that code in the workers)")
    s.add_argument("--benchopt-out", default=None, metavar="DIR|FILE.parquet",
                   help="also write the runs as benchopt's result table (benchopt merge / "
                        "plot; polnlos_opt/bench/benchopt_table.py)")

    s = command(subparsers, "report",
                "write report.md, report.html and charts of a benchmark output folder",
                "Write report.md, report.html and figures/ of a benchmark output folder (bench "
                "writes them itself at the end of a sweep).",
                "example:\n  polnlos report results/bench-default/",
                cmd_report, json_help="one line of JSON on stdout: the files written")
    s.add_argument("dir", metavar="DIR", help="benchmark output folder (holding results.csv)")
    s.add_argument("--add-benchopt", action="append", metavar="RUN.parquet",
                   help="first add the curves of a benchopt result table to the folder's runs "
                        "(backend benchopt:<solver>; repeatable)")
