"""The HTML report as a reader meets it: rendered headless in Chromium (Debian's package).

A tiny benchmark (the tiny scene, one model, three backends, seconds) is run and reported;
``report.html`` is loaded in headless Chromium with a probe script appended that reports
every image the browser could not decode. The page fails on any console message (the report
itself never logs, so a message is an error: an uncaught exception or a broken image) and
on an ``<img>`` whose source is not a non-empty PNG data URI or an existing non-empty file.
Without Chromium on PATH the browser tests skip and say so (``.ci/run`` installs it).
"""

from __future__ import annotations

import base64
import csv
import json
import re
import shutil
import statistics
import subprocess
import tempfile
from pathlib import Path

import pytest

from polnlos_opt.bench import ReportError, benchmark_from_dict, run_benchmark, write_report
from polnlos_opt.bench.report.charts import PROFILE_NOTE, overlapping_curves, styles_of
from polnlos_opt.bench.report.document import run_summary
from polnlos_opt.bench.report.loading import group_repeats, load_results
from polnlos_opt.bench.tables import split_run_id
from polnlos_opt.cli.main import main

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
needs_chromium = pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed "
                                    "(apt-get install chromium; .ci/run does it)")
#: appended to a copy of the page: one console line per image the browser failed to load
PROBE = ("<script>window.addEventListener('load',function(){"
         "document.querySelectorAll('img').forEach(function(im,i){"
         "if(!im.complete||im.naturalWidth===0){console.error('broken image '+i);}});});"
         "</script>")


@pytest.fixture(scope="module")
def report_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("html") / "bench"
    d = {"name": "html", "time_limit": 5.0, "reference_time_limit": 60.0, "tier": "low",
         "threads": 1, "backends": ["clarabel", "nlopt-mma", "nlopt-ccsaq"],
         "grid": {"scenes": ["tiny"], "models": ["intensity"], "images": ["smiley"],
                  "black_levels": [0.0], "noise_levels": [0.01], "lams": [1e-4],
                  "constraints": ["exact"], "seeds": [0]}}
    run_benchmark(benchmark_from_dict(d), out, jobs=1, quiet=True)
    write_report(out)
    return out


def chromium_page(html_file: Path) -> tuple[str, list[str]]:
    """(DOM after load, console messages) of ``html_file`` in headless Chromium."""
    with tempfile.TemporaryDirectory() as profile:
        run = subprocess.run(
            [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
             "--no-first-run", "--disable-background-networking", "--disable-component-update",
             "--disable-sync", f"--user-data-dir={profile}", "--enable-logging=stderr", "--v=0",
             "--virtual-time-budget=10000", "--dump-dom", html_file.resolve().as_uri()],
            capture_output=True, text=True, timeout=120)
    console = [line for line in run.stderr.splitlines() if ":CONSOLE" in line]
    assert run.returncode == 0 and "<body" in run.stdout, run.stderr[-2000:]
    return run.stdout, console


def image_problems(dom: str, base: Path) -> list[str]:
    """Each <img> whose source is not a decodable non-empty PNG data URI or an existing
    non-empty file next to the page."""
    bad = []
    srcs = re.findall(r"<img\b[^>]*?\bsrc=[\"']([^\"']*)[\"']", dom)
    for i, src in enumerate(srcs):
        if src.startswith("data:"):
            head, _, data = src.partition(",")
            raw = base64.b64decode(data) if head.endswith(";base64") else b""
            if not raw.startswith(b"\x89PNG\r\n\x1a\n") or len(raw) < 100:
                bad.append(f"img {i}: data URI is not a PNG ({len(raw)} bytes)")
        else:
            p = base / src
            if not p.is_file() or p.stat().st_size == 0:
                bad.append(f"img {i}: {src} missing or empty")
    return bad


def check_in_browser(page: Path) -> list[str]:
    """Console messages and image problems of ``page`` (with the probe appended to a copy)."""
    probe = page.with_name(page.stem + "-probe.html")
    probe.write_text(page.read_text().replace("</body>", PROBE + "</body>"))
    dom, console = chromium_page(probe)
    return console + image_problems(dom, page.parent)


@needs_chromium
def test_report_renders_without_console_errors_or_missing_images(report_dir):
    html = (report_dir / "report.html").read_text()
    assert html.count("<img") >= 6
    assert check_in_browser(report_dir / "report.html") == []


@needs_chromium
def test_the_browser_check_catches_a_missing_image_and_a_script_error(report_dir):
    page = report_dir / "broken.html"
    page.write_text((report_dir / "report.html").read_text().replace(
        "</body>", "<img src='figures/none.png'><script>notDefined();</script></body>"))
    problems = check_in_browser(page)
    assert any("broken image" in p for p in problems)
    assert any("notDefined" in p for p in problems)
    assert any("figures/none.png missing" in p for p in problems)


