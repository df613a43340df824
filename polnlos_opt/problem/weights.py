"""Choosing a regularisation weight without the truth: Morozov's discrepancy principle.

Rule (the user can run it on photographs: it needs the data's noise std, which the camera
model gives, ``Problem.noise_std``): pick the relative weight w (``lam`` or ``tv_weight`` as
:func:`~polnlos_opt.problem.assemble.make_problem` takes them) whose reconstruction x(w)
leaves a residual the size of the noise,

    ||A x(w) - y||^2 = tau * sum_i noise_std_i^2        (tau = 1 by default)

The residual of a convex penalised least-squares problem does not decrease as its weight
grows, so the weight is found by bracketing on a factor-``grid_ratio`` grid from ``lo`` up,
then bisection in log w until the bracket is narrower than a factor 1 + ``rtol``; the
answer interpolates log w linearly in log residual inside the last bracket. Each step is
one solve by the caller's ``solve`` (any backend; the problem layer imports none). When even
``hi`` leaves a residual below the target the largest weight is returned, when ``lo``
already exceeds it the smallest, both flagged in ``WeightChoice.bracketed``.

A model mismatch between the data and the inversion model adds to the residual (it is not
noise), which pushes the rule towards larger weights; the experiments report the rule's
weight beside the oracle's (best error against the truth), never the oracle alone.

Two rules that need neither the truth nor the noise level, on the solutions of a geometric
grid of weights w_1 < ... < w_K (:func:`weight_curve`, one solve per weight):

* quasi-optimality (Tikhonov & Glasko 1965; Bauer & Lukas 2011): the w_k minimising
  ||x(w_k) - x(w_k+1)||, where the solution moves least from one grid weight to the next
  (:func:`quasi_optimal_weight`);
* L-curve corner (Hansen & O'Leary 1993): the grid point of largest curvature of
  (log ||A x - y||^2, log R(x)), R the regulariser (TV(x), or ||tikhonov_diag * x||^2 for
  lam), curvature of the circle through each point and its two neighbours
  (:func:`lcurve_weight`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .core import Problem, ProblemError

WEIGHT_KINDS = ("lam", "tv_weight")


def reweighted(problem: Problem, kind: str, relative: float) -> Problem:
    """A copy of ``problem`` with its ``kind`` ("lam" or "tv_weight") set from a relative
    value (stored lam = w ||A||_2^2, stored tv_weight = w ||A||_2^2 I_max); the other weight,
    the data and ||A||_2 are shared. A TV reweighting keeps the cached quadratic form."""
    if kind not in WEIGHT_KINDS:
        raise ProblemError(f"kind: must be one of {WEIGHT_KINDS}, got {kind!r}")
    if not (math.isfinite(relative) and relative >= 0):
        raise ProblemError(f"{kind}: relative weight must be >= 0 and finite, got {relative}")
    a2 = problem.a_norm ** 2
    stored = relative * a2 if kind == "lam" else relative * a2 * problem.I_max
    meta = dict(problem.meta, **{("lam_relative" if kind == "lam" else "tv_relative"): relative})
    out = dataclasses.replace(problem, meta=meta, a_norm_given=problem.a_norm, **{kind: stored})
    if getattr(problem, "full_data", None) is not None:  # a compressed problem's full data
        out.full_data = problem.full_data
    if kind == "tv_weight" and "scaled" in problem.__dict__ and "gram" in problem.scaled.__dict__:
        sc = problem.scaled
        out.use_precomputed(gram=sc.gram, Aty=sc.Aty, lipschitz=sc.lipschitz)
    return out


def noise_energy(problem: Problem) -> float:
    """sum_i noise_std_i^2 (radiance^2): the expected ||noise||^2 of y."""
    if problem.noise_std is None and problem.meta.get("noise_energy") is not None:
        return float(problem.meta["noise_energy"])  # a compressed problem: of the full data
    if problem.noise_std is None:
        raise ProblemError("noise_std: the discrepancy principle needs the data's noise std "
                           "(Problem.noise_std, recorded by make_problem and the camera model)")
    return float(np.sum(problem.noise_std ** 2))


def residual_sq(problem: Problem, x) -> float:
    """||A x - y||^2 + ls_offset (radiance^2): the full data's residual for a compressed problem."""
    r = problem.A @ np.asarray(x, float) - problem.y
    return float(r @ r) + problem.ls_offset


