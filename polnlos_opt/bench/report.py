"""Summaries, charts and the report of a benchmark output folder (see :mod:`.bench`).

* Summary per backend and scenario: success rate (qpbenchmark's rule, :func:`.bench.success_flags`),
  shifted geometric mean of time (shift 10 s; a failed run is charged its time limit), median
  relative gap, image error and PSNR.
* Dolan-More performance profiles over the instances (scenario x seed x tier): for solver s,
  rho_s(tau) = fraction of instances solved within tau times the fastest solver's time.
* Charts (matplotlib Agg, PNG and SVG in ``figures/``): accuracy against time per scenario
  (relative gap and image error; iterative traces as curves, single-answer solvers as
  points, the Pareto front of the backends marked), convergence curves, performance
  profile, reconstructions (truth and each backend, per black level and model), failure /
  stability maps (success rate and image error over noise level x black level), scaling
  (time against unknowns, log-log, fitted slope).
* ``report.md`` (figures linked) and ``report.html`` (self-contained: PNGs base64-embedded).
"""

from __future__ import annotations

import base64
import html
import json
import math
import re
from pathlib import Path

import numpy as np

from .sweep import REFERENCE_COLUMNS, RESULT_COLUMNS, TIERS, TRACE_COLUMNS, Table

SHIFT = 10.0  #: s, shift of the shifted geometric mean (qpbenchmark)
GAP_FLOOR_PLOT = 1e-16  #: relative gaps below this (or negative) are drawn at this value
PROFILE_NOTE = ("With three or more solvers the order of the non-best curves depends on "
                "which solvers are compared: adding or removing a solver can swap them "
                "(the ratios are to the best solver of each instance).")
BOOL_COLUMNS = ("success", "success_low", "success_mid", "success_high", "killed",
                "reused_reference")


class ReportError(ValueError):
    """The folder holds no benchmark results; the message says what is missing."""


# --- loading -------------------------------------------------------------------------------
def load_results(out: str | Path):
    """(results, traces, references) DataFrames; traces only of attempts with a results row."""
    import pandas as pd

    out = Path(out)
    if not (out / "results.csv").exists():
        raise ReportError(f"{out}: no results.csv (not a benchmark output folder?)")

    def frame(name, cols):
        rows = Table(out / name, cols).read()
        return pd.DataFrame(rows, columns=cols)

    res = frame("results.csv", RESULT_COLUMNS)
    numeric = ["black_level", "noise", "lam", "seed", "n", "m", "n_components", "image_rows",
               "image_cols", "tier_tol", "time_limit", "iterations", "seconds", "build_seconds",
               "solve_seconds", "objective", "f_ref", "relative_gap", "max_violation",
               "optimality", "relative_error", "psnr", "trace_points", "blas_threads", "threads"]
    for c in numeric:
        res[c] = pd.to_numeric(res[c], errors="coerce")
    for c in BOOL_COLUMNS:
        res[c] = res[c].astype(str).str.lower() == "true"
    res = res.drop_duplicates("run_id", keep="last").reset_index(drop=True)
    tr = frame("traces.csv", TRACE_COLUMNS)
    for c in ("k", "seconds", "objective", "max_violation", "relative_gap", "relative_error"):
        tr[c] = pd.to_numeric(tr[c], errors="coerce")
    keep = set(zip(res["run_id"], res["attempt"]))
    tr = tr[[(a, b) in keep for a, b in zip(tr["run_id"], tr["attempt"])]].reset_index(drop=True)
    refs = frame("references.csv", REFERENCE_COLUMNS).drop_duplicates("problem_key", keep="last")
    for c in ("objective", "seconds", "max_violation", "optimality", "iterations"):
        refs[c] = pd.to_numeric(refs[c], errors="coerce")
    return res, tr, refs


# --- statistics ----------------------------------------------------------------------------
def shifted_geometric_mean(times, shift: float = SHIFT) -> float:
    """exp(mean(log(t + shift))) - shift (s)."""
    t = np.asarray(list(times), float)
    if t.size == 0:
        return float("nan")
    return float(np.exp(np.mean(np.log(t + shift))) - shift)


def charged_times(df) -> np.ndarray:
    """Run times with failures charged their time limit (qpbenchmark)."""
    t = np.where(df["success"].to_numpy(), df["seconds"].to_numpy(float), df["time_limit"].to_numpy(float))
    return np.where(np.isfinite(t), t, df["time_limit"].to_numpy(float))


