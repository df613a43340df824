"""Measure the peak memory of each step of a problem's life, beside its estimate.

Run as ``python -m polnlos_opt.bench.memory_probe --rows N --patches P --steps build,admm``
(one fresh process per call, so one measurement never inherits another's heap): the scene
(``--scene``, default glossy-close) is resized to an N x N monitor of the same screen size
and P x P wall patches of the same region, its ``--model`` problem built with ``--noise``, and
each step in order run with the peak-RSS mark reset before it
(:func:`forward.memory.reset_peak_rss`). A step's *increment* is its peak RSS minus the
resident set before it: what it needs on top of what is already held, the quantity the
estimates of :mod:`polnlos_opt.problem.memory` predict. Prints one JSON line:
{"grid": ..., "m": ..., "n": ..., "steps": [{"step", "estimate_bytes", "rss_before",
"peak_rss", "increment_bytes", "seconds", ...}]}.

Steps: ``build`` (LTM, simulation, problem), ``export`` (write the problem file to
``--file``), ``load`` (read ``--file`` instead of building), ``gram`` (the scaled problem and
its quadratic form), a backend name (``admm``, ``clarabel``, ...: its setup and solve with
``--time-limit``; ``admm:<factor>`` chooses admm's factorisation), ``reference`` (the certified reference, :mod:`.reference`).
"""

from __future__ import annotations

import argparse
import gc
import json
import sys
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="glossy-close")
    ap.add_argument("--rows", type=int, required=True)
    ap.add_argument("--patches", type=int, required=True)
    ap.add_argument("--model", default="linear")
    ap.add_argument("--noise", type=float, default=1e-3)
    ap.add_argument("--lam", type=float, default=1e-4)
    ap.add_argument("--steps", default="build")
    ap.add_argument("--file", default=None, help="problem file written by export, read by load")
    ap.add_argument("--time-limit", type=float, default=600.0)
    args = ap.parse_args(argv)

    import numpy as np  # noqa: F401  (imported before the baseline)
    import scipy.linalg  # noqa: F401
    import scipy.sparse.linalg  # noqa: F401

    from forward.memory import peak_rss_bytes, reset_peak_rss, rss_bytes
    from polnlos_opt import backends
    from polnlos_opt.problem import memory as est
    import forward
    from forward.regrid import regridded_scene
    from polnlos_opt.problem.io import load_bytes_of_file, load_problem, save_problem
    from polnlos_opt.problem.spec import ProblemSpec

    scene = regridded_scene(forward.load_scene(args.scene), args.rows, patches=args.patches)
    shape = est.problem_shape(scene, args.model)
    steps, out = [s for s in args.steps.split(",") if s], []
    p = None
    for step in steps:
        gc.collect()
        before = rss_bytes()
        reset_peak_rss()
        t0 = time.perf_counter()
        extra = {}
        if step == "build":
            estimate = est.build_bytes(scene, args.model)
            p = ProblemSpec(scene, model=args.model, noise=args.noise, weight=args.lam).build()
        elif step == "export":
            estimate = est.export_bytes(p.m, p.n)
            save_problem(p, args.file)
        elif step == "load":
            estimate = load_bytes_of_file(args.file)
            p = load_problem(args.file)
        elif step == "gram":
            estimate = est.gram_bytes(p.m, p.n)
            _ = p.scaled.gram
        elif step == "reference":
            from polnlos_opt.bench.reference import certified_reference

            estimate = est.reference_bytes(p.m, p.n, held=_held(p))
            ref = certified_reference(p, time_limit=args.time_limit)
            extra = {"certified_gap": ref["certified_gap"], "source": ref["source"]}
        else:  # a backend, optionally "admm:<factor>"
            name, _, factor = step.partition(":")
            estimate = est.backend_bytes(name, p.m, p.n, held=_held(p), factor=factor or None)
            res = backends.run(p, name, backends.SolverOptions(
                time_limit=args.time_limit, extra={"factor": factor} if factor else {}))
            extra = {"status": res.status, "rank": res.info.get("rank"),
                     "factor_seconds": res.info.get("factor_seconds"),
                     "build_seconds": res.build_seconds, "solve_seconds": res.solve_seconds,
                     "iterations": res.iterations,
                     "certified_gap": res.info.get("certified_gap")}
        seconds = time.perf_counter() - t0
        peak = peak_rss_bytes()
        out.append({"step": step, "estimate_bytes": estimate, "rss_before": before,
                    "peak_rss": peak, "increment_bytes": peak - before, "seconds": seconds,
                    **extra})
    print(json.dumps({"scene": args.scene, "rows": args.rows, "patches": args.patches,
                      "model": args.model, "m": shape[0], "n": shape[1], "steps": out}))
    return 0


def _held(p) -> dict:
    """What the problem already holds (a later step's estimate does not count it twice)."""
    sc = p.__dict__.get("scaled")
    held = sc.__dict__ if sc is not None else {}
    return {"scaled": sc is not None, "gram": "gram" in held,
            "admm_factor": bool(held.get("_admm_data_factor"))}


if __name__ == "__main__":
    sys.exit(main())
