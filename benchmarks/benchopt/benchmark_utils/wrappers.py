"""Thin benchopt solvers over the backend registry (:func:`polnlos_opt.backends.run`).

Each solver file names one registry backend; the backend runs at its default (best measured)
formulation with the options ``polnlos bench`` gives it at the mid tier (``tol`` = 1e-7, the
tier's tolerance / 10; a solver parameter), on a fresh copy of the problem holding the
precomputed quadratic form as a harness worker's does (:func:`.problems.fresh_copy`, made in
the untimed ``pre_run_hook``), so a run here and a run of the harness pay for the same work.

* :class:`CallbackSolver` (iterative backends: admm, admm-thesis, pdhg, fista, nlopt, scipy): one run,
  ``sampling_strategy = "callback"``. The backend's own trace sampler
  (:class:`polnlos_opt.solvers.base.Tracer`, 12 samples per decade of iterations) hands each
  sampled iterate to benchopt's callback through the registry's trace sink
  (:func:`polnlos_opt.solvers.base.set_trace_sink`, the hook ``polnlos bench`` streams its
  traces with); every sample is a point of the curve (``get_next``: the next sample), and
  the time the callback spends evaluating is excluded from both clocks. The curve ends where
  the backend's own stopping rule ends the run (admm: a certified gap <= ``tol``; the answer
  it returns is the last point, at the time it returned), or when
  benchopt stops it (``--timeout``, ``-n``): the next sample then raises :class:`StopRun`
  inside the backend, which the registry records as a failed run, and the point benchopt
  evaluated last is the result. ``--timeout`` is also the backend's ``time_limit``.
* :class:`ToleranceSolver` (interior-point backends: clarabel, ipopt, cvxpy):
  ``sampling_strategy = "tolerance"``, one solve per tolerance 1, 0.1, 0.01, ... down to the
  ``tol`` parameter; the last solve is the harness's run (its tolerance and options; the
  time limit is :data:`DEFAULT_TIME_LIMIT`, as every solve here).

``get_result`` also returns ``backend_seconds``: the wall time of ``backends.run`` less the
time spent in the trace sink (the harness's ``seconds``; NaN for a point inside a run), so a
curve's last ``time`` minus it is the wrapper's own overhead.

A backend that does not support the problem (``supports``, e.g. nlopt on a TV problem) is
skipped with its reason.
"""

from __future__ import annotations

import math
import time

import numpy as np
from benchopt import BaseSolver
from benchopt.stopping_criterion import NoCriterion, StoppingCriterion

from polnlos_opt import backends
from polnlos_opt.problem.verdict import TIERS
from polnlos_opt.solvers import split_backend
from polnlos_opt.solvers.base import set_trace_sink

from .problems import fresh_copy

#: the harness's tolerance at the mid tier (polnlos_opt.bench.spec.BackendSpec.options)
HARNESS_TOL = TIERS["mid"] / 10
#: a backend's time limit when benchopt gives no --timeout, s
DEFAULT_TIME_LIMIT = 600.0
#: iteration cap of a callback run (benchopt's -n and --timeout end the curve before it)
CALLBACK_MAX_ITER = 10 ** 7


class StopRun(Exception):
    """Raised in the trace sink when benchopt's callback says stop: ends the backend's run."""


def supports(problem, backend: str) -> tuple[bool, str]:
    """(ok, reason) of ``backend`` (``name[:formulation]``) on ``problem``, as
    :func:`polnlos_opt.solvers.run` decides it before solving."""
    name, formulation = split_backend(backend)
    mod = backends.backend_module(name)
    formulation = backends.resolve_formulation(name, formulation)
    if hasattr(mod, "supports_formulation"):
        return mod.supports_formulation(problem, name, formulation)
    if hasattr(mod, "supports_named"):
        return mod.supports_named(problem, name)
    return mod.supports(problem)


