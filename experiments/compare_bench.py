"""Two benchmark output folders compared row by row: is the second the same benchmark?

A row is a (scenario, backend, formulation) of ``results.csv`` (its last run). For the rows of
both folders: the problem key, the scene hash, the LTM's hash (the arrays of the
``cache/ltm`` file the problem was built from: its key from the folder's own
``benchmark.toml``), the status, the verdict, and the objective and the solution's error
against the truth (``relative_error``) within a relative tolerance (``--rtol``; how many are
bit-identical is said too). Rows only in one folder are listed; a differing status or number is
marked time-limit related when either run stopped at its wall-clock limit (status
``time_limit``, killed, or at >= 90% of its limit): such a run depends on the machine's load,
so only those may differ between two runs of the same code. Every cached problem present in
both is compared array by array (timings in the metadata aside). Writes Markdown (``--out``),
prints it too; exit status 1 when a row of both differs where no time limit explains it, or a
row of the first folder is missing from the second (rows only in the second are new rows:
listed, not a difference).

    python experiments/compare_bench.py BEFORE_DIR AFTER_DIR [--rtol 1e-6] [--out FILE.md]
"""

from __future__ import annotations

import argparse
import hashlib
from pathlib import Path

import numpy as np
import pandas as pd

from common import markdown_table, write_text

ROW = ("scenario", "backend", "formulation")
EQUAL = ("problem_key", "scene_hash", "ltm_hash", "status", "verdict")
CLOSE = ("objective", "relative_error")


def _hash_npz(path: Path) -> str:
    """sha256 of every array of an .npz but its metadata text, in name order."""
    h = hashlib.sha256()
    with np.load(path) as z:
        for k in sorted(set(z.files) - {"meta_json"}):
            h.update(k.encode() + np.ascontiguousarray(z[k]).tobytes())
    return h.hexdigest()[:16]


def ltm_keys(folder: Path) -> dict:
    """Problem key -> LTM key of the folder's benchmark (empty if it cannot be read)."""
    from polnlos_opt.bench import load_benchmark
    from polnlos_opt.bench.grid import expand

    try:
        problems, _ = expand(load_benchmark(folder / "benchmark.toml"))
    except Exception as e:  # an older folder's TOML: the LTM column stays empty, said below
        print(f"{folder}: no LTM keys ({type(e).__name__}: {e})")
        return {}
    return {p.key: p.ltm_key for p in problems.values()}


def runs(folder: Path) -> pd.DataFrame:
    """The last run of every (scenario, backend, formulation), with its LTM's hash."""
    df = pd.read_csv(folder / "results.csv", dtype=str, keep_default_na=False)
    df = df.drop_duplicates("run_id", keep="last").drop_duplicates(list(ROW), keep="last")
    keys, hashes = ltm_keys(folder), {}
    for k in set(keys.values()):
        path = folder / "cache" / "ltm" / f"{k}.npz"
        hashes[k] = _hash_npz(path) if path.exists() else "missing"
    df["ltm_hash"] = [hashes.get(keys.get(k), "") for k in df.problem_key]
    return df.set_index(list(ROW))


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return float("nan")


def close(a: str, b: str, rtol: float) -> bool:
    """Equal text, both NaN/empty, or within ``rtol`` relative to the larger magnitude."""
    x, y = _number(a), _number(b)
    if a == b or (np.isnan(x) and np.isnan(y)):
        return True
    return bool(abs(x - y) <= rtol * max(abs(x), abs(y), np.finfo(float).tiny))


def at_limit(row) -> bool:
    """The run stopped at its wall-clock limit (its result depends on the machine's load)."""
    seconds, limit = _number(row.seconds), _number(row.time_limit)
    return (row.status == "time_limit" or row.killed.lower() == "true"
            or (np.isfinite(seconds) and np.isfinite(limit) and seconds >= 0.9 * limit))


def cache_agreement(a: Path, b: Path, kind: str) -> tuple[int, int, list]:
    """(files in both, files whose arrays are all equal, names of the others) of cache/kind."""
    names = sorted({p.name for p in (a / "cache" / kind).glob("*.npz")}
                   & {p.name for p in (b / "cache" / kind).glob("*.npz")})
    differ = [n for n in names if _hash_npz(a / "cache" / kind / n)
              != _hash_npz(b / "cache" / kind / n)]
    return len(names), len(names) - len(differ), differ


