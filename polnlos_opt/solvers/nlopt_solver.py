"""NLopt backends: MMA ("nlopt-mma") and CCSAQ ("nlopt-ccsaq"), Svanberg's conservative
convex separable approximations, on the scaled problem: the constrained formulations
(``mma-constrained``, ``ccsaq-constrained``) of the ``nlopt`` family, kept as its
constrained rows. The ``nlopt`` registry name runs any of the family's formulations
(``options.formulation``): ``lbfgs-polar`` (its default, the fastest measured) and
``auglag-lbfgs`` (:mod:`.nlopt_polar`), ``mma-constrained`` and ``ccsaq-constrained`` (here).

    f_hat(u) = u^T Q u - 2 q^T u + ||y_hat||^2,   grad = 2 (Q u - q)   (Q = scaled.gram, q = A^T y)

(one n x n matvec per evaluation; the constant keeps f_hat equal to the true residual so that
NLopt's relative tolerances are relative to it; its cancellation costs about
log10(||y_hat||^2 / f_hat) digits, ~3 on the tiny scene.) Bounds are those implied by the set
(:func:`.scipy_solver.scaled_bounds`: s0 in [0, 1], s_k in [-rho, rho] where implied, else
[-1, 1]); the cones are vector inequality constraints (``add_inequality_mconstraint``, tolerance
0) in the smooth form of :func:`.scipy_solver.smooth_pixel_constraints`: exact
|s|^2 - (rho s0)^2 <= 0; thesis s1 -+ rho s0 <= 0 (linear rows) and |s|^2 - s0^2 <= 0, each with
its dense (m, n) Jacobian filled by fancy indexing (NLopt's interface is dense).

Box-only models (n_components == 1: intensity, known-angle) have no constraint rows; both names
then run NLopt's LD_LBFGS (Luksan's limited-memory variable metric, which handles bounds):
on the tiny scene it matches Clarabel (|relative gap| ~1e-8) in ~100 evaluations where MMA needs
~15000 (``options.extra['box_algorithm'] = 'mma'`` runs the named algorithm instead).

CCSA solves a dual problem with one variable per constraint row at every evaluation, each dual
evaluation costing O(rows x n) over NLopt's dense Jacobian; NLopt's default (dual solved to
ftol_rel 1e-14, up to 100000 dual evaluations) spent the whole of 120 s on the first evaluation
of the thesis scene (900 rows x 2700 unknowns), so ``dual_maxeval`` defaults to 100
(:data:`DEFAULT_PARAMS`; on the tiny scene the gap after 300 evaluations is about the same).

Measured (2 shared cores, noise 0.01): CCSA suits few constraints, not one active cone per
pixel against a dense ill-conditioned Q. Tiny scene, linear model (192 unknowns, 62 of 64 cones
active at the optimum): relative gap ~0.2 after 150 evaluations, 0.1-0.16 after 20 s, and both
algorithms may claim XTOL/FTOL ("optimal") at such gaps. Thesis scene, linear, exact (2700
unknowns, 900 cones), 120 s: MMA 11 evaluations, gap 1.1; CCSAQ 48 evaluations, gap 0.41.

Tolerances: ``options.tol`` sets ``ftol_rel`` and ``xtol_rel``. These are step-based: NLopt stops
when one outer iteration changes f by less than tol |f| or every u_j by less than tol |u_j|, which
is no optimality certificate (a slowly converging CCSA run stops early; the harness checks
optimality independently). ``max_iter`` is ``maxeval`` (objective evaluations, inner CCSA
iterations included) and ``time_limit`` is ``maxtime`` (checked between evaluations).
Result codes: SUCCESS / STOPVAL / FTOL / XTOL -> ``optimal`` (a claim), MAXEVAL -> ``max_iter``,
MAXTIME -> ``time_limit``, ROUNDOFF_LIMITED and other errors -> ``failed`` (with the best x).

The returned x is the best of (a) the lowest-objective evaluated iterate whose violation
(:meth:`ConstraintSet.max_violation`, scaled = relative units) is <= :data:`FEASIBILITY_TOL`
and (b) NLopt's final point projected exactly onto K; its violation is therefore <= 1e-9.
``options.extra``: ``x0`` (start, problem units, projected onto K; default s0 = 1/2, s = 0),
``params`` (dict passed to ``opt.set_param``, e.g. ``{"inner_maxeval": 10}``), ``box_algorithm``.
"""

from __future__ import annotations

import time

import nlopt
import numpy as np

from . import ALIASES, resolve_formulation, split_backend
from .base import Result, SolverOptions, Tracer, check, unknown_extra
from .nlopt_common import (CODE_NAMES, FEASIBILITY_TOL,  # noqa: F401
                           best_point, kept_errors, quadratic_objective, status_of)
from .scipy_solver import scaled_bounds, smooth_pixel_constraints, start_point

NAME = "nlopt"
ALGORITHMS = {"nlopt-mma": nlopt.LD_MMA, "nlopt-ccsaq": nlopt.LD_CCSAQ}
BOX_ALGORITHMS = {"lbfgs": nlopt.LD_LBFGS, "mma": None}  #: None: the registry name's algorithm
#: NLopt parameters set unless ``options.extra['params']`` overrides them (see module docstring)
DEFAULT_PARAMS = {"dual_maxeval": 100}

