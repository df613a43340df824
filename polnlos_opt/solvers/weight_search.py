"""The solves of a weight rule: one problem reweighted many times, memoised and warm-started.

:class:`WeightSearch` (``search(kind)``, as :meth:`polnlos_opt.problem.spec.ProblemSpec.build`
and :func:`polnlos_opt.problem.regularisation.settle_weight` take it) is the ``solve``
callable that
:func:`polnlos_opt.problem.regularisation.choose_weight` (and the rules of
:mod:`polnlos_opt.problem.weights`) call once per weight: each weight is solved once (memo by
its relative value, 6 significant digits), by ``backend`` (default ``admm``, the fastest
certified backend on both Tikhonov and TV problems) to a certified gap ``tol`` (default 1e-4:
the image moves far less than between grid weights), each solve capped at ``max_iter``
iterations (:data:`SEARCH_MAX_ITER`), so the rule's curve does not depend on the machine's
load, and at ``time_limit`` seconds only as a guard against a hang
(:data:`SEARCH_WALL_GUARD`); its last iterate is used also when a solve stops at a limit (the
statuses are recorded and printed: a curve from capped solves is inexact). For TV problems admm keeps its factorisation between weights (``reuse_factor``:
only the TV weight changes) and starts from the solution of the nearest weight solved so far.
"""

from __future__ import annotations

import numpy as np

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

    def weight_of(self, p) -> float:
        key = "lam_relative" if self.kind == "lam" else "tv_relative"
        return float(f"{p.meta[key]:.6g}")

    def __call__(self, p) -> np.ndarray:
        w = self.weight_of(p)
        if w not in self.memo:
            extra = {}
            if self.backend == "admm" and p.has_tv:
                extra["reuse_factor"] = True
                finite = [v for v in self.memo if np.all(np.isfinite(self.memo[v][0]))]
                if finite:
                    near = min(finite, key=lambda v: abs(np.log(max(v, 1e-300) / max(w, 1e-300))))
                    extra["x0"] = self.memo[near][0]
            opts = SolverOptions(tol=self.tol, time_limit=self.time_limit, max_iter=self.max_iter,
                                 trace=False, extra=extra)
            res = run(p, self.backend, opts)
            if not np.all(np.isfinite(res.x)):
                raise ValueError(f"weight rule: the {self.backend} search solve at weight {w:g} "
                                 f"returned no answer ({res.status}: {res.message})")
            self.memo[w] = (res.x, res.status, res.solve_seconds, res.iterations)
        return self.memo[w][0]

    def statuses(self) -> list:
        """The distinct statuses of the solves so far (sorted)."""
        return sorted({v[1] for v in self.memo.values()})


__all__ = ["WeightSearch", "SEARCH_MAX_ITER", "SEARCH_WALL_GUARD"]