@dataclass
class WeightChoice:
    """The chosen relative weight, its solution and every evaluation (w, ||A x - y||^2)."""

    kind: str
    weight: float
    x: np.ndarray
    residual_sq: float
    target_sq: float
    bracketed: bool
    evaluations: list = field(default_factory=list)
    criterion: list = field(default_factory=list)  #: a grid rule's, per curve weight (NaN: none)


def discrepancy_weight(problem: Problem, kind: str, solve: Callable[[Problem], np.ndarray], *,
                       tau: float = 1.0, lo: float = 1e-8, hi: float = 1.0,
                       grid_ratio: float = 10.0, rtol: float = 0.05,
                       max_solves: int = 30) -> WeightChoice:
    """The discrepancy-principle weight of ``kind`` for ``problem`` (module docstring).

    ``solve(problem) -> x`` (problem units); ``tau`` scales the target; ``lo``, ``hi``
    bound the relative weight. The problem's other weight stays as it is.
    """
    if not (tau > 0 and 0 < lo < hi and grid_ratio > 1 and rtol > 0 and max_solves >= 3):
        raise ProblemError("discrepancy_weight: needs tau > 0, 0 < lo < hi, grid_ratio > 1, "
                           "rtol > 0 and max_solves >= 3")
    target = tau * noise_energy(problem)
    evaluations = []

    def evaluate(w):
        p = reweighted(problem, kind, w)
        x = np.asarray(solve(p), float)
        evaluations.append((w, residual_sq(p, x)))
        return x, evaluations[-1][1]

    w_lo, (x_lo, r_lo) = lo, evaluate(lo)
    if r_lo >= target:
        return WeightChoice(kind, lo, x_lo, r_lo, target, False, evaluations)
    w_hi = None
    w = lo
    while w < hi and len(evaluations) < max_solves:
        w = min(w * grid_ratio, hi)
        x, r = evaluate(w)
        if r >= target:
            w_hi, r_hi = w, r
            break
        w_lo, x_lo, r_lo = w, x, r
    if w_hi is None:
        return WeightChoice(kind, w_lo, x_lo, r_lo, target, False, evaluations)
    while w_hi / w_lo > 1 + rtol and len(evaluations) < max_solves:
        w = math.sqrt(w_lo * w_hi)
        x, r = evaluate(w)
        if r >= target:
            w_hi, r_hi = w, r
        else:
            w_lo, r_lo = w, r
    t = (math.log(target) - math.log(max(r_lo, 1e-300))) / max(
        math.log(max(r_hi, 1e-300)) - math.log(max(r_lo, 1e-300)), 1e-300)
    w = math.exp(math.log(w_lo) + min(max(t, 0.0), 1.0) * math.log(w_hi / w_lo))
    x, r = evaluate(w)
    return WeightChoice(kind, w, x, r, target, True, evaluations)


@dataclass
class CurvePoint:
    """One grid weight's solution: relative weight, x (problem units), ||A x - y||^2 and the
    regulariser R(x) (TV(x), or ||tikhonov_diag * x||^2 for lam)."""

    weight: float
    x: np.ndarray
    residual_sq: float
    penalty: float


def regulariser_value(problem: Problem, kind: str, x) -> float:
    """R(x) of the weight ``kind``: TV(x) for "tv_weight", ||tikhonov_diag * x||^2 for "lam"."""
    x = np.asarray(x, float)
    if kind == "tv_weight":
        return problem.total_variation(x)
    return float(np.sum((problem.tikhonov_diag * x) ** 2))


def weight_curve(problem: Problem, kind: str, solve: Callable[[Problem], np.ndarray],
                 weights, settled: Callable[[list], bool] | None = None) -> list[CurvePoint]:
    """The solutions of ``problem`` reweighted to each relative weight (sorted ascending;
    ``solve`` is called from the largest weight down, so a memoising caller can warm-start).
    ``settled(curve)``: called on the curve so far (its top weights, ascending); True stops
    the walk there (the weights below cannot change the rule's choice)."""
    ws = sorted({float(w) for w in weights})
    if len(ws) < 3 or ws[0] <= 0:
        raise ProblemError(f"weights: need >= 3 distinct positive weights, got {len(ws)}")
    points = []
    for w in reversed(ws):
        p = reweighted(problem, kind, w)
        x = np.asarray(solve(p), float)
        points.append(CurvePoint(w, x, residual_sq(p, x), regulariser_value(p, kind, x)))
        if settled is not None and settled(points[::-1]):
            break
    return points[::-1]


