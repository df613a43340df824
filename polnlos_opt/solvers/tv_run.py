"""What the first-order TV backends (:mod:`.admm_tv`, :mod:`.pdhg_tv`, :mod:`.fista_tv`)
share: when to polish and what to return (:class:`Finisher`, :func:`tv_result`), the dense
x-step inverse (:func:`dense_inverse`) and the size rule (:func:`dense_supports`); their solve
wrapper is :func:`.base.solve_with`."""

from __future__ import annotations

import time

import numpy as np
from scipy.linalg import lapack

from forward.memory import require_memory

from .base import Result
from .tv_polish import POLISH_MAX_N, polish_tv


def dense_supports(problem, name: str, what: str):
    """(ok, reason): a backend whose dense n x n ``what`` is for n <= POLISH_MAX_N."""
    if problem.n > POLISH_MAX_N:
        return False, f"{name}: its dense {what} is for n <= {POLISH_MAX_N}, got {problem.n}"
    return True, ""


def dense_inverse(M: np.ndarray, what: str) -> np.ndarray:
    """The upper triangle of M^-1 for a symmetric positive definite M (overwritten): Cholesky
    (dpotrf) then its inverse (dpotri), n^3 flops, applied by dsymv (one pass over n^2 / 2
    entries per product: measured 0.62 ms at n = 1200, a sixth of two triangular solves)."""
    U, info = lapack.dpotrf(M, lower=0, overwrite_a=1, clean=0)
    if info != 0:
        raise RuntimeError(f"dpotrf: {what} not positive definite (info {info})")
    inv, info = lapack.dpotri(U, lower=0, overwrite_c=1)
    if info != 0:
        raise RuntimeError(f"dpotri: {what}: info {info}")
    return inv


class FactorCache:
    """The last ``size`` x-step factorisations of runs with ``reuse_factor``, newest last,
    found by the identity of the matrices they factorise and a key of the other values."""

    def __init__(self, size: int = 3):
        self.size, self.entries = size, []

    def get(self, mats: tuple, key, build, reuse: bool):
        """(the cached factorisation of ``mats`` and ``key``, True), else (``build()``, False)
        (kept when ``reuse``)."""
        for entry in self.entries if reuse else ():
            if all(a is b for a, b in zip(entry[0], mats)) and entry[1] == key:
                return entry[2], True
        value = build()
        if reuse:
            self.entries.append((mats, key, value))
            del self.entries[:-self.size]
        return value, False


def check_dense_memory(n: int, backend: str) -> None:
    require_memory(8.0 * n * n, f"{backend}'s dense {n} x {n} x-step inverse", "problem",
                   hint="a smaller grid, or admm with tv_factor 'split'")


class Finisher:
    """What a first-order TV run returns and when it polishes (scaled units).

    At each of the run's checks :meth:`offer` gets its feasible iterate u, TV dual p, its
    unprojected point v (admm's x-step point, pdhg's u~), the groups its TV variable holds at
    exactly zero and the Lagrangian bound of u at (v, p) (``own_gap``, computed by the run
    with Q). That bound is second order in ||u - v||; where it is not yet within the
    tolerance but below ``trigger``, the run's point is polished (:func:`polish_tv`, to the
    run's tolerance and deadline), again only after the bound fell ``progress`` x and at least
    ``wait`` x the last polish's own time has passed (polishing takes at most about a third
    of the run), and at most ``max_attempts`` times.
    :attr:`best` is the best (u, p, v, in-run gap) seen; a point counts as certified only
    when the verdict's computation, :func:`polnlos_opt.problem.certificate.certify_at`
    (extended precision, products with A), confirms it <= tol."""

    def __init__(self, problem, tol: float, deadline: float, *, enabled: bool = True,
                 trigger: float = 1e-3, progress: float = 3.0, wait: float = 1.0,
                 max_attempts: int = 6):
        self.problem, self.sc = problem, problem.scaled
        self.tol, self.deadline = float(tol), deadline
        self.enabled, self.trigger, self.progress = enabled, trigger, progress
        self.wait, self.max_attempts = wait, max_attempts
        self.target = self.tol  #: the in-run gap asked (lowered if rounding bites)
        self.best = None  #: (u, p, v or None, in-run gap)
        self.exact = None  #: the verdict's gap of best, once computed
        self.attempts = self.rounds = 0
        self.seconds = 0.0
        self._next_time = -np.inf
        self._next_gap = np.inf

    def _keep(self, u, p, v, gap) -> None:
        if self.best is None or gap < self.best[3]:
            self.best = (np.array(u, float), np.array(p, float),
                         None if v is None else np.array(v, float), float(gap))
            self.exact = None

    def _exact(self) -> float:
        from ..problem.certificate import certify_at

        if self.exact is None:
            u, p, v, _ = self.best
            pr = self.problem
            self.exact = certify_at(pr, pr.from_scaled(u), pr.from_scaled(u if v is None else v),
                                    p).certified_gap
        return self.exact

    def _certified(self) -> bool:
        if self.best is None or self.best[3] > self.target:
            return False
        if self._exact() > self.tol:  # rounding of the in-run gap: ask more of the next
            self.target = self.target / 10
        return self.exact <= self.tol

    def offer(self, u, p, v, flat, own_gap: float) -> bool:
        """Record the iterate, polish when due (class docstring); True once certified."""
        self._keep(u, p, v, own_gap)
        if self._certified():
            return True
        now = time.perf_counter()
        if not (self.enabled and own_gap <= min(self.trigger, self._next_gap)
                and now >= self._next_time and now < self.deadline
                and self.attempts < self.max_attempts):
            return False
        res = polish_tv(self.sc, u, p, flat, target=self.target, deadline=self.deadline)
        self.attempts += 1
        self.rounds += res.rounds
        self.seconds += res.seconds
        self._next_time = time.perf_counter() + self.wait * res.seconds
        self._next_gap = own_gap / self.progress
        self._keep(res.u, res.p, None, res.gap)
        return self._certified()

    def final(self, u, p, v, own_gap: float):
        """(u, p, v or None, the verdict's gap) of the best recorded point and the run's last."""
        self._keep(u, p, v, own_gap)
        return self.best[0], self.best[1], self.best[2], self._exact()

    def info(self) -> dict:
        return {"polish_attempts": self.attempts, "polish_rounds": self.rounds,
                "polish_seconds": self.seconds}


def tv_result(name: str, label: str, problem, run: tuple, tracer, finish: Finisher,
              build_seconds: float, info: dict) -> Result:
    """The :class:`Result` of a first-order TV run; ``run`` = (status, iterations, the answer
    u_best and the run's last iterate (scaled), the verdict's gap); "(polished)" in the
    message when the polish's point is the answer."""
    status, k, u_best, u_last, gap = run
    tracer.add(u_best)
    polished = " (polished)" if finish.attempts and not np.array_equal(u_best, u_last) else ""
    return Result(backend=name, x=problem.from_scaled(u_best), status=status, iterations=k,
                  build_seconds=build_seconds, solve_seconds=time.perf_counter() - tracer.t0,
                  trace=tracer.finish(problem),
                  message=f"{label} {status} after {k} iterations{polished} (certified gap "
                          f"{gap:.2e})", info=info)


__all__ = ["FactorCache", "Finisher", "check_dense_memory", "dense_inverse", "dense_supports",
           "tv_result"]
