"""The report of a benchmark output folder: ``report.md``, ``report.html`` and ``figures/``."""

from __future__ import annotations

from pathlib import Path

from ...problem.verdict import TIERS
from ..tables import atomic_write
from .charts import (PROFILE_NOTE, chart_accuracy, chart_convergence, chart_failure_maps,
                     chart_profile, chart_reconstructions, chart_scaling, chart_uncertainty,
                     styles_of)
from .loading import ReportError, group_repeats, load_metadata, load_posteriors, load_results
from .render import fmt, render_html, render_md, table_rows
from .statistics import (SHIFT, backend_table, is_sampler_run, nanmedian, summary_table,
                         verdict_rows)


def write_report(out: str | Path) -> Path:
    """Write ``report.md``, ``report.html`` and ``figures/`` for the folder; returns report.md.

    The page opens with the verdict (per scenario the winner and its independent check), then
    a table of contents; the per-scenario charts and the long tables are folded sections.
    The repetitions of ``bench --repeat N`` count as one run each, timed by their median
    (:func:`.loading.group_repeats`), their spread in the section "Repeated timings". Both
    files are written atomically; a corrupt ``benchmark.json`` is a ReportError naming it."""
    out = Path(out)
    res, tr, refs = load_results(out)
    if res.empty:
        raise ReportError(f"{out}: results.csv has no runs yet")
    meta = load_metadata(out)
    res, tr, _ = group_repeats(res, tr)
    figdir = out / "figures"
    backends = _ordered(meta.get("backends", []), res["backend"])
    styles = styles_of(backends)
    scenarios = _ordered(meta.get("scenarios", []), res["scenario"])
    res = res.assign(_s=[scenarios.index(v) for v in res["scenario"]],
                     _b=[backends.index(v) for v in res["backend"]])
    res = res.sort_values(["_s", "_b", "seed"], kind="stable").reset_index(drop=True)
    verdicts = verdict_rows(res)
    first = res.iloc[0]

    blocks = [("h", 1, f"Benchmark report: {meta.get('name', first['benchmark'])}"),
              ("p", run_summary(res, meta, scenarios, backends))]
    posts = load_posteriors(out)
    blocks.append(("section", "verdict", "Verdict",
                   verdict_blocks(res, refs, scenarios, verdicts, posts), False))
    blocks.append(("toc",))

    n_status = res["status"].value_counts()
    env = {k: first[k] for k in ("host", "cpu", "cpu_count", "python", "numpy", "scipy", "casadi",
                                 "nlopt", "clarabel", "emcee", "git_commit", "blas", "threads")}
    about = ([("p", meta["description"])] if meta.get("description") else []) + [
        ("p", f"{len(res)} runs over {len(scenarios)} scenarios and {len(backends)} backends; "
              f"statuses: " + ", ".join(f"{k} {v}" for k, v in n_status.items())
         + ". Success = the backend says optimal AND relative gap to the certified "
           "reference and max violation (relative to I_max) within the tier's "
           f"tolerance ({', '.join(f'{k} {v:g}' for k, v in TIERS.items())}), at a "
           "tier no tighter than the reference's certified gap (else unverifiable). "
           "A sampler's success is the sampler rule instead: its draws pass R-hat and ESS "
           "on the harness's recheck AND its posterior mean and interval widths are within "
           "the sampler tier of the reference posterior (the Verdict's sampler table). "
           "Unsupported runs are n/a: excluded from success rates and time means."),
        ("table", [["item", "value"]] + [[k, fmt(v)] for k, v in env.items()])]
    blocks.append(("section", "about", "About this benchmark", about, True))

    blocks.append(("section", "scenarios", "Scenarios", [("table", [
        ["#", "scenario", "n", "m", "reference", "f_ref", "certified gap (max)", "source",
         "ref seconds"]] + [
        [f"S{i + 1}", s, fmt(float(res[res.scenario == s]["n"].iloc[0])),
         fmt(float(res[res.scenario == s]["m"].iloc[0])),
         ", ".join(sorted(set(res[res.scenario == s]["reference_status"].astype(str)))),
         fmt(nanmedian(res[res.scenario == s]["f_ref"])),
         fmt(float(refs[refs.scenario == s]["certified_gap"].max())),
         ", ".join(sorted(set(refs[refs.scenario == s]["source"].astype(str)))),
         fmt(nanmedian(refs[refs.scenario == s]["seconds"] + refs[refs.scenario == s]
                       ["certify_seconds"].fillna(0)))] for i, s in enumerate(scenarios)])],
        False))

    bt = backend_table(res).sort_values(["tier", "success_rate", "sgm_seconds"],
                                        ascending=[True, False, True], kind="stable")
    blocks.append(("section", "backends", "Backends over all scenarios", [
        ("table", table_rows(bt, ["tier", "backend", "formulation", "runs", "n/a", "success_rate",
                                  "success_low", "success_mid", "success_high",
                                  "sgm_seconds", "median_error", "crashed", "killed"],
                             rate_cols=("success_rate", "success_low", "success_mid",
                                        "success_high"))),
        ("p", "formulation: the named formulation each backend ran (its default is its best "
              "measured one, results/formulations.md). "
              f"sgm_seconds: shifted geometric mean of time (shift {SHIFT:g} s), a "
              "failed run charged its time limit. success_low/mid/high: the same "
              "runs checked at each tier.")], False))
    st = summary_table(res)
    st["order"] = [(scenarios.index(s), tier, -(r if r == r else -1), t if t == t else 1e300)
                   for s, tier, r, t in zip(st["scenario"], st["tier"], st["success_rate"],
                                            st["sgm_seconds"])]
    st = st.sort_values("order").reset_index(drop=True)
    st["scenario"] = [f"S{scenarios.index(s) + 1}" for s in st["scenario"]]
    blocks.append(("section", "per-scenario", "Per scenario", [("table", table_rows(
        st, ["scenario", "tier", "backend", "runs", "n/a", "unverifiable", "success_rate",
             "sgm_seconds", "median_seconds", "median_gap", "median_violation", "median_error",
             "median_psnr", "statuses"], rate_cols=("success_rate",)))], True))
    if res["repeats"].max() > 1:
        blocks.append(("section", "repeats", "Repeated timings",
                       repeat_blocks(res, scenarios), False))
    blocks.append(("section", "checks", "Checks", [("list", consistency_checks(res))], False))

    png, note = chart_profile(res, styles, figdir, "profile")
    blocks.append(("section", "profile", "Performance profile",
                   [("img", png, PROFILE_NOTE + (" " + note if note else ""))], False))
    winners = {}
    for v in verdicts:
        if v["winner"]:
            winners.setdefault(v["scenario"], []).append(f"{v['winner']} ({v['tier']})")
    for i, s in enumerate(scenarios):
        png, note = chart_accuracy(res, tr, s, styles, figdir, f"accuracy-S{i + 1}")
        won = ", ".join(winners.get(s, [])) or "no backend solved every run"
        blocks.append(("section", f"S{i + 1}", f"S{i + 1}: {s} (won by {won})", [
            ("img", png, "Accuracy against time. Traces as curves (each backend its own colour, "
                         "line style and marker), final answers as points (o success, x "
                         "failure); squares and dashed steps: the Pareto front of the backends "
                         "(median time and accuracy over seeds). Gaps <= 0 drawn at 1e-16."
             + (" " + note if note else "")),
            ("img", chart_convergence(res, tr, s, styles, figdir, f"convergence-S{i + 1}"),
             "Convergence of each backend (all seeds).")], True))
    recs = []
    regs = res["regulariser"].fillna("").astype(str)
    panels = list(dict.fromkeys(zip(res["scene"], regs)))  # one grid per scene and regulariser
    for k, (scene, reg) in enumerate(panels):
        stem = "reconstructions" if len(panels) == 1 else f"reconstructions-{k + 1}"
        rec = chart_reconstructions(res[regs == reg], out, figdir, stem, scene=scene)
        if rec:
            what = f" with {reg}" if reg and len(set(regs)) > 1 else ""
            recs.append(("img", rec, f"Scene {scene}{what}: s0 images of the first seed, truth "
                                     f"first (the benchmark's description says what each "
                                     f"scene can show)."))
    unc = chart_uncertainty(res, out, figdir, "uncertainty-maps")
    if unc:
        recs.append(("img", unc, "Sampler runs: posterior mean, per-pixel std, 90% "
                                 "highest-density interval width and where the truth falls "
                                 "outside its interval (converged or not: see the verdict)."))
    blocks.append(("section", "reconstructions", "Reconstructions", recs, False))
    maps = []
    for model in dict.fromkeys(res["model"]):
        f = chart_failure_maps(res, figdir, f"failure-map-{model}", model)
        if f:
            maps.append(("img", f, f"Model {model}: success rate and median image error over "
                                   f"noise level x black level (all seeds)."))
    blocks.append(("section", "failure-maps", "Failure and stability maps", maps, True))
    sc, slopes = chart_scaling(res, styles, figdir, "scaling")
    scaling = [("img", sc, "Median time of successful runs against the number of unknowns.")]
    if slopes:
        scaling.append(("table", [["backend (model)", "fitted slope of log t vs log n"]]
                        + [[k, fmt(v)] for k, v in slopes.items()]))
    blocks.append(("section", "scaling", "Scaling", scaling, True))
    from ..stages import report_blocks

    stage_blocks = report_blocks(out, figdir)
    if stage_blocks:
        blocks.append(("section", "stages", "Per-stage scaling (compressed operator)",
                       stage_blocks, False))

    atomic_write(out / "report.md", render_md(blocks))
    atomic_write(out / "report.html", render_html(blocks, figdir, meta.get("name", "benchmark")))
    return out / "report.md"


