"""Regularisers by name and their weight: a number, or a rule evaluated on the problem.

One vocabulary for the CLI (``--regulariser``, ``--weight``), the benchmark files
(``grid.regularisers``) and the experiments:

==============  ==========================================  ============================
name            objective term                              weight (relative, see below)
==============  ==========================================  ============================
tikhonov        lam ||tikhonov_diag * x||^2, s0 only         lam
tikhonov-all    lam ||x||^2, every Stokes component          lam
tv              tv_weight TV(s0) (isotropic)                 tv_weight
tv-s012         tv_weight (TV(s0) + TV(s1) + TV(s2))         tv_weight
==============  ==========================================  ============================

Weights are relative, as :func:`~polnlos_opt.problem.assemble.make_problem` takes them
(stored lam = w ||A||_2^2, stored tv_weight = w ||A||_2^2 I_max). A TV problem keeps a small
Tikhonov term beside TV (:data:`TV_LAM`, on s0) unless the caller sets another.

A weight is a number >= 0 or a rule (:data:`WEIGHT_RULES`; :mod:`.weights` holds the rules
themselves): ``quasi-optimality`` (the default, :data:`DEFAULT_RULE`) and ``l-curve`` need
neither the truth nor the noise level, ``discrepancy`` needs the data's noise std, and
``oracle`` (best s0 error against the ground truth over the grid) exists only where a truth
does, and is labelled as such everywhere it is reported: it is the yardstick a rule is judged
by, never available on photographs. Grid rules solve the problem at each weight of a geometric
grid (:data:`DEFAULT_GRIDS`, per weight kind); :func:`choose_weight` returns the chosen weight
and the rule's criterion over the weights tried (:class:`RuleOutcome`: the curve that is
printed, saved and plotted).

Quasi-optimality here is the largest weight at a local minimum of the relative steps
||x(w_k) - x(w_k+1)|| / ||x(w_k)|| above the first step (the global minimum when there is
none): on a constrained
problem the steps also vanish at the low end of a wide grid, where the regulariser stops
acting, and the relative form keeps the shrinking of x at large weights from reading as
stability (:func:`~polnlos_opt.problem.weights.quasi_optimal_weight`). Measured
(results/tv/README.md, the global form, glossy-close over five seeds): quasi-optimality within
2-5% of the oracle's error on the smiley and equal to it on the bar, the L-curve within 4-9%,
the discrepancy principle up to 1.76x (model mismatch counts as noise there); the shipped form
in results/tv_floor.md.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..outputs import pyplot, save_png
from .core import Problem, ProblemError
from .weights import (discrepancy_weight, lcurve_weight, quasi_optimal_weight, quasi_settled,
                      reweighted, weight_curve)


@dataclass(frozen=True)
class Regulariser:
    """A named regulariser: which weight it sets and on which components."""

    name: str
    kind: str  #: "lam" (Tikhonov) or "tv_weight" (TV)
    tikhonov: str  #: Tikhonov operator of the lam term: "s0" or "identity"
    tv_components: tuple  #: TV components (empty for Tikhonov)
    description: str


REGULARISERS = {
    "tikhonov": Regulariser("tikhonov", "lam", "s0", (), "Tikhonov on s0"),
    "tikhonov-all": Regulariser("tikhonov-all", "lam", "identity", (),
                                "Tikhonov on every Stokes component"),
    "tv": Regulariser("tv", "tv_weight", "s0", ("s0",), "isotropic total variation of s0"),
    "tv-s012": Regulariser("tv-s012", "tv_weight", "s0", ("s0", "s1", "s2"),
                           "isotropic total variation of s0, s1 and s2 (one weight)"),
}
#: relative Tikhonov weight (on s0) kept beside a TV regulariser (the measured TV runs' value)
TV_LAM = 1e-7
#: rules in the order they are offered; ``oracle`` needs the ground truth
WEIGHT_RULES = ("quasi-optimality", "l-curve", "discrepancy", "oracle")
DEFAULT_RULE = "quasi-optimality"
#: weight kind -> (lo, hi, count) of the geometric grid the grid rules solve on
DEFAULT_GRIDS = {"lam": (1e-9, 1e-3, 13), "tv_weight": (1e-7, 1e-4, 7)}
#: what each rule's criterion is, for tables and plots
CRITERIA = {"quasi-optimality": "||x(w_k) - x(w_k+1)|| / ||x(w_k)|| (largest-weight local "
                                "minimum above the first step)",
            "l-curve": "curvature of (log ||Ax-y||^2, log R(x)) (maximised)",
            "discrepancy": "||Ax-y||^2 / (tau sum noise_std^2) (target 1)",
            "oracle": "relative s0 error against the TRUTH (minimised; not a rule)"}


def regulariser(name: str) -> Regulariser:
    """The :class:`Regulariser` called ``name``; ValueError naming the choices otherwise."""
    if name not in REGULARISERS:
        raise ProblemError(f"regulariser: unknown {name!r}; choose from {list(REGULARISERS)}")
    return REGULARISERS[name]


def parse_weight(value) -> float | str:
    """A weight as given by a user or a file: a finite number >= 0, or a rule name of
    :data:`WEIGHT_RULES`. ProblemError (a ValueError) naming ``weight`` otherwise."""
    if isinstance(value, bool):
        raise ProblemError(f"weight: expected a number >= 0 or a rule {list(WEIGHT_RULES)}, "
                           f"got {value!r}")
    if isinstance(value, str):
        text = value.strip()
        if text in WEIGHT_RULES:
            return text
        try:
            value = float(text)
        except ValueError:
            raise ProblemError(f"weight: expected a number >= 0 or a rule {list(WEIGHT_RULES)}, "
                               f"got {value!r}") from None
    if not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise ProblemError(f"weight: must be a finite number >= 0 or a rule "
                           f"{list(WEIGHT_RULES)}, got {value!r}")
    return float(value)


def parse_grid(text: str, kind: str = "tv_weight") -> tuple:
    """``"lo,hi,count"`` as a (lo, hi, count) grid spec (0 < lo < hi, count >= 3)."""
    try:
        lo, hi, count = (s.strip() for s in str(text).split(","))
        lo, hi, count = float(lo), float(hi), int(count)
    except ValueError:
        raise ProblemError(f"weight grid: expected 'lo,hi,count' (e.g. "
                           f"{','.join(f'{v:g}' for v in DEFAULT_GRIDS[kind])}), got {text!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi and count >= 3):
        raise ProblemError(f"weight grid: needs 0 < lo < hi and count >= 3, got {text!r}")
    return lo, hi, count


def grid_weights(spec) -> np.ndarray:
    """The geometric grid of a (lo, hi, count) spec."""
    lo, hi, count = spec
    return np.logspace(math.log10(lo), math.log10(hi), int(count))


def problem_arguments(name: str, weight: float, *, lam: float | None = None) -> dict:
    """make_problem's keyword arguments for regulariser ``name`` at relative ``weight``
    (a number); ``lam`` is the Tikhonov weight beside TV (default :data:`TV_LAM`)."""
    reg = regulariser(name)
    if reg.kind == "lam":
        return {"lam": weight, "tikhonov": reg.tikhonov, "tv_weight": 0.0}
    return {"lam": TV_LAM if lam is None else lam, "tikhonov": reg.tikhonov,
            "tv_weight": weight, "tv_components": reg.tv_components}


def check_rule_possible(rule: str, problem: Problem) -> None:
    """ProblemError when ``rule`` cannot run on ``problem`` (oracle without a truth,
    discrepancy without a noise std)."""
    if rule == "oracle" and problem.x_true is None:
        raise ProblemError("weight: 'oracle' needs the ground truth (a simulated scene, or "
                           "--truth); it is not available on this problem")
    if rule == "discrepancy" and problem.noise_std is None:
        raise ProblemError("weight: 'discrepancy' needs the data's noise std (camera noise "
                           "or --noise); this problem has none")


@dataclass
class RuleOutcome:
    """The weight a rule chose and the curve it chose it from (every weight tried)."""

    rule: str
    kind: str  #: "lam" or "tv_weight"
    weight: float  #: chosen relative weight
    x: np.ndarray  #: the search's solution at the chosen weight (problem units)
    weights: list  #: relative weights tried, ascending
    criterion: list  #: the rule's criterion at each weight (NaN where it has none)
    residual_sq: list  #: ||A x(w) - y||^2 at each weight
    penalty: list  #: R(x(w)) at each weight (TV(x) or ||tikhonov_diag * x||^2)
    seconds: float  #: wall time of the whole rule (every search solve)
    solves: int
    interior: bool  #: the choice is not an end of the grid (bracketed, for discrepancy)
    uses_truth: bool  #: True only for the oracle
    statuses: list = field(default_factory=list)  #: search solve statuses (distinct)
    errors: list = field(default_factory=list)  #: relative s0 error per weight (oracle only)

    @property
    def criterion_name(self) -> str:
        return CRITERIA[self.rule]

    def summary(self) -> dict:
        """JSON-safe fields (no x): what --json prints and the files record."""
        def clean(v):
            return [None if not math.isfinite(float(a)) else float(a) for a in v]

        return {"rule": self.rule, "kind": self.kind, "weight": self.weight,
                "uses_truth": self.uses_truth,
                "label": self.rule + (" (uses the ground truth)" if self.uses_truth else ""),
                "criterion_name": self.criterion_name, "weights": clean(self.weights),
                "criterion": clean(self.criterion), "residual_sq": clean(self.residual_sq),
                "penalty": clean(self.penalty), "errors": clean(self.errors),
                "seconds": self.seconds, "solves": self.solves, "interior": self.interior,
                "statuses": list(self.statuses)}


def choose_weight(problem: Problem, kind: str, rule: str, solve: Callable[[Problem], np.ndarray],
                  grid=None, *, statuses: Callable[[], list] | None = None) -> RuleOutcome:
    """The relative weight of ``kind`` ("lam" or "tv_weight") that ``rule`` picks for
    ``problem`` (its other weight unchanged), with the rule's curve.

    ``solve(problem) -> x`` is any backend (the problem layer imports none; a memoising,
    warm-starting search such as :class:`polnlos_opt.solvers.weight_search.WeightSearch`
    makes a grid cheap). ``grid``: a (lo, hi, count) spec or the weights themselves
    (default :data:`DEFAULT_GRIDS`). The discrepancy principle brackets and bisects within
    [lo, hi] instead. ``statuses()`` lists the search's solve statuses (recorded).
    """
    if rule not in WEIGHT_RULES:
        raise ProblemError(f"weight: unknown rule {rule!r}; choose from {list(WEIGHT_RULES)}")
    check_rule_possible(rule, problem)
    if grid is None:
        grid = DEFAULT_GRIDS[kind]
    weights = grid_weights(grid) if isinstance(grid, tuple) else np.asarray(grid, float)
    t0 = time.perf_counter()
    if rule == "discrepancy":
        ratio = float(weights[1] / weights[0]) if len(weights) > 1 else 10.0
        c = discrepancy_weight(problem, kind, solve, lo=float(weights[0]), hi=float(weights[-1]),
                               grid_ratio=ratio, rtol=0.5)
        ev = sorted(c.evaluations)
        ws = [w for w, _ in ev]
        res = [r for _, r in ev]
        seconds = time.perf_counter() - t0
        return RuleOutcome(rule, kind, c.weight, c.x, ws, [r / c.target_sq for r in res], res,
                           [float("nan")] * len(ws), seconds, len(c.evaluations), c.bracketed,
                           False, statuses() if statuses else [])
    # quasi-optimality stops once its choice is settled (the weights below cannot change it)
    curve = weight_curve(problem, kind, solve, weights,
                         settled=quasi_settled if rule == "quasi-optimality" else None)
    if rule == "oracle":
        errors = [reweighted(problem, kind, c.weight).relative_error(c.x) for c in curve]
        i = int(np.nanargmin(errors))
        choice_w, choice_x, crit, interior = curve[i].weight, curve[i].x, errors, 0 < i < len(curve) - 1
    else:
        choice = (quasi_optimal_weight(kind, curve, interior=True, relative=True)
                  if rule == "quasi-optimality"
                  else lcurve_weight(kind, curve))
        choice_w, choice_x, interior = choice.weight, choice.x, choice.bracketed
        crit = choice.criterion  # the rule's criterion at each grid weight (module .weights)
        errors = []
    return RuleOutcome(rule, kind, float(choice_w), choice_x, [c.weight for c in curve], crit,
                       [c.residual_sq for c in curve], [c.penalty for c in curve],
                       time.perf_counter() - t0, len(curve), bool(interior), rule == "oracle",
                       statuses() if statuses else [], errors)


def build_weight(name: str, weight, grid=None) -> float:
    """The relative weight a problem is built at before :func:`settle_weight`: the number
    itself, or for a rule the top of its grid (default :data:`DEFAULT_GRIDS`)."""
    if not isinstance(weight, str):
        return float(weight)
    return float((grid if grid is not None else DEFAULT_GRIDS[regulariser(name).kind])[1])


def settle_weight(base: Problem, name: str, weight, grid=None, search=None) -> Problem:
    """``base`` (regulariser ``name`` built at :func:`build_weight`) with its weight settled:
    a number as it is, a rule by :func:`choose_weight` over ``grid`` with the solves of
    ``search(kind)`` (required then, e.g. :class:`polnlos_opt.solvers.weight_search.
    WeightSearch`; the problem layer imports no solver), the problem reweighted to the
    choice. The meta records ``regulariser``, ``weight_rule`` ("number" or the rule),
    ``weight_relative``, ``weight_rule_seconds`` and for a rule its curve
    ``weight_rule_curve`` (:meth:`RuleOutcome.summary`)."""
    if not isinstance(weight, str):
        base.meta.update(regulariser=name, weight_rule="number", weight_relative=float(weight),
                         weight_rule_seconds=0.0)
        return base
    if search is None:
        raise ProblemError(f"weight: the rule {weight!r} needs search solves (search="
                           f"polnlos_opt.solvers.weight_search.WeightSearch)")
    kind = regulariser(name).kind
    solve = search(kind)
    outcome = choose_weight(base, kind, weight, solve, grid,
                            statuses=getattr(solve, "statuses", None))
    p = reweighted(base, kind, outcome.weight)
    p.meta.update(regulariser=name, weight_rule=weight, weight_relative=outcome.weight,
                  weight_rule_seconds=outcome.seconds, weight_rule_curve=outcome.summary())
    return p


def plot_rule(summary: dict, path, title: str = "") -> None:
    """A small figure of a rule's criterion over the weights tried, the choice marked (PNG at
    ``path``, written atomically); ``summary`` is :meth:`RuleOutcome.summary`."""
    plt = pyplot()

    w = np.asarray(summary["weights"], float)
    c = np.asarray([np.nan if v is None else v for v in summary["criterion"]], float)
    ok = np.isfinite(c)
    fig, ax = plt.subplots(figsize=(4.2, 3.0))
    ax.plot(w[ok], c[ok], "o-", color="C0")
    ax.axvline(summary["weight"], color="C3", ls="--", lw=1,
               label=f"chosen {summary['weight']:.3g}")
    ax.set_xscale("log")
    if summary["rule"] != "l-curve" and np.all(c[ok] > 0):
        ax.set_yscale("log")
    ax.set_xlabel(f"relative {'TV weight' if summary['kind'] == 'tv_weight' else 'lam'}")
    ax.set_ylabel(summary["rule"] + (" (truth)" if summary["uses_truth"] else ""))
    ax.set_title(title or f"{summary['rule']}: {summary['criterion_name']}", fontsize=7)
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_png(fig, path, dpi=100)


__all__ = ["CRITERIA", "DEFAULT_GRIDS", "DEFAULT_RULE", "REGULARISERS", "Regulariser",
           "RuleOutcome", "TV_LAM", "WEIGHT_RULES", "build_weight", "check_rule_possible",
           "choose_weight",
           "grid_weights", "parse_grid", "parse_weight", "plot_rule", "problem_arguments",
           "regulariser", "settle_weight"]
