"""The contract every registered backend passes (optimisers and samplers alike).

Adding a backend is one module and one registry line (:mod:`polnlos_opt.backends`); these
tests then hold it to the interface: the statuses it may return, ``max_iter`` and
``time_limit`` honoured, the trace's shape, unknown options refused, and a feasible x or NaN
with a failure status.
"""

import math
import re
import time

import numpy as np
import pytest

from polnlos_opt import backends
from polnlos_opt.problem import Problem, tikhonov_weights
from polnlos_opt.solvers import STATUSES, SolverOptions
from polnlos_opt.solvers.base import TRACE_FIELDS

#: every backend in every named formulation, as "name:formulation"
NAMES = [f"{name}:{f}" for name in sorted(backends.BACKENDS) for f in backends.formulations(name)]
FEASIBLE_TOL = 1e-6  #: max violation (relative to I_max) of any returned x
LIMIT_SLACK = 5.0  #: s of start-up a time-limited run may take beyond its limit


def _small_problem(c: int, n_pixels: int, m: int, seed: int, **kw) -> Problem:
    rng = np.random.default_rng(seed)
    A = rng.random((m, n_pixels * c))
    x = np.zeros((n_pixels, c))
    x[:, 0] = 0.1 + 0.8 * rng.random(n_pixels)
    if c > 1:
        x[:, 1] = 0.3 * x[:, 0]
    x = x.ravel()
    return Problem(A=A, y=A @ x + 0.01 * rng.standard_normal(m), n_components=c, I_max=1.0,
                   rho_max=0.6, lam=1e-3, tikhonov_diag=tikhonov_weights(n_pixels, c, "s0"),
                   x_true=x, **kw)


@pytest.fixture(scope="module", params=["cone", "box", "tv"])
def small_problem(request):
    """A 4-pixel Stokes-cone problem (12 unknowns), a 9-pixel box problem and the cone
    problem with isotropic TV on s0 of its 2 x 2 image: every backend, the sampler included,
    can run them in well under a second per call (or refuses TV as ``unsupported``)."""
    if request.param == "tv":
        return _small_problem(3, 4, 24, 0, image_shape=(2, 2), tv_weight=0.5)
    return _small_problem(3, 4, 24, 0) if request.param == "cone" else _small_problem(1, 9, 18, 1)


def _check_result(p: Problem, res) -> None:
    assert res.status in STATUSES
    assert np.shape(res.x) == (p.n,)
    if np.all(np.isfinite(res.x)):
        assert p.max_violation(res.x) <= FEASIBLE_TOL, (res.backend, p.max_violation(res.x))
        assert math.isclose(res.objective, p.objective(res.x), rel_tol=1e-12)
    else:
        assert np.all(np.isnan(res.x)) and res.status not in ("optimal", "max_iter", "time_limit")
    for sample in res.trace:
        assert len(sample) == len(TRACE_FIELDS)
        assert all(isinstance(v, float) or np.isscalar(v) for v in sample)
    seconds = [s[0] for s in res.trace]
    assert seconds == sorted(seconds)


@pytest.mark.parametrize("name", NAMES)
def test_max_iter_is_honoured(name, small_problem):
    res = backends.run(small_problem, name, SolverOptions(max_iter=2))
    _check_result(small_problem, res)
    assert res.status in ("max_iter", "optimal", "unsupported"), res.message
    assert res.iterations <= 2, (res.iterations, res.message)


@pytest.mark.parametrize("name", NAMES)
def test_time_limit_is_honoured(name, small_problem):
    t0 = time.perf_counter()
    res = backends.run(small_problem, name, SolverOptions(time_limit=1e-3))
    elapsed = time.perf_counter() - t0
    _check_result(small_problem, res)
    assert res.status in ("time_limit", "optimal", "max_iter", "unsupported"), res.message
    assert elapsed < 1e-3 + LIMIT_SLACK


@pytest.mark.parametrize("name", NAMES)
def test_unknown_option_is_refused(name, small_problem):
    res = backends.run(small_problem, name, SolverOptions(extra={"no_such_option": 1}))
    assert res.status in ("failed", "unsupported")
    assert np.all(np.isnan(res.x))
    if res.status == "failed":
        assert "no_such_option" in res.message, res.message


@pytest.mark.parametrize("name", [n for n in NAMES
                                  if n.partition(":")[0] not in backends.SAMPLER_BACKENDS])
def test_optimisers_solve_the_small_problem(name, small_problem):
    res = backends.run(small_problem, name, SolverOptions(tol=1e-8, time_limit=30))
    _check_result(small_problem, res)
    if small_problem.has_tv and res.status == "unsupported":  # a backend without TV says so
        assert re.search("total.variation|TV", res.message), res.message
        assert np.all(np.isnan(res.x))
        return
    assert res.status == "optimal", res.message
    if small_problem.has_tv:  # every backend that solves TV claims a certified gap
        assert small_problem.certified_gap(res.x) <= 1e-5, (name, res.message)
    ref = backends.run(small_problem, "clarabel", SolverOptions(tol=1e-10))
    # the thesis's clipping ADMM and the natural CVXPY model with the solvers' default
    # tolerances are known to stop short (a finding of results/formulations.md, not a bug)
    tol = 1e-2 if name.startswith("admm-thesis") or ":natural-" in name else 1e-4
    assert small_problem.relative_gap(res.x, ref.objective) <= tol
    assert res.trace, "a traced run records at least its final point"


def test_unsupported_returns_nan_and_a_reason():
    big = _small_problem(3, 20, 80, 2)  # 60 unknowns: beyond emcee's range
    res = backends.run(big, "emcee", SolverOptions(max_iter=2))
    assert res.status == "unsupported" and res.message
    assert np.all(np.isnan(res.x))


def test_unknown_backend_names_the_choices():
    with pytest.raises(ValueError, match="available"):
        backends.backend_module("gurobi")


def test_registry_is_one_line_per_backend():
    for name, module in backends.BACKENDS.items():
        mod = backends.backend_module(name)
        assert mod.__name__ == module
        assert callable(getattr(mod, "solve", None)) or callable(getattr(mod, "solve_named", None))
        assert callable(getattr(mod, "supports", None)) or callable(getattr(mod, "supports_named",
                                                                              None))


def test_every_run_records_its_formulation(small_problem):
    """The default formulation is the registry's first; the name:formulation form and
    SolverOptions.formulation pick the same one; a wrong name is refused with the choices."""
    res = backends.run(small_problem, "ipopt", SolverOptions(max_iter=3))
    assert res.formulation == backends.formulations("ipopt")[0]
    res = backends.run(small_problem, "nlopt:auglag-lbfgs", SolverOptions(max_iter=3))
    assert res.formulation == "auglag-lbfgs"
    res = backends.run(small_problem, "nlopt", SolverOptions(max_iter=3,
                                                             formulation="auglag-lbfgs"))
    assert res.formulation == "auglag-lbfgs"
    with pytest.raises(ValueError, match="lbfgs-polar"):
        backends.run(small_problem, "nlopt:lbfgs", SolverOptions(max_iter=3))
    with pytest.raises(ValueError, match="disagree"):
        backends.run(small_problem, "nlopt:auglag-lbfgs", SolverOptions(formulation="lbfgs-polar"))


def test_formulations_are_declared_in_the_registry_only():
    """Formulation names have one home, the registry: no backend module lists its own copy."""
    for name in backends.BACKENDS:
        mod = backends.backend_module(name)
        for attr in ("FORMULATIONS", "DEFAULT_FORMULATION"):
            assert not hasattr(mod, attr), f"{mod.__name__}.{attr} repeats the registry"
