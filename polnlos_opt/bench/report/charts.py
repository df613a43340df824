"""Charts of a benchmark (matplotlib Agg, PNG and SVG in ``figures/``).

Accuracy against time per scenario (relative gap and image error; iterative traces as
curves, single-answer solvers as points, the Pareto front of the backends marked),
convergence curves, performance profile, reconstructions (truth and each backend, per black
level and model), failure / stability maps (success rate and image error over noise level x
black level), scaling (time against unknowns, log-log, fitted slope). Each ``chart_*``
returns the PNG's file name in ``figdir``.

Every backend has its own colour, line style and marker (:func:`styles_of`), so curves that
lie on top of each other stay distinguishable; :func:`overlapping_curves` finds them, and the
charts say so in a note. Figures are at most :data:`FIG_MAX_WIDTH_IN` wide at :data:`DPI`, the
HTML page's content width, so their text is shown at its drawn size (no smaller than 7 pt,
about 11 px).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ...outputs import pyplot as _plt
from .statistics import fitted_slope, nanmedian, pareto_front, performance_profile

GAP_FLOOR_PLOT = 1e-16  #: relative gaps below this (or negative) are drawn at this value
DPI = 110  #: PNG resolution, pixels per inch
FIG_MAX_WIDTH_IN = 9.6  #: widest figure (in); at DPI this is the report page's content width
LINESTYLES = ("-", "--", "-.", ":")
#: per-backend markers; o, x, ^, v and s mean run outcomes and the Pareto front in chart_accuracy
MARKERS = ("D", "P", "*", "h", "<", ">", "p", "d", "H", "8")
PROFILE_NOTE = ("With three or more solvers the order of the non-best curves depends on "
                "which solvers are compared: adding or removing a solver can swap them "
                "(the ratios are to the best solver of each instance). Each curve is over the "
                "instances its backend supports (unsupported runs are n/a); samplers are "
                "judged in the verdict instead.")


def colours_of(backends):
    """A tab10 colour per backend."""
    plt = _plt()
    cmap = plt.get_cmap("tab10")
    return {b: cmap(i % 10) for i, b in enumerate(backends)}


def styles_of(backends) -> dict:
    """Per backend the matplotlib keywords color, ls, marker and markevery: colours, line
    styles and markers all differ between neighbours in the list, and each backend's markers
    sit at its own offset along a curve, so identical curves still show every backend."""
    colours = colours_of(backends)
    return {b: {"color": colours[b], "ls": LINESTYLES[i % len(LINESTYLES)],
                "marker": MARKERS[i % len(MARKERS)], "markevery": (0.03 + 0.09 * (i % 10), 0.25)}
            for i, b in enumerate(backends)}


def overlapping_curves(curves: dict, rtol: float = 1e-3, min_fraction: float = 0.8) -> list:
    """Pairs of curves drawn (almost) on top of each other.

    ``curves``: name -> (x, y) arrays with x increasing (steps or polylines; log-spaced x is
    fine). Both are sampled as step functions on the union of their x values inside the
    common x range; a pair overlaps when ``|ya - yb| <= rtol * max(|ya|, |yb|, 1e-300)`` at
    ``min_fraction`` of those samples or more and the common range is at least half of the
    wider one (in log x when every x > 0). Returns (a, b, fraction) with fraction in [0, 1].
    """
    names = list(curves)
    prepared = {}
    for n in names:
        x, y = (np.asarray(v, float) for v in curves[n])
        ok = np.isfinite(x) & np.isfinite(y)
        if ok.sum() >= 1:
            prepared[n] = (x[ok], y[ok])
    out = []
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            if a not in prepared or b not in prepared:
                continue
            (xa, ya), (xb, yb) = prepared[a], prepared[b]
            logx = min(xa.min(), xb.min()) > 0
            tx = np.log if logx else (lambda v: v)
            lo, hi = max(xa.min(), xb.min()), min(xa.max(), xb.max())
            wide = max(tx(max(xa.max(), xb.max())) - tx(min(xa.min(), xb.min())), 0.0)
            if hi < lo or (wide > 0 and (tx(hi) - tx(lo)) < 0.5 * wide):
                continue
            grid = np.union1d(xa, xb)
            grid = grid[(grid >= lo) & (grid <= hi)]
            va = ya[np.clip(np.searchsorted(xa, grid, side="right") - 1, 0, len(xa) - 1)]
            vb = yb[np.clip(np.searchsorted(xb, grid, side="right") - 1, 0, len(xb) - 1)]
            same = np.abs(va - vb) <= rtol * np.maximum(np.maximum(np.abs(va), np.abs(vb)), 1e-300)
            frac = float(same.mean()) if grid.size else 0.0
            if frac >= min_fraction:
                out.append((a, b, frac))
    return out


def overlap_note(pairs, what: str = "curves") -> str:
    """One sentence naming the overlapping pairs ('' when there are none)."""
    if not pairs:
        return ""
    said = "; ".join(f"{a} and {b}" + ("" if f >= 0.999 else f" (over {100 * f:.0f}% of it)")
                     for a, b, f in pairs)
    return (f"Overlapping {what} (drawn on top of each other; told apart by line style and "
            f"marker): {said}.")


def _save(fig, figdir: Path, stem: str, tight: bool = True) -> str:
    """``fig`` (laid out tight, unless its margins are set) as PNG and SVG; the PNG's name."""
    if tight:
        fig.tight_layout()
    figdir.mkdir(parents=True, exist_ok=True)
    fig.savefig(figdir / f"{stem}.png", dpi=DPI)
    fig.savefig(figdir / f"{stem}.svg")
    _plt().close(fig)
    return f"{stem}.png"