def summary_table(res):
    """One row per (scenario, tier, backend)."""
    import pandas as pd

    rows = []
    for (scen, tier, backend), g in res.groupby(["scenario", "tier", "backend"], sort=False):
        statuses = g["status"].value_counts()
        rows.append({"scenario": scen, "tier": tier, "backend": backend, "runs": len(g),
                     "success_rate": float(g["success"].mean()),
                     "sgm_seconds": shifted_geometric_mean(charged_times(g)),
                     "median_seconds": float(np.nanmedian(g["seconds"])) if g["seconds"].notna().any()
                     else float("nan"),
                     "median_gap": _nanmedian(g["relative_gap"]),
                     "median_violation": _nanmedian(g["max_violation"]),
                     "median_error": _nanmedian(g["relative_error"]),
                     "median_psnr": _nanmedian(g["psnr"].replace(np.inf, np.nan)),
                     "statuses": ", ".join(f"{k} {v}" for k, v in statuses.items())})
    return pd.DataFrame(rows)


def backend_table(res):
    """One row per (tier, backend) over every scenario."""
    import pandas as pd

    rows = []
    for (tier, backend), g in res.groupby(["tier", "backend"], sort=False):
        rows.append({"tier": tier, "backend": backend, "runs": len(g),
                     "success_rate": float(g["success"].mean()),
                     "success_low": float(g["success_low"].mean()),
                     "success_mid": float(g["success_mid"].mean()),
                     "success_high": float(g["success_high"].mean()),
                     "sgm_seconds": shifted_geometric_mean(charged_times(g)),
                     "median_error": _nanmedian(g["relative_error"]),
                     "crashed": int((g["status"] == "crashed").sum()),
                     "killed": int(g["killed"].sum())})
    return pd.DataFrame(rows)


def _nanmedian(s) -> float:
    v = np.asarray(s, float)
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else float("nan")


def performance_profile(res):
    """(taus, {backend: rho(tau)}, n_instances): Dolan-More over scenario x seed x tier."""
    backends = list(dict.fromkeys(res["backend"]))
    inst = {}
    for _, r in res.iterrows():
        t = r["seconds"] if r["success"] and np.isfinite(r["seconds"]) else np.inf
        inst.setdefault((r["scenario"], r["seed"], r["tier"]), {})[r["backend"]] = max(t, 1e-6)
    ratios = {b: [] for b in backends}
    for times in inst.values():
        best = min(times.values())
        for b in backends:
            t = times.get(b, np.inf)
            ratios[b].append(t / best if np.isfinite(best) else np.inf)
    finite = [r for v in ratios.values() for r in v if np.isfinite(r)]
    top = max(finite + [2.0]) * 1.5
    taus = np.geomspace(1.0, top, 400)
    profile = {b: np.array([np.mean(np.asarray(v) <= t) for t in taus]) for b, v in ratios.items()}
    return taus, profile, len(inst)


def pareto_front(points):
    """Indices of the non-dominated points of (time, error) pairs (both minimised), by time."""
    pts = [(t, e, i) for i, (t, e) in enumerate(points) if np.isfinite(t) and np.isfinite(e)]
    pts.sort()
    front, best = [], np.inf
    for t, e, i in pts:
        if e < best:
            front.append(i)
            best = e
    return front


def fitted_slope(n, t) -> float:
    """Least-squares slope of log t against log n (NaN with fewer than two sizes)."""
    n, t = np.asarray(n, float), np.asarray(t, float)
    ok = np.isfinite(n) & np.isfinite(t) & (n > 0) & (t > 0)
    if len(set(n[ok])) < 2:
        return float("nan")
    return float(np.polyfit(np.log(n[ok]), np.log(t[ok]), 1)[0])


# --- charts --------------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _colours(backends):
    plt = _plt()
    cmap = plt.get_cmap("tab10")
    return {b: cmap(i % 10) for i, b in enumerate(backends)}


def _save(fig, figdir: Path, stem: str) -> str:
    figdir.mkdir(parents=True, exist_ok=True)
    fig.savefig(figdir / f"{stem}.png", dpi=110)
    fig.savefig(figdir / f"{stem}.svg")
    _plt().close(fig)
    return f"{stem}.png"