def compare(a: Path, b: Path, rtol: float) -> tuple[str, int]:
    """(the Markdown report, the number of differences no time limit explains)."""
    ra, rb = runs(a), runs(b)
    both = sorted(set(ra.index) & set(rb.index))
    only = {"before": sorted(set(ra.index) - set(rb.index)),
            "after": sorted(set(rb.index) - set(ra.index))}
    same = {k: sum(ra.at[r, k] == rb.at[r, k] for r in both) for k in EQUAL + CLOSE}
    found = sum(ra.at[r, "ltm_hash"] not in ("", "missing") for r in both)
    near = {k: sum(close(ra.at[r, k], rb.at[r, k], rtol) for r in both) for k in CLOSE}
    rows = []
    for r in both:
        x, y = ra.loc[r], rb.loc[r]
        bad = [k for k in EQUAL if x[k] != y[k]] + [k for k in CLOSE
                                                      if not close(x[k], y[k], rtol)]
        if bad:
            rows.append({"scenario": r[0].replace("|", "\\|"), "backend": r[1],
                         "formulation": r[2], "differs": ", ".join(bad),
                         "status": f"{x.status} / {y.status}",
                         "objective": f"{x.objective} / {y.objective}",
                         "seconds": f"{_number(x.seconds):.3g} / {_number(y.seconds):.3g}",
                         "time limit (s)": f"{x.time_limit} / {y.time_limit}",
                         "time-limit related": at_limit(x) or at_limit(y)})
    unexplained = [r for r in rows if not r["time-limit related"]]
    status_rows = [r for r in rows if "status" in r["differs"]]
    lines = [f"# `{a}` (before) against `{b}` (after)", "",
             f"Rows (scenario, backend, formulation): {len(ra)} and {len(rb)}; {len(both)} in "
             f"both, {len(only['before'])} only before, {len(only['after'])} only after.", "",
             f"Equal in both, of {len(both)}: "
             + ", ".join(f"{k} {same[k]}" for k in EQUAL)
             + f" (LTM file found for {found})"
             + "; " + ", ".join(f"{k} {near[k]} within rtol {rtol:g} ({same[k]} bit-identical)"
                                for k in CLOSE) + ".", "",
             f"Statuses that differ: {len(status_rows)} "
             f"({sum(r['time-limit related'] for r in status_rows)} "
             f"time-limit related). Rows that differ in anything: {len(rows)}, "
             f"{len(rows) - len(unexplained)} time-limit related, {len(unexplained)} not.", ""]
    for kind in ("problems", "ltm"):
        n, equal, differ = cache_agreement(a, b, kind)
        lines.append(f"- cache/{kind}: {n} files in both, {equal} with every array equal"
                     + (f"; differing: {', '.join(differ)}" if differ else ""))
    for side, keys in only.items():
        if keys:
            lines += ["", f"Only {side}: " + "; ".join(" ".join(k) for k in keys)]
    if rows:
        lines += ["", markdown_table(rows, list(rows[0]))]
    n_bad = len(unexplained) + len(only["before"])
    lines += ["", "Verdict: " + (f"the same results on the {len(both)} rows of both (every "
                                 f"difference time-limit related)" if n_bad == 0 else
                                 f"{len(unexplained)} rows differ where no time limit explains "
                                 f"it, {len(only['before'])} rows lost")
              + f"; {len(only['after'])} new rows."]
    return "\n".join(lines) + "\n", n_bad


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("before", type=Path)
    ap.add_argument("after", type=Path)
    ap.add_argument("--rtol", type=float, default=1e-6,
                    help="relative tolerance of objective and relative_error (default 1e-6)")
    ap.add_argument("--out", type=Path, default=None, help="Markdown file to write")
    args = ap.parse_args(argv)
    text, n_bad = compare(args.before, args.after, args.rtol)
    print(text)
    if args.out:
        write_text(text, args.out)
    return 1 if n_bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
