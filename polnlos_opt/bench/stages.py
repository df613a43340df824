"""Per-stage cost of the large-monitor path against the monitor size (``polnlos bench
scaling --stages``).

For glossy-close scaled to N x N monitor pixels (the same 0.3 m screen, ceil(40 N / 30)^2
wall patches, linear model, camera noise, relative Tikhonov weight 1e-5), one child process
per size measures, stage by stage, the wall time and the peak resident memory (the process's
RSS sampled every 20 ms during the stage, so a stage's peak includes what earlier stages
still hold):

``build``
    the dense LTM (``forward.build_ltm``), where it fits (``dense_max``; skipped above);
``data``
    the honest data (``forward.simulate_data``: full Mueller, true polarisation, the
    (monitor, wall) subdivision ``subdivide``, or ``large_subdivide`` from ``large_from``
    pixels on; its mismatch with the inverting model is recorded);
``compression``
    ``forward.compress`` (single pass over A's blocks, never holding A);
``<backend>``
    each backend on the compressed problem (admm always, the others up to ``backends_max``),
    with its status;
``certify``
    the independent certificates of admm's answer (:mod:`polnlos_opt.problem.check`): its
    certified gap on the compressed objective and on the full problem (one streaming pass
    over A's blocks, :func:`~polnlos_opt.problem.full_certificate.certify_full`); admm's
    own claimed gap is kept apart as ``admm_own_gap``.

:func:`growth_exponents` fits value ~ n^e per stage (least squares in log-log, n = 3 N^2
unknowns); :func:`write_stages` writes ``stages.csv``, ``stages.md`` and the log-log chart
``stages.png`` into the output folder (the benchmark report links them when present).
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from forward.memory import rss_bytes

from ..outputs import pyplot

STAGES = ("build", "data", "compression")
#: columns of stages.csv besides the per-stage ``<stage>_s`` / ``<stage>_peak_gb``
FIELDS = ("size", "n", "m", "rank", "subdivide", "mismatch", "status", "message")


class StagePeak:
    """Context manager: wall seconds and peak RSS (bytes) of the block, sampled by a thread."""

    def __init__(self, period: float = 0.02):
        self.period = period

    def __enter__(self):
        self.peak = rss_bytes()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()
        self.t0 = time.perf_counter()
        return self

    def _sample(self):
        while not self._stop.wait(self.period):
            self.peak = max(self.peak, rss_bytes())

    def __exit__(self, *exc):
        self.seconds = time.perf_counter() - self.t0
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, rss_bytes())
        return False


def measure_size(N: int, *, backends=("admm",), backends_max: int = 16, dense_max: int = 48,
                 subdivide=(2, 2), large_subdivide=(1, 2), large_from: int = 96,
                 sketch_size="auto", time_limit: float = 600.0, tol: float = 1e-6,
                 blas_threads: int = 1, max_bytes: float = 6e9) -> dict:
    """One size's stages (module docstring), in this process. The compression runs the
    default rank rule, its sketch capped at ``max_bytes`` (default 6 GB, so that the path
    stays within 8 GB end to end)."""
    import forward

    from forward.regrid import regridded_scene

    from ..problem.assemble import clean_physics_data
    from ..problem.check import own_certified_gap
    from ..problem.full_certificate import certify_full
    from ..problem.spec import ProblemSpec
    from ..solvers import run
    from ..solvers.base import SolverOptions

    # glossy-close with an N x N monitor on the same 0.3 m screen, ceil(40 N / 30)^2 patches
    scene = regridded_scene(forward.load_scene("glossy-close"), N)
    sub = tuple(large_subdivide if N >= large_from else subdivide)
    out = {"size": N, "subdivide": f"{sub[0]}x{sub[1]}"}
    if N <= dense_max:
        with StagePeak() as st:
            ltm = forward.build_ltm(scene, "linear")
        out.update(build_s=st.seconds, build_peak_gb=st.peak / 1e9)
        del ltm
    with StagePeak() as st:
        clean_physics_data(scene, "smiley", 3, sub, "exact")
    out.update(data_s=st.seconds, data_peak_gb=st.peak / 1e9)
    # the problem reuses the data just simulated (the build's cache), so this stage is
    # the compression and the problem's assembly (camera noise, projection of y)
    with StagePeak() as st:
        p = ProblemSpec(scene, model="linear", weight=1e-5, subdivide=sub, operator="compressed",
                        compression={"sketch_size": sketch_size, "blas_threads": blas_threads,
                                     "max_bytes": max_bytes}).build()
    c = p.meta["compression"]
    out.update(compression_s=st.seconds, compression_peak_gb=st.peak / 1e9, m=c["m"], n=c["n"],
               rank=c["rank"], mismatch=p.meta["model_mismatch"],
               error_bound_relative=c["error_bound_relative"], sketch_size=c["sketch_size"],
               compression_warning=c.get("warning"))
    opts = SolverOptions(tol=tol, max_iter=50000, time_limit=time_limit, trace=False)
    f_admm = None
    for name in ["admm"] + [b for b in backends if b != "admm"]:
        if name != "admm" and N > backends_max:
            continue
        with StagePeak() as st:
            r = run(p, name, opts)
        out.update({f"{name}_s": st.seconds, f"{name}_peak_gb": st.peak / 1e9,
                    f"{name}_status": r.status})
        if name == "admm" and np.all(np.isfinite(r.x)):  # the answer the others are compared with
            f_admm = p.objective(r.x)
            out["admm_own_gap"] = r.info.get("certified_gap")  # the backend's claim, kept apart
            with StagePeak() as st:  # the independent certificates (problem.check)
                out["admm_certified_gap"] = own_certified_gap(  # the polish: n x n, small n
                    p, r.x, dual_point=r.info.get("dual_point"), polish_it=p.n <= 6000)
                full = certify_full(p, r.x, scene)
            out.update(certify_s=st.seconds, certify_peak_gb=st.peak / 1e9,
                       admm_full_certified_gap=full.certified_gap, full_objective=full.objective)
        elif np.all(np.isfinite(r.x)):
            out[f"{name}_relative_gap"] = p.relative_gap(r.x, f_admm)
    out["status"] = "ok"
    return out


def _cell(v) -> str:
    """A stages.md / report cell: "" for None, floats to 3 digits."""
    return "" if v is None else (f"{v:.3g}" if isinstance(v, float) else str(v))


def stage_names(rows: list[dict]) -> list[str]:
    """Stages present in ``rows``, in order: build, data, compression, then the backends."""
    names = [s for s in STAGES if any(f"{s}_s" in r for r in rows)]
    names += sorted({k[:-2] for r in rows for k in r if k.endswith("_s")} - set(names))
    return names


def loglog_slope(pts) -> float | None:
    """Least-squares slope e of log(value) against log(n) over (n, value) points with
    value > 0 (value ~ n^e); None with fewer than 2 distinct n."""
    pts = [(n, v) for n, v in pts if n and v and v > 0]
    if len({n for n, _ in pts}) < 2:
        return None
    x, y = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    return float(np.polyfit(x, y, 1)[0])


def growth_exponents(rows: list[dict], key: str = "_s") -> dict[str, float]:
    """:func:`loglog_slope` per stage (>= 2 sizes): value ~ n^e. ``key`` "_s" (time) or
    "_peak_gb" (memory)."""
    out = {}
    for st in stage_names(rows):
        e = loglog_slope((r.get("n"), r.get(st + key)) for r in rows)
        if e is not None:
            out[st] = e
    return out


def scaling_chart(panels: list, title: str, paths: list[Path]) -> list[Path]:
    """A log-log chart, one panel per (ylabel, [(label, points (n, value), style)]) of
    ``panels`` (side by side, x = unknowns n), saved to every path of ``paths``."""
    plt = pyplot()

    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4.2), squeeze=False)
    for ax, (ylabel, series) in zip(axes[0], panels):
        for label, pts, style in series:
            ax.loglog(*zip(*sorted(pts)), style, label=label)
        ax.set_xlabel("unknowns n = 3 N^2")
        ax.set_ylabel(ylabel)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    for p in paths:
        fig.savefig(p, dpi=110)
    plt.close(fig)
    return list(paths)


def write_stages(rows: list[dict], out_dir: Path, *, note: str = "",
                 chart: bool = True) -> list[Path]:
    """stages.csv, stages.md and (``chart``) the log-log chart stages.png / .svg (time and
    peak memory per stage against n, with the fitted exponents) into ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stages = stage_names(rows)
    keys = list(FIELDS) + [f"{s}{k}" for s in stages for k in ("_s", "_peak_gb")]
    keys += sorted({k for r in rows for k in r} - set(keys))
    with open(out_dir / "stages.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k) for k in keys})
    e_t, e_m = growth_exponents(rows, "_s"), growth_exponents(rows, "_peak_gb")
    lines = ["# Per-stage cost against the monitor size (glossy-close, linear model, "
             "compressed operator)", "", note, "",
             "| N | n | m | rank | data split | " + " | ".join(f"{s} s" for s in stages)
             + " | " + " | ".join(f"{s} peak GB" for s in stages) + " |",
             "|" + "---|" * (5 + 2 * len(stages))]

    for r in rows:
        if r.get("status") != "ok":
            lines.append(f"| {r.get('size')} | failed: {r.get('message', '')} |")
            continue
        lines.append(f"| {r['size']} | {r['n']} | {r['m']} | {r['rank']} | {r['subdivide']} | "
                     + " | ".join(_cell(r.get(f"{s}_s")) for s in stages) + " | "
                     + " | ".join(_cell(r.get(f"{s}_peak_gb")) for s in stages) + " |")
    lines += ["", "Fitted growth exponents (value ~ n^e, least squares in log-log over the "
              "sizes run; chart `stages.png`):", "", "| stage | time e | peak memory e |",
              "|---|---|---|"]
    lines += [f"| {s} | {_cell(e_t.get(s))} | {_cell(e_m.get(s))} |" for s in stages]
    statuses = [f"N = {r['size']}: {s} {r.get(f'{s}_status')} ("
                + (f"certified gap {_cell(r.get('admm_certified_gap'))} on the compressed objective, "
                   f"{_cell(r.get('admm_full_certified_gap'))} on the full problem; its own claim "
                   f"{_cell(r.get('admm_own_gap'))}" if s == "admm" else
                   f"objective {_cell(r.get(f'{s}_relative_gap'))} relative to admm's")
                + ")" for r in rows for s in stages if r.get(f"{s}_status")]
    if statuses:
        lines += ["", "Backend outcomes on the compressed problem (admm's answer certified "
                  "independently by problem.check: on the compressed objective and, by one "
                  "streaming pass over A's blocks, on the full problem; the others' objective "
                  "relative to admm's answer): " + "; ".join(statuses) + "."]
    (out_dir / "stages.md").write_text("\n".join(lines) + "\n")
    written = [out_dir / "stages.csv", out_dir / "stages.md"]
    if e_t and chart:
        panels = []
        for key, exps, lab in (("_s", e_t, "seconds"), ("_peak_gb", e_m, "peak RSS, GB")):
            series = []
            for s in stages:
                pts = [(r["n"], r[s + key]) for r in rows if r.get(s + key)]
                if pts:
                    e = exps.get(s)
                    series.append((s + ("" if e is None else f" (n^{e:.2f})"), pts, "o-"))
            panels.append((lab, series))
        written += scaling_chart(panels, "glossy-close, compressed operator: cost per stage "
                                 "against n", [out_dir / "stages.png", out_dir / "stages.svg"])
    return written


def run_stages(sizes, out_dir: Path, *, quiet: bool = False, **options) -> list[dict]:
    """Each size in its own child process (so each peak is its own), then
    :func:`write_stages`. A child that fails is a row with its message, never lost; rows of
    other sizes already in the folder's stages.csv are kept (a size run again replaces its
    row), so the sizes can be measured in separate runs."""
    rows = []
    load = os.getloadavg()
    for N in sizes:
        load_now = os.getloadavg()[0]
        cmd = [sys.executable, "-m", "polnlos_opt.bench.stages", "--child", str(N),
               "--options", json.dumps(options)]
        t = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode == 0 and proc.stdout.strip():
            row = json.loads(proc.stdout.strip().splitlines()[-1])
        else:
            err = proc.stderr.strip().splitlines()
            row = {"size": N, "status": "failed", "message": err[-1] if err else
                   f"exit status {proc.returncode}"}
        row["child_wall_seconds"] = time.perf_counter() - t
        row["load_start"], row["load_end"] = load_now, os.getloadavg()[0]
        rows.append(row)
        if not quiet:
            print(json.dumps(row, default=float), flush=True)
    end = os.getloadavg()
    if (Path(out_dir) / "stages.csv").exists():
        done = {r["size"] for r in rows}
        rows = sorted([r for r in read_stages(out_dir) if r.get("size") not in done] + rows,
                      key=lambda r: r.get("size", 0))
    write_stages(rows, out_dir, note=f"One run, one child process per size; load average "
                 f"{load[0]:.1f} at the start, {end[0]:.1f} at the end of the last run (2 cores; "
                 f"each row's own load average in its load_start / load_end). Options: "
                 f"{json.dumps(options)}.")
    return rows


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description="one size of polnlos bench scaling --stages")
    ap.add_argument("--child", type=int, required=True)
    ap.add_argument("--options", default="{}")
    args = ap.parse_args(argv)
    print(json.dumps(measure_size(args.child, **json.loads(args.options)), default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())


def read_stages(out_dir: Path) -> list[dict]:
    """The rows of ``stages.csv`` (numbers as numbers, empty cells dropped)."""
    rows = []
    with open(Path(out_dir) / "stages.csv", newline="") as f:
        for r in csv.DictReader(f):
            row = {}
            for k, v in r.items():
                if v in ("", None):
                    continue
                try:
                    row[k] = int(v) if v.lstrip("-").isdigit() else float(v)
                except ValueError:
                    row[k] = v
            rows.append(row)
    return rows


def report_blocks(out_dir: Path, figdir: Path) -> list:
    """Report blocks (:mod:`.report.render`) of a folder's ``stages.csv``: the per-stage
    table, the fitted exponents and the log-log chart (copied into ``figdir``); [] without
    one."""
    import shutil

    out_dir = Path(out_dir)
    if not (out_dir / "stages.csv").exists():
        return []
    rows = [r for r in read_stages(out_dir) if r.get("status") == "ok"]
    if not rows:
        return [("p", "stages.csv holds no completed size.")]
    stages = stage_names(rows)
    e_t, e_m = growth_exponents(rows, "_s"), growth_exponents(rows, "_peak_gb")

    table = [["N", "n", "rank"] + [f"{s} s" for s in stages] + [f"{s} peak GB" for s in stages]]
    table += [[str(r["size"]), str(r["n"]), str(r.get("rank", ""))]
              + [_cell(r.get(f"{s}_s")) for s in stages] + [_cell(r.get(f"{s}_peak_gb")) for s in stages]
              for r in rows]
    blocks = [("p", "`polnlos bench scaling --stages`: glossy-close scaled to N x N, the "
                    "compressed operator; time and peak RSS of each stage (stages.csv, "
                    "stages.md)."), ("table", table),
              ("table", [["stage", "time exponent e (t ~ n^e)", "memory exponent"]]
               + [[s, _cell(e_t.get(s)), _cell(e_m.get(s))] for s in stages])]
    if (out_dir / "stages.png").exists():
        figdir.mkdir(parents=True, exist_ok=True)
        for ext in ("png", "svg"):
            if (out_dir / f"stages.{ext}").exists():
                shutil.copyfile(out_dir / f"stages.{ext}", figdir / f"stages.{ext}")
        blocks.append(("img", "stages.png", "Per-stage time and peak memory against n (log-log)."))
    return blocks