def test_page_opens_with_the_verdict_and_is_navigable(report_dir):
    html = (report_dir / "report.html").read_text()
    body = html[html.index("<body>"):]
    # the verdict table (winner and its independent check) comes before everything else
    assert body.index("id='verdict'") < body.index("<nav>") < body.index("id='about'")
    verdict = body[body.index("id='verdict'"):body.index("<nav>")]
    assert "independent check of the winner" in verdict and "runs verified" in verdict
    assert "<strong>" in verdict and "**" not in html
    # the table of contents links to every section, and every link has its target
    targets = re.findall(r"<a href='#([^']+)'>", body)
    assert {"verdict", "S1", "profile", "reconstructions"} <= set(targets)
    for t in targets:
        assert f"id='{t}'" in body, t
    # scenario sections are folded; the job and repeat counts are shown
    assert re.search(r"<details id='S1'><summary><h2>S1: tiny\|", body.replace("<wbr>", ""))
    assert "jobs 1 (one run at a time)" in body and "each run timed once" in body
    # the profile's note is said once, in the caption (not also drawn into the figure)
    assert html.count(PROFILE_NOTE[:60]) == 1


def test_summary_line_shows_jobs_and_repeat_when_recorded(report_dir):
    from polnlos_opt.bench.report import load_results

    res = load_results(report_dir)[0]
    meta = json.loads((report_dir / "benchmark.json").read_text())
    assert meta["jobs"] == 1 and meta["repeat"] == 1
    line = run_summary(res, {**meta, "jobs": 2, "repeat": 3}, ["s"], ["a", "b"])
    assert "**2 concurrent jobs: the timings are of runs sharing the machine**" in line
    assert "each timed run repeated 3 times" in line
    old = run_summary(res, {"time_limit": 5.0}, ["s"], ["a"])  # a folder from before the keys
    assert "jobs" not in old and "repeat" not in old and "time limit 5 s" in old


def test_coinciding_curves_are_found_and_styles_differ():
    x = [1.0, 2.0, 4.0, 8.0]
    pairs = overlapping_curves({"a": (x, [0, 0.5, 0.5, 1]), "b": (x, [0, 0.5, 0.5, 1]),
                                "c": (x, [0, 0.1, 0.2, 0.3])}, rtol=1e-12)
    assert pairs == [("a", "b", 1.0)]
    assert overlapping_curves({"a": (x, [1, 1, 1, 1]), "b": ([100, 200], [1, 1])}) == []
    st = styles_of(["a", "b", "c"])
    for k in ("ls", "marker", "markevery"):
        assert len({str(s[k]) for s in st.values()}) == 3, k


# --- repeated runs, a corrupt benchmark.json, atomic writes ------------------------------
REPEAT = 3


@pytest.fixture(scope="module")
def repeated_dir(tmp_path_factory):
    """The tiny scene with clarabel and admm, every run repeated 3 times (about 10 s)."""
    out = tmp_path_factory.mktemp("repeat") / "bench"
    d = {"name": "repeat", "time_limit": 5.0, "reference_time_limit": 60.0, "tier": "low",
         "threads": 1, "backends": ["clarabel", "admm"],
         "grid": {"scenes": ["tiny"], "models": ["intensity"], "images": ["smiley"],
                  "black_levels": [0.0], "noise_levels": [0.01], "lams": [1e-4],
                  "constraints": ["exact"], "seeds": [0]}}
    run_benchmark(benchmark_from_dict(d), out, jobs=1, quiet=True, repeat=REPEAT)
    write_report(out)
    return out


def _md_table(md: str, heading: str) -> list[list[str]]:
    """The table rows (header first, the |---| line dropped) of the section ``heading`` of
    report.md, up to the next section."""
    body = md[md.index(heading) + len(heading):]
    body = body[:body.find("\n## ")] if "\n## " in body else body
    rows = [[c.strip() for c in ln.strip("|").split("|")]
            for ln in body.splitlines() if ln.startswith("|")]
    return [rows[0]] + rows[2:]


def test_repeated_runs_are_one_row_each_with_median_and_spread(repeated_dir):
    with open(repeated_dir / "results.csv", newline="") as f:
        raw = list(csv.DictReader(f))
    times: dict[str, list[float]] = {}
    for r in raw:
        times.setdefault(split_run_id(r["run_id"])[0], []).append(float(r["seconds"]))
    assert len(times) == 2 and all(len(t) == REPEAT for t in times.values())
    md = (repeated_dir / "report.md").read_text()
    html = (repeated_dir / "report.html").read_text()
    assert md.splitlines()[2].startswith(f"2 runs: 1 scenarios x 2 backends, tier low "
                                         f"({2 * REPEAT} timed solves)")
    # the tables count runs, not repetitions
    per = _md_table(md, "## Per scenario")
    runs_col = per[0].index("runs")
    assert [r[runs_col] for r in per[1:]] == ["1", "1"]
    # one row per run with the median and spread of its repetitions' times
    rep = _md_table(md, "## Repeated timings")
    head = rep[0]
    assert len(rep) == 1 + 2
    got = sorted((r[head.index("backend")], r[head.index("repeats")], r[head.index("median (s)")],
                  r[head.index("min (s)")], r[head.index("max (s)")]) for r in rep[1:])
    by_backend = {r["backend"]: split_run_id(r["run_id"])[0] for r in raw}
    want = sorted((b, str(REPEAT), _fmt(statistics.median(times[g])), _fmt(min(times[g])),
                   _fmt(max(times[g]))) for b, g in by_backend.items())
    assert got == want
    assert "id='repeats'" in html and "<a href='#repeats'>" in html