def quasi_settled(curve: list[CurvePoint], relative: bool = True) -> bool:
    """Whether the top part ``curve`` (ascending) of a weight curve already fixes the interior
    quasi-optimality choice of :func:`quasi_optimal_weight`: a local minimum of the steps at
    an index >= 1 of ``curve`` (its lower neighbour's step known). The choice is the largest
    such weight and depends only on its two neighbouring steps, so solving the weights below
    it cannot change it; without one the walk goes on (the global minimum needs them all)."""
    if len(curve) < 3:
        return False
    steps = [quasi_step(curve, k, relative) for k in range(len(curve) - 1)]
    last = len(steps) - 1
    return any(steps[k] <= steps[k - 1] and (k == last or steps[k] <= steps[k + 1])
               for k in range(1, len(steps)))


def _choice(kind, curve, i, criterion) -> WeightChoice:
    c = curve[i]
    return WeightChoice(kind, c.weight, c.x, c.residual_sq, float("nan"), 0 < i < len(curve) - 1,
                        [(p.weight, p.residual_sq) for p in curve], criterion)


def quasi_step(curve: list[CurvePoint], k: int, relative: bool = False) -> float:
    """||x_k - x_k+1|| (problem units), divided by ||x_k|| when ``relative``."""
    step = float(np.linalg.norm(curve[k].x - curve[k + 1].x))
    return step / max(float(np.linalg.norm(curve[k].x)), np.finfo(float).tiny) if relative else step


def quasi_optimal_weight(kind: str, curve: list[CurvePoint], *,
                         interior: bool = False, relative: bool = False) -> WeightChoice:
    """The quasi-optimality choice on a weight curve (module docstring): w_k with the smallest
    ||x_k - x_k+1||; ``bracketed`` is False when it is an end of the grid.

    ``interior``: the largest weight at a *local minimum* of the steps above the first
    (steps k >= 1; the last step counts when it is below its left neighbour), the global
    minimum when there is none: the most regularised of the stable solutions. On a
    constrained problem the steps also vanish at the low end of a wide grid for a reason
    other than stability: there the regulariser no longer acts (x(w) tends to the constrained
    least-squares answer), and the global minimum then sits at the grid's low end.
    ``relative``: the steps divided by ||x_k||, so that the shrinking of x(w) at large
    weights does not read as stability."""
    steps = [quasi_step(curve, k, relative) for k in range(len(curve) - 1)]
    if interior:
        last = len(steps) - 1
        local = [k for k in range(1, len(steps))
                 if steps[k] <= steps[k - 1] and (k == last or steps[k] <= steps[k + 1])]
        if local:
            return _choice(kind, curve, max(local), steps + [float("nan")])
    return _choice(kind, curve, int(np.argmin(steps)), steps + [float("nan")])


def lcurve_weight(kind: str, curve: list[CurvePoint]) -> WeightChoice:
    """The L-curve corner on a weight curve (module docstring): the interior grid point of
    largest signed curvature (the corner bends towards the origin) of (log residual, log R)."""
    pts = np.array([[math.log(max(c.residual_sq, 1e-300)), math.log(max(c.penalty, 1e-300))]
                    for c in curve])
    best, best_k = -math.inf, 1
    kappas = [float("nan")] * len(curve)
    for k in range(1, len(curve) - 1):
        a, b, c = pts[k - 1], pts[k], pts[k + 1]
        cross = (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0])
        denom = np.linalg.norm(b - a) * np.linalg.norm(c - b) * np.linalg.norm(c - a)
        kappa = 2.0 * cross / denom if denom > 0 else 0.0
        kappas[k] = kappa
        if kappa > best:
            best, best_k = kappa, k
    return _choice(kind, curve, best_k, kappas)


def oracle_weight(problem: Problem, kind: str, solve: Callable[[Problem], np.ndarray],
                  weights) -> tuple[float, np.ndarray, list]:
    """(best relative weight, its x, [(w, relative s0 error)]) over ``weights`` against the
    truth: the comparison the rule is judged by, never a rule itself."""
    if problem.x_true is None:
        raise ProblemError("x_true: the oracle weight needs the ground truth")
    rows = []
    best = (math.inf, None, None)
    for w in weights:
        p = reweighted(problem, kind, float(w))
        x = np.asarray(solve(p), float)
        err = p.relative_error(x)
        rows.append((float(w), err))
        if err < best[0]:
            best = (err, float(w), x)
    return best[1], best[2], rows


__all__ = ["WEIGHT_KINDS", "CurvePoint", "WeightChoice", "discrepancy_weight", "lcurve_weight",
           "noise_energy", "oracle_weight", "quasi_optimal_weight", "quasi_settled", "quasi_step",
           "regulariser_value", "residual_sq", "reweighted", "weight_curve"]
