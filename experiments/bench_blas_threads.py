"""BLAS threads per operation: each dense operation of the solve path timed with 1 and with 2
OpenBLAS threads, side by side in one run (alternating, median of ``--repeat``).

The problem is glossy-close at ``--rows`` (default 30; round(4 rows / 3) patches), linear
model, noise 1e-3. Operations: the Gram A^T A (BLAS-3), ||A||_2 by Lanczos (ARPACK: BLAS-2
products plus small LAPACK), a QR and an SVD of A (as the structure report and lstsq do),
admm's pivoted Cholesky (dpstrf), a Cholesky of an n x n matrix, the certificate (extended
precision, numpy loops), the polish (reduced Hessian and Cholesky), products A v and A^T r.
Prints seconds per thread count and the ratio t(2) / t(1) (> 1: the second thread costs
more than it gives), with the load average; writes results/blas_threads.csv and .md.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import scipy.linalg as sla
from scipy.linalg import lapack
from threadpoolctl import threadpool_limits

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from common import markdown_table, write_table  # noqa: E402


def operations(p):
    from polnlos_opt.problem.certificate import certify, polish
    from polnlos_opt.problem.operator import spectral_norm

    sc = p.scaled
    A = sc.A
    Q = np.asarray(sc.gram)
    x = p.project(np.full(p.n, 0.3 * p.I_max))
    v = np.random.default_rng(0).normal(size=p.n)
    r = np.random.default_rng(1).normal(size=p.m)
    sub = A[: min(A.shape[0], 2 * A.shape[1] // 3), : A.shape[1] // 2].copy()
    return {
        "gram A^T A (syrk)": lambda: A.T @ A,
        "spectral norm (svds)": lambda: spectral_norm(A),
        "QR of a block of A": lambda: np.linalg.qr(sub),
        "SVD values of a block of A": lambda: sla.svdvals(sub, check_finite=False),
        "pivoted Cholesky (dpstrf)": lambda: lapack.dpstrf(np.array(Q, order="F"), tol=1e-13,
                                                            lower=1, overwrite_a=1),
        "Cholesky of 2Q + I": lambda: sla.cho_factor(2 * Q + np.eye(p.n), check_finite=False),
        "A v and A^T r (gemv)": lambda: (A @ v, A.T @ r),
        "certify (extended precision)": lambda: certify(p, x),
        "polish (reduced Newton)": lambda: polish(p, x, rounds=1),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=30)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="a 12 x 12 grid, one repetition")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent.parent / "results"))
    args = ap.parse_args(argv)
    rows = 12 if args.quick else args.rows
    repeat = 1 if args.quick else args.repeat

    import forward
    from forward.regrid import regridded_scene
    from polnlos_opt.problem.spec import ProblemSpec

    p = ProblemSpec(scene=regridded_scene(forward.load_scene("glossy-close"), rows,
                                      patches=round(4 * rows / 3)), model="linear",
                    noise=0.001).build()
    ops = operations(p)
    load = os.getloadavg()
    print(f"glossy-close {rows} x {rows}, m {p.m}, n {p.n}; load average {load}", flush=True)
    out = []
    for name, fn in ops.items():
        times = {1: [], 2: []}
        for _ in range(repeat):
            for k in (1, 2):
                with threadpool_limits(limits=k, user_api="blas"):
                    t0 = time.perf_counter()
                    fn()
                    times[k].append(time.perf_counter() - t0)
        t1, t2 = statistics.median(times[1]), statistics.median(times[2])
        out.append({"operation": name, "rows": rows, "m": p.m, "n": p.n, "seconds_1": t1,
                    "seconds_2": t2, "ratio_2_over_1": t2 / t1})
        print(f"  {name:32s} 1 thread {t1:9.4f} s   2 threads {t2:9.4f} s   t2/t1 {t2 / t1:6.2f}",
              flush=True)
    end = os.getloadavg()
    outdir = Path(args.out)
    outdir.mkdir(parents=True, exist_ok=True)
    write_table(out, outdir / "blas_threads.csv")
    (outdir / "blas_threads.md").write_text(
        f"# BLAS threads per operation\n\n`python experiments/bench_blas_threads.py "
        f"{' '.join(argv or sys.argv[1:])}`: glossy-close {rows} x {rows}, linear, m {p.m}, "
        f"n {p.n}; median of {repeat}, 1 and 2 threads alternating; load average "
        f"{load[0]:.1f} at start, {end[0]:.1f} at the end (2 cores, shared).\n\n"
        + markdown_table(out, ["operation", "seconds_1", "seconds_2", "ratio_2_over_1"],
                         {"seconds_1": "{:.4f}", "seconds_2": "{:.4f}",
                          "ratio_2_over_1": "{:.2f}"}) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
