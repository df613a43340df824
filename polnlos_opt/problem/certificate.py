"""A certificate of optimality on the full objective (y^T y included), computed outside the
backends: a dual bound d <= f* from a dual feasible point, and a polish that makes it tight.

Problem (scaled units, :attr:`Problem.scaled`): f(u) = ||A u - y||^2 + offset + lam ||d * u||^2
over K. (A TV problem is certified by its own Lagrangian bound instead, :func:`_certify_tv`:
objective and bound include the TV term; :func:`polish` leaves it as it is.) For ANY point v
(feasible or not) f is convex, so with g = grad f(v) and sigma_K the
support function of the compact K (closed form per pixel),

    f* >= f(v) + min_{u in K} g^T (u - v) = f(v) - g^T v - sigma_K(-g) =: d(v)

(the Fenchel dual at the dual point 2 (A v - y), the bound the ``admm`` backend uses). The
certified gap of a feasible x = u is then evaluated as a sum of non-negative terms (no
cancellation against y^T y; residuals, gradients and sums in extended precision,
np.longdouble, for a dense A, converted by blocks of rows: no extended copy of A):

    f(u) - d(v) = ||A (u - v)||^2 + lam ||d * (u - v)||^2 + sum_pixels [sigma_Ki(-g_i) + g_i^T u_i]

With v = u this is the Frank-Wolfe gap: 0 exactly at an optimum, but only first order in the
distance to it (an interior pixel with a gradient of size e contributes ~ e). :func:`polish`
makes it second order: it identifies the active face of every pixel (apex, cone surface, top
face, edge), takes reduced Newton steps on those faces (one Cholesky of the reduced Hessian
plus a tiny proximal term, so a rank-deficient A^T A is no obstacle), and uses the unprojected
Newton point as v: its gradient vanishes on every free direction and lies in the normal cone
on the active ones, so both terms are quadratic in the step. Faces are identified exactly for
the ``exact`` Stokes cone and the box; for the ``thesis`` set only interior pixels move (the
bound stays valid, only looser).

``certified_gap = (f(x) - d) / max(f(x), GAP_FLOOR y^T y)``: dimensionless, the same
normalisation as :func:`~polnlos_opt.problem.verdict.relative_gap_value`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from forward.threads import factorisation_threads

from .verdict import GAP_FLOOR

#: a pixel's constraint counts as active when it is within this distance (scaled units)
ACTIVE_TOL = 1e-7


@dataclass
class Certificate:
    """f(x), the dual bound d <= f* (both in the problem's units) and the certified gap."""

    objective: float  #: f(x), problem units
    bound: float  #: d <= f*, problem units
    certified_gap: float  #: (f(x) - d) / max(f(x), GAP_FLOOR y^T y), dimensionless
    bregman: float  #: ||A (x - v)||^2 + lam ||d (x - v)||^2 share of the scaled gap
    support: float  #: sum of the per-pixel support terms (scaled), >= 0 for a feasible x
    max_violation: float  #: of x, relative to I_max

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def pixel_support_terms(constraints, g: np.ndarray, u: np.ndarray) -> np.ndarray:
    """sigma_Ki(-g_i) + g_i^T u_i per pixel (n_pixels,): >= 0 for u_i in K_i."""
    H = -np.asarray(g).reshape(-1, constraints.c)
    U = np.asarray(u, H.dtype).reshape(-1, constraints.c)
    lead = constraints.support_lead(H)
    return constraints.I_max * np.maximum(lead, 0.0) - np.sum(H * U, axis=1)


def _matvec(sc, u) -> np.ndarray:
    """A u in extended precision (dense A)."""
    u = np.asarray(u, sc.op.extended_dtype)
    out = np.empty(sc.A.shape[0], u.dtype)
    for rows, Ab in sc.op.row_blocks():
        out[rows] = np.asarray(Ab @ u).ravel()
    return out


def _residual_and_gradient(sc, u):
    """r = A u - y and grad f(u) = 2 (A^T r + lam d^2 u), in extended precision (one pass
    over A by blocks of rows)."""
    dt = sc.op.extended_dtype
    u = np.asarray(u, dt)
    y, d = np.asarray(sc.y, dt), np.asarray(sc.d, dt)
    r = np.empty(sc.A.shape[0], dt)
    Atr = np.zeros(sc.A.shape[1], dt)
    for rows, Ab in sc.op.row_blocks():
        r[rows] = np.asarray(Ab @ u).ravel() - y[rows]
        Atr += np.asarray(Ab.T @ r[rows]).ravel()
    return r, 2 * (Atr + sc.lam * d * d * u)


def certify(problem, x, dual_point=None, tv_dual=None) -> Certificate:
    """The certificate of x (problem units) from the bound at ``dual_point`` (problem units;
    default x itself, the Frank-Wolfe bound). Valid for any dual point. TV problems: the
    better of the bounds at the best TV dual and at ``tv_dual`` (a backend's TV dual, scaled
    units; projected onto its feasible set here, so any value gives a valid bound)."""
    sc = problem.scaled
    u = problem.to_scaled(problem._check_x(x))
    if sc.has_tv:
        return _certify_tv(problem, x, u, tv_dual)
    return certify_at(problem, x, x if dual_point is None else dual_point)


def _scaled_certificate(problem, x, f_hat: float, bregman: float, support: float):
    """The :class:`Certificate` of x from its scaled objective ``f_hat`` and its scaled gap
    bound bregman + support, in problem units, the gap relative to max(f, GAP_FLOOR y^T y)."""
    gap_hat = bregman + support
    scale = problem.alpha ** 2
    floor = max(f_hat, GAP_FLOOR * problem.scaled.yty, np.finfo(float).tiny)
    return Certificate(objective=scale * f_hat, bound=scale * (f_hat - gap_hat),
                       certified_gap=gap_hat / floor, bregman=bregman, support=support,
                       max_violation=problem.max_violation(x))


def _certify_tv(problem, x, u, tv_dual=None) -> Certificate:
    """The certificate of a TV problem (:func:`polnlos_opt.problem.core.dual_gap`, the
    smallest over the best TV dual of :func:`~polnlos_opt.problem.core.best_tv_dual` and
    ``tv_dual``): the objective includes the TV term, the bound is the Lagrangian's; no
    usable dual gives an infinite gap. (The best-dual program is solved to ~1e-6 relative
    accuracy on 1200+ unknowns, so a backend's own dual is often the tighter one.)"""
    from .core import best_tv_dual, dual_gap

    sc = problem.scaled
    scale = problem.alpha ** 2
    n_p = sc.tv_op.shape[0]
    duals = [best_tv_dual(sc, u)]
    if tv_dual is not None:
        duals.append(np.asarray(tv_dual, float).reshape(-1))
    best = None
    for p in duals:
        if p is None or p.shape != (n_p,) or not np.all(np.isfinite(p)):
            continue
        gap_hat, f_hat = dual_gap(sc, u, p)
        if best is None or gap_hat < best[0]:
            best = (gap_hat, f_hat)
    if best is None:
        f_hat = sc.objective(u)
        return Certificate(objective=scale * f_hat, bound=-np.inf, certified_gap=np.inf,
                           bregman=0.0, support=np.inf, max_violation=problem.max_violation(x))
    gap_hat, f_hat = best
    return _scaled_certificate(problem, x, f_hat, 0.0, gap_hat)


# --- the polish: reduced Newton steps on the active faces ---------------------------------
def face_basis(constraints, u: np.ndarray, tol: float = ACTIVE_TOL) -> sp.csr_matrix:
    """Z (n, n_free), sparse, orthonormal columns: the directions along the active face of
    every pixel of u (scaled units); a pixel at the apex contributes none."""
    c, rho, t_max = constraints.c, constraints.rho, constraints.I_max
    U = np.asarray(u).reshape(-1, c)
    rows, cols, vals = [], [], []
    col = 0

    def add(pixel, vec):
        nonlocal col
        nz = np.flatnonzero(vec)
        rows.extend(pixel * c + nz)
        cols.extend([col] * nz.size)
        vals.extend(vec[nz])
        col += 1

    eye = np.eye(c)
    for i, p in enumerate(U):
        t = p[0]
        low, top = t <= tol, t >= t_max - tol
        if c == 1:
            if not (low or top):
                add(i, eye[0])
            continue
        s = p[1:]
        r = float(np.linalg.norm(s))
        if low and r <= tol:
            continue
        if constraints.name != "exact":
            inside = (not low and not top and abs(s[0]) < rho * t - tol and r < t - tol)
            if inside:
                for k in range(c):
                    add(i, eye[k])
            continue
        on_cone = r >= rho * t - tol and r > 0
        if not on_cone:
            for k in range(0 if not (low or top) else 1, c):
                add(i, eye[k])
            continue
        sh = s / r
        perp = sla.null_space(sh[None, :])  # (c-1, c-2) orthonormal
        for k in range(perp.shape[1]):
            add(i, np.concatenate([[0.0], perp[:, k]]))
        if not top and not low:
            gen = np.concatenate([[1.0], rho * sh])
            add(i, gen / np.linalg.norm(gen))
    return sp.csr_matrix((vals, (rows, cols)), shape=(U.size, col))


def _newton_point(sc, u: np.ndarray, tol: float, prox: float, sweeps: int) -> np.ndarray:
    """v = u + Z q, q a (proximal) minimiser of f(u + Z q): the reduced Newton point."""
    Z = face_basis(sc.constraints, u, tol)
    if Z.shape[1] == 0:
        return u.copy()
    Q = sc.gram
    ZtQ = np.asarray((Z.T @ Q))
    H = np.asarray(Z.T @ ZtQ.T)
    del ZtQ  # memory: at most two n_free x n_free arrays from here (H and the factor)
    H += H.T
    H *= 0.5
    mu = prox * max(float(np.max(np.diag(H))), np.finfo(float).tiny)
    Hmu = H.copy()
    Hmu[np.diag_indices_from(Hmu)] += mu
    with factorisation_threads():  # LAPACK Cholesky: slower with 2 threads (forward.threads)
        factor = sla.cho_factor(Hmu, lower=True, overwrite_a=True, check_finite=False)
    del Hmu
    rhs = -0.5 * np.asarray(Z.T @ sc.gradient(u)).ravel()
    q = np.zeros_like(rhs)
    for _ in range(sweeps):  # proximal-point iterations on H q = rhs
        q = q + sla.cho_solve(factor, rhs - H @ q, check_finite=False)
    return u + np.asarray(Z @ q).ravel()


def polish(problem, x, *, rounds: int = 4, tol: float = ACTIVE_TOL, prox: float = 1e-12,
           sweeps: int = 3, target: float = 0.0) -> tuple[np.ndarray, Certificate]:
    """The best-certified of x and its reduced-Newton polishes (problem units), with the
    certificate; never worse-certified than x itself (module docstring). Stops early once
    the certified gap is <= ``target``. Start from an exactly projected point (e.g. admm's):
    an interior-point answer sits ~1e-7 inside its active faces, which then go unrecognised."""
    sc = problem.scaled
    project = sc.constraints.project
    best_x = problem.project(problem._check_x(x)) if problem.max_violation(x) > 0 else \
        np.asarray(x, float)
    best = certify(problem, best_x)
    if sc.has_tv:  # the faces of a TV problem include its flat groups: no polish here
        return best_x, best
    u = problem.to_scaled(best_x)
    for _ in range(rounds):
        v = _newton_point(sc, u, tol, prox, sweeps)
        u_new = project(v)
        x_new, v_x = problem.from_scaled(u_new), problem.from_scaled(v)
        cert = certify(problem, x_new, v_x)
        for cand_x, cand in ((x_new, cert), (problem.from_scaled(u), certify(
                problem, problem.from_scaled(u), v_x))):
            if cand.certified_gap < best.certified_gap:
                best_x, best = cand_x, cand
        if best.certified_gap <= target:
            break
        u = u_new
    return best_x, best


def full_problem_bound(problem, x, certified_gap: float) -> dict:
    """What a certified gap of a compressed problem guarantees on the full problem.

    For a compressed problem (``problem.compressed``: A = S_k V_k^T, ``meta["compression"]``
    with ``error_bound`` eps >= ||A_full - U_k S_k V_k^T||_2, valid with probability
    ``probability``, and ``x_norm_max`` R >= ||x|| on the constraint set) and x with a
    certified relative gap g on the compressed objective f_c: with
    delta(x) = eps ||x|| (2 sqrt(ls_c(x)) + eps ||x||) >= |f(x) - f_c(x)| (ls_c the
    compressed least-squares term, ls_offset included),

        f(x) - min f <= g max(f_c(x), GAP_FLOOR y^T y) + delta(x)
                        + eps R (2 sqrt(f_c(x) + delta(x)) + 3 eps R)

    (the last term bounds |f_c - f| at the full problem's unknown minimiser x*). R is the
    smaller of ``x_norm_max`` and what the Tikhonov term allows x*: f(x*) <= f(x) <=
    f_c(x) + delta(x) and f >= lam ||d x||^2, so with d the s0 indicator and
    ||(s1, s2)|| <= rho s0 per pixel, ||x*|| <= sqrt((1 + rho^2) (f_c(x) + delta(x)) / lam)
    (``minimiser_norm_bound``). Returned relative to max(f_c(x) - delta(x), GAP_FLOOR y^T y)
    as ``full_gap_bound``, with its parts (problem units). A full problem returns
    ``full_gap_bound`` = ``certified_gap``."""
    x = problem._check_x(x)
    f_c = problem.objective(x)
    floor = max(GAP_FLOOR * problem.yty, np.finfo(float).tiny)
    if not problem.compressed:
        return {"full_gap_bound": float(certified_gap), "compressed": False}
    comp = problem.meta["compression"]
    eps, R = float(comp["error_bound"]), float(comp["x_norm_max"])
    r = problem.A @ x - problem.y
    ls_c = float(r @ r) + problem.ls_offset
    delta_x = eps * float(np.linalg.norm(x)) * (2.0 * np.sqrt(ls_c) + eps * float(np.linalg.norm(x)))
    R = min(R, _minimiser_norm_bound(problem, f_c + delta_x))
    delta_opt = eps * R * (2.0 * np.sqrt(f_c + delta_x) + 3.0 * eps * R)
    absolute = float(certified_gap) * max(f_c, floor) + delta_x + delta_opt
    return {"full_gap_bound": absolute / max(f_c - delta_x, floor), "compressed": True,
            "objective_change_bound": delta_x, "minimiser_change_bound": delta_opt,
            "probability": float(comp["probability"]), "error_bound": eps,
            "minimiser_norm_bound": R}


def _minimiser_norm_bound(problem, f_upper: float) -> float:
    """Bound on ||x*|| of any x* with objective <= ``f_upper`` from its Tikhonov term
    lam ||d x||^2 <= f_upper: every component weighted (||x|| <= sqrt(f / lam) / min d), or
    d on s0 only with the cone ||(s1, ...)|| <= rho s0 (rho_max, or 1 for the thesis set):
    sqrt((1 + rho^2) f / lam); inf otherwise."""
    lam = float(problem.lam)
    if not (lam > 0 and np.isfinite(f_upper)):
        return float("inf")
    d = np.asarray(problem.tikhonov_diag, float).reshape(-1, problem.n_components)
    if np.all(d > 0):
        return float(np.sqrt(f_upper / lam) / d.min())
    if problem.n_components > 1 and np.all(d[:, 0] > 0) and not np.any(d[:, 1:]):
        rho = float(problem.rho_max) if problem.constraints == "exact" else 1.0
        return float(np.sqrt((1.0 + rho * rho) * f_upper / lam) / d[:, 0].min())
    return float("inf")


def certify_at(problem, x, dual_point, tv_dual=None) -> Certificate:
    """The certificate of x (problem units) from the Lagrangian bound at any point v
    (``dual_point``, problem units) and TV dual p (``tv_dual``, scaled units, projected onto
    its discs; ignored without TV): g convex and TV(u) >= p^T op u for every u, so

        f* >= min_{u in K} g(v) + grad g(v)^T (u - v) + p^T op u,

    and with u = x scaled the gap is, as a sum of non-negative terms (extended precision as
    :func:`certify`), ||A (u - v)||^2 + lam ||d (u - v)||^2 + sum_pixels [sigma_Ki(-h_i) +
    h_i^T u_i] + [tv TV(u) - p^T op u], h = grad g(v) + op^T p. With v = u it is the bound
    :func:`certify` evaluates for a TV problem; a first-order method's unprojected iterate
    (admm's x-step point, pdhg's u~) makes it second order in their distance. Valid for any
    v and p."""
    from .regularisers import group_norms, project_groups

    sc = problem.scaled
    u = problem.to_scaled(problem._check_x(x))
    v = problem.to_scaled(problem._check_x(dual_point))
    r, _ = _residual_and_gradient(sc, u)
    d = np.asarray(sc.d, r.dtype)
    f_hat = float(np.sum(r * r) + sc.offset + sc.lam * np.sum((d * u) ** 2))
    uu = np.asarray(u, r.dtype)
    du = uu - np.asarray(v, r.dtype)
    Adu = _matvec(sc, du)
    bregman = float(np.sum(Adu * Adu) + sc.lam * np.sum((d * du) ** 2))
    _, g = _residual_and_gradient(sc, v)
    tv_bracket = 0.0
    if sc.has_tv:
        p = project_groups(np.asarray(tv_dual if tv_dual is not None else
                                      np.zeros(sc.tv_op.shape[0]), float).reshape(-1),
                           sc.tv_weight)
        Du = sc.tv_op @ u
        tv_val = float(np.sum(group_norms(Du)))
        f_hat += sc.tv_weight * tv_val
        g = g + np.asarray(sc.tv_op.T @ p, r.dtype).ravel()
        tv_bracket = max(sc.tv_weight * tv_val - float(p @ Du), 0.0)
    support = float(np.sum(pixel_support_terms(sc.constraints, g, uu))) + tv_bracket
    return _scaled_certificate(problem, x, f_hat, bregman, support)


__all__ = ["ACTIVE_TOL", "Certificate", "certify", "certify_at", "face_basis",
           "full_problem_bound", "pixel_support_terms", "polish"]