def _log_label(v, _):
    """A log axis's plain-text tick label (module-level: figures are pickled)."""
    e = math.floor(math.log10(v)) if v > 0 else 0
    return f"{v:g}" if -3 <= e <= 3 else f"{v:.0e}".replace("e+0", "e").replace("e-0", "e-")


def _plain_label(v, _):
    return f"{v:g}"


def _log_axes(ax, x=True, y=True) -> None:
    """Log scales with a few plain-text labels (mathtext tick labels are slow to draw):
    decades, or 1-2-5 steps when the data span less than two decades. Call after plotting."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullLocator

    label = _log_label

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


def chart_accuracy(res, tr, scenario: str, styles, figdir: Path, stem: str) -> tuple[str, str]:
    """Time (log) against relative gap and image error for every backend of one scenario.

    Returns (PNG name, note on overlapping traces or '')."""
    plt = _plt()
    g = res[res["scenario"] == scenario]
    fig, axes = plt.subplots(1, 2, figsize=(FIG_MAX_WIDTH_IN, 4.4))
    notes = []
    for ax, col, label in ((axes[0], "relative_gap", "relative gap to the certified reference"),
                           (axes[1], "relative_error", "relative image error ||s0 - s0*|| / ||s0*||")):
        medians, curves = [], {}
        for backend, gb in g.groupby("backend", sort=False):
            finals = []
            st = styles[backend]
            c = st["color"]
            legend = iter([backend])  # the backend's name on the first line it draws
            for _, r in gb.iterrows():
                t = tr[tr["run_id"] == r["run_id"]].sort_values("seconds")
                y = _clip_gap(t[col]) if col == "relative_gap" else t[col].to_numpy(float)
                if len(t) > 1 and np.isfinite(y).sum() > 1:
                    x = np.maximum(t["seconds"].to_numpy(float), 1e-4)
                    curves.setdefault(backend, (x, y))
                    ax.plot(x, y, color=c, ls=st["ls"], marker=st["marker"],
                            markevery=st["markevery"], ms=4, alpha=0.85, lw=1.2,
                            label=next(legend, None))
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
                        label=next(legend, None))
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
        note = overlap_note(overlapping_curves(curves, rtol=1e-3), f"traces of the {col}")
        if note:
            notes.append(note)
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
    return _save(fig, figdir, stem), " ".join(notes)


def chart_convergence(res, tr, scenario: str, styles, figdir: Path, stem: str) -> str:
    """Relative gap (solid) and max violation (dashed) against time, one panel per backend."""
    plt = _plt()
    g = res[res["scenario"] == scenario]
    backends = list(dict.fromkeys(g["backend"]))
    cols = min(4, len(backends))
    rows = math.ceil(len(backends) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(FIG_MAX_WIDTH_IN * cols / 4, 2.6 * rows),
                             squeeze=False, sharex=True, sharey=True)
    for ax, b in zip(axes.flat, backends):
        for _, r in g[g["backend"] == b].iterrows():
            t = tr[tr["run_id"] == r["run_id"]].sort_values("seconds")
            if len(t):
                x = np.maximum(t["seconds"], 1e-4)
                mk = "o" if len(t) < 3 else None
                ax.plot(x, _clip_gap(t["relative_gap"]), "-", color=styles[b]["color"], lw=1,
                        marker=mk)
                ax.plot(x, np.maximum(t["max_violation"], GAP_FLOOR_PLOT), "--",
                        color=styles[b]["color"],
                        lw=0.8, alpha=0.6, marker=mk, mfc="none")
            else:
                ax.text(0.5, 0.5, r["status"], transform=ax.transAxes, ha="center", fontsize=8)
        ax.set_title(b, fontsize=9)
        ax.tick_params(labelsize=7)
        ax.grid(True, alpha=0.3)
    _log_axes(axes.flat[0])  # shared axes: one set of locators serves every panel
    for ax in axes[-1]:
        ax.set_xlabel("time (s, log)", fontsize=8)
    for ax in axes[:, 0]:
        ax.set_ylabel("gap (solid),\nviolation (dashed)", fontsize=7)
    for ax in axes.flat:
        ax.label_outer()  # tick labels on the outer panels only (the axes are shared)
    for ax in list(axes.flat)[len(backends):]:
        ax.axis("off")
    fig.suptitle(f"convergence: relative gap (solid), max violation (dashed) vs time (s)\n{scenario}",
                 fontsize=9)
    # fixed margins instead of tight_layout (which measured 36 of the report's 222 s under
    # the profiler: it lays out every tick label of every panel twice)
    fig.subplots_adjust(left=0.08, right=0.99, bottom=0.5 / (2.6 * rows) + 0.04,
                        top=1 - 0.8 / (2.6 * rows) - 0.02, wspace=0.08, hspace=0.35)
    return _save(fig, figdir, stem, tight=False)


def chart_profile(res, styles, figdir: Path, stem: str) -> tuple[str, str]:
    """The Dolan-More performance profile; returns (PNG name, note on overlapping curves or '').

    A curve identical to an earlier one is labelled ``name (= other)`` in the legend."""
    from matplotlib.ticker import FuncFormatter

    plt = _plt()
    taus, prof, n_inst = performance_profile(res)
    pairs = overlapping_curves({b: (taus, rho) for b, rho in prof.items()}, rtol=1e-12,
                               min_fraction=0.9)
    same_as = {}
    for a, b, frac in pairs:
        if frac >= 0.999:
            same_as.setdefault(b, a)
    fig, ax = plt.subplots(figsize=(7.5, 4.4))
    for b, rho in prof.items():
        st = styles[b]
        ax.step(taus, rho, where="post", color=st["color"], ls=st["ls"], marker=st["marker"],
                markevery=st["markevery"], ms=5, lw=1.4,
                label=b + (f" (= {same_as[b]})" if b in same_as else ""))
    ax.set_xscale("log", base=2)
    ax.xaxis.set_major_formatter(FuncFormatter(_plain_label))
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("tau: time / fastest successful time on the instance (log2)")
    ax.set_ylabel("fraction of instances solved")
    ax.set_title(f"Dolan-More performance profile ({n_inst} instances)", fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7.5, loc="lower right")
    return _save(fig, figdir, stem), overlap_note(pairs)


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
    ncols = len(backends) + 1
    panel = min(1.7, FIG_MAX_WIDTH_IN / ncols)  # in: the titles stay at their drawn size
    fig, axes = plt.subplots(len(combos), ncols, figsize=(panel * ncols, (panel + 0.45)
                                                          * len(combos) + 0.4), squeeze=False)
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
            ax.set_title(title, fontsize=8)
    reg = str(first.get("regulariser") or "")
    weight = (f" ({first['weight_rule']} {first['weight']:.3g})"
              if reg and first.get("weight") == first.get("weight") else "")
    fig.suptitle(f"reconstructions (s0): {first['scene']}, noise {first['noise']:g}, "
                 f"seed {first['seed']:g}" + (f", {reg}{weight}" if reg else ""), fontsize=9)
    return _save(fig, figdir, stem)


def chart_uncertainty(res, out: Path, figdir: Path, stem: str) -> str | None:
    """Uncertainty maps of every sampler run that saved them (``<x_path>.uq.npz`` beside its
    posterior mean): s0 posterior mean, std, 90% interval width and where the truth falls
    outside its interval, one row per run."""
    rows = []
    for _, r in res.iterrows():
        xp = str(r.get("x_path") or "")
        if not xp or not (out / xp).with_suffix(".uq.npz").exists():
            continue
        truth = _truth(out, r["problem_key"])
        if truth is None:
            continue
        with np.load((out / xp).with_suffix(".uq.npz")) as z:
            uq = {k: z[k] for k in z.files}
        if not {"posterior_std", "lower_90", "upper_90"} <= set(uq):
            continue
        rows.append((r, truth, np.load(out / xp), uq))
    if not rows:
        return None
    plt = _plt()
    fig, axes = plt.subplots(len(rows), 4, figsize=(7.2, 1.9 * len(rows) + 0.4), squeeze=False)
    for i, (r, (x_true, c, shape, I_max), mean, uq) in enumerate(rows):
        lo, hi = uq["lower_90"][0::c], uq["upper_90"][0::c]
        panels = [("posterior mean", mean[0::c], "gray", (0, I_max)),
                  ("std", uq["posterior_std"][0::c], "magma", (0, None)),
                  ("90% width", hi - lo, "magma", (0, None))]
        if x_true is not None:
            t = x_true[0::c]
            miss = (t < lo) | (t > hi)
            panels.append((f"truth outside ({miss.mean():.0%})", miss * 1.0, "Reds", (0, 1)))
        for j, ax in enumerate(axes[i]):
            ax.set_xticks([])
            ax.set_yticks([])
            if j >= len(panels):
                continue
            name, img, cmap, (vmin, vmax) = panels[j]
            im = ax.imshow(np.reshape(img, shape), cmap=cmap, vmin=vmin, vmax=vmax,
                           interpolation="nearest")
            fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
            ax.set_title(name, fontsize=8)
        axes[i, 0].set_ylabel(f"{r['backend']}\n{r['scene']} {r['model']}\nbl "
                              f"{r['black_level']:g}", fontsize=7)
    fig.suptitle("uncertainty maps (s0) of the sampler runs", fontsize=9)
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
                             figsize=(min(FIG_MAX_WIDTH_IN,
                                          0.6 + (0.55 * len(noise) + 0.5) * len(backends)),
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
            ax.set_xticks(range(len(noise)), [f"{v:g}" for v in noise], fontsize=7)
            ax.set_yticks(range(len(bls)), [f"{v:g}" for v in bls] if j == 0 else [], fontsize=7)
            if i == 0:
                ax.set_title(b, fontsize=7)
            else:
                ax.set_xlabel("noise", fontsize=7)
        axes[0, 0].set_ylabel("success\nblack level", fontsize=7)
        axes[1, 0].set_ylabel("image error\nblack level", fontsize=7)
    fig.suptitle(f"failure / stability map: model {model}", fontsize=9)
    return _save(fig, figdir, stem)


def chart_scaling(res, styles, figdir: Path, stem: str) -> tuple[str, dict]:
    """Median time against unknowns n per backend (and model), log-log, with fitted slopes."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.5, 4.4))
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
        ax.plot(med.index, med.to_numpy(), mk, ls=styles[b]["ls"], color=styles[b]["color"],
                label=f"{b} {model}" + (f" slope {s:.2f}" if np.isfinite(s) else ""))
    _log_axes(ax)
    ax.set_xlabel("unknowns n (log)")
    ax.set_ylabel("median time of successful runs (s, log)")
    ax.set_title("scaling: time against problem size (slope = fitted exponent)", fontsize=9)
    ax.grid(True, alpha=0.3)
    if slopes:
        ax.legend(fontsize=7, loc="best")
    else:
        ax.text(0.5, 0.5, "no successful runs", transform=ax.transAxes, ha="center")
    return _save(fig, figdir, stem), slopes