def repeat_blocks(res, scenarios) -> list:
    """The section on ``--repeat``: per run (one row, whatever its repetitions) the median,
    min, max and interquartile range of its time and the relative spread (max - min) /
    median; the statuses when the repetitions disagree."""
    rows = [["#", "backend", "tier", "seed", "repeats", "median (s)", "min (s)", "max (s)",
             "IQR (s)", "spread (max-min)/median", "statuses"]]
    for _, r in res.iterrows():
        med = r["seconds"]
        spread = (r["seconds_max"] - r["seconds_min"]) / med if med > 0 else float("nan")
        rows.append([f"S{scenarios.index(r['scenario']) + 1}", r["backend"], r["tier"],
                     fmt(r["seed"]), fmt(int(r["repeats"])), fmt(med), fmt(r["seconds_min"]),
                     fmt(r["seconds_max"]), fmt(r["seconds_iqr"]),
                     f"{100 * spread:.0f}%" if spread == spread else "-",
                     str(r["repeat_statuses"])])
    return [("p", "One row per run: its repetitions (bench --repeat, run ids <id>-r<k>) are "
                  "folded into it. Every other table and chart uses the median time of the "
                  "repetitions and the answer of the first; timings.csv holds the same "
                  "numbers."),
            ("table", rows)]


