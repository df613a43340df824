"""The files ``polnlos uq --out`` writes: summary.json, the posterior maps, corner and trace
plots, the coverage table and posterior_summary.npz, for a sampler's draws, for extrapolated
summaries and for the MAP-based region."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..outputs import atomic_write, save_arrays, save_png
from .jsonio import dumps


def _trace_picks(problem, std: np.ndarray) -> list[int]:
    """The s0 unknowns of the largest, median and smallest posterior std (trace, corner)."""
    s0_idx = np.arange(0, problem.n, problem.n_components)
    order = s0_idx[np.argsort(std[s0_idx])]
    return sorted({int(order[-1]), int(order[len(order) // 2]), int(order[0])})


def _summary_json(out_dir, summary: dict) -> tuple[Path, list[Path]]:
    """(folder, [its summary.json]): ``out_dir`` created and the summary written first."""
    out = Path(out_dir)
    atomic_write(out / "summary.json", dumps(summary, indent=1))
    return out, [out / "summary.json"]


def _save_figures(out: Path, summary: dict, n: int, written: list, figures, arrays: dict,
                  label: str | None = None) -> list[str]:
    """Save (name, figure) pairs, the coverage table (of ``n`` unknowns, its row ``label``,
    default "<sampler> on <scene>") and ``arrays`` as posterior_summary.npz into ``out``,
    appending to ``written``; returns every path written."""
    from ..uq import plots

    for name, fig in figures:
        save_png(fig, out / name, 110, bbox_inches="tight")
        written.append(out / name)
    if summary.get("coverage"):
        plots.coverage_table([{"label": label or f"{summary['sampler']} on {summary['scene']}",
                               "coverage": summary["coverage"], "n": n}],
                             path=out / "coverage.md")
        written.append(out / "coverage.md")
    written.append(save_arrays(out / "posterior_summary.npz", arrays))
    return [str(p) for p in written]


def write_extrapolated_outputs(out_dir, summary: dict, ex) -> list[str]:
    """summary.json, and when extrapolated: posterior_maps.png (from the extrapolated
    summaries), trace.png (the fine run's chains), coverage.md and posterior_summary.npz
    (mean, std, lower_90, upper_90: extrapolated)."""
    from ..uq import plots

    out, written = _summary_json(out_dir, summary)
    if not ex.info.get("combined"):
        return [str(p) for p in written]
    problem = ex.runs[0].posterior.problem
    lo, hi = ex.intervals[0.9]
    picks = _trace_picks(problem, ex.std)
    title = f"{summary['sampler']}, MY widths {ex.widths[0]:g} and {ex.widths[1]:g}"
    return _save_figures(out, summary, problem.n, written, [
        ("posterior_maps.png", plots.summary_maps(problem, ex.mean, ex.std, lo, hi, title=title)),
        ("trace.png", plots.trace_plot(ex.runs[0].chains.chains, picks))],
        dict(mean=ex.mean, std=ex.std, lower_90=lo, upper_90=hi,
             method=np.array(summary["interval"])))


def write_region_outputs(out_dir, summary: dict, region) -> list[str]:
    """summary.json, and for a certified region posterior_maps.png (MAP, 90% local interval,
    misses), coverage.md and posterior_summary.npz (map; s0_lower_<L>, s0_upper_<L> per
    pixel for L = 50, 90, 95), every file labelled as the approximate MAP-based region."""
    from ..uq import plots

    out, written = _summary_json(out_dir, summary)
    if not region.certified or 0.9 not in region.levels:
        return [str(p) for p in written]
    lo, hi = region.bounds(0.9)
    fig = plots.region_maps(region.problem, region.x_map, lo, hi, level=0.9,
                            truth=region.truth_s0, title=f"{summary['scene']}: {summary['method']}")
    arrays = {"map": region.x_map, "method": np.array(summary["method"])}
    for lev, row in region.levels.items():
        tag = int(round(100 * lev))
        arrays[f"s0_lower_{tag}"], arrays[f"s0_upper_{tag}"] = row["lower"], row["upper"]
    return _save_figures(out, summary, region.info["n_pixels"], written,
                         [("posterior_maps.png", fig)], arrays,
                         f"map-region ({summary['method']}) on {summary['scene']}"
                         f", s0 per {'pixel' if region.superpixel == 1 else 'superpixel'}")


def write_outputs(out_dir, summary: dict, res) -> list[str]:
    """Write summary.json, posterior_maps.png, corner.png, trace.png, coverage.md and
    posterior_summary.npz (mean, std, 90% interval) into ``out_dir``; returns the paths."""
    from ..uq import plots
    from ..uq.diagnostics import credible_interval

    out, written = _summary_json(out_dir, summary)
    flat = res.chains.flat
    if flat.shape[0] == 0:
        return [str(p) for p in written]
    problem = res.posterior.problem
    std = flat.std(0)
    picks = _trace_picks(problem, std)
    lo, hi = credible_interval(flat, 0.9, *problem.constraint_set.entry_bounds(problem.n))
    return _save_figures(out, summary, problem.n, written, [
        ("posterior_maps.png", plots.posterior_maps(flat, problem)),
        ("corner.png", plots.corner_plot(flat, picks, truth=problem.x_true)),
        ("trace.png", plots.trace_plot(res.chains.chains, picks))],
        dict(mean=flat.mean(0), std=std, lower_90=lo, upper_90=hi))
