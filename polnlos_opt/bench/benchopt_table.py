"""Our run record and benchopt's result table, each into the other, so one report holds both.

benchopt (1.10) writes one row per point of a curve: ``objective_name``, ``solver_name`` and
``dataset_name`` (parametrised names, ``name[p=v,...]``, parameters sorted, values as Python
writes them), ``idx_rep``, ``sampling_strategy``, ``stop_val``, ``time`` (the solver's own
seconds), ``objective_value`` and one ``objective_<key>`` per key of the objective's
``evaluate_result``, ``p_solver_*`` / ``p_dataset_*`` parameters and provenance columns
(``platform*``, ``system-*``, ``version-*``, ``run_date``). The benchmark shipped in
``benchmarks/benchopt`` returns them from ``objective.py``'s ``evaluate_result``.

* :func:`to_benchopt`: a ``polnlos bench`` output folder's runs and traces as benchopt rows:
  each trace sample a point (``Iteration``; its PSNR from its image error and the answer's
  pair, one truth), then the run's answer at its ``seconds``; a run without a trace is one
  point (``Run_once``). Its solver is ``polnlos-bench:<backend>[tol=..]``
  (:data:`HARNESS_PREFIX`: beside benchopt's own ``<backend>[tol=..]`` in one plot, never
  merged with it); its dataset the benchmark's name for the same grid point
  (``<scene>[black_level=..,lam=..,model=..,noise=..,seed=..]``, ``weight`` instead of ``lam``
  for TV). The run record's own fields ride along as ``polnlos_<field>`` columns.
* :func:`from_benchopt`: benchopt's curves as runs of our record (backend
  ``benchopt:<solver_name>``, :data:`BENCHOPT_PREFIX`) with their points as trace rows. A
  benchopt row records no solver status: the curve's last point is taken as the solver's answer
  (status ``optimal``, said so in ``message``) and judged by the independent checks its
  ``objective_*`` columns carry (relative gap, max violation, the reference's certified gap),
  so it succeeds only where the check passes. Rows written by :func:`to_benchopt` come back as
  the runs they were.

Command line (``python -m polnlos_opt.bench.benchopt_table``)::

    to-benchopt   RESULTS_DIR OUT.parquet   # a polnlos bench folder -> benchopt's table
    from-benchopt RUN.parquet RESULTS_DIR   # benchopt's curves added to a folder's tables
                  [--tier mid]              # (then: polnlos report RESULTS_DIR)

A folder is created when missing; runs already in it (by run id) are not added twice.

``polnlos bench ... --benchopt-out DIR`` and ``polnlos report DIR --add-benchopt RUN.parquet``
do the same from the CLI.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
from pathlib import Path

from ..problem.verdict import TIERS, success_flags
from .record import RESULT_COLUMNS, RunRecord, as_float, kinds, run_verdicts

#: benchopt's objective name of the benchmark in benchmarks/benchopt
OBJECTIVE_NAME = "polnlos"
#: solver names of harness runs in benchopt's table start with this
HARNESS_PREFIX = "polnlos-bench:"
#: backend labels of benchopt curves in our run record start with this
BENCHOPT_PREFIX = "benchopt:"
#: a sampler's check (NaN, and claimed_status "", on an optimiser's point)
SAMPLER_KEYS = ("converged", "mean_error", "width_error", "reference_mc_error")
#: tier name -> level (higher is tighter); "none" passes no tier
TIER_LEVEL = {"none": 0, "low": 1, "mid": 2, "high": 3}
#: RunRecord fields carried as polnlos_<field> columns (:func:`to_benchopt`)
CARRIED_PREFIX = "polnlos_"


def tightest_tier(verdicts: dict) -> str:
    """The tightest tier whose verdict (tier -> "success" / "failed" / "unverifiable", as
    :func:`polnlos_opt.problem.verdict.tier_verdicts` or
    :func:`polnlos_opt.bench.posterior_reference.sampler_verdicts` give them) is a success,
    else "none"."""
    passed = [t for t, v in verdicts.items() if v == "success" and t in TIER_LEVEL]
    return max(passed, key=TIER_LEVEL.get) if passed else "none"


def tier_reached(gap, violation, certified_gap) -> str:
    """The tightest tier a point passes by the independent checks alone: the harness's rule
    (:func:`polnlos_opt.bench.record.run_verdicts`) on the point taken as a claimed optimum,
    so gap and violation decide; "unverifiable" when no tier succeeds but the checks pass
    at a tier the reference cannot certify; else "none"."""
    gap, violation = as_float(gap), as_float(violation)
    verdicts = run_verdicts("optimal", gap, violation, as_float(certified_gap))
    tier = tightest_tier(verdicts)
    if tier == "none" and any(success_flags("optimal", gap, violation)[t]
                              and v == "unverifiable" for t, v in verdicts.items()):
        return "unverifiable"
    return tier


def tier_level(tier: str) -> float:
    """:data:`TIER_LEVEL` of a tier name, NaN for "unverifiable"."""
    return float(TIER_LEVEL.get(tier, math.nan))


def parametrised_name(name: str, params: dict) -> str:
    """``name[k=v,...]`` with the parameters sorted, as benchopt names a parametrised class
    (each value as str of the Python value: 0.0, 1e-05, linear)."""
    if not params:
        return name
    return f"{name}[" + ",".join(f"{k}={_plain(params[k])}" for k in sorted(params)) + "]"


def split_name(name: str) -> str:
    """The class name of a parametrised name (``admm[tol=1e-07]`` -> ``admm``)."""
    return str(name).split("[", 1)[0]


def dataset_params(run) -> dict:
    """The benchmark's dataset parameters of a run row: model, black_level, noise, seed, and
    lam (Tikhonov) or weight (TV: the rule's name, or the number)."""
    params = {"model": str(run["model"]), "black_level": float(run["black_level"]),
              "noise": float(run["noise"]), "seed": int(run["seed"])}
    if str(run.get("regulariser") or "").startswith("tv"):
        rule = str(run.get("weight_rule") or "")
        params["weight"] = rule if rule and rule != "number" else float(run["weight"])
    else:
        params["lam"] = float(run["lam"])
    return params


def to_benchopt(res, traces):
    """benchopt's table (a DataFrame) of a harness folder's runs ``res``
    (:func:`polnlos_opt.bench.tables.runs_frame`, or the report's
    :func:`~polnlos_opt.bench.report.load_results`) and its ``traces``; see the module
    docstring."""
    import pandas as pd

    from ..backends import SAMPLER_BACKENDS

    by_run = {k: g.sort_values("k") for k, g in traces.groupby(["run_id", "attempt"])} \
        if len(traces) else {}
    rows = []
    for _, run in res.iterrows():
        options = run["options"]
        options = json.loads(options) if isinstance(options, str) and options else options
        options = options if isinstance(options, dict) else {}
        tol = as_float(options.get("tol"))
        solver = parametrised_name(HARNESS_PREFIX + str(run["backend"]), {"tol": tol})
        params = dataset_params(run)
        dataset = parametrised_name(str(run["scene"]), params)
        cert = as_float(run.get("reference_certified_gap"))
        base = {"objective_name": OBJECTIVE_NAME, "obj_description": "",
                "solver_name": solver, "solver_description": str(run.get("formulation") or ""),
                "dataset_name": dataset, "idx_rep": _repeat(run), "p_solver_tol": tol,
                **{f"p_dataset_{k}": v for k, v in params.items()},
                "objective_reference_certified_gap": cert,
                "objective_reference_value": as_float(run.get("f_ref")),
                "objective_problem_key": str(run["problem_key"]),
                "objective_scenario": str(run["scenario"]),
                "platform-architecture": str(run.get("machine") or ""),
                "system-processor": str(run.get("cpu") or ""),
                "system-cpus": run.get("cpu_count"), "version-numpy": str(run.get("numpy") or ""),
                "version-scipy": str(run.get("scipy") or ""),
                "benchmark-git-tag": str(run.get("git_commit") or ""),
                "run_date": str(run.get("started_at") or ""),
                **{CARRIED_PREFIX + f: _cell(run.get(f)) for f in RESULT_COLUMNS}}
        sampler = str(run["backend_name"]) in SAMPLER_BACKENDS
        base.update({"objective_claimed_status": str(run["status"]) if sampler else "",
                     **{f"objective_{k}": as_float(run.get(k)) if sampler else math.nan
                        for k in SAMPLER_KEYS}})
        trace = by_run.get((run["run_id"], run["attempt"]))
        strategy = "Iteration" if trace is not None and len(trace) else "Run_once"
        points = []
        # PSNR = C - 20 log10(relative error) for one truth: C from the answer's pair
        err_end, psnr_end = as_float(run["relative_error"]), as_float(run["psnr"])
        c = psnr_end + 20 * math.log10(err_end) if err_end > 0 and math.isfinite(psnr_end) \
            else math.nan
        if trace is not None:
            for _, t in trace.iterrows():
                err = as_float(t["relative_error"])
                points.append((int(t["k"]), t["seconds"], t["objective"], t["relative_gap"],
                               t["max_violation"], err,
                               c - 20 * math.log10(err) if err > 0 else math.nan))
        points.append((len(points), run["seconds"], run["objective"], run["relative_gap"],
                       run["max_violation"], run["relative_error"], run["psnr"]))
        for k, seconds, f, gap, viol, err, psnr in points:
            last = k == len(points) - 1
            tier = tightest_tier({t: run.get(f"verdict_{t}") for t in TIERS}) \
                if sampler and last else tier_reached(gap, viol, cert)
            rows.append({**base, "sampling_strategy": strategy, "stop_val": float(k),
                         "time": as_float(seconds), "objective_value": as_float(f),
                         "objective_backend_seconds": as_float(seconds) if last else math.nan,
                         "objective_relative_gap": as_float(gap),
                         "objective_max_violation": as_float(viol),
                         "objective_relative_error": as_float(err), "objective_psnr": as_float(psnr),
                         "objective_tier": tier, "objective_tier_level": tier_level(tier)})
    return pd.DataFrame(rows)


def _repeat(run) -> int:
    from .tables import split_run_id

    return split_run_id(str(run["run_id"]))[1]


def _cell(v):
    """A run-record value as one parquet cell (dicts as JSON text, missing as None)."""
    import pandas as pd

    if isinstance(v, dict):
        return json.dumps(v, sort_keys=True)
    if v is None or (not isinstance(v, str) and pd.isna(v)):
        return None
    return _plain(v)


def from_benchopt(df, tier: str = "mid") -> tuple[list[dict], list[dict]]:
    """(run rows, trace rows) of our record (RunRecord / TraceRecord fields) for every curve
    of benchopt's table ``df``, judged at ``tier``; see the module docstring."""
    if tier not in TIERS:
        raise ValueError(f"tier: {tier!r} is not one of {list(TIERS)}")
    missing = {"solver_name", "dataset_name", "time", "objective_value"} - set(df.columns)
    if missing:
        raise ValueError(f"not a benchopt result table: no column(s) {sorted(missing)}")
    runs, traces = [], []
    keys = ["objective_name", "solver_name", "dataset_name", "idx_rep"]
    keys = [k for k in keys if k in df.columns]
    for _, curve in df.groupby(keys, sort=False, dropna=False):
        # benchopt's own order: the order the points were taken in (a tolerance curve's
        # times are of separate solves, not one clock)
        carried = CARRIED_PREFIX + "run_id"
        if carried in curve and isinstance(curve[carried].iloc[-1], str):
            run = _carried_run(curve.iloc[-1])
            points = curve.iloc[:-1]
        else:
            run = _benchopt_run(curve, tier)
            points = curve
        for k, (_, p) in enumerate(points.iterrows()):
            traces.append({"run_id": run["run_id"], "attempt": run["attempt"],
                           "backend": run["backend"], "problem_key": run["problem_key"],
                           "k": k, "seconds": as_float(p["time"]),
                           "objective": as_float(p["objective_value"]),
                           "max_violation": as_float(p.get("objective_max_violation")),
                           "relative_gap": as_float(p.get("objective_relative_gap")),
                           "relative_error": as_float(p.get("objective_relative_error"))})
        run["trace_points"] = len(points)
        runs.append(run)
    return runs, traces


def _carried_run(row) -> dict:
    """The run record a :func:`to_benchopt` row carries (its polnlos_<field> columns)."""
    import pandas as pd

    out = {}
    for name, kind in kinds(RunRecord).items():
        v = row.get(CARRIED_PREFIX + name)
        if kind is dict:
            v = json.loads(v) if isinstance(v, str) and v else {}
        elif v is not None and not isinstance(v, str) and pd.isna(v):
            v = None
        out[name] = _plain(v)  # numpy scalars as Python values (the CSV cells' repr)
    return out


def _benchopt_run(curve, tier: str) -> dict:
    """A run record of one benchopt curve (its last point the answer)."""
    from .posterior_reference import sampler_verdicts

    last = curve.iloc[-1]
    solver, dataset = str(last["solver_name"]), str(last["dataset_name"])
    ident = json.dumps([str(last.get("objective_name")), solver, dataset,
                        str(last.get("idx_rep")), str(last.get("run_date"))])
    run_id = "benchopt-" + hashlib.sha256(ident.encode()).hexdigest()[:16]
    gap, viol = as_float(last.get("objective_relative_gap")), as_float(last.get("objective_max_violation"))
    cert = as_float(last.get("objective_reference_certified_gap"))
    claimed = last.get("objective_claimed_status")
    sampler = isinstance(claimed, str) and claimed != ""
    sample = {k: as_float(last.get(f"objective_{k}")) for k in SAMPLER_KEYS}
    status = claimed if sampler else "optimal"
    if sampler:  # the harness's sampler rule on the point's own check
        mc = sample["reference_mc_error"]
        verdicts = sampler_verdicts(status, sample["converged"] == 1.0, sample["mean_error"],
                                    sample["width_error"],
                                    "converged" if math.isfinite(mc) else "", mc)
    else:
        verdicts = run_verdicts(status, gap, viol, cert)
    flags = {t: v == "success" for t, v in verdicts.items()}
    params = {c[len("p_dataset_"):]: _plain(last[c]) for c in curve.columns
              if c.startswith("p_dataset_")}
    regulariser = "tv" if "weight" in params else "tikhonov"
    weight = params.get("weight", params.get("lam"))
    run = {name: ("" if kind is str else None) for name, kind in kinds(RunRecord).items()}
    run.update({
        "run_id": run_id, "attempt": run_id, "benchmark": "benchopt",
        "scenario": str(last.get("objective_scenario") or dataset),
        "problem_key": str(last.get("objective_problem_key") or ""),
        "scene": split_name(dataset), "model": str(params.get("model", "")),
        "image": "", "black_level": as_float(params.get("black_level")),
        "noise": as_float(params.get("noise")),
        "lam": as_float(params.get("lam")), "constraints": "", "seed": params.get("seed"),
        "backend": BENCHOPT_PREFIX + solver, "backend_name": split_name(solver),
        "options": {c[len("p_solver_"):]: _plain(last[c]) for c in curve.columns
                    if c.startswith("p_solver_")},
        "tier": tier, "tier_tol": TIERS[tier], "time_limit": as_float(last["time"]),
        "status": status,
        "message": ("benchopt sampler run: its claim and its draws' check as the objective "
                    "recorded them" if sampler else
                    "benchopt curve: its last point taken as the solver's answer (benchopt "
                    "records no solver status); judged by the independent checks"),
        "killed": False, "reused_reference": False,
        "iterations": int(as_float(last.get("stop_val"))) if math.isfinite(
            as_float(last.get("stop_val"))) and str(last.get("sampling_strategy")) == "Iteration"
        else None,
        "seconds": as_float(last["time"]), "objective": as_float(last["objective_value"]),
        "f_ref": as_float(last.get("objective_reference_value")),
        "reference_status": "optimal" if math.isfinite(cert) and cert <= TIERS["low"] else "",
        "relative_gap": gap, "max_violation": viol,
        "relative_error": as_float(last.get("objective_relative_error")),
        "psnr": as_float(last.get("objective_psnr")),
        "success": flags[tier], "success_low": flags["low"], "success_mid": flags["mid"],
        "success_high": flags["high"],
        "x_path": "", "threads": 0, "started_at": str(last.get("run_date") or "")[:19],
        "machine": str(last.get("platform-architecture") or ""),
        "cpu": str(last.get("system-processor") or ""),
        "cpu_count": _int(last.get("system-cpus")),
        "numpy": str(last.get("version-numpy") or ""),
        "scipy": str(last.get("version-scipy") or ""),
        "reference_certified_gap": cert, "verdict": verdicts[tier],
        "verdict_low": verdicts["low"], "verdict_mid": verdicts["mid"],
        "verdict_high": verdicts["high"], "regulariser": regulariser,
        "weight_rule": params["weight"] if isinstance(params.get("weight"), str) else "number",
        "weight": as_float(weight) if not isinstance(weight, str) else None})
    if sampler:
        mc = sample["reference_mc_error"]
        run.update(converged=sample["converged"] == 1.0, mean_error=sample["mean_error"],
                   width_error=sample["width_error"], reference_mc_error=mc,
                   reference_posterior="converged" if math.isfinite(mc) else "none")
    return run


def _plain(v):
    return v.item() if hasattr(v, "item") else v


def _int(v):
    v = as_float(v)
    return int(v) if math.isfinite(v) else None


def read_benchopt(path):
    """benchopt's result table from a .parquet (or .csv) file; ValueError naming the file."""
    import pandas as pd

    path = Path(path)
    try:
        return pd.read_csv(path) if path.suffix == ".csv" else pd.read_parquet(path)
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: not a readable benchopt result table ({e})") from None


def write_benchopt(out_dir, dest) -> Path:
    """Write benchopt's table of a harness folder ``out_dir`` to ``dest`` (a .parquet file,
    or a folder that gets ``polnlos-bench-<folder>.parquet``), atomically; returns the path."""
    import os

    from .report import load_results
    from .tables import Table, runs_frame

    _, traces, _ = load_results(out_dir)  # (ReportError: not a benchmark folder)
    res = runs_frame(Table(Path(out_dir) / "results.csv", RESULT_COLUMNS).read())
    dest = Path(dest)
    if dest.suffix != ".parquet":
        dest = dest / f"polnlos-bench-{Path(out_dir).resolve().name}.parquet"
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.with_name(dest.name + f".{os.getpid()}.tmp")
    to_benchopt(res, traces).to_parquet(tmp, index=False)
    os.replace(tmp, dest)
    return dest


def add_benchopt(path, out_dir, tier: str | None = None) -> int:
    """Append the curves of benchopt's table ``path`` to the tables of the harness folder
    ``out_dir`` (created if missing; rows already there by run id are skipped) and rewrite
    its results.parquet; returns the number of runs added. ``tier``: the tier they are
    judged at (None: the folder's runs' last tier, else mid)."""
    from .tables import open_tables, write_parquet

    table = read_benchopt(path)
    tables = open_tables(Path(out_dir))
    for t in tables.values():
        t.repair()
    rows = tables["results"].read()
    if tier is None:
        tier = rows[-1]["tier"] if rows and rows[-1].get("tier") in TIERS else "mid"
    runs, traces = from_benchopt(table, tier)
    have = {r["run_id"] for r in rows}
    new = [r for r in runs if r["run_id"] not in have]
    ids = {r["run_id"] for r in new}
    tables["traces"].append([t for t in traces if t["run_id"] in ids])
    tables["results"].append(new)
    write_parquet(Path(out_dir))
    return len(new)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m polnlos_opt.bench.benchopt_table",
                                description="Convert between a polnlos bench output folder "
                                            "and benchopt's result table.")
    sub = p.add_subparsers(dest="command", required=True)
    a = sub.add_parser("to-benchopt", help="a polnlos bench folder -> benchopt's table")
    a.add_argument("results_dir")
    a.add_argument("out", help="OUT.parquet, or a folder")
    b = sub.add_parser("from-benchopt", help="benchopt's curves -> a polnlos bench folder")
    b.add_argument("parquet")
    b.add_argument("results_dir")
    b.add_argument("--tier", default=None, choices=sorted(TIERS, key=TIERS.get),
                   help="tier the curves are judged at (default: the folder's, else mid)")
    args = p.parse_args(argv)
    try:
        if args.command == "to-benchopt":
            print(write_benchopt(args.results_dir, args.out))
        else:
            n = add_benchopt(args.parquet, args.results_dir, args.tier)
            print(f"{n} benchopt run(s) added to {args.results_dir} "
                  f"(report: polnlos report {args.results_dir})")
    except (ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