def run_summary(res, meta: dict, scenarios, backends) -> str:
    """One line: runs, scenarios, backends, tiers, time limit, and the job and repeat counts
    when ``benchmark.json`` records them (``jobs``, ``repeat``)."""
    tiers = ", ".join(dict.fromkeys(res["tier"].astype(str)))
    parts = [f"{len(res)} runs: {len(scenarios)} scenarios x {len(backends)} backends, tier "
             f"{tiers}"]
    if "repeats" in res and res["repeats"].max() > 1:
        parts[0] += f" ({int(res['repeats'].sum())} timed solves)"
    if meta.get("time_limit") is not None:
        parts.append(f"time limit {fmt(float(meta['time_limit']))} s per run")
    jobs, repeat = meta.get("jobs"), meta.get("repeat")
    if jobs is not None:
        try:
            concurrent = int(jobs) > 1
        except (TypeError, ValueError):
            concurrent = False
        parts.append(f"**{jobs} concurrent jobs: the timings are of runs sharing the machine**"
                     if concurrent else f"jobs {jobs} (one run at a time)")
    if repeat is not None:
        parts.append("each run timed once" if str(repeat) == "1" else
                     f"each timed run repeated {repeat} times (times are medians; spread in "
                     f"Repeated timings and timings.csv)")
    return "; ".join(parts) + "."


def winner_check(res, refs, v) -> str:
    """The independent check behind a verdict row: the winner's worst relative gap and max
    violation over its runs against the tier's tolerance, and the reference's certificate."""
    g = res[(res["scenario"] == v["scenario"]) & (res["tier"] == v["tier"])
            & (res["backend"] == v["winner"]) & (res["status"] != "unsupported")]
    tol = float(g["tier_tol"].max())
    cert = refs[refs["scenario"] == v["scenario"]]["certified_gap"]
    cert_txt = f"; reference certified to {float(cert.max()):.1e}" if len(cert) else ""
    return (f"{int(g['success'].sum())}/{len(g)} runs verified: worst gap "
            f"{float(g['relative_gap'].max()):.1e}, worst violation "
            f"{max(float(g['max_violation'].max()), 0.0):.1e} (tolerance {tol:g}){cert_txt}")


