"""The report of a benchmark output folder: ``report.md``, ``report.html`` and ``figures/``."""

from __future__ import annotations

import json
from pathlib import Path

from ...problem.verdict import TIERS
from .charts import (PROFILE_NOTE, chart_accuracy, chart_convergence, chart_failure_maps,
                     chart_profile, chart_reconstructions, chart_scaling, colours_of)
from .loading import ReportError, load_results
from .render import fmt, render_html, render_md, table_rows
from .statistics import SHIFT, backend_table, nanmedian, summary_table


def write_report(out: str | Path) -> Path:
    """Write ``report.md``, ``report.html`` and ``figures/`` for the folder; returns report.md."""
    out = Path(out)
    res, tr, refs = load_results(out)
    if res.empty:
        raise ReportError(f"{out}: results.csv has no runs yet")
    figdir = out / "figures"
    meta_path = out / "benchmark.json"
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    backends = _ordered(meta.get("backends", []), res["backend"])
    colours = colours_of(backends)
    scenarios = _ordered(meta.get("scenarios", []), res["scenario"])
    res = res.assign(_s=[scenarios.index(v) for v in res["scenario"]],
                     _b=[backends.index(v) for v in res["backend"]])
    res = res.sort_values(["_s", "_b", "seed"], kind="stable").reset_index(drop=True)
    blocks = []  # (kind, ...): h level text, p text, list items, table rows, img file caption

    first = res.iloc[0]
    blocks.append(("h", 1, f"Benchmark report: {meta.get('name', first['benchmark'])}"))
    if meta.get("description"):
        blocks.append(("p", meta["description"]))
    n_status = res["status"].value_counts()
    blocks.append(("p", f"{len(res)} runs over {len(scenarios)} scenarios and {len(backends)} "
                        f"backends; statuses: " + ", ".join(f"{k} {v}" for k, v in n_status.items())
                   + ". Success = the backend says optimal AND relative gap to the Clarabel "
                     "reference and max violation (relative to I_max) within the tier's "
                     f"tolerance ({', '.join(f'{k} {v:g}' for k, v in TIERS.items())})."))
    env = {k: first[k] for k in ("host", "cpu", "cpu_count", "python", "numpy", "scipy", "casadi",
                                 "nlopt", "clarabel", "emcee", "git_commit", "blas", "threads")}
    blocks.append(("table", [["item", "value"]] + [[k, fmt(v)] for k, v in env.items()]))

    blocks.append(("h", 2, "Scenarios"))
    blocks.append(("table", [["#", "scenario", "n", "m", "reference", "f_ref", "ref seconds"]] + [
        [f"S{i + 1}", s, fmt(float(res[res.scenario == s]["n"].iloc[0])),
         fmt(float(res[res.scenario == s]["m"].iloc[0])),
         ", ".join(sorted(set(res[res.scenario == s]["reference_status"].astype(str)))),
         fmt(nanmedian(res[res.scenario == s]["f_ref"])),
         fmt(nanmedian(refs[refs.scenario == s]["seconds"]))] for i, s in enumerate(scenarios)]))

    blocks.append(("h", 2, "Backends over all scenarios"))
    bt = backend_table(res)
    blocks.append(("table", table_rows(bt, ["tier", "backend", "runs", "success_rate",
                                            "success_low", "success_mid", "success_high",
                                            "sgm_seconds", "median_error", "crashed", "killed"],
                                       rate_cols=("success_rate", "success_low", "success_mid",
                                                  "success_high"))))
    blocks.append(("p", f"sgm_seconds: shifted geometric mean of time (shift {SHIFT:g} s), a "
                        "failed run charged its time limit. success_low/mid/high: the same "
                        "runs checked at each tier."))
    blocks.append(("h", 2, "Per scenario"))
    st = summary_table(res)
    st["order"] = [(scenarios.index(s), tier, backends.index(b))
                   for s, tier, b in zip(st["scenario"], st["tier"], st["backend"])]
    st = st.sort_values("order").reset_index(drop=True)
    st["scenario"] = [f"S{scenarios.index(s) + 1}" for s in st["scenario"]]
    blocks.append(("table", table_rows(st, ["scenario", "tier", "backend", "runs",
                                            "success_rate", "sgm_seconds", "median_seconds",
                                            "median_gap", "median_violation", "median_error",
                                            "median_psnr", "statuses"],
                                       rate_cols=("success_rate",))))

    checks = []
    better = res[(res["relative_gap"] < -res["tier_tol"]) & (res["max_violation"] <= res["tier_tol"])]
    if len(better):
        checks.append(f"{len(better)} run(s) feasible within tolerance with an objective below the "
                      f"reference by more than the tolerance: the reference may be inaccurate "
                      f"({', '.join(sorted(set(better['backend'])))}).")
    for st_name in ("crashed", "time_limit"):
        bad = res[res["status"] == st_name]
        if len(bad):
            checks.append(f"{len(bad)} run(s) {st_name}: " + ", ".join(
                f"{b} x{c}" for b, c in bad["backend"].value_counts().items()) +
                (f" ({int(bad['killed'].sum())} killed by the harness)" if st_name == "time_limit" else ""))
    imp = res[res["message"].astype(str).str.startswith("backend import failed")]
    if len(imp):
        checks.append("backends that failed to import: " + ", ".join(sorted(set(imp["backend"]))))
    claimed = res[(res["status"] == "optimal") & ~res["success"]]
    if len(claimed):
        checks.append(f"{len(claimed)} run(s) claimed optimal but failed the independent check: "
                      + ", ".join(f"{b} x{c}" for b, c in claimed["backend"].value_counts().items()))
    reused = res[res["reused_reference"]]
    if len(reused):
        checks.append(f"{len(reused)} Clarabel run(s) are the reference solve itself (same settings, "
                      f"finished within the time limit), not solved twice.")
    blocks.append(("h", 2, "Checks"))
    blocks.append(("list", checks or ["No crashes, kills or inconsistent claims."]))

    blocks.append(("h", 2, "Performance profile"))
    blocks.append(("img", chart_profile(res, colours, figdir, "profile"), PROFILE_NOTE))
    for i, s in enumerate(scenarios):
        blocks.append(("h", 2, f"S{i + 1}: {s}"))
        blocks.append(("img", chart_accuracy(res, tr, s, colours, figdir, f"accuracy-S{i + 1}"),
                       "Accuracy against time. Traces as curves, final answers as points "
                       "(o success, x failure); squares and dashed steps: the Pareto front of "
                       "the backends (median time and accuracy over seeds). Gaps <= 0 drawn at "
                       "1e-16."))
        blocks.append(("img", chart_convergence(res, tr, s, colours, figdir, f"convergence-S{i + 1}"),
                       "Convergence of each backend (all seeds)."))
    blocks.append(("h", 2, "Reconstructions"))
    rec = chart_reconstructions(res, out, figdir, "reconstructions")
    if rec:
        blocks.append(("img", rec, "s0 images of the first seed, truth first."))
    blocks.append(("h", 2, "Failure and stability maps"))
    for model in dict.fromkeys(res["model"]):
        f = chart_failure_maps(res, figdir, f"failure-map-{model}", model)
        if f:
            blocks.append(("img", f, f"Model {model}: success rate and median image error over "
                                     f"noise level x black level (all seeds)."))
    blocks.append(("h", 2, "Scaling"))
    sc, slopes = chart_scaling(res, colours, figdir, "scaling")
    blocks.append(("img", sc, "Median time of successful runs against the number of unknowns."))
    if slopes:
        blocks.append(("table", [["backend (model)", "fitted slope of log t vs log n"]]
                       + [[k, fmt(v)] for k, v in slopes.items()]))

    md = render_md(blocks)
    (out / "report.md").write_text(md)
    (out / "report.html").write_text(render_html(blocks, figdir, meta.get("name", "benchmark")))
    return out / "report.md"


def _ordered(preferred, values) -> list:
    """Distinct ``values`` in the order of ``preferred`` (the benchmark's), others after."""
    present = list(dict.fromkeys(values))
    return [v for v in preferred if v in present] + [v for v in present if v not in preferred]
