"""Shared plumbing of the experiments: argument parsing, solving, atomic table writing."""

from __future__ import annotations

import argparse
import csv
import json
import os
from pathlib import Path

import numpy as np

import forward
from polnlos_opt import backends as solvers

RESULTS = Path(__file__).resolve().parent.parent / "results"


def parser(description: str) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--scene", default="thesis", help="built-in scene or TOML file")
    ap.add_argument("--quick", action="store_true", help="tiny scene, fewer settings (smoke run)")
    ap.add_argument("--out", default=str(RESULTS), help="directory for tables and figures")
    ap.add_argument("--backend", default="clarabel")
    ap.add_argument("--time-limit", type=float, default=300.0)
    return ap


def bench_parser(doc: str, *, quick: str, time_limit: float) -> argparse.ArgumentParser:
    """The flags every benchmark script shares: ``--quick`` (a smoke run, ``quick`` says
    which), ``--out`` (the folder of its tables) and ``--time-limit`` (per run, s); the
    description is the first line of the script's docstring ``doc``."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help=quick)
    ap.add_argument("--out", default=str(RESULTS), help="directory for tables and figures")
    ap.add_argument("--time-limit", type=float, default=time_limit, help="per run, s")
    return ap


def scene_of(args) -> forward.Scene:
    return forward.load_scene("tiny" if args.quick else args.scene)


def solve(problem, backend: str, time_limit: float):
    """Run a backend and the independent checks; returns (Result, evaluate dict)."""
    res = solvers.run(problem, backend, solvers.SolverOptions(time_limit=time_limit))
    ev = problem.evaluate(res.x) if np.all(np.isfinite(res.x)) else {}
    return res, ev


def write_table(rows: list[dict], path: Path) -> Path:
    """Write rows as CSV atomically (temporary file, then rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    keys = list(dict.fromkeys(k for r in rows for k in r))
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, path)
    return path


def read_table(path: Path, text_columns=()) -> list[dict]:
    """Rows of a CSV written by :func:`write_table`: numbers as floats (except
    ``text_columns``), empty cells dropped."""
    def value(k, v):
        if k in text_columns:
            return v
        try:
            return float(v)
        except ValueError:
            return v

    with Path(path).open() as f:
        return [{k: value(k, v) for k, v in r.items() if v != ""} for r in csv.DictReader(f)]