def verdict_table(res, refs, scenarios, verdicts) -> list[list[str]]:
    rows = [["#", "scenario", "winner", "time (s)", "margin", "independent check of the winner",
             "did not solve every run"]]
    for v in verdicts:
        lost = sorted(v["failed"])
        if v["winner"] is None:
            win, t, margin, check = "none", "-", "-", "no backend solved every run"
        else:
            win, t = v["winner"], fmt(v["winner_seconds"])
            margin = (f"{v['margin']:.3g}x over {v['runner_up']}" if v["runner_up"]
                      else "only one")
            check = winner_check(res, refs, v)
        rows.append([f"S{scenarios.index(v['scenario']) + 1}", f"{v['scenario']} ({v['tier']})",
                     win, t, margin, check, ", ".join(lost) or "-"])
    return rows


def consistency_checks(res) -> list[str]:
    """Lines on runs that contradict the reference, crashed, timed out, failed to import or
    claimed an optimum the check refutes."""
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
    sampler, optimal = is_sampler_run(res), res["status"] == "optimal"
    # a sampler's status optimal is its own claim to have converged: judged apart
    conv = res["converged"].fillna(False).astype(bool) if "converged" in res else sampler & False
    for bad, what in ((optimal & ~res["success"] & ~sampler,
                       "run(s) claimed optimal but failed the independent check"),
                      (sampler & optimal & ~conv, "sampler run(s) claimed convergence but the "
                                                  "harness's recheck of their draws failed"),
                      (sampler & conv & ~res["success"] & (res["verdict"] == "failed"),
                       "sampler run(s) converged but their mean or interval widths miss the "
                       "reference posterior by more than the tier")):
        if bad.any():
            checks.append(f"{int(bad.sum())} {what}: " + ", ".join(
                f"{b} x{c}" for b, c in res[bad]["backend"].value_counts().items()))
    if "repeat_statuses" in res:
        mixed = res[res["repeat_statuses"].astype(str).str.contains(",")]
        if len(mixed):
            checks.append(f"{len(mixed)} run(s) whose repetitions ended differently (their "
                          f"first repetition is reported): " + ", ".join(
                              f"{b} ({st})" for b, st in zip(mixed["backend"],
                                                             mixed["repeat_statuses"])))
    reused = res[res["reused_reference"]]
    if len(reused):
        checks.append(f"{len(reused)} Clarabel run(s) are the reference solve itself (same settings, "
                      f"finished within the time limit), not solved twice.")
    return checks or ["No crashes, kills or inconsistent claims."]


def sampler_table(res, scenarios, verdicts, posts) -> list[list[str]] | None:
    """Per scenario with sampler runs: the fastest successful sampler (converged on the
    recheck AND within the tier against the reference posterior), the reference posterior's
    own diagnostics, every sampler's errors, and the truth's coverage in its own column."""
    from ..posterior_reference import SAMPLER_TIERS

    rows = [["#", "scenario", "sampler winner", "reference posterior (its own diagnostics)",
             "samplers: converged (recheck), mean / width error, verdict",
             "coverage of the truth (scene and model)"]]
    for v in verdicts:
        if not v["samplers"]:
            continue
        g = res[res["scenario"] == v["scenario"]]
        p = posts[posts["problem_key"].isin(set(g["problem_key"]))] if len(posts) else posts
        if len(p):
            q = p.iloc[-1]
            ref = (f"{q['sampler']} {q['status']}: R-hat {q['rhat_max']:.4f}, ESS bulk "
                   f"{fmt(q['ess_bulk_min'])} / tail {fmt(q['ess_tail_min'])}, MC error "
                   f"{fmt(q['mc_error'])}, {fmt(q['seconds'])} s" if q["status"] != "none"
                   else f"none: {q['reason']}")
        else:
            ref = "none"
        win = v.get("sampler_winner")
        est = v["samplers"]
        tol = SAMPLER_TIERS.get(v["tier"], float("nan"))
        rows.append([f"S{scenarios.index(v['scenario']) + 1}",
                     f"{v['scenario']} ({v['tier']}, tol {tol:g})",
                     f"**{win}** ({fmt(est[win]['sgm_seconds'])} s)" if win else "none", ref,
                     "; ".join(f"{b}: {e['converged']}, {fmt(e['mean_error'])} / "
                               f"{fmt(e['width_error'])}, {e['verdicts']}" for b, e in est.items()),
                     "; ".join(f"{b} {fmt(e['coverage_90'])}" for b, e in est.items())])
    return rows if len(rows) > 1 else None


