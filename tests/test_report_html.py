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
import json
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import pytest

from polnlos_opt.bench import benchmark_from_dict, run_benchmark, write_report
from polnlos_opt.bench.report.charts import PROFILE_NOTE, overlapping_curves, styles_of
from polnlos_opt.bench.report.document import run_summary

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
