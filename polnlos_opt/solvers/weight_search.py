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
statuses are recorded and printed: a curve from capped solves is inexact).

What the solves share (the rule must cost a small multiple of one solve): the reweighted
copies share the base problem's data and, for TV, its quadratic form Q (formed for the first
copy solved and installed in every later one); admm (and pdhg) keep their TV
x-step factorisations between weights (``reuse_factor``: only the TV weight changes, and the
x-step's matrix does not depend on it for one penalty pair); a Tikhonov search shares admm's
factor of A^T A between the copies (only lam's diagonal changes, which admm's Woodbury step
takes per weight); and every solve starts from the solution of the nearest weight solved so
far (the grid is walked from the largest weight down). :meth:`WeightSearch.start_of` gives the
final solve at the chosen weight the same start and shares.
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
        self._factors, self._A, self._a_norm = None, None, None
        self._rho = {}  #: relative weight -> admm's final penalty (a Tikhonov warm start)
        self._tv = None  #: (A, y, a_norm, lam, Q, A^T y, Lipschitz) of the first TV copy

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

    def _share_tv(self, p) -> None:
        """Give the TV reweighting ``p`` the quadratic form Q of the first copy (the same A, y
        and lam: only the TV weight differs), so Q is formed once and admm's and pdhg's cached
        x-step factorisations, keyed by Q itself, are reused."""
        if p.compressed:
            return
        if self._tv is None:
            sc = p.scaled
            self._tv = (p.A, p.y, p.a_norm, p.lam, sc.gram, sc.Aty, sc.lipschitz)
        elif p.A is self._tv[0] and p.y is self._tv[1] and (p.a_norm, p.lam) == self._tv[2:4] \
                and "gram" not in p.scaled.__dict__:
            p.use_precomputed(gram=self._tv[4], Aty=self._tv[5], lipschitz=self._tv[6])

    def _nearest(self, w):
        """The solved weight nearest ``w`` (log scale) with a finite answer, or None."""
        finite = [v for v in self.memo if np.all(np.isfinite(self.memo[v][0]))]
        return min(finite, key=lambda v: abs(np.log(max(v, 1e-300) / max(w, 1e-300))),
                   default=None)

    def start_of(self, p, backend: str | None = None) -> dict:
        """``extra`` options for a solve of ``p`` (a reweighting of the searched problem, e.g.
        the final solve at the chosen weight) by ``backend`` (default the search's): the
        nearest solved weight's x as x0, and the shared Q / A^T A factor and TV
        factorisation; {} for a backend other than admm and pdhg."""
        backend = backend or self.backend
        extra = {}
        if backend not in ("admm", "pdhg"):
            return extra
        if p.has_tv:
            self._share_tv(p)
            extra["reuse_factor"] = True
        elif backend == "admm":
            self._share(p)
        near = self._nearest(self.weight_of(p))
        if near is not None:
            extra["x0"] = self.memo[near][0]
            if not p.has_tv and backend == "admm" and near in self._rho:
                extra["rho0"] = self._rho[near]  # its penalty too: each change of rho costs
                # admm a new r x r factorisation
        return extra

    def __call__(self, p) -> np.ndarray:
        w = self.weight_of(p)
        if w not in self.memo:
            extra = self.start_of(p)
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


__all__ = ["WeightSearch", "SEARCH_MAX_ITER", "SEARCH_WALL_GUARD"]
