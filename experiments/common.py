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


def dump_json(obj, path: Path) -> Path:
    return write_text(json.dumps(obj, indent=2, default=float), path)