def verdict_blocks(res, refs, scenarios, verdicts, posts=None) -> list:
    """The report's opening: a table with per scenario and tier the fastest backend that
    solved every run, its margin over the next and its independent check; the samplers'
    table (the fastest sampler that converged and matches the reference posterior, with
    the reference's own diagnostics); then in words one reason per failed backend, the n/a
    ones, and each sampler's estimates."""
    import pandas as pd

    posts = pd.DataFrame(columns=["problem_key"]) if posts is None else posts
    blocks = [("table", verdict_table(res, refs, scenarios, verdicts), "verdict")]
    samp = sampler_table(res, scenarios, verdicts, posts)
    if samp:
        from ..posterior_reference import SAMPLER_TIERS, VERIFY_FACTOR

        blocks += [("table", samp, "sampler verdict"),
                   ("p", "Samplers are judged like solvers, against a reference answer to the "
                         "same question: the reference posterior from an exact sampler run "
                         "long (posteriors.csv). A run succeeds when it claims convergence, its "
                         "draws pass R-hat and ESS on the harness's own recheck AND its "
                         "posterior mean (RMS error in "
                         "posterior stds) and 90% interval widths (RMS relative error) are "
                         "within the tier: " + ", ".join(f"{k} {t:g}" for k, t in
                                                         SAMPLER_TIERS.items())
                         + f"; a tier tighter than {VERIFY_FACTOR:g} x the reference's own "
                           "Monte Carlo error is unverifiable. The coverage of the truth is a "
                           "property of the scene and the model (a truth on the constraint's "
                           "boundary, the model's mismatch with the data), not of the sampler.")]
    items = []
    for v in verdicts:
        label = f"S{scenarios.index(v['scenario']) + 1} {v['scenario']}, tier {v['tier']}"
        if v["winner"] is None:
            head = f"{label}: no backend solved every run."
        elif v["runner_up"] is None:
            head = (f"{label}: **{v['winner']}** is the only backend that solved every run "
                    f"({v['winner_seconds']:.3g} s shifted geometric mean).")
        else:
            head = (f"{label}: **{v['winner']}** is fastest among the backends that solved every "
                    f"run ({v['winner_seconds']:.3g} s), {v['margin']:.3g}x faster than "
                    f"{v['runner_up']}; ranked: {', '.join(v['ranked'])}.")
        parts = [head] + [f"{b} failed: {why.rstrip('.')}."
                          for b, why in sorted(v["failed"].items())]
        if v["na"]:
            parts.append(f"n/a (unsupported, not counted): {', '.join(v['na'])}.")
        if v["samplers"]:
            best = v.get("sampler_winner")
            parts.append(f"Fastest sampler that converged and matches the reference posterior "
                         f"within the tier: **{best}** ({v['samplers'][best]['sgm_seconds']:.3g}"
                         f" s)." if best else "No sampler converged and matched the reference "
                         "posterior within the tier in every run.")
        for b, est in v["samplers"].items():
            parts.append(f"{b} (sampler, medians over runs): converged in {est['converged']} "
                         f"runs on the recheck of its draws, R-hat {est['rhat_max']:.3g}, "
                         f"{est['ess_per_second']:.3g} ESS/s; against the reference posterior "
                         f"({est['reference']}): mean error {est['mean_error']:.3g} posterior "
                         f"stds, interval-width error {est['width_error']:.3g}; verdicts "
                         f"{est['verdicts']}; posterior mean image error "
                         f"{est['relative_error']:.3g}; coverage of the truth by its 90% "
                         f"intervals {est['coverage_90']:.3g} (scene and model).")
        items.append(" ".join(parts))
    if len(refs) and "certified_gap" in refs:
        worst = refs["certified_gap"].max()
        blocks.append(("p", f"Every reference carries a certified gap on the full objective "
                            f"(y^T y included); the largest is {worst:.1e}, so tiers tighter "
                            f"than that are unverifiable, never a success."))
    blocks.append(("section", "verdict-details", "Verdict in words: why the others lost",
                   [("list", items)], True))
    return blocks


def _ordered(preferred, values) -> list:
    """Distinct ``values`` in the order of ``preferred`` (the benchmark's), others after."""
    present = list(dict.fromkeys(values))
    return [v for v in preferred if v in present] + [v for v in present if v not in preferred]