def _log_axes(ax, x=True, y=True) -> None:
    """Log scales with a few plain-text labels (mathtext tick labels are slow to draw):
    decades, or 1-2-5 steps when the data span less than two decades. Call after plotting."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullLocator

    def label(v, _):
        e = math.floor(math.log10(v)) if v > 0 else 0
        return f"{v:g}" if -3 <= e <= 3 else f"{v:.0e}".replace("e+0", "e").replace("e-0", "e-")

    for on, axis, setter, lim in ((x, ax.xaxis, ax.set_xscale, ax.get_xlim),
                                  (y, ax.yaxis, ax.set_yscale, ax.get_ylim)):
        if on:
            setter("log")
            lo, hi = lim()
            narrow = lo > 0 and hi / lo < 100
            axis.set_major_locator(LogLocator(base=10, subs=(1, 2, 5) if narrow else (1,),
                                              numticks=8))
            axis.set_major_formatter(FuncFormatter(label))
            axis.set_minor_locator(NullLocator())


def _clip_gap(v):
    v = np.asarray(v, float)
    return np.where(np.isfinite(v), np.maximum(v, GAP_FLOOR_PLOT), np.nan)


def chart_accuracy(res, tr, scenario: str, colours, figdir: Path, stem: str) -> str:
    """Time (log) against relative gap and image error for every backend of one scenario."""
    plt = _plt()
    g = res[res["scenario"] == scenario]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, col, label in ((axes[0], "relative_gap", "relative gap to the Clarabel reference"),
                           (axes[1], "relative_error", "relative image error ||s0 - s0*|| / ||s0*||")):
        medians = []
        for backend, gb in g.groupby("backend", sort=False):
            finals = []
            c = colours[backend]
            first = True
            for _, r in gb.iterrows():
                t = tr[tr["run_id"] == r["run_id"]].sort_values("seconds")
                y = _clip_gap(t[col]) if col == "relative_gap" else t[col].to_numpy(float)
                if len(t) > 1 and np.isfinite(y).sum() > 1:
                    ax.plot(np.maximum(t["seconds"], 1e-4), y, "-", color=c, alpha=0.8, lw=1.2,
                            label=backend if first else None)
                    first = False
                fy = _clip_gap([r[col]])[0] if col == "relative_gap" else r[col]
                finals.append((r["seconds"], fy))
                ax.plot([max(r["seconds"], 1e-4)], [fy], "o" if r["success"] else "x", color=c,
                        ms=6, label=backend if first else None)
                first = False
            medians.append((_nanmedian([f[0] for f in finals]), _nanmedian([f[1] for f in finals])))
        front = pareto_front(medians)
        if front:
            fx = [max(medians[i][0], 1e-4) for i in front]
            fy = [medians[i][1] for i in front]
            ax.step(fx, fy, where="post", color="k", ls="--", lw=1, alpha=0.6)
            ax.plot(fx, fy, "s", mfc="none", mec="k", ms=10, label="Pareto front")
        _log_axes(ax, y=col == "relative_gap")
        ax.set_xlabel("time (s, log)")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7, loc="best")
    fig.suptitle(f"accuracy against time: {scenario}\n(curves: traces; o success, x failure)",
                 fontsize=9)
    fig.tight_layout()
    return _save(fig, figdir, stem)


def chart_convergence(res, tr, scenario: str, colours, figdir: Path, stem: str) -> str:
    """Relative gap (solid) and max violation (dashed) against time, one panel per backend."""
    plt = _plt()
    g = res[res["scenario"] == scenario]
    backends = list(dict.fromkeys(g["backend"]))
    cols = min(4, len(backends))
    rows = math.ceil(len(backends) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.6 * rows), squeeze=False,
                             sharex=True, sharey=True)
    for ax, b in zip(axes.flat, backends):
        for _, r in g[g["backend"] == b].iterrows():
            t = tr[tr["run_id"] == r["run_id"]].sort_values("seconds")
            if len(t):
                x = np.maximum(t["seconds"], 1e-4)
                mk = "o" if len(t) < 3 else None
                ax.plot(x, _clip_gap(t["relative_gap"]), "-", color=colours[b], lw=1, marker=mk)
                ax.plot(x, np.maximum(t["max_violation"], GAP_FLOOR_PLOT), "--", color=colours[b],
                        lw=0.8, alpha=0.6, marker=mk, mfc="none")
            else:
                ax.text(0.5, 0.5, r["status"], transform=ax.transAxes, ha="center", fontsize=8)
        _log_axes(ax)
        ax.set_title(b, fontsize=9)
        ax.grid(True, alpha=0.3)
    for ax in list(axes.flat)[len(backends):]:
        ax.axis("off")
    fig.suptitle(f"convergence: relative gap (solid), max violation (dashed) vs time (s)\n{scenario}",
                 fontsize=9)
    fig.tight_layout()
    return _save(fig, figdir, stem)


def chart_profile(res, colours, figdir: Path, stem: str) -> str:
    from matplotlib.ticker import FuncFormatter

    plt = _plt()
    taus, prof, n_inst = performance_profile(res)
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for b, rho in prof.items():
        ax.step(taus, rho, where="post", color=colours[b], label=b)
    ax.set_xscale("log", base=2)
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("tau: time / fastest successful time on the instance (log2)")
    ax.set_ylabel("fraction of instances solved")
    ax.set_title(f"Dolan-More performance profile ({n_inst} instances)", fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    fig.text(0.01, 0.01, PROFILE_NOTE, fontsize=6.5, wrap=True)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    return _save(fig, figdir, stem)


def _truth(out: Path, problem_key: str):
    p = out / "cache" / "problems" / f"{problem_key}.npz"
    if not p.exists():
        return None
    with np.load(p, allow_pickle=False) as z:
        return z["x_true"] if "x_true" in z.files else None, int(z["n_components"]), \
            tuple(z["image_shape"].tolist()), float(z["I_max"])


def chart_reconstructions(res, out: Path, figdir: Path, stem: str) -> str | None:
    """Truth and each backend's s0 image, one row per (model, black level) (first of the rest)."""
    plt = _plt()
    first = res.iloc[0]
    g = res[(res["scene"] == first["scene"]) & (res["noise"] == first["noise"])
            & (res["lam"] == first["lam"]) & (res["constraints"] == first["constraints"])
            & (res["image"] == first["image"]) & (res["seed"] == first["seed"])
            & (res["tier"] == first["tier"])]
    combos = list(dict.fromkeys(zip(g["model"], g["black_level"])))
    backends = list(dict.fromkeys(g["backend"]))
    if not combos:
        return None
    fig, axes = plt.subplots(len(combos), len(backends) + 1,
                             figsize=(1.7 * (len(backends) + 1), 1.9 * len(combos)), squeeze=False)
    for i, (model, bl) in enumerate(combos):
        gi = g[(g["model"] == model) & (g["black_level"] == bl)]
        truth = _truth(out, gi["problem_key"].iloc[0])
        vmax = truth[3] if truth else 1.0
        for j in range(len(backends) + 1):
            ax = axes[i, j]
            ax.set_xticks([])
            ax.set_yticks([])
            if j == 0:
                img, title = (None, "truth (missing)") if truth is None or truth[0] is None else \
                    (truth[0][0::truth[1]].reshape(truth[2]), "truth")
                ax.set_ylabel(f"{model}\nbl {bl:g}", fontsize=8)
            else:
                b = backends[j - 1]
                rb = gi[gi["backend"] == b]
                img, title = None, f"{b}\n(no x)"
                if len(rb) and rb["x_path"].iloc[0] and truth is not None:
                    xp = out / rb["x_path"].iloc[0]
                    if xp.exists():
                        img = np.load(xp)[0::truth[1]].reshape(truth[2])
                        title = f"{b}\nerr {rb['relative_error'].iloc[0]:.3f}"
                elif len(rb):
                    title = f"{b}\n{rb['status'].iloc[0]}"
            if img is not None:
                ax.imshow(img, cmap="gray", vmin=0, vmax=vmax, interpolation="nearest")
            ax.set_title(title, fontsize=7)
    fig.suptitle(f"reconstructions (s0): {first['scene']}, noise {first['noise']:g}, "
                 f"seed {first['seed']:g}", fontsize=9)
    fig.tight_layout()
    return _save(fig, figdir, stem)


