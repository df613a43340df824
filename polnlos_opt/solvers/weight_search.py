"""The solves of a weight rule: one problem reweighted many times, memoised and warm-started.

:class:`WeightSearch` is the ``solve`` callable that
:func:`polnlos_opt.problem.regularisation.choose_weight` (and the rules of
:mod:`polnlos_opt.problem.weights`) call once per weight: each weight is solved once (memo by
its relative value, 6 significant digits), by ``backend`` (default ``admm``, the fastest
certified backend on both Tikhonov and TV problems) to a certified gap ``tol`` (default 1e-4:
the image moves far less than between grid weights), each solve capped at ``max_iter``
iterations (:data:`SEARCH_MAX_ITER`), so the rule's curve does not depend on the machine's
load, and at ``time_limit`` seconds only as a guard against a hang
(:data:`SEARCH_WALL_GUARD`); its last iterate is used also when a solve stops at a limit (the
statuses are recorded and printed: a curve from capped solves is inexact).

What the solves share (the rule must cost a small multiple of one solve): the reweighted
copies share the base problem's data and, for TV, its quadratic form Q (formed once, before
the first copy is made, by :func:`regularised_problem`); admm (and pdhg) keep their TV
x-step factorisations between weights (``reuse_factor``: only the TV weight changes, and the
x-step's matrix does not depend on it for one penalty pair); a Tikhonov search shares admm's
factor of A^T A between the copies (only lam's diagonal changes, which admm's Woodbury step
takes per weight); and every solve starts from the solution of the nearest weight solved so
far (the grid is walked from the largest weight down).
"""

from __future__ import annotations

import numpy as np

from ..problem.regularisation import (DEFAULT_GRIDS, choose_weight, problem_arguments,
                                      regulariser)
from ..problem.weights import reweighted
from . import run
from .base import SolverOptions


SEARCH_MAX_ITER = 20000  #: iterations per search solve (admm reaches gap 1e-4 on glossy-close TV)
SEARCH_WALL_GUARD = 600.0  #: seconds per search solve: a hang guard, not the precision control


class WeightSearch:
    """``search(problem) -> x`` for the reweightings of one base problem (module docstring)."""

    def __init__(self, kind: str, *, backend: str = "admm", tol: float = 1e-4,
                 time_limit: float = SEARCH_WALL_GUARD, max_iter: int = SEARCH_MAX_ITER):
        self.kind, self.backend = kind, backend
        self.tol, self.time_limit, self.max_iter = tol, time_limit, max_iter
        self.memo = {}  #: relative weight -> (x, status, seconds, iterations)
        self._factors, self._A, self._a_norm = None, None, None
        self._rho = {}  #: relative weight -> admm's final penalty (a Tikhonov warm start)

    def weight_of(self, p) -> float:
        key = "lam_relative" if self.kind == "lam" else "tv_relative"
        return float(f"{p.meta[key]:.6g}")

    def _share(self, p) -> None:
        """Give ``p`` the factor of A^T A admm computed for an earlier copy (same A and
        scaling: only the weights differ) so it is factorised once per search."""
        sc = p.scaled
        if self._factors is None:
            self._factors = sc.__dict__.setdefault("_admm_data_factor", {})
        elif sc.A is self._A or (sc.A.shape == self._A.shape and p.a_norm == self._a_norm):
            sc.__dict__.setdefault("_admm_data_factor", self._factors)
        self._A, self._a_norm = sc.A, p.a_norm

    def __call__(self, p) -> np.ndarray:
        w = self.weight_of(p)
        if w not in self.memo:
            extra = {}
            if self.backend in ("admm", "pdhg"):
                if p.has_tv:
                    extra["reuse_factor"] = True
                elif self.backend == "admm":
                    self._share(p)
                finite = [v for v in self.memo if np.all(np.isfinite(self.memo[v][0]))]
                if finite:
                    near = min(finite, key=lambda v: abs(np.log(max(v, 1e-300) / max(w, 1e-300))))
                    extra["x0"] = self.memo[near][0]
                    if not p.has_tv and self.backend == "admm" and near in self._rho:
                        extra["rho0"] = self._rho[near]  # its penalty too: each change of rho
                        # costs admm a new r x r factorisation
            opts = SolverOptions(tol=self.tol, time_limit=self.time_limit, max_iter=self.max_iter,
                                 trace=False, extra=extra)
            res = run(p, self.backend, opts)
            if not np.all(np.isfinite(res.x)):
                raise ValueError(f"weight rule: the {self.backend} search solve at weight {w:g} "
                                 f"returned no answer ({res.status}: {res.message})")
            self.memo[w] = (res.x, res.status, res.solve_seconds, res.iterations)
            if isinstance(res.info.get("rho"), float) and res.info["rho"] > 0:
                self._rho[w] = res.info["rho"]
        return self.memo[w][0]

    def statuses(self) -> list:
        """The distinct statuses of the solves so far (sorted)."""
        return sorted({v[1] for v in self.memo.values()})


def regularised_problem(build, name: str, weight, *, lam: float | None = None, grid=None,
                        time_limit: float = SEARCH_WALL_GUARD, backend: str = "admm",
                        tol: float = 1e-4, max_iter: int = SEARCH_MAX_ITER):
    """(problem, RuleOutcome or None): the problem ``build(**kwargs)`` makes with regulariser
    ``name`` at ``weight`` (a relative number, or a rule name of
    :data:`~polnlos_opt.problem.regularisation.WEIGHT_RULES` evaluated here by a
    :class:`WeightSearch` over ``grid``, default the kind's
    :data:`~polnlos_opt.problem.regularisation.DEFAULT_GRIDS`). ``build`` takes
    make_problem's keyword arguments lam, tikhonov, tv_weight, tv_components. ``lam`` is the
    Tikhonov weight beside TV; ``tol``, ``max_iter``, ``time_limit``: each search solve's
    certified gap, iteration cap and wall-clock guard. The problem's meta records ``regulariser``, ``weight_rule``
    ("number" or the rule), ``weight_relative`` and ``weight_rule_seconds``."""
    reg = regulariser(name)
    if not isinstance(weight, str):
        p = build(**problem_arguments(name, float(weight), lam=lam))
        p.meta.update(regulariser=name, weight_rule="number", weight_relative=float(weight),
                      weight_rule_seconds=0.0)
        return p, None
    spec = grid if grid is not None else DEFAULT_GRIDS[reg.kind]
    hi = spec[1] if isinstance(spec, tuple) else max(spec)
    base = build(**problem_arguments(name, float(hi), lam=lam))
    if reg.kind == "tv_weight" and backend in ("admm", "pdhg") and not base.compressed:
        _ = base.scaled.gram  # formed once: every TV reweighting shares it
    search = WeightSearch(reg.kind, backend=backend, time_limit=time_limit, tol=tol,
                          max_iter=max_iter)
    outcome = choose_weight(base, reg.kind, weight, search, spec, statuses=search.statuses)
    p = reweighted(base, reg.kind, outcome.weight)
    if reg.kind == "lam" and backend == "admm":
        search._share(p)  # the final solve reuses the search's factor of A^T A
    p.meta.update(regulariser=name, weight_rule=weight, weight_relative=outcome.weight,
                  weight_rule_seconds=outcome.seconds, weight_rule_curve=outcome.summary())
    return p, outcome


__all__ = ["WeightSearch", "regularised_problem", "SEARCH_MAX_ITER", "SEARCH_WALL_GUARD"]