#: formulation of the ``nlopt`` registry name -> the registry name that runs it here
CONSTRAINED = {split_backend(spec)[1]: alias for alias, spec in ALIASES.items()}


def supports(problem):
    return supports_named(problem, "nlopt-mma")


def supports_formulation(problem, name: str, formulation: str):
    """Support of registry ``name`` in ``formulation`` (see :func:`solve_named`)."""
    if name == "nlopt":
        formulation = formulation or resolve_formulation(name)
        if formulation in CONSTRAINED:
            return supports_named(problem, CONSTRAINED[formulation])
        from .nlopt_polar import supports as polar_supports

        return polar_supports(problem, formulation)
    return supports_named(problem, name)


def supports_named(problem, name: str):
    if name not in ALGORITHMS:
        return False, f"nlopt: unknown registry name {name!r}; serves {sorted(ALGORITHMS)}"
    if problem.has_tv:
        return False, (f"{name}: total variation is nonsmooth on flat regions, where MMA / CCSAQ "
                       "need a gradient; solve TV problems with admm, clarabel or ipopt")
    return True, ""


def solve(problem, options: SolverOptions) -> Result:
    return solve_named(problem, options, "nlopt-mma")


def _dense_jacobian_filler(group, n: int):
    """A function writing group's Jacobian at u into NLopt's dense (m, n) buffer."""
    rows = np.repeat(np.arange(group.m), group.cols.shape[1])
    cols = group.cols.ravel()

    def fill(grad, u):
        grad.fill(0.0)
        grad[rows, cols] = group.jac(u).ravel()

    return fill


def solve_named(problem, options: SolverOptions, name: str) -> Result:
    if name == "nlopt":
        formulation = resolve_formulation(name, options.formulation)  # ValueError if unknown
        if formulation in CONSTRAINED:
            return solve_named(problem, options, CONSTRAINED[formulation])
        from . import nlopt_polar

        solvers = {"lbfgs-polar": nlopt_polar.solve_polar,
                   "auglag-lbfgs": nlopt_polar.solve_auglag}
        return solvers[formulation](problem, options)
    ok, reason = supports_named(problem, name)
    if not ok:
        raise ValueError(reason)
    unknown_extra(options, name, ("x0", "params", "box_algorithm"))
    box_choice = options.extra.get("box_algorithm", "lbfgs")
    check(box_choice in BOX_ALGORITHMS, "extra['box_algorithm']",
          f"one of {sorted(BOX_ALGORITHMS)}", repr(box_choice))
    t0 = time.perf_counter()
    sc = problem.scaled
    n = problem.n
    Q, q, c0 = sc.gram, sc.Aty, sc.yty
    groups = smooth_pixel_constraints(problem)
    algorithm = ALGORITHMS[name]
    if not groups and BOX_ALGORITHMS[box_choice] is not None:
        algorithm = BOX_ALGORITHMS[box_choice]
    lo, hi = scaled_bounds(problem)
    u0 = np.clip(start_point(problem, options), lo, hi)
    tracer = Tracer(options.trace)
    best = {"f": np.inf, "u": None}
    evals = [0]

    errors = []
    objective = quadratic_objective(Q, q, c0, sc.constraints, tracer, best, evals)

    opt = nlopt.opt(algorithm, n)
    opt.set_exceptions_enabled(False)
    opt.set_min_objective(kept_errors(errors, objective))
    opt.set_lower_bounds(lo)
    opt.set_upper_bounds(hi)
    for g in groups:
        fill = _dense_jacobian_filler(g, n)

        def constraint(result, u, grad, g=g, fill=fill):
            result[:] = g.value(u)
            if grad.size:
                fill(grad, u)

        opt.add_inequality_mconstraint(kept_errors(errors, constraint), np.zeros(g.m))
    opt.set_ftol_rel(options.tol)
    opt.set_xtol_rel(options.tol)
    opt.set_maxeval(int(options.max_iter))
    opt.set_maxtime(float(options.time_limit))
    params = {**DEFAULT_PARAMS, **dict(options.extra.get("params", {}))} if groups else \
        dict(options.extra.get("params", {}))
    for key, value in params.items():
        opt.set_param(str(key), float(value))
    build = time.perf_counter() - t0

    t1 = time.perf_counter()
    tracer.start()
    try:
        u_final = np.asarray(opt.optimize(u0), float)
    except Exception:
        if errors:
            raise errors[0] from None
        raise
    solve_s = time.perf_counter() - t1
    code = opt.last_optimize_result()

    u = best_point(sc, best["u"], u_final, lo, hi, tracer)
    status = status_of(code)
    code_name = CODE_NAMES.get(code, str(code))
    message = f"nlopt {opt.get_algorithm_name()}: {code_name}"
    if opt.get_errmsg():
        message += f" ({opt.get_errmsg()})"
    return Result(backend=name, x=problem.from_scaled(u), status=status,
                  iterations=int(opt.get_numevals()), build_seconds=build, solve_seconds=solve_s,
                  trace=tracer.finish(problem), message=message,
                  info={"nlopt_result": code_name, "algorithm": opt.get_algorithm_name(),
                        "evaluations": int(opt.get_numevals()), "ftol_rel": options.tol,
                        "xtol_rel": options.tol, "n_constraint_rows": sum(g.m for g in groups),
                        "params": params})