class BackendSolver(BaseSolver):
    """Shared part of the wrappers: ``backend`` is the registry name (``name[:formulation]``)."""

    backend = ""
    parameters = {"tol": [HARNESS_TOL]}
    requirements = []
    time_limit = DEFAULT_TIME_LIMIT  #: the backend's time limit per solve, s

    def skip(self, problem, **objective):
        ok, reason = supports(problem, self.backend)
        return (False, None) if ok else (True, f"{self.backend}: {reason}")

    def set_objective(self, problem, **objective):
        self.problem = problem
        self.x = np.zeros(problem.n)  # feasible (every constraint set holds 0)

    def fresh(self) -> None:
        """A new copy of the problem for the next run (untimed: called in pre_run_hook)."""
        self.run_problem = fresh_copy(self.problem)
        self.x = np.zeros(self.problem.n)
        self.status, self.message = "", ""
        self.backend_seconds = math.nan
        self.sink_seconds = 0.0

    def solve(self, options: backends.SolverOptions):
        """``backends.run`` of the run's problem; ``backend_seconds`` its wall time less the
        time spent in the trace sink (benchopt's evaluations): the harness's ``seconds``."""
        t0 = time.perf_counter()
        res = backends.run(self.run_problem, self.backend, options)
        self.backend_seconds = time.perf_counter() - t0 - self.sink_seconds
        self.status, self.message = res.status, res.message
        return res

    def get_result(self):
        return dict(x=self.x, backend_seconds=self.backend_seconds)


class CallbackSolver(BackendSolver):
    """An iterative backend whose trace samples are benchopt's callback calls."""

    sampling_strategy = "callback"
    stopping_criterion = NoCriterion(strategy="callback")

    def get_next(self, stop_val):
        return stop_val + 1  # evaluate at every trace sample (already 12 per decade)

    def warm_up(self):
        self.run_once(2)  # compiled kernels and imports, outside every timed run

    def pre_run_hook(self, stop_val):
        self.fresh()

    def run(self, callback):
        problem = self.run_problem
        stopped = []

        def sink(seconds, u):
            t0 = time.perf_counter()
            if stopped:
                raise StopRun("benchopt's stopping criterion")
            self.x = problem.from_scaled(u)
            go_on = callback()
            self.sink_seconds += time.perf_counter() - t0
            if not go_on:
                stopped.append(True)
                raise StopRun("benchopt's stopping criterion")

        timeout = getattr(getattr(callback, "stopping_criterion", None), "timeout", None)
        options = backends.SolverOptions(
            tol=self.tol, max_iter=CALLBACK_MAX_ITER, trace=True,
            time_limit=float(timeout) if timeout else DEFAULT_TIME_LIMIT)
        if not callback():  # the starting point (0, feasible) at time 0
            return
        set_trace_sink(sink)
        try:
            res = self.solve(options)
        finally:
            set_trace_sink(None)
        if not stopped and np.all(np.isfinite(res.x)):
            self.x = res.x  # the answer, returned after the last trace sample: its own point
            callback()


class ToleranceSchedule(StoppingCriterion):
    """Stop once the tolerance schedule has reached the solver's ``tol`` (NaN: diverged)."""

    def __init__(self, strategy="tolerance", key_to_monitor="value", minimize=True):
        super().__init__(strategy=strategy, key_to_monitor=key_to_monitor, minimize=minimize)

    def init_stop_val(self):
        super().init_stop_val()
        return 1.0  # the schedule's first tolerance (benchopt's own start is 3e38)

    def check_convergence(self, objective_list):
        stop_val = objective_list[-1]["stop_val"]
        floor = getattr(self.solver, "tol", HARNESS_TOL)
        done = stop_val <= floor * (1 + 1e-9)
        return done, 1.0 if done else math.log(min(stop_val, 1.0)) / math.log(floor)


class ToleranceSolver(BackendSolver):
    """An interior-point backend solved once per tolerance of a decade schedule."""

    sampling_strategy = "tolerance"
    stopping_criterion = ToleranceSchedule()

    def get_next(self, stop_val):
        return max(min(stop_val, 1.0) / 10.0, getattr(self, "tol", HARNESS_TOL))

    def tolerance_options(self, tol: float) -> backends.SolverOptions:
        """The backend's options at a schedule tolerance above ``self.tol``."""
        return backends.SolverOptions(tol=tol, time_limit=self.time_limit)

    def pre_run_hook(self, stop_val):
        self.fresh()

    def run(self, stop_val):
        tol = min(float(stop_val), 1.0)
        if tol <= self.tol * (1 + 1e-9):  # the harness's run
            options = backends.SolverOptions(tol=self.tol, time_limit=self.time_limit)
        else:
            options = self.tolerance_options(tol)
        res = self.solve(options)
        self.x = res.x
