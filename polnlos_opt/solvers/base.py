"""One interface for every backend: ``solve(problem, options) -> Result``.

A backend module defines ``NAME``, ``supports(problem) -> (bool, reason)`` and
``solve(problem, options) -> Result``. Backends work on ``problem.scaled`` and return x in the
problem's units. :func:`polnlos_opt.solvers.run` wraps every call: it refuses unsupported
problems, turns exceptions into status ``failed`` and recomputes ``objective`` with the one
definition in :mod:`polnlos_opt.problem`. A backend's own claims are kept in ``status`` and
``message``; the independent checks live in ``Problem.evaluate``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from threadpoolctl import threadpool_limits

#: optimal: the backend claims success; max_iter / time_limit: stopped at a limit with its
#: best iterate; failed: error or non-success answer; unsupported: refused before solving;
#: crashed: the worker process died (set by the harness).
STATUSES = ("optimal", "max_iter", "time_limit", "failed", "unsupported", "crashed")


#: the fields of one trace sample, in order
TRACE_FIELDS = ("seconds", "objective", "max_violation", "relative_error")


def trace_point(problem, x, seconds: float) -> list:
    """A one-sample trace [(seconds, f(x), max violation, relative error)] of a finite x."""
    if not np.all(np.isfinite(x)):
        return []
    return [(seconds, problem.objective(x), problem.max_violation(x), problem.relative_error(x))]


@dataclass
class SolverOptions:
    tol: float = 1e-8  #: backend's own stopping tolerance (meaning documented per backend)
    max_iter: int = 20000
    time_limit: float = 60.0  #: wall-clock seconds, hard where the backend allows it
    trace: bool = True  #: sample iterates along the path (objective computed afterwards)
    verbose: bool = False
    extra: dict = field(default_factory=dict)  #: backend-specific options
    #: named formulation of the backend (:data:`polnlos_opt.solvers.FORMULATIONS`); "" = the
    #: backend's default, its best measured one (``solvers.run`` fills in the name it ran)
    formulation: str = ""

    def __post_init__(self):
        check(self.tol > 0, "tol", "> 0", self.tol)
        check(self.max_iter >= 1, "max_iter", ">= 1", self.max_iter)
        check(self.time_limit > 0, "time_limit", "> 0", self.time_limit)


def check(ok: bool, key: str, must: str, got) -> None:
    """The one form of an option error: ValueError ``<key>: must be <must>, got <got>``
    unless ``ok``."""
    if not ok:
        raise ValueError(f"{key}: must be {must}, got {got}")


def auto_or_positive(o: dict, key: str) -> None:
    """Check that option ``key`` is "auto" or a number > 0."""
    check(o[key] == "auto" or isinstance(o[key], (int, float)) and o[key] > 0, key,
          "'auto' or > 0", repr(o[key]))


def unknown_extra(options, name: str, known) -> None:
    """ValueError naming the ``options.extra`` keys that backend ``name`` does not know."""
    unknown = set(options.extra) - set(known)
    if unknown:
        raise ValueError(f"extra: unknown {name} options {sorted(unknown)}; known {sorted(known)}")


def known_options(options, name: str, defaults: dict, more: dict | None = None) -> dict:
    """``defaults`` (then ``more``) updated by ``options.extra``; ValueError on a key not in
    ``defaults`` or a ``blas_threads`` below 1."""
    unknown_extra(options, name, defaults)
    o = {**defaults, **(more or {}), **options.extra}
    check(o["blas_threads"] is None or int(o["blas_threads"]) >= 1, "blas_threads",
          ">= 1 or None", o["blas_threads"])
    return o


@dataclass
class Result:
    backend: str
    x: np.ndarray  #: solution in the problem's units and ordering
    status: str
    objective: float = float("nan")  #: Problem.objective(x), set by the wrapper
    iterations: int = 0
    build_seconds: float = 0.0  #: model building (e.g. CasADi graph, factorisations)
    solve_seconds: float = 0.0
    #: (seconds, objective, max_violation, relative_error) samples along the path
    #: (:data:`TRACE_FIELDS`; relative_error NaN without a truth)
    trace: list = field(default_factory=list)
    message: str = ""
    info: dict = field(default_factory=dict)
    formulation: str = ""  #: the named formulation that ran (set by ``solvers.run``)


#: process-wide receiver of trace samples as they are taken: ``sink(seconds, u)`` (scaled
#: iterate) or None. The benchmark worker sets it (:func:`set_trace_sink`) to stream a run's
#: path to the harness, so a run killed at its hard limit still has its trace.
_TRACE_SINK = None


def set_trace_sink(sink) -> None:
    """Install ``sink(seconds, u)`` (or None) for every :class:`Tracer` created afterwards."""
    global _TRACE_SINK
    _TRACE_SINK = sink


class Tracer:
    """Samples (time, iterate) at roughly geometric iteration counts, cheaply.

    The objective and violations of each sample are computed after the solve by
    :meth:`finish`, outside the timed region. With a trace sink installed
    (:func:`set_trace_sink`) each sample is also handed to it when taken; the time the sink
    takes is excluded from the samples' clock.
    """

    def __init__(self, enabled: bool = True, per_decade: int = 12):
        self.enabled = enabled
        self.sink = _TRACE_SINK
        self.samples: list[tuple[float, np.ndarray]] = []
        self.t0 = time.perf_counter()
        self._next = 1
        self._ratio = 10 ** (1 / per_decade)

    def start(self) -> None:
        self.t0 = time.perf_counter()

    def maybe(self, iteration: int, u: np.ndarray) -> None:
        if self.enabled and iteration >= self._next:
            self.add(u)
            self._next = max(self._next + 1, int(self._next * self._ratio))

    def add(self, u: np.ndarray) -> None:
        if self.enabled:
            t = time.perf_counter()
            self.samples.append((t - self.t0, np.array(u, dtype=float)))
            if self.sink is not None:
                self.sink(t - self.t0, self.samples[-1][1])
                self.t0 += time.perf_counter() - t  # the sink's time is not the solver's

    def finish(self, problem) -> list:
        """The :func:`trace_point` of every sample with a finite iterate."""
        return [p for t, u in self.samples for p in trace_point(problem, problem.from_scaled(u), t)]


def start_clock(options: SolverOptions) -> tuple[Tracer, float, float]:
    """An iteration loop's clock: a started :class:`Tracer` (``options.trace``), its start
    time t0 (perf_counter, s) and the deadline t0 + ``options.time_limit``."""
    tracer = Tracer(options.trace)
    tracer.start()
    return tracer, tracer.t0, tracer.t0 + options.time_limit


def solve_with(body, problem, options, o: dict):
    """``body(problem, options, o, build_seconds)`` with Q, A^T y and y^T y formed first (the
    build, timed) and ``o["blas_threads"]`` BLAS threads."""
    t_build = time.perf_counter()
    sc = problem.scaled
    _ = (sc.gram, sc.Aty, sc.yty)
    build_seconds = time.perf_counter() - t_build
    with threadpool_limits(limits=o["blas_threads"], user_api="blas"):
        return body(problem, options, o, build_seconds)
