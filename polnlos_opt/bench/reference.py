"""The certified reference of a problem: the best solution that carries a certified gap on the
full objective (:mod:`polnlos_opt.problem.certificate`), whichever backend produced it.

Pipeline (:func:`certified_reference`): Clarabel at 1e-10 on the quadratic form when the
problem is small enough to finish (its interior-point answer was measured 0.8-1.1e-8 above the
optimum on the shipped problems: the quadratic form's own gap leaves y^T y out), then exact
``admm`` warm-started from the best point so far until its own certified gap reaches
``ADMM_TARGET`` (time-boxed: max(20 s, 3 x Clarabel's time) after a Clarabel answer, else the
rest of the budget), then the reduced-Newton
:func:`~polnlos_opt.problem.certificate.polish`; admm and polish once more if still short
(short again when the first round got past the high tier: ``SHORT_ROUND_BELOW``).
Every candidate is certified independently of the backend that produced it; the one with the
smallest certified gap is the reference. Measured on the default benchmark's thesis-32 linear
problem (n = 2700, 1 core): Clarabel 12 s, certified gap 2.4e-8; + admm + polish 2.3e-11.

The budget is the reference's own (:func:`reference_time_limit`, scaled by the problem's
size: a solver's time limit says nothing about what its reference needs). ``target`` stops
the pipeline once the certified gap is below it (default ``CERTIFIED_TARGET``; ``polnlos
solve`` asks for a tenth of its tier).
A TV problem is certified by its own Lagrangian bound (:func:`~polnlos_opt.problem.certificate.certify`)
and stops at ``TV_CERTIFIED_TARGET`` (no polish).
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..problem.certificate import certify, polish
from ..problem.verdict import TIERS

#: the certified gap every reference should reach (tighter than the high tier's 1e-9)
CERTIFIED_TARGET = 1e-10
#: the admm stage stops at this certified gap (its own, on a low-rank Q~ <= Q; the polish
#: after it closes the rest)
ADMM_TARGET = 1e-10
#: TV problems: their certificate is the Lagrangian bound at the best TV dual (no polish);
#: a reference certified to this gap verifies the mid tier (1e-6), and admm's last decades
#: on TV cost minutes (results/tv/README.md), so the admm stage stops here
TV_CERTIFIED_TARGET = 1e-7
#: Clarabel's cost grows ~ n^3 (9-60 s at 2700 unknowns): above this it is not tried
CLARABEL_MAX_N = 6000
#: the smallest reference budget, s
REFERENCE_MIN_SECONDS = 120.0
#: flop rate the budget assumes (one loaded core of the project's machine, BLAS-3; measured
#: A^T A of the 48 x 48 glossy-close linear problem, 2 m n^2 = 1.2e12 flops, in 240-600 s
#: on 2 shared cores): the budget is a limit, the pipeline stops at its target before it
BUDGET_FLOPS_PER_SECOND = 2e9


def reference_time_limit(m: int, n: int) -> float:
    """The reference's budget for a dense (m, n) problem, s: max(REFERENCE_MIN_SECONDS,
    (2 m n^2 + n^3) / BUDGET_FLOPS_PER_SECOND), the cost of forming A^T A and of one dense
    factorisation (Clarabel's or admm's) at the assumed rate."""
    return max(REFERENCE_MIN_SECONDS, (2.0 * m * n * n + float(n) ** 3) / BUDGET_FLOPS_PER_SECOND)


#: admm's first round after Clarabel (then polish; then the full box): the polish needs its
#: exactly projected active set, not its last digits. Measured on the default benchmark's
#: glossy-close-tv linear data as a Tikhonov problem (n = 1200, lam 1e-5): 5000 iterations
#: (18.4 s) left admm's certified gap at 1.0e-6, 500 (2.3 s) at 9.5e-7, and the polish after
#: either reached 1.4e-12 (reference 22.8 s -> 6.7 s)
FIRST_ROUND_ITER = 500


#: the second admm round is FIRST_ROUND_ITER long too when the first round's polish left the
#: certified gap below this (the high tier), the full box only above it. Measured: thesis-32
#: linear of the default benchmark, first polish 3.8e-10, the full-box second round 33 s of
#: admm + 6 s of polish ended at 3.8e-10 again; tiny (noise 1e-6), first polish 1.03e-10, the
#: full box (20 s) + polish 8.3e-11, a 500-iteration round (0.13 s) + polish 8.7e-11
SHORT_ROUND_BELOW = TIERS["high"]


def certified_reference(problem, *, time_limit: float | None = None, clarabel_x=None,
                        clarabel_seconds: float = 0.0, target: float = CERTIFIED_TARGET,
                        clarabel_tv_dual=None, known=()) -> dict:
    """The reference of ``problem``: {x, objective, bound, certified_gap, source, status,
    seconds, time_limit, candidates}. ``time_limit`` is its budget, s (None:
    :func:`reference_time_limit` of the problem's shape). ``clarabel_x`` is Clarabel's answer
    when the caller already ran it (``clarabel_seconds`` its time); otherwise Clarabel runs
    here if n <= CLARABEL_MAX_N. Stops once the certified gap is <= ``target``. ``status`` is
    "optimal" when the certified gap is within the loosest tier. TV problems: each candidate's
    certificate also tries its backend's TV dual (``clarabel_tv_dual`` for a given
    ``clarabel_x``). ``known``: points the caller already has (dicts with ``source``,
    ``x`` and optionally ``tv_dual``, ``dual_point``, ``seconds``; e.g. the answer being
    judged), certified first (:func:`~polnlos_opt.problem.certificate.certify`, and at a
    given dual point :func:`~polnlos_opt.problem.certificate.certify_at`): when one is
    within ``target`` nothing else runs (a TV answer certified to a tenth of the tier needs no
    Clarabel solve, minutes at 2,700 unknowns)."""
    from .. import backends
    from ..problem.certificate import certify_at

    if time_limit is None:
        time_limit = reference_time_limit(problem.m, problem.n)
    target = min(float(target), TIERS["low"])
    if problem.has_tv:
        target = max(target, TV_CERTIFIED_TARGET)
    t0 = time.perf_counter()
    deadline = t0 + time_limit
    candidates = []

    def add(source, x, seconds, tv_dual=None):
        if x is None or not np.all(np.isfinite(x)):
            return
        cert = certify(problem, x, tv_dual=tv_dual)
        candidates.append({"source": source, "x": np.asarray(x, float), "cert": cert,
                           "seconds": seconds})

    for cand in known:
        x, v, before = cand.get("x"), cand.get("dual_point"), len(candidates)
        add(cand.get("source", "known point"), x, cand.get("seconds", 0.0), cand.get("tv_dual"))
        if len(candidates) > before and v is not None and np.shape(v) == np.shape(x) \
                and np.all(np.isfinite(v)):
            cert = certify_at(problem, x, v, cand.get("tv_dual"))
            if cert.certified_gap < candidates[-1]["cert"].certified_gap:
                candidates[-1]["cert"] = cert
    if candidates and min(c["cert"].certified_gap for c in candidates) <= target:
        clarabel_x = None  # a known point is certified: nothing else runs
    elif clarabel_x is None and problem.n <= CLARABEL_MAX_N:
        res = backends.run(problem, "clarabel", backends.SolverOptions(
            tol=1e-10, time_limit=max(1.0, 0.5 * time_limit)))
        clarabel_seconds = res.solve_seconds + res.build_seconds
        clarabel_x = res.x if res.status in ("optimal", "max_iter", "time_limit") else None
        clarabel_tv_dual = res.info.get("tv_dual")
    add("clarabel", clarabel_x, clarabel_seconds, clarabel_tv_dual)
    for round_ in range(2):  # admm (time-boxed) then polish; twice when still short
        best_gap = min((c["cert"].certified_gap for c in candidates), default=math.inf)
        if best_gap <= target:
            break
        start = min(candidates, key=lambda c: c["cert"].certified_gap) if candidates else None
        box = deadline - time.perf_counter()
        if clarabel_x is not None:
            box = min(box, max(20.0, 3.0 * clarabel_seconds))
        if box < 0.5:
            break
        t1 = time.perf_counter()
        extra = {"eps_abs": 0.0, "eps_rel": 0.0}
        if start is not None:
            extra["x0"] = start["x"]
        # a short first round: the polish needs admm's active set, not its last digits
        # (tiny, noise 1e-6: admm's 20 s box, 45,000 iterations, ended at gap 8.7e-4 and the
        # polish from it reached 6e-11 in 0.08 s); the full box only when that is not enough
        # polish ended short of the target but past SHORT_ROUND_BELOW: a second short round
        # (a new active set for the polish), not the full box
        short = not problem.has_tv and (clarabel_x is not None if round_ == 0
                                        else best_gap <= SHORT_ROUND_BELOW)
        res = backends.run(problem, "admm", backends.SolverOptions(
            tol=target if problem.has_tv else min(ADMM_TARGET, target),
            max_iter=FIRST_ROUND_ITER if short else 1_000_000, time_limit=box, extra=extra))
        label = (start["source"] + "+admm") if start is not None else "admm"
        add(label, res.x, time.perf_counter() - t1, res.info.get("tv_dual"))
        if time.perf_counter() < deadline and not problem.has_tv:
            t1 = time.perf_counter()
            x_pol, cert = polish(problem, candidates[-1]["x"], target=target / 10)
            candidates.append({"source": label + "+polish", "x": x_pol, "cert": cert,
                               "seconds": time.perf_counter() - t1})
    if not candidates:
        return {"x": None, "objective": None, "bound": None, "certified_gap": None,
                "source": "", "status": "failed", "seconds": time.perf_counter() - t0,
                "time_limit": time_limit, "candidates": []}
    best = min(candidates, key=lambda c: (c["cert"].certified_gap, c["cert"].objective))
    gap = best["cert"].certified_gap
    return {"x": best["x"], "objective": best["cert"].objective, "bound": best["cert"].bound,
            "certified_gap": gap, "source": best["source"],
            "status": "optimal" if math.isfinite(gap) and gap <= TIERS["low"] else "failed",
            "max_violation": best["cert"].max_violation,
            "seconds": time.perf_counter() - t0, "time_limit": time_limit,
            "candidates": [{"source": c["source"], "certified_gap": c["cert"].certified_gap,
                            "objective": c["cert"].objective, "seconds": c["seconds"]}
                           for c in candidates]}


__all__ = ["ADMM_TARGET", "CERTIFIED_TARGET", "CLARABEL_MAX_N", "FIRST_ROUND_ITER",
           "SHORT_ROUND_BELOW", "TV_CERTIFIED_TARGET", "certified_reference",
           "reference_time_limit"]
