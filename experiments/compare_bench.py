"""Two benchmark output folders compared row by row: is the second the same benchmark?

For every run id of both folders' ``results.csv`` (the last row of each): problem key, scene
hash, status, verdict and objective (bit for bit); every cached problem (its arrays, the
metadata's timings aside) and LTM file compared array by array; the rows that differ listed
with whether a time limit was involved (a run at its wall-clock limit depends on the
machine's load, so only those may differ between two runs of the same code), and the wall
times side by side. Writes Markdown (``--out``), prints it too.

    python experiments/compare_bench.py BEFORE_DIR AFTER_DIR [--out results/FILE.md]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from common import markdown_table, write_text

KEYS = ("problem_key", "scene_hash", "status", "verdict", "objective")


def _runs(folder: Path) -> pd.DataFrame:
    df = pd.read_csv(folder / "results.csv", dtype=str, keep_default_na=False)
    return df.drop_duplicates("run_id", keep="last").set_index("run_id")


def cache_agreement(a: Path, b: Path, kind: str) -> tuple[int, int, list]:
    """(files in both, files whose arrays are all equal, names of the others) of cache/kind."""
    names = sorted({p.name for p in (a / "cache" / kind).glob("*.npz")}
                   & {p.name for p in (b / "cache" / kind).glob("*.npz")})
    differ = []
    for name in names:
        za, zb = np.load(a / "cache" / kind / name), np.load(b / "cache" / kind / name)
        arrays = sorted((set(za.files) | set(zb.files)) - {"meta_json"})
        if any(k not in za.files or k not in zb.files
               or not np.array_equal(za[k], zb[k], equal_nan=za[k].dtype.kind == "f")
               for k in arrays):
            differ.append(name)
    return len(names), len(names) - len(differ), differ


def compare(a: Path, b: Path) -> str:
    ra, rb = _runs(a), _runs(b)
    common = sorted(set(ra.index) & set(rb.index))
    same = {k: int(sum(ra.at[r, k] == rb.at[r, k] for r in common)) for k in KEYS}
    rows = []
    for r in common:
        x, y = ra.loc[r], rb.loc[r]
        if all(x[k] == y[k] for k in KEYS):
            continue
        limited = "time_limit" in (x.status, y.status) or "True" in (x.killed, y.killed)
        rows.append({"backend": x.backend, "scenario": x.scenario.replace("|", "\\|"),
                     "status": f"{x.status} / "
                     f"{y.status}", "verdict": f"{x.verdict} / {y.verdict}",
                     "objective": f"{x.objective} / {y.objective}",
                     "seconds": f"{float(x.seconds):.3g} / {float(y.seconds):.3g}",
                     "time limit (s)": x.time_limit, "a time limit hit": limited})
    lines = [f"# `{a}` against `{b}`", "",
             f"Runs: {len(ra)} and {len(rb)}, {len(common)} run ids in both. Equal in both, of "
             f"{len(common)}: " + ", ".join(f"{k} {v}" for k, v in same.items()) + ".", ""]
    for kind in ("problems", "ltm"):
        n, equal, differ = cache_agreement(a, b, kind)
        lines.append(f"- cache/{kind}: {n} files in both, {equal} with every array equal"
                     + (f"; differing: {', '.join(differ)}" if differ else ""))
    unexplained = [r for r in rows if not r["a time limit hit"]]
    lines += ["", f"Rows that differ: {len(rows)}, of which {len(rows) - len(unexplained)} "
              f"had a run at its time limit (before / after)", ""]
    if rows:
        lines.append(markdown_table(rows, list(rows[0])))
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("before", type=Path)
    ap.add_argument("after", type=Path)
    ap.add_argument("--out", type=Path, default=None, help="Markdown file to write")
    args = ap.parse_args(argv)
    text = compare(args.before, args.after)
    print(text)
    if args.out:
        write_text(text, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