def write_text(text: str, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
    return path


def markdown_table(rows: list[dict], keys: list[str], fmt: dict | None = None) -> str:
    fmt = fmt or {}
    head = "| " + " | ".join(keys) + " |\n|" + "---|" * len(keys) + "\n"
    body = ""
    for r in rows:
        cells = []
        for k in keys:
            v = r.get(k, "")
            cells.append(fmt[k].format(v) if k in fmt and isinstance(v, (int, float)) else str(v))
        body += "| " + " | ".join(cells) + " |\n"
    return head + body


def save_figure(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp" + path.suffix)
    fig.savefig(tmp, dpi=110)
    os.replace(tmp, path)
    return path


def image_grid(rows: list, path: Path, *, panel=(2.2, 2.2), vmax=None, fontsize: int = 8,
               row_labels=None) -> Path:
    """Save a grid of images, one list of (title, image or None) per row: grey images on
    [0, vmax] (``vmax`` one number, one per row, or None for each image's own range), RGB
    images as they are; a missing image leaves its titled panel empty. ``panel`` (w, h) is
    one panel's size in inches; ``row_labels`` name the rows on the left."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ncols = max(len(r) for r in rows)
    fig, axes = plt.subplots(len(rows), ncols, figsize=(panel[0] * ncols, panel[1] * len(rows)),
                             squeeze=False)
    for i, row in enumerate(rows):
        top = vmax[i] if isinstance(vmax, (list, tuple)) else vmax
        for j, ax in enumerate(axes[i]):
            ax.set_xticks([])
            ax.set_yticks([])
            if j >= len(row):
                ax.axis("off")
                continue
            title, img = row[j]
            if img is not None:
                ax.imshow(img, **({} if np.ndim(img) == 3 else
                                  {"cmap": "gray", "vmin": 0, "vmax": top}))
            ax.set_title(title, fontsize=fontsize)
        if row_labels is not None:
            axes[i, 0].set_ylabel(row_labels[i], fontsize=fontsize + 1)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
    return path


def dump_json(obj, path: Path) -> Path:
    return write_text(json.dumps(obj, indent=2, default=float), path)


def seed_statistics(build, *, lams, seeds: int, backend: str = "admm", tol: float = 1e-6,
                    time_limit: float = 300.0, keep=None) -> dict:
    """Oracle weight on seed 0, then every seed at that weight: the error statistics of one
    configuration, with every solver status (a run that is not ``optimal`` is never averaged).

    ``build(seed, lam)`` returns a Problem. ``keep(problem, x)`` (optional) adds per-seed
    values (returned as lists under their keys). Returns lam_oracle, err_mean/min/max/std,
    psnr_mean, seconds (median), n_ok, statuses, and ``first`` = (problem, x) of seed 0.
    """
    import time

    opts = solvers.SolverOptions(tol=tol, time_limit=time_limit)
    best = None
    for lam in lams:
        p = build(0, lam)
        res = solvers.run(p, backend, opts)
        if res.status == "optimal":
            e = p.relative_error(res.x)
            if best is None or e < best[0]:
                best = (e, lam)
    out = {"lam_oracle": np.nan, "err_mean": np.nan, "err_min": np.nan, "err_max": np.nan,
           "err_std": np.nan, "psnr_mean": np.nan, "seconds": np.nan, "n_ok": 0,
           "statuses": "no weight solved", "first": None}
    if best is None:
        return out
    errs, psnrs, secs, statuses, extra = [], [], [], [], {}
    for seed in range(seeds):
        p = build(seed, best[1])
        t0 = time.perf_counter()
        res = solvers.run(p, backend, opts)
        sec = time.perf_counter() - t0
        statuses.append(res.status)
        if res.status != "optimal":
            continue
        errs.append(p.relative_error(res.x))
        psnrs.append(p.psnr(res.x))
        secs.append(sec)
        for k, v in (keep(p, res.x) if keep else {}).items():
            extra.setdefault(k, []).append(v)
        if out["first"] is None:
            out["first"] = (p, res.x)
    out.update(lam_oracle=best[1], n_ok=len(errs), statuses=",".join(sorted(set(statuses))),
               **extra)
    if errs:
        out.update(err_mean=float(np.mean(errs)), err_min=float(np.min(errs)),
                   err_max=float(np.max(errs)), err_std=float(np.std(errs)),
                   psnr_mean=float(np.mean(psnrs)), seconds=float(np.median(secs)))
    return out


def spread(stats: dict, key: str = "err") -> str:
    """'mean [min, max]' of a seed_statistics entry, or the statuses when nothing solved."""
    if not stats.get("n_ok"):
        return f"n/a ({stats.get('statuses')})"
    return f"{stats[key + '_mean']:.3f} [{stats[key + '_min']:.3f}, {stats[key + '_max']:.3f}]"


def at_grid(scene: forward.Scene, rows: int | None, patches: int | None) -> forward.Scene:
    """``scene`` with a rows x rows monitor (same screen size: the pitch scales) and
    patches x patches wall patches (same ROI); None keeps the scene's own monitor or patches
    (:func:`forward.regrid.regridded_scene`)."""
    from forward.regrid import regridded_scene

    return regridded_scene(scene, rows, patches=patches or scene.camera.patches)


def finding_parser(description: str, default_lams: list, **quick) -> argparse.ArgumentParser:
    """The parser of a thesis-finding experiment: --scenes, --lams, --noise, --seeds, admm,
    a 16 x 16 monitor seen as 24 x 24 patches; ``quick`` the values --quick sets (the tiny
    glossy-close scene at its own grid, 2 seeds)."""
    ap = parser(description)
    ap.add_argument("--scenes", nargs="+", default=["thesis", "glossy-close"])
    ap.add_argument("--lams", type=float, nargs="+", default=default_lams,
                    help="relative weights; the oracle on the first configuration, seed 0")
    ap.add_argument("--noise", type=float, default=1e-3)
    ap.add_argument("--seeds", type=int, default=5)
    ap.set_defaults(backend="admm", quick_values={"scenes": ["glossy-close-tiny"], "seeds": 2,
                                                  "rows": None, "patches": None, **quick})
    add_grid_args(ap, 16, 24)
    return ap


def parse(ap: argparse.ArgumentParser, argv) -> argparse.Namespace:
    """``ap``'s arguments, with the values of ``--quick`` applied."""
    args = ap.parse_args(argv)
    if args.quick:
        for k, v in getattr(args, "quick_values", {}).items():
            setattr(args, k, v)
    return args


def add_grid_args(ap, rows: int | None = None, patches: int | None = None) -> None:
    """--rows / --patches: run a scene at a smaller grid (stated in the output)."""
    ap.add_argument("--rows", type=int, default=rows,
                    help=f"monitor rows = cols (default {rows or 'the scene own'})")
    ap.add_argument("--patches", type=int, default=patches,
                    help=f"wall patches per side (default {patches or 'the scene own'})")
