"""Charts of a benchmark (matplotlib Agg, PNG and SVG in ``figures/``).

Accuracy against time per scenario (relative gap and image error; iterative traces as
curves, single-answer solvers as points, the Pareto front of the backends marked),
convergence curves, performance profile, reconstructions (truth and each backend, per black
level and model), failure / stability maps (success rate and image error over noise level x
black level), scaling (time against unknowns, log-log, fitted slope). Each ``chart_*``
returns the PNG's file name in ``figdir``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .statistics import fitted_slope, nanmedian, pareto_front, performance_profile

GAP_FLOOR_PLOT = 1e-16  #: relative gaps below this (or negative) are drawn at this value
PROFILE_NOTE = ("With three or more solvers the order of the non-best curves depends on "
                "which solvers are compared: adding or removing a solver can swap them "
                "(the ratios are to the best solver of each instance). Each curve is over the "
                "instances its backend supports (unsupported runs are n/a); samplers are "
                "judged in the verdict instead.")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def colours_of(backends):
    """A tab10 colour per backend."""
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


#: where a run without a finite answer is drawn (the top edge of a log axis)
NO_ANSWER_Y = 1.0


def _clip_gap(v):
    v = np.asarray(v, float)
    return np.where(np.isfinite(v), np.maximum(v, GAP_FLOOR_PLOT), np.nan)


def chart_accuracy(res, tr, scenario: str, colours, figdir: Path, stem: str) -> str:
    """Time (log) against relative gap and image error for every backend of one scenario."""
    plt = _plt()
    g = res[res["scenario"] == scenario]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, col, label in ((axes[0], "relative_gap", "relative gap to the certified reference"),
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
                if r["status"] == "unsupported":
                    continue
                fy = _clip_gap([r[col]])[0] if col == "relative_gap" else r[col]
                t_run = r["seconds"] if np.isfinite(r["seconds"]) else r["time_limit"]
                finals.append((t_run, fy))
                if np.isfinite(fy):
                    marker = "o" if r["success"] else "x"
                else:  # killed or no answer: drawn at its time on the top edge
                    fy, marker = NO_ANSWER_Y, "^" if r["killed"] else "v"
                ax.plot([max(t_run, 1e-4)], [fy], marker, color=c, ms=6,
                        label=backend if first else None)
                first = False
            medians.append((nanmedian([f[0] for f in finals]), nanmedian([f[1] for f in finals])))
        front = pareto_front(medians)
        if front:
            fx = [max(medians[i][0], 1e-4) for i in front]
            fy = [medians[i][1] for i in front]
            ax.step(fx, fy, where="post", color="k", ls="--", lw=1, alpha=0.6)
            ax.plot(fx, fy, "s", mfc="none", mec="k", ms=10, label="Pareto front")
        if col == "relative_gap":
            for tol in sorted(set(g["tier_tol"].dropna())):
                ax.axhline(tol, color="0.3", ls=":", lw=1.2, label=f"tier threshold {tol:g}")
        _log_axes(ax, y=col == "relative_gap")
        ax.set_xlabel("time (s, log)")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    na = sorted(set(g[g["status"] == "unsupported"]["backend"]))
    if na:
        axes[0].text(0.01, 0.01, "unsupported (not run): " + ", ".join(na),
                     transform=axes[0].transAxes, fontsize=7, va="bottom")
    axes[0].legend(fontsize=7, loc="best")
    fig.suptitle(f"accuracy against time: {scenario}\n(curves: traces; o success, x failure, "
                 f"^ killed, v no answer: at the run's time on the top edge)", fontsize=9)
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
        ax.set_xlabel("time (s, log)", fontsize=8)
        ax.set_ylabel("gap (solid), violation (dashed)", fontsize=8)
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


def chart_reconstructions(res, out: Path, figdir: Path, stem: str,
                          scene: str | None = None) -> str | None:
    """Truth and each backend's s0 image of one scene (default: the first), one row per
    (model, black level); the first value of every other grid axis."""
    plt = _plt()
    if scene is not None:
        res = res[res["scene"] == scene]
    if not len(res):
        return None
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
            err[bls.index(bl), noise.index(nz)] = nanmedian(c["relative_error"])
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