def _fmt(v: float) -> str:
    from polnlos_opt.bench.report.render import fmt
    return fmt(float(v))


def test_group_repeats_keeps_the_first_answer_and_lists_mixed_statuses(repeated_dir):
    res, tr, _ = load_results(repeated_dir)
    k = res.index[res["run_id"].str.endswith("-r2")][0]
    res.loc[k, "status"] = "time_limit"
    runs, traces, timings = group_repeats(res, tr)
    assert len(runs) == 2 and set(runs["run_id"]) == set(timings["run_group"])
    assert not runs["run_id"].str.contains("-r").any()
    assert set(traces["run_id"]) <= set(runs["run_id"]) and len(traces) < len(tr)
    mixed = runs[runs["run_group"] == split_run_id(res.loc[k, "run_id"])[0]]
    assert mixed["repeat_statuses"].iloc[0] == "optimal,time_limit"
    assert mixed["status"].iloc[0] == "optimal"


@pytest.mark.parametrize("content,why", [(b'{"name": "x", ', "not valid JSON"),
                                          (b"\xff\xfe{}", "not UTF-8"),
                                          (b"[1, 2]", "expected a JSON object")])
def test_corrupt_benchmark_json_is_one_error_naming_the_file(report_dir, tmp_path, capsys,
                                                            content, why):
    out = tmp_path / "copy"
    shutil.copytree(report_dir, out, ignore=shutil.ignore_patterns("cache"))
    (out / "benchmark.json").write_bytes(content)
    with pytest.raises(ReportError, match=why):
        write_report(out)
    assert main(["report", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "benchmark.json" in err[0]
    assert why in err[0] and "Traceback" not in err[0]


def test_report_files_are_replaced_whole_or_not_at_all(report_dir, tmp_path, monkeypatch):
    """A write that fails half-way (disk full) leaves the previous report.md and report.html
    as they were: the text goes to a temporary file renamed over the report."""
    out = tmp_path / "copy"
    shutil.copytree(report_dir, out, ignore=shutil.ignore_patterns("cache"))
    before = {n: (out / n).read_bytes() for n in ("report.md", "report.html")}
    real_write = Path.write_text

    def half_then_full(self, text, *a, **kw):
        real_write(self, text[:len(text) // 2], *a, **kw)
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(Path, "write_text", half_then_full)
    with pytest.raises(OSError, match="No space"):
        write_report(out)
    monkeypatch.undo()
    assert {n: (out / n).read_bytes() for n in before} == before
    write_report(out)
    assert (out / "report.md").read_text().startswith("# Benchmark report: html")


def test_consistency_check_tells_samplers_from_optimisers():
    """A converged sampler reports status optimal (its own claim to have converged): it is
    never listed as "claimed optimal but failed the independent check"; a sampler whose
    claim the recheck of its draws refutes, or whose draws miss the reference posterior, is
    listed as such; an optimiser's refuted claim as before."""
    import pandas as pd

    from polnlos_opt.bench.report.document import consistency_checks

    def row(backend, name, status, success, converged=None, verdict="", ref=""):
        return {"backend": backend, "backend_name": name, "status": status, "success": success,
                "converged": converged, "verdict": verdict, "reference_posterior": ref,
                "relative_gap": 0.0, "max_violation": 0.0, "tier_tol": 1e-6, "killed": False,
                "message": "", "reused_reference": False}

    res = pd.DataFrame([
        row("cone-gibbs", "cone-gibbs", "optimal", True, True, "success", "converged"),
        row("skrock", "skrock", "optimal", False, True, "unverifiable", "none"),
        row("emcee", "emcee", "optimal", False, False, "failed", "converged"),
        row("myula", "myula", "optimal", False, True, "failed", "converged"),
        row("nlopt", "nlopt", "optimal", False, verdict="failed"),
        row("admm", "admm", "optimal", True, verdict="success")])
    lines = consistency_checks(res)
    assert "1 run(s) claimed optimal but failed the independent check: nlopt x1" in lines
    assert any("claimed convergence but the harness's recheck of their draws failed: emcee x1"
               in ln for ln in lines)
    assert any("miss the reference posterior by more than the tier: myula x1" in ln
               for ln in lines)
    assert not any("cone-gibbs" in ln or "skrock" in ln for ln in lines)