def chart_failure_maps(res, figdir: Path, stem: str, model: str) -> str | None:
    """Success rate (top) and median image error (bottom) over noise level x black level,
    one column per backend (all seeds, lambdas and constraint sets pooled)."""
    plt = _plt()
    g = res[res["model"] == model]
    if g.empty:
        return None
    noise = sorted(g["noise"].unique())
    bls = sorted(g["black_level"].unique())
    backends = list(dict.fromkeys(g["backend"]))
    maps = {}
    for b in backends:
        succ = np.full((len(bls), len(noise)), np.nan)
        err = np.full_like(succ, np.nan)
        for (bl, nz), c in g[g["backend"] == b].groupby(["black_level", "noise"]):
            succ[bls.index(bl), noise.index(nz)] = c["success"].mean()
            err[bls.index(bl), noise.index(nz)] = _nanmedian(c["relative_error"])
        maps[b] = (succ, err)
    errs = np.concatenate([m[1].ravel() for m in maps.values()])
    emax = float(np.nanmax(errs)) if np.isfinite(errs).any() else 1.0
    fig, axes = plt.subplots(2, len(backends), squeeze=False,
                             figsize=(0.6 + (0.55 * len(noise) + 0.5) * len(backends),
                                      1.2 + 0.9 * len(bls)))
    for j, b in enumerate(backends):
        for i, (data, cmap, vmax, fmt) in enumerate(((maps[b][0], "RdYlGn", 1.0, "{:.0%}"),
                                                     (maps[b][1], "viridis_r", emax, "{:.2f}"))):
            ax = axes[i, j]
            ax.imshow(data, cmap=cmap, vmin=0, vmax=max(vmax, 1e-12), aspect="auto")
            for (r, c), v in np.ndenumerate(data):
                dark = np.isfinite(v) and (v / max(vmax, 1e-12) < 0.25 if i == 0 else
                                           v / max(vmax, 1e-12) > 0.6)
                ax.text(c, r, "-" if not np.isfinite(v) else fmt.format(v), ha="center",
                        va="center", fontsize=7, color="w" if dark else "k")
            ax.set_xticks(range(len(noise)), [f"{v:g}" for v in noise], fontsize=6)
            ax.set_yticks(range(len(bls)), [f"{v:g}" for v in bls] if j == 0 else [], fontsize=6)
            if i == 0:
                ax.set_title(b, fontsize=7)
            else:
                ax.set_xlabel("noise", fontsize=7)
        axes[0, 0].set_ylabel("success\nblack level", fontsize=7)
        axes[1, 0].set_ylabel("image error\nblack level", fontsize=7)
    fig.suptitle(f"failure / stability map: model {model}", fontsize=9)
    fig.tight_layout()
    return _save(fig, figdir, stem)


