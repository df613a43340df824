"""Benchmark: LTM build time and peak memory against writing an output array of the same size.

For the thesis scene at camera grids of 32x32 and 64x64 patches, in one run, prints for each
model: the build time, the time to allocate and write an array of the output's size once
(``np.empty`` + fill), their ratio (target <= 5 for the full polarised LTM), the builder's
peak traced memory (tracemalloc, which numpy reports to) and its ratio to the output size
(target <= 1.5). Writes ``results/bench_ltm_build.csv``.
"""

from __future__ import annotations

import argparse
import csv
import time
import tracemalloc
from pathlib import Path

import numpy as np

import forward


def best_of(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def write_once(shape, dtype):
    a = np.empty(shape, dtype=dtype)
    a.fill(1.0)
    return a


def peak_bytes(fn) -> int:
    tracemalloc.start()
    tracemalloc.reset_peak()
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grids", type=int, nargs="+", default=[32, 64])
    ap.add_argument("--models", nargs="+", default=["full", "linear", "intensity"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="results/bench_ltm_build.csv")
    args = ap.parse_args(argv)
    base = forward.load_scene("thesis")
    rows = []
    print(f"{'grid':>6} {'model':>10} {'dtype':>8} {'out MB':>8} {'build s':>8} {'write s':>8} "
          f"{'time x':>7} {'peak MB':>8} {'mem x':>6}")
    for grid in args.grids:
        scene = base.with_changes(camera={"patches": (grid, grid)})
        for model in args.models:
            for dtype in (np.float64, np.float32):
                ltm = forward.build_ltm(scene, model, dtype=dtype)
                shape, out_bytes = ltm.shape, ltm.matrix.nbytes
                del ltm
                t_build = best_of(lambda: forward.build_ltm(scene, model, dtype=dtype), args.repeats)
                t_write = best_of(lambda: write_once(shape, dtype), args.repeats)
                peak = peak_bytes(lambda: forward.build_ltm(scene, model, dtype=dtype))
                row = {"grid": grid, "model": model, "dtype": np.dtype(dtype).name,
                       "shape": f"{shape[0]}x{shape[1]}", "output_mb": out_bytes / 2**20,
                       "build_s": t_build, "write_s": t_write, "time_ratio": t_build / t_write,
                       "peak_mb": peak / 2**20, "memory_ratio": peak / out_bytes}
                rows.append(row)
                print(f"{grid:>6} {model:>10} {row['dtype']:>8} {row['output_mb']:8.1f} {t_build:8.3f} "
                      f"{t_write:8.3f} {row['time_ratio']:7.2f} {row['peak_mb']:8.1f} "
                      f"{row['memory_ratio']:6.2f}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp")
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    tmp.replace(out)
    print(f"targets (full polarised): time x <= 5, mem x <= 1.5; written {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
