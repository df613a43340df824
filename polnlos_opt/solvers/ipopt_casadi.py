"""IPOPT (MUMPS) through CasADi nlpsol/MX on the scaled problem.

Named formulations ``<Hessian form>-<cone form>`` (``options.formulation``, listed in
:data:`polnlos_opt.solvers.FORMULATIONS`; ``ipopt:<name>`` in the CLI and benchmark files):

* ``factor-perspective`` (default, the registry's first: the fastest measured,
  results/formulations.md), ``factor-squared``: the low-rank factor W below, where A^T A has
  one (rank <= ``FACTOR_MAX_SHARE`` n at the tolerance's truncation); otherwise the dense
  Hessian (``info["hessian_form"]`` says which ran);
* ``dense-perspective``, ``dense-squared``: the quadratic form itself.

Hessian forms of f_hat(u) = u^T Q u - 2 q^T u + y_hat^T y_hat (Q = problem.scaled.gram,
q = A_hat^T y_hat):

* factor: a pivoted Cholesky factor W (r x n) of A_hat^T A_hat (:mod:`.lowrank`), truncated
  once the trace of the remainder E = A_hat^T A_hat - W^T W is <= the tolerance's share
  (:func:`.lowrank.trace_tolerance`: the bound trace(E) ||u||^2 on the objective change stays
  below ``TRUNCATION_SHARE`` x ``options.tol`` relative to f; ``extra["rank_tol"]`` sets
  trace(E) instead), and extra variables z = W u:
  minimise z^T z + sum(lam d^2 u^2) - 2 q^T u + const s.t. W u - z = 0 (linear rows,
  ``jac_c_constant``). The Lagrangian Hessian is block diagonal and cheap; the bound at the
  answer is recorded as ``info["truncation_bound"]`` (and ``_rel``, relative to f_hat); f is
  recomputed exactly by the wrapper. MUMPS eliminates the W rows first, so the gain is in
  the build (no dense n x n symbolic Hessian), the evaluations and a rank-r front.
* dense: the quadratic form itself, Hessian 2 triu(Q).

All matrices and vectors (W or Q, q, lam d^2, rho, the constant) are NLP *parameters*, so one
built solver serves every problem of the same structure. Models are cached in this module by
(n, n_components, constraints, cone form, formulation, TV structure or None, r), r rounded up to a multiple of
``RANK_BUCKET`` (W padded with zero rows, which changes nothing), and their nlpsol instances
by the IPOPT options (tol, verbose, extra pass-through); ``max_iter`` and ``time_limit`` are
enforced by the iteration callback, so they never force a rebuild. ``info["cache_hit"]``
says whether this call reused a built solver.

Constraints, per pixel (s0, s = (s1, s2[, s3])): 0 <= s0 <= 1 as variable bounds and

* ``"exact"``:  |s|^2 - (rho s0)^2 <= 0,
* ``"thesis"``: s1 - rho s0 <= 0, s1 + rho s0 >= 0 and |s|^2 - s0^2 <= 0,
* 1-component models: bounds only.

With s0 >= 0 these squared forms describe exactly the convex sets of
:mod:`polnlos_opt.constraints`. ``extra["cone_form"] = "perspective"`` writes the cone rows as
|s|^2 / s0 - a s0 <= 0 instead (convex, non-degenerate at the apex, with
``bound_relax_factor`` 0 so s0 > 0 stays strict): with the factor Hessian the fastest form
measured on the thesis and glossy-close scenes (results/formulations.md). The apex (s0 = 0, s = 0) is
degenerate for the squared form, so the default start is the interior point s0 = 0.5, s = 0;
``extra["x0"]`` (problem units) overrides it. A squared row met to IPOPT's tolerance delta
still allows |s| - rho s0 ~ sqrt(delta) near the apex, so the returned x is IPOPT's last
iterate *projected* onto the exact set (:meth:`Problem.project`); ``info
["ipopt_max_violation"]`` and ``info["projection_shift"]`` record the raw violation and shift.

Total variation (``problem.has_tv``): the epigraph, one variable t_g >= 0 per TV group (after
u and z), objective + tv_hat sum t and rows a_g^2 + b_g^2 - t_g^2 <= 0 with (a_g, b_g) =
(op u)_g (the sparse TV operator a constant of the model, whose cache key adds the image shape
and TV components; tv_hat is a parameter). ``extra["tv_form"]``: "perspective" (default,
``DEFAULT_TV_FORM``) writes the rows as (a_g^2 + b_g^2) / t_g - t_g <= 0 with t_g > 0 kept by
``bound_relax_factor`` 0, "squared" as a_g^2 + b_g^2 - t_g^2 <= 0 (t_g >= 0). Both are exactly
the convex epigraph; the squared rows are degenerate at the apex (flat groups, where the
optimum puts many t_g = 0): on the test problems at tol 1e-8 they stopped 1e-6 to 5e-6 above
Clarabel's optimum, the perspective rows 1e-10 to 1e-8. t starts at ||(op u0)_g|| +
``TV_START_MARGIN``. The certified gap of a TV
answer is the problem's own (:meth:`Problem.certified_gap`), never IPOPT's claim.

Derivatives are supplied: grad f, the Lagrangian Hessian's upper triangle (constraint part
derived by CasADi on the small per-pixel graph) and the constraint Jacobian; the dense
parameters are never differentiated (``calc_lam_p`` off).

Status: Solve_Succeeded -> optimal; the callback's stops (User_Requested_Stop) -> max_iter
or time_limit; IPOPT's own Maximum_Iterations_Exceeded -> max_iter and Maximum_WallTime /
CpuTime_Exceeded -> time_limit (reachable through ``extra``); everything else -> failed,
including Solved_To_Acceptable_Level (IPOPT's looser ``acceptable_tol``, not the requested
``tol``). The (projected) last iterate is returned in every case.

Options: ``tol`` -> IPOPT tol (its scaled NLP error); constr_viol_tol and compl_inf_tol are
tol^1.5 (the squared rows' violation is quadratic in distance); ``max_iter`` counts IPOPT
iterations; ``time_limit`` (wall seconds from the start of :func:`solve`, the model build
included) is checked by the iteration callback once per iteration, like IPOPT's
max_wall_time: a factorisation in progress is never cut short, and a build that used up the
budget returns ``time_limit`` before IPOPT starts; so the harness's hard kill is left for a
single iteration longer than its grace. Trace samples go to the trace sink as they are taken
(:func:`.base.set_trace_sink`: the benchmark streams them, so a stopped run keeps its curve).
``verbose`` -> print_level 5. ``extra``: "x0", "tv_form", "rank_tol"; any other key is an
IPOPT option (its own cached nlpsol). MUMPS runs with ``mumps_permuting_scaling`` 0 and AMD
ordering (``mumps_pivot_order`` 0): the default matching-based compressed ordering merges
constraint rows into the dense block (about 2x the flops on the thesis scene).
``build_seconds`` covers model/solver construction, the factor W and parameter packing;
``solve_seconds`` the IPOPT call alone.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np
import scipy.sparse as sp

from ..problem.regularisers import tv_operator

from . import resolve_formulation
from .base import Result, SolverOptions, Tracer, check, start_clock
from .lowrank import capped_factor, rank_tolerance, truncation_bound

NAME = "ipopt"
START_S0 = 0.5  #: default interior start for s0 (scaled units); s components start at 0
RANK_BUCKET = 32  #: factor rank rounded up to a multiple of this for cache reuse
IPOPT_MAX_ITER = 10 ** 8  #: IPOPT's own cap; options.max_iter is enforced by the callback
CONE_FORMS = ("squared", "perspective")
#: the factor form is used while its rank is <= this share of n and <= lowrank.GREEDY_MAX_RANK
#: (else the dense Hessian): measured on glossy-close (rank ~2000 of 2700 at tol 1e-7) the
#: factor's LAPACK factorisation and CasADi build took > 30 s on the loaded machine
FACTOR_MAX_SHARE = 0.25
OWN_EXTRA = ("x0", "rank_tol", "tv_form")
#: barrier rules of the perspective cone, tried in turn while one fails (neither a success
#: nor a budget stop) and time remains. Measured: on the thesis scene the adaptive rule drives
#: mu to 1e-11 while apex pixels (s0 -> 0, |s|^2 / s0 ill-conditioned) are unresolved and the
#: dual infeasibility grows to 1e5-1e17, where the monotone (Fiacco-McCormick) rule converges
#: in 42 iterations; on the tiny scene (linear, exact) monotone ends in
#: Infeasible_Problem_Detected and adaptive converges in 38. ``extra["mu_strategy"]`` fixes one.
PERSPECTIVE_MU_STRATEGIES = ("monotone", "adaptive")
DEFAULT_TV_FORM = "perspective"
TV_START_MARGIN = 1e-2  #: t_g starts at ||(op u0)_g|| + this (scaled units): strictly inside

STATUS_MAP = {
    "Solve_Succeeded": "optimal",
    "Maximum_Iterations_Exceeded": "max_iter",
    "Maximum_WallTime_Exceeded": "time_limit",
    "Maximum_CpuTime_Exceeded": "time_limit",
}

_MODELS: dict = {}  #: structure key -> _Model


def supports(problem):
    return True, ""


def clear_cache() -> None:
    """Forget every built model and solver."""
    _MODELS.clear()


class _IterationMonitor(ca.Callback):
    """IPOPT iteration callback: samples u = x[:n] into a Tracer and enforces the budgets.

    Called once per IPOPT iteration (0, 1, ...); asks IPOPT to stop (User_Requested_Stop)
    once ``max_iter`` iterations are done or the next iteration (as long as the longest so
    far) would end after ``deadline`` (perf_counter seconds), recording why in
    ``stop_reason``: the limit is honoured from inside, not by the harness's kill. Budgets live here, not in the IPOPT options, so one
    cached nlpsol serves every max_iter / time_limit.
    """

    def __init__(self, name: str, nx: int, ng: int, n: int):
        ca.Callback.__init__(self)
        self.nx, self.ng, self.n = nx, ng, n
        self.reset(None, 1, float("inf"))
        self.construct(name, {})

    def reset(self, tracer: Tracer | None, max_iter: int, deadline: float) -> None:
        self.tracer, self.max_iter, self.deadline = tracer, max_iter, deadline
        self.iteration, self.stop_reason = -1, None
        self.last_call, self.longest_step = None, 0.0

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        name = ca.nlpsol_out(i)
        if name == "f":
            return ca.Sparsity.scalar()
        if name in ("x", "lam_x"):
            return ca.Sparsity.dense(self.nx)
        if name in ("g", "lam_g"):
            return ca.Sparsity.dense(self.ng)
        return ca.Sparsity(0, 0)

    def eval(self, arg):
        self.iteration += 1
        if self.tracer is not None and self.tracer.enabled:
            self.tracer.maybe(self.iteration, np.asarray(arg[0], float).ravel()[:self.n])
        now = time.perf_counter()
        if self.last_call is not None:
            self.longest_step = max(self.longest_step, now - self.last_call)
        self.last_call = now
        if self.iteration >= self.max_iter:
            self.stop_reason = "max_iter"
        elif now + self.longest_step >= self.deadline:  # the next iteration would overrun
            self.stop_reason = "time_limit"
        return [1 if self.stop_reason else 0]


def _cone(u, c: int, constraints: str, cone_form: str, rho):
    """Per-pixel constraint rows g(u) (MX, pixel-major blocks) and their bounds (lbg, ubg)."""
    L = u.shape[0] // c
    if c == 1:
        return ca.MX(0, 1), [], []
    X = ca.reshape(u, c, L)  # column l = pixel l
    s0, s = X[0, :], X[1:, :]
    norm2 = ca.sum1(s ** 2)
    a = rho ** 2 if constraints == "exact" else 1.0
    # |s|^2 <= a s0^2 (squared) or |s|^2 / s0 <= a s0 (perspective, s0 > 0 kept by IPOPT)
    cone = (norm2 - a * s0 ** 2) if cone_form == "squared" else (norm2 / s0 - a * s0)
    if constraints == "exact":
        return cone.T, [-np.inf] * L, [0.0] * L
    g = ca.vertcat((s[0, :] - rho * s0).T, (s[0, :] + rho * s0).T, cone.T)
    return g, [-np.inf] * L + [0.0] * L + [-np.inf] * L, [0.0] * L + [np.inf] * L + [0.0] * L


class _Model:
    """The symbolic NLP for one structure key and its IPOPT instances by options."""

    def __init__(self, n: int, c: int, constraints: str, cone_form: str, formulation: str,
                 tv: tuple | None, r: int):
        self.key = (n, c, constraints, cone_form, formulation, tv, r)
        self.n, self.r, self.formulation = n, r, formulation
        u = ca.MX.sym("u", n)
        z = ca.MX.sym("z", r)
        # TV epigraph (module docstring): t_g >= ||(op u)_g||, rows a^2 + b^2 - t^2 <= 0
        op = tv_operator(tv[0], c, tv[1]) if tv else None
        self.nt = nt = op.shape[0] // 2 if tv else 0
        t = ca.MX.sym("t", nt)
        x = ca.vertcat(u, z, t)
        n_mat = r * n if formulation == "factor" else n * n
        p = ca.MX.sym("p", n_mat + 2 * n + 2 + (1 if tv else 0))
        M = ca.reshape(p[:n_mat], r if formulation == "factor" else n, n)
        q, lamd2 = p[n_mat:n_mat + n], p[n_mat + n:n_mat + 2 * n]
        rho, const = p[n_mat + 2 * n], p[n_mat + 2 * n + 1]
        g_cone, lbg, ubg = _cone(u, c, constraints, cone_form, rho)
        n_cone = g_cone.shape[0]
        lam_cone = ca.MX.sym("lam_cone", n_cone)
        if c > 1:  # per-pixel c x c blocks, derived on the small constraint graph only
            jac_cone = ca.jacobian(g_cone, u)
            hess_cone = ca.triu(ca.hessian(ca.dot(lam_cone, g_cone), u)[0])
        else:
            jac_cone, hess_cone = ca.MX(0, n), ca.MX(n, n)
        lam_tv = ca.MX.sym("lam_tv", nt)
        if tv:
            tv_w = p[n_mat + 2 * n + 2]
            op = sp.csc_matrix(op)
            a = ca.mtimes(ca.DM(op[0::2]), u)
            b = ca.mtimes(ca.DM(op[1::2]), u)
            g_tv = (a ** 2 + b ** 2 - t ** 2 if tv[2] == "squared"
                    else (a ** 2 + b ** 2) / t - t)
            jac_tv_u, jac_tv_t = ca.jacobian(g_tv, u), ca.jacobian(g_tv, t)
            hess_tv_u = ca.triu(ca.hessian(ca.dot(lam_tv, g_tv), u)[0])
            hess_tv_t = ca.triu(ca.hessian(ca.dot(lam_tv, g_tv), t)[0])
            hess_tv_ut = ca.jacobian(ca.gradient(ca.dot(lam_tv, g_tv), u), t)
            f_tv, grad_t = tv_w * ca.sum1(t), tv_w * ca.MX.ones(nt)
        else:
            g_tv, jac_tv_u, jac_tv_t = ca.MX(0, 1), ca.MX(0, n), ca.MX(0, 0)
            hess_tv_u, hess_tv_t, hess_tv_ut = ca.MX(n, n), ca.MX(0, 0), ca.MX(n, 0)
            f_tv, grad_t = 0.0, ca.MX(0, 1)
        lbg = list(lbg) + [-np.inf] * nt
        ubg = list(ubg) + [0.0] * nt
        lam_f = ca.MX.sym("lam_f")
        if formulation == "factor":
            f = ca.dot(z, z) + ca.dot(lamd2, u ** 2) - 2.0 * ca.dot(q, u) + const + f_tv
            grad = ca.vertcat(2.0 * (lamd2 * u - q), 2.0 * z, grad_t)
            g = ca.vertcat(ca.mtimes(M, u) - z, g_cone, g_tv)
            jac = ca.vertcat(ca.horzcat(M, -ca.MX.eye(r), ca.MX(r, nt)),
                             ca.horzcat(jac_cone, ca.MX(n_cone, r), ca.MX(n_cone, nt)),
                             ca.horzcat(jac_tv_u, ca.MX(nt, r), jac_tv_t))
            self.lbg = np.concatenate([np.zeros(r), lbg])
            self.ubg = np.concatenate([np.zeros(r), ubg])
            lam_g = ca.MX.sym("lam_g", g.shape[0])
            hess_u = (ca.substitute(hess_cone, lam_cone, lam_g[r:r + n_cone])
                      + ca.substitute(hess_tv_u, lam_tv, lam_g[r + n_cone:])
                      + ca.diag(2.0 * lam_f * lamd2))
            lt = lam_g[r + n_cone:]
            hess = ca.blockcat([[hess_u, ca.MX(n, r), ca.substitute(hess_tv_ut, lam_tv, lt)],
                                [ca.MX(r, n), ca.diag(2.0 * lam_f * ca.MX.ones(r)), ca.MX(r, nt)],
                                [ca.MX(nt, n), ca.MX(nt, r), ca.substitute(hess_tv_t, lam_tv, lt)]])
        else:
            Mu = ca.mtimes(M, u)
            f = ca.dot(u, Mu) - 2.0 * ca.dot(q, u) + const + f_tv
            grad = ca.vertcat(2.0 * (Mu - q), grad_t)
            g = ca.vertcat(g_cone, g_tv)
            jac = ca.vertcat(ca.horzcat(jac_cone, ca.MX(n_cone, nt)),
                             ca.horzcat(jac_tv_u, jac_tv_t))
            self.lbg, self.ubg = np.asarray(lbg, float), np.asarray(ubg, float)
            lam_g = ca.MX.sym("lam_g", g.shape[0])
            lt = lam_g[n_cone:]
            hess = ca.blockcat([[2.0 * lam_f * ca.triu(M)
                                 + ca.substitute(hess_cone, lam_cone, lam_g[:n_cone])
                                 + ca.substitute(hess_tv_u, lam_tv, lt),
                                 ca.substitute(hess_tv_ut, lam_tv, lt)],
                                [ca.MX(nt, n), ca.substitute(hess_tv_t, lam_tv, lt)]])
        self.ng = g.shape[0]
        self.functions = {
            "grad_f": ca.Function("grad_f", [x, p], [f, grad], ["x", "p"], ["f", "grad_f_x"]),
            "jac_g": ca.Function("jac_g", [x, p], [g, jac], ["x", "p"], ["g", "jac_g_x"]),
            "hess_lag": ca.Function("hess_lag", [x, p, lam_f, lam_g], [hess],
                                    ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"]),
        }
        self.nlp = {"x": x, "p": p, "f": f, "g": g}
        self.name = "_".join(map(str, self.key[:5] + (r,))) + (
            "_tv" + "x".join(map(str, tv[0])) + "_" + "".join(map(str, tv[1])) + "_" + tv[2]
            if tv else "")
        self.callback = _IterationMonitor("ipopt_monitor_" + self.name, n + r + nt, self.ng, n)
        self.solvers: dict = {}

    def solver(self, ipopt_options: dict):
        """(nlpsol, cache_hit) for these IPOPT options."""
        key = tuple(sorted((k, repr(v)) for k, v in ipopt_options.items()))
        hit = key in self.solvers
        if not hit:
            opts = {"ipopt": dict(ipopt_options), "print_time": False, "calc_lam_p": False,
                    "iteration_callback": self.callback, **self.functions}
            self.solvers[key] = ca.nlpsol("ipopt_" + self.name, "ipopt",
                                          self.nlp, opts)
        return self.solvers[key], hit


def ipopt_options(options: SolverOptions, formulation: str, cone_form: str,
                  tv_form: str | None = None) -> dict:
    """The IPOPT option dict for ``options`` (``extra`` keys not in OWN_EXTRA pass through)."""
    tol = float(options.tol)
    opts = {"tol": tol, "constr_viol_tol": tol ** 1.5, "compl_inf_tol": tol ** 1.5,
            "max_iter": IPOPT_MAX_ITER, "print_level": 5 if options.verbose else 0, "sb": "yes",
            "linear_solver": "mumps", "hessian_approximation": "exact",
            "mu_strategy": "adaptive", "mumps_permuting_scaling": 0, "mumps_pivot_order": 0}
    if cone_form == "perspective" or tv_form == "perspective":
        opts["bound_relax_factor"] = 0.0  # keeps s0 > 0 strictly, where |s|^2 / s0 is defined
    if cone_form == "perspective":
        opts["mu_strategy"] = PERSPECTIVE_MU_STRATEGIES[0]  # see PERSPECTIVE_MU_STRATEGIES
    if formulation == "factor":
        opts["jac_c_constant"] = "yes"  # the equality rows W u - z = 0 are linear
    opts.update({k: v for k, v in options.extra.items() if k not in OWN_EXTRA})
    return opts


def start_point(problem, options: SolverOptions) -> np.ndarray:
    """Scaled start u0: ``extra["x0"]`` (problem units) or s0 = 0.5, s = 0 per pixel."""
    if "x0" in options.extra:
        x0 = np.asarray(options.extra["x0"], float)
        if x0.shape != (problem.n,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"extra['x0']: expected a finite array of shape ({problem.n},), "
                             f"got shape {x0.shape}")
        return problem.to_scaled(x0)
    u0 = np.zeros((problem.n_pixels, problem.n_components))
    u0[:, 0] = START_S0
    return u0.ravel()


def _parameters(problem, hessian_form: str, trace_tol: float):
    """(matrix block of p, bucketed rank r, info) for the Hessian form; the factor falls back
    to the dense form when its rank would exceed FACTOR_MAX_SHARE n."""
    sc = problem.scaled
    n = problem.n
    info = {"hessian_form": "dense"}
    if hessian_form == "factor":
        W, remainder = capped_factor(sc, trace_tol, FACTOR_MAX_SHARE)
        if W is not None:
            rank = W.shape[0]
            r = min(n, -(-max(rank, 1) // RANK_BUCKET) * RANK_BUCKET)
            Wp = np.zeros((r, n))
            Wp[:rank] = W
            return Wp.ravel(order="F"), r, {"rank": rank, "remainder_trace": remainder,
                                            "trace_tol": trace_tol, "hessian_form": "factor"}
        info["hessian_form"] = (f"dense (factor rank > {FACTOR_MAX_SHARE:g} n at trace tol "
                                f"{trace_tol:.1e})")
    return sc.gram.ravel(order="F"), 0, info


def solve(problem, options: SolverOptions) -> Result:
    t0 = time.perf_counter()
    deadline = t0 + float(options.time_limit)  #: the build counts against the time limit
    name = resolve_formulation(NAME, options.formulation)
    hessian_form, cone_form = name.split("-")  # the registry's names: <Hessian>-<cone form>
    n, c = problem.n, problem.n_components
    sc = problem.scaled
    u0 = start_point(problem, options)
    matrix, r, info = _parameters(problem, hessian_form, rank_tolerance(sc, u0, options))
    formulation = "factor" if r else "dense"
    tv_form = options.extra.get("tv_form", DEFAULT_TV_FORM)
    check(tv_form in CONE_FORMS, "extra['tv_form']", f"one of {CONE_FORMS}", repr(tv_form))
    tv = ((tuple(int(v) for v in problem.image_shape), tuple(problem.tv_components), tv_form)
          if problem.has_tv else None)
    key = (n, c, problem.constraints if c > 1 else "box", cone_form if c > 1 else "none",
           formulation, tv, r)
    if key not in _MODELS:
        _MODELS[key] = _Model(*key)
    model = _MODELS[key]
    base_options = ipopt_options(options, formulation, cone_form, tv[2] if tv else None)
    strategies = ([base_options["mu_strategy"]] if "mu_strategy" in options.extra or c == 1
                  or cone_form != "perspective" else list(PERSPECTIVE_MU_STRATEGIES))
    solver, cache_hit = model.solver(base_options)
    params = np.concatenate([matrix, sc.Aty, sc.lam * sc.d ** 2, [problem.rho_max, sc.yty]]
                            + ([[sc.tv_weight]] if tv else []))
    x0 = np.concatenate([u0, np.reshape(matrix, (r, n), order="F") @ u0]) if r else u0
    nt = model.nt
    if nt:  # strictly inside the TV epigraph
        Du = sc.tv_op @ u0
        x0 = np.concatenate([x0, np.hypot(Du[0::2], Du[1::2]) + TV_START_MARGIN])
    lbu, ubu = sc.constraints.entry_bounds(n)
    if c > 1:
        free = np.arange(n) % c != 0  # s components: bounded through the cone rows only
        lbu[free], ubu[free] = -np.inf, np.inf
    lbx = np.concatenate([lbu, np.full(r, -np.inf), np.zeros(nt)])
    ubx = np.concatenate([ubu, np.full(r, np.inf), np.full(nt, np.inf)])
    build = time.perf_counter() - t0
    tracer, t1, _ = start_clock(options)
    monitor = model.callback
    monitor.reset(tracer, int(options.max_iter), deadline)
    iterations_before = 0
    if t1 >= deadline:  # the build used the budget: stop before IPOPT, with the start
        status, u_raw, monitor.stop_reason, monitor.iteration = "not started", u0, "time_limit", 0
        ours, mapped = True, "time_limit"
    else:
        tried, iterations_before = [], 0
        try:
            for k, strategy in enumerate(strategies):
                if k:  # the previous rule failed: the next one, from the start, same budget
                    solver, _ = model.solver({**base_options, "mu_strategy": strategy})
                    iterations_before += monitor.iteration + 1
                    monitor.reset(tracer, max(int(options.max_iter) - iterations_before, 1),
                                  deadline)
                sol = solver(x0=x0, p=params, lbx=lbx, ubx=ubx, lbg=model.lbg, ubg=model.ubg)
                status = str(solver.stats().get("return_status", "unknown"))
                tried.append(f"{strategy}: {status}")
                ours = status == "User_Requested_Stop" and monitor.stop_reason is not None
                mapped = monitor.stop_reason if ours else STATUS_MAP.get(status, "failed")
                if mapped != "failed" or time.perf_counter() >= deadline:
                    break
        finally:
            monitor.tracer = None
        info["mu_strategies"] = tried
        u_raw = np.asarray(sol["x"], float).ravel()[:n]
    solve_s = time.perf_counter() - t1
    x_raw = problem.from_scaled(u_raw)
    finite = bool(np.all(np.isfinite(x_raw)))
    x = problem.project(x_raw) if finite else x_raw
    if mapped != "optimal":  # a stopped or failed run returns its best (projected) sample
        samples = [problem.project(problem.from_scaled(u)) for _, u in tracer.samples]
        samples = [v for v in samples if np.all(np.isfinite(v))]
        best = min(samples, key=problem.objective, default=None)
        if best is not None and (not finite or problem.objective(best) < problem.objective(x)):
            x, finite = best, True
            info["returned"] = "best sampled iterate (projected)"
    if np.all(np.isfinite(x_raw)):
        info["ipopt_max_violation"] = problem.max_violation(x_raw)
        info["projection_shift"] = float(np.max(np.abs(x - x_raw)) / problem.I_max)
    if finite:
        tracer.add(problem.to_scaled(x))
    if formulation == "factor" and finite:
        info.update(truncation_bound(info["remainder_trace"], sc, problem.to_scaled(x)))
    info.update({"ipopt_status": status, "cache_hit": cache_hit, "formulation": name,
                 "cone_form": cone_form, "structure": key, "tol": float(options.tol)})
    message = f"ipopt status {status}" + (f" ({monitor.stop_reason} reached)" if ours else "")
    return Result(backend=NAME, x=x, status=mapped, iterations=iterations_before + max(monitor.iteration, 0),
                  build_seconds=build, solve_seconds=solve_s, trace=tracer.finish(problem),
                  message=message, info=info)