def chart_scaling(res, colours, figdir: Path, stem: str) -> tuple[str, dict]:
    """Median time against unknowns n per backend (and model), log-log, with fitted slopes."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 4.4))
    slopes = {}
    markers = "osD^v<>"
    for (b, model), g in res.groupby(["backend", "model"], sort=False):
        ok = g[g["success"] & g["seconds"].notna()]
        if ok.empty:
            continue
        med = ok.groupby("n")["seconds"].median()
        s = fitted_slope(med.index, med.to_numpy())
        slopes[f"{b} ({model})"] = s
        mk = markers[sorted(res["model"].unique()).index(model) % len(markers)]
        ax.plot(med.index, med.to_numpy(), "-" + mk, color=colours[b],
                label=f"{b} {model}" + (f" slope {s:.2f}" if np.isfinite(s) else ""))
    _log_axes(ax)
    ax.set_xlabel("unknowns n (log)")
    ax.set_ylabel("median time of successful runs (s, log)")
    ax.set_title("scaling: time against problem size (slope = fitted exponent)", fontsize=9)
    ax.grid(True, alpha=0.3)
    if slopes:
        ax.legend(fontsize=6, loc="best")
    else:
        ax.text(0.5, 0.5, "no successful runs", transform=ax.transAxes, ha="center")
    fig.tight_layout()
    return _save(fig, figdir, stem), slopes


# --- report --------------------------------------------------------------------------------
def _fmt(v) -> str:
    if isinstance(v, (float, np.floating)):
        if not np.isfinite(v):
            return "-"
        if v == 0:
            return "0"
        return f"{v:.3g}" if 1e-3 <= abs(v) < 1e4 else f"{v:.2e}"
    return str(v)


def _table(df, cols, rate_cols=()) -> list[list[str]]:
    out = [list(cols)]
    for _, r in df.iterrows():
        out.append([f"{100 * r[c]:.0f}%" if c in rate_cols and np.isfinite(r[c]) else _fmt(r[c])
                    for c in cols])
    return out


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
    colours = _colours(backends)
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
    blocks.append(("table", [["item", "value"]] + [[k, _fmt(v)] for k, v in env.items()]))

    blocks.append(("h", 2, "Scenarios"))
    blocks.append(("table", [["#", "scenario", "n", "m", "reference", "f_ref", "ref seconds"]] + [
        [f"S{i + 1}", s, _fmt(float(res[res.scenario == s]["n"].iloc[0])),
         _fmt(float(res[res.scenario == s]["m"].iloc[0])),
         ", ".join(sorted(set(res[res.scenario == s]["reference_status"].astype(str)))),
         _fmt(_nanmedian(res[res.scenario == s]["f_ref"])),
         _fmt(_nanmedian(refs[refs.scenario == s]["seconds"]))] for i, s in enumerate(scenarios)]))

    blocks.append(("h", 2, "Backends over all scenarios"))
    bt = backend_table(res)
    blocks.append(("table", _table(bt, ["tier", "backend", "runs", "success_rate", "success_low",
                                        "success_mid", "success_high", "sgm_seconds",
                                        "median_error", "crashed", "killed"],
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
    blocks.append(("table", _table(st, ["scenario", "tier", "backend", "runs", "success_rate",
                                        "sgm_seconds", "median_seconds", "median_gap",
                                        "median_violation", "median_error", "median_psnr",
                                        "statuses"], rate_cols=("success_rate",))))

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
                       + [[k, _fmt(v)] for k, v in slopes.items()]))

    md = _render_md(blocks)
    (out / "report.md").write_text(md)
    (out / "report.html").write_text(_render_html(blocks, figdir, meta.get("name", "benchmark")))
    return out / "report.md"


def _ordered(preferred, values) -> list:
    """Distinct ``values`` in the order of ``preferred`` (the benchmark's), others after."""
    present = list(dict.fromkeys(values))
    return [v for v in preferred if v in present] + [v for v in present if v not in preferred]


def _render_md(blocks) -> str:
    lines = []
    for b in blocks:
        if b[0] == "h":
            lines += ["#" * b[1] + " " + b[2], ""]
        elif b[0] == "p":
            lines += [b[1], ""]
        elif b[0] == "list":
            lines += [f"- {item}" for item in b[1]] + [""]
        elif b[0] == "table":
            rows = [[c.replace("|", "/") for c in r] for r in b[1]]
            lines.append("| " + " | ".join(rows[0]) + " |")
            lines.append("|" + "---|" * len(rows[0]))
            lines += ["| " + " | ".join(r) + " |" for r in rows[1:]]
            lines.append("")
        elif b[0] == "img":
            lines += [f"![{b[2]}](figures/{b[1]})", "", f"*{b[2]}* ([SVG](figures/"
                      f"{re.sub(r'.png$', '.svg', b[1])}))", ""]
    return "\n".join(lines)


def _render_html(blocks, figdir: Path, title: str) -> str:
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
             "<style>body{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em}"
             "table{border-collapse:collapse;font-size:12px;margin:0.5em 0}"
             "td,th{border:1px solid #ccc;padding:2px 6px;text-align:left}"
             "img{max-width:100%}figcaption{font-size:12px;color:#444}</style></head><body>"]
    for b in blocks:
        if b[0] == "h":
            parts.append(f"<h{b[1]}>{html.escape(b[2])}</h{b[1]}>")
        elif b[0] == "p":
            parts.append(f"<p>{html.escape(b[1])}</p>")
        elif b[0] == "list":
            parts.append("<ul>" + "".join(f"<li>{html.escape(i)}</li>" for i in b[1]) + "</ul>")
        elif b[0] == "table":
            head = "".join(f"<th>{html.escape(c)}</th>" for c in b[1][0])
            body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>"
                           for r in b[1][1:])
            parts.append(f"<table><tr>{head}</tr>{body}</table>")
        elif b[0] == "img":
            data = base64.b64encode((figdir / b[1]).read_bytes()).decode()
            parts.append(f"<figure><img src='data:image/png;base64,{data}' alt='{html.escape(b[2])}'>"
                         f"<figcaption>{html.escape(b[2])}</figcaption></figure>")
    parts.append("</body></html>")
    return "\n".join(parts)
