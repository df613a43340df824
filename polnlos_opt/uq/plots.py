"""Figures and tables of posterior samples (matplotlib, Agg; no corner package needed).

* :func:`posterior_maps`: intensity (s0) images of the truth, posterior mean, standard
  deviation, the highest-density interval's bounds and width (one-sided at 0 and I_max), and
  where the truth falls outside its interval (the uncertainty maps).
* :func:`region_maps`: the same maps for a MAP-based region (MAP, local interval bounds and
  width, misses).
* :func:`corner_plot`: pairwise 2-D histograms and 1-D marginals of a few unknowns.
* :func:`trace_plot`: per-chain traces of a few unknowns.
* :func:`coverage_table`: credible-interval coverage per level with its binomial error (markdown).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..outputs import atomic_write, pyplot
from .diagnostics import LEVELS, credible_interval

plt = pyplot()


def _save(fig, path):
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=110, bbox_inches="tight")
    return fig


def posterior_maps(samples: np.ndarray, problem, path=None, level: float = 0.9, title: str = ""):
    """s0 maps (image_shape) of truth, mean, std, interval bounds and width; samples (S, n)."""
    s0 = np.asarray(samples)[:, 0::problem.n_components]
    lo, hi = credible_interval(s0, level, np.zeros(s0.shape[1]),
                               np.full(s0.shape[1], problem.I_max))
    return _s0_maps(problem, s0.mean(0), s0.std(0), lo, hi, level, title, path)


def summary_maps(problem, mean: np.ndarray, std: np.ndarray, lower: np.ndarray,
                 upper: np.ndarray, path=None, level: float = 0.9, title: str = ""):
    """The maps of :func:`posterior_maps` from per-unknown summaries (n,) instead of draws
    (a Richardson-Romberg extrapolation, :mod:`.extrapolate`, has no draws): s0 of the
    truth, mean, std, interval bounds and width, and where the truth falls outside."""
    c = problem.n_components
    return _s0_maps(problem, np.asarray(mean)[0::c], np.asarray(std)[0::c],
                    np.asarray(lower)[0::c], np.asarray(upper)[0::c], level, title, path)


def _s0_maps(problem, mean, std, lo, hi, level, title, path):
    """Panels of s0 (n_pixels,) summaries: truth, mean, std, bounds, width, truth outside."""
    panels = [("posterior mean", mean), ("posterior std", std), (f"{level:.0%} lower", lo),
              (f"{level:.0%} upper", hi), (f"{level:.0%} width", hi - lo)]
    if problem.x_true is not None:
        truth = problem.x_true[0::problem.n_components]
        panels.insert(0, ("truth", truth))
        outside = (truth < lo) | (truth > hi)
        panels.append((f"truth outside {level:.0%} ({outside.mean():.0%})", outside * 1.0))
    return _draw_maps(panels, problem, title, path)


def region_maps(problem, x_map: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                path=None, level: float = 0.9, title: str = "", truth=None):
    """The uncertainty maps of a MAP-based region (:mod:`.map_region`): s0 of the truth, the
    MAP, the local interval's bounds and width (n_pixels,) and where the truth falls outside.
    ``truth`` (n_pixels,) overrides the truth's s0 the misses are judged on (superpixels:
    their mean)."""
    c = problem.n_components
    tag = f"{level:.0%} local"
    panels = [("MAP", np.asarray(x_map)[0::c]), (f"{tag} lower", lower),
              (f"{tag} upper", upper), (f"{tag} width", upper - lower)]
    if problem.x_true is not None:
        panels.insert(0, ("truth", problem.x_true[0::c]))
        judged = problem.x_true[0::c] if truth is None else np.asarray(truth)
        outside = ~((judged >= lower) & (judged <= upper))
        panels.append((f"truth outside ({outside.mean():.0%})", outside * 1.0))
    return _draw_maps(panels, problem, title, path)


def _draw_maps(panels, problem, title, path):
    """One row of s0 images: grey for values (0..I_max), magma for spreads, red for misses."""
    shape = problem.image_shape or (problem.n_pixels,)
    if len(shape) == 1:
        shape = (1, shape[0])
    fig, axes = plt.subplots(1, len(panels), figsize=(2.6 * len(panels), 2.8), squeeze=False)
    for ax, (name, img) in zip(axes[0], panels):
        spread = name.startswith("posterior std") or name.endswith("width")
        miss = name.startswith("truth outside")
        im = ax.imshow(np.reshape(img, shape), cmap="Reds" if miss else "magma" if spread
                       else "gray", vmin=0, vmax=1 if miss else None if spread
                       else problem.I_max)
        ax.set_title(name, fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
    if title:
        fig.suptitle(title, fontsize=10)
    return _save(fig, path)


def corner_plot(samples: np.ndarray, indices, labels=None, truth=None, path=None, bins: int = 40):
    """Corner plot of ``samples[:, indices]``; ``truth`` (n,) marks the true values."""
    idx = list(indices)
    k = len(idx)
    if k < 1:
        raise ValueError("indices: give at least one unknown")
    labels = labels or [f"x[{i}]" for i in idx]
    X = np.asarray(samples)[:, idx]
    fig, axes = plt.subplots(k, k, figsize=(2.2 * k, 2.2 * k), squeeze=False)
    for r in range(k):
        for c in range(k):
            ax = axes[r, c]
            if c > r:
                ax.axis("off")
                continue
            if r == c:
                ax.hist(X[:, r], bins=bins, color="0.3", histtype="step", density=True)
                if truth is not None:
                    ax.axvline(truth[idx[r]], color="tab:red", lw=1)
                ax.set_yticks([])
            else:
                ax.hist2d(X[:, c], X[:, r], bins=bins, cmap="Greys")
                if truth is not None:
                    ax.plot(truth[idx[c]], truth[idx[r]], "+", color="tab:red", ms=8)
            if r == k - 1:
                ax.set_xlabel(labels[c], fontsize=8)
            if c == 0 and r > 0:
                ax.set_ylabel(labels[r], fontsize=8)
            ax.tick_params(labelsize=6)
    return _save(fig, path)


def trace_plot(chains: np.ndarray, indices, labels=None, path=None):
    """Traces of ``chains[:, :, i]`` for i in ``indices``; chains (n_chains, n_draws, n)."""
    idx = list(indices)
    labels = labels or [f"x[{i}]" for i in idx]
    fig, axes = plt.subplots(len(idx), 1, figsize=(7, 1.6 * len(idx)), sharex=True, squeeze=False)
    for ax, i, lab in zip(axes[:, 0], idx, labels):
        for ch in range(chains.shape[0]):
            ax.plot(chains[ch, :, i], lw=0.5, alpha=0.8)
        ax.set_ylabel(lab, fontsize=8)
        ax.tick_params(labelsize=6)
    axes[-1, 0].set_xlabel("draw")
    return _save(fig, path)


def coverage_table(rows, levels=LEVELS, path=None) -> str:
    """Markdown table: one row per dict {"label", "coverage": {level: frac}, "n": checks}."""
    head = "| run | checks | " + " | ".join(f"{lv:.0%} (nominal)" for lv in levels) + " |"
    lines = [head, "|" + "---|" * (2 + len(levels))]
    for row in rows:
        n = int(row["n"])
        cells = []
        for lv in levels:
            p = row["coverage"].get(float(lv), float("nan"))
            err = np.sqrt(lv * (1 - lv) / n) if n > 0 else float("nan")
            cells.append(f"{p:.3f} ± {err:.3f}")
        lines.append(f"| {row['label']} | {n} | " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n\n± is the binomial standard error at the nominal level.\n"
    if path is not None:
        atomic_write(path, text)
    return text
