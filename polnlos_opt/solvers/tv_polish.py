"""Active-set Newton polish of a total-variation answer, and its certificate.

First-order TV methods (:mod:`.admm_tv`, :mod:`.pdhg_tv`, :mod:`.fista_tv`; what they share
to stop and answer is in :mod:`.tv_run`) find the
structure of the solution quickly (which pixels sit on which face of their Stokes cone,
which TV groups are flat) but its last digits slowly. Like OSQP's solution polishing, this
module takes that structure and solves the problem restricted to it by Newton's method
(scaled units, :class:`~polnlos_opt.problem.core.ScaledProblem`):

    minimise g(u) + tv_hat sum_{g not flat} ||D_g u||   over u on the active faces,
    subject to D_g u = 0 for the flat groups g,

g(u) = u^T Q u - 2 b^T u + y^T y. One round: each pixel's face and whether it binds are read
from the current point and gradient (projected-Newton rule, Bertsekas 1982: a face binds only
when the gradient pushes outwards, its multiplier positive; the cone surface's multiplier
nu = -s^ . grad_s, the top face's from the rest of the stationarity), binding pixels are
snapped onto their face, the face's tangent directions form Z (n, n_free, sparse), and the
Newton system of the Lagrangian on Z with the flat groups as equality constraints

    [H  C^T] [dq]   [-Z^T (G + D_N^T p_N)]      H = 2 Z^T Q Z + Z^T (TV Hessian + cone
    [C   0 ] [mu] = [-D_F u              ]          curvature nu (I - s^ s^T) / |s|) Z,
                                                 C = D_F Z,

is solved by a Cholesky factor of H and the Schur complement of the flat rows. The step is
projected back onto K with a backtracking line search on the objective; the flat groups'
multipliers mu are their TV dual, p_N = tv_hat w / ||w|| the others'. Groups whose multiplier
leaves the disc are released, groups that close are added; pixels are re-read each round.
Every round is judged by the certificate of the TV problem (:func:`certified_gap`:
:func:`polnlos_opt.problem.core.dual_gap` on the exact Q at the projected point with the
recovered dual, the bound the verdict's :func:`polnlos_opt.problem.certificate.certify` uses
with a backend's ``tv_dual``), and the best-certified point is returned, never one worse than
the start. Exact Stokes cone and box only (the thesis set is returned unpolished); memory and
time are those of one dense n_free x n_free Cholesky per round.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from ..problem.regularisers import group_norms, project_groups
from .tv_certificate import _gradient, best_dual_on, certified_gap, repair_dual

#: largest n the polish factorises (one dense n x n Cholesky per round)
POLISH_MAX_N = 6000


@dataclass
class PolishResult:
    """The best-certified point of a polish (scaled units) and how it got there."""

    u: np.ndarray
    p: np.ndarray
    gap: float
    rounds: int = 0
    seconds: float = 0.0
    history: list = field(default_factory=list)  #: (round, gap, n_free, n_flat, step)


def _perp_basis(sh: np.ndarray) -> np.ndarray:
    """(L, d, d-1): orthonormal bases of the complement of the unit vectors sh (L, d), d = 2, 3."""
    L, d = sh.shape
    if d == 1:
        return np.zeros((L, 1, 0))
    if d == 2:
        return np.stack([-sh[:, 1], sh[:, 0]], axis=1)[:, :, None]
    e = np.zeros_like(sh)
    e[np.arange(L), np.argmin(np.abs(sh), axis=1)] = 1.0
    a = e - np.sum(e * sh, axis=1)[:, None] * sh
    a /= np.linalg.norm(a, axis=1)[:, None]
    b = np.cross(sh, a)
    return np.stack([a, b], axis=2)


class _Faces:
    """Each pixel's binding face at u with the Lagrangian gradient Gt (module docstring):
    the snapped point, the tangent basis Z and the cone curvature."""

    def __init__(self, K, u: np.ndarray, Gt: np.ndarray, eps: float, released=None):
        c, rho = K.c, K.rho
        U = u.reshape(-1, c).copy()
        Gp = Gt.reshape(-1, c)
        rows, cols, vals = [], [], []
        ncol = 0

        def add(pix, comp_vals):  # one tangent column per entry of pix: comp_vals (len, c)
            nonlocal ncol
            k = pix.size
            if not k:
                return
            cidx = ncol + np.arange(k)
            for j in range(c):
                v = comp_vals[:, j]
                nz = v != 0
                rows.append(pix[nz] * c + j)
                cols.append(cidx[nz])
                vals.append(v[nz])
            ncol += k

        eye = np.eye(c)
        self.curv = np.zeros(0)
        self.curv_pix = np.zeros(0, int)
        self.curv_sh = np.zeros((0, max(c - 1, 1)))
        t = U[:, 0]
        # a face is released only for a multiplier of the wrong sign beyond rounding
        m_tol = 1e-7 * max(float(np.max(np.abs(Gp), initial=0.0)), 1e-300)
        if c == 1:
            low = (t <= eps) & (Gp[:, 0] > -m_tol)
            high = (t >= 1 - eps) & (Gp[:, 0] < m_tol)
            U[low, 0], U[high, 0] = 0.0, 1.0
            self.free = ~(low | high)
            free = np.flatnonzero(self.free)
            add(free, np.ones((free.size, 1)))
        else:
            s = U[:, 1:]
            r = np.linalg.norm(s, axis=1)
            gs = Gp[:, 1:]
            apex = (t <= eps) & (r <= eps)
            top = (t >= 1 - eps) & ~apex
            cone = (r >= rho * t - eps) & ~apex
            sh = s / np.maximum(r, 1e-300)[:, None]
            nu = -np.sum(sh * gs, axis=1)
            lam_top = -Gp[:, 0] + np.where(cone, rho * nu, 0.0)
            if released is not None:  # the faces as they lie, except the faces released
                nu = np.where(released[0], -1.0, np.abs(nu) + 1e-300)
                lam_top = np.where(released[1], -1.0, np.abs(lam_top) + 1e-300)
            # apex: where the steepest feasible descent leads (projection of -Gt on the cone)
            a_t, a_s = -Gp[:, 0], -gs
            a_r = np.linalg.norm(a_s, axis=1)
            # inside the cone: every direction is free; in its polar cone: the apex binds;
            # else the projection of -Gt lies on the surface: move along that generator
            apex_free = apex & (a_r <= rho * a_t) & (a_t > 0)
            apex_bind = apex & ~apex_free & (a_t + rho * a_r <= m_tol)
            apex_cone = apex & ~apex_free & ~apex_bind
            g = np.sqrt(1 + rho * rho)
            nu_ok, lam_ok = nu > -m_tol, lam_top > -m_tol
            on_cone = cone & ~top & nu_ok
            top_only = top & ~(cone & nu_ok) & lam_ok
            top_cone = top & cone & nu_ok & lam_ok
            on_cone |= top & cone & nu_ok & ~lam_ok
            free = ~(apex | on_cone | top_only | top_cone) | apex_free
            self.free = free
            # snap the binding pixels onto their faces
            U[apex_bind] = 0.0
            U[top_only | top_cone, 0] = 1.0
            snap = on_cone | top_cone
            U[snap, 1:] = rho * U[snap, 0][:, None] * sh[snap]
            idx = np.flatnonzero(free)
            for j in range(c):
                add(idx, np.tile(eye[j], (idx.size, 1)))
            idx = np.flatnonzero(top_only)
            for j in range(1, c):
                add(idx, np.tile(eye[j], (idx.size, 1)))
            # the cone surface: perpendicular directions (curved: nu / |s|) and the generator
            idx = np.flatnonzero(on_cone | top_cone)
            P = _perp_basis(sh[idx])
            for j in range(P.shape[2]):
                add(idx, np.column_stack([np.zeros(idx.size), P[:, :, j]]))
            idx_gen = np.flatnonzero(on_cone)
            add(idx_gen, np.column_stack([np.ones(idx_gen.size), rho * sh[idx_gen]]) / g)
            dirs = np.flatnonzero(apex_cone)
            d_s = a_s[dirs] / np.maximum(a_r[dirs], 1e-300)[:, None]
            d_s[a_r[dirs] == 0] = np.eye(c - 1)[0]
            add(dirs, np.column_stack([np.ones(dirs.size), rho * d_s]) / g)
            self.curv_pix = idx
            self.curv = np.maximum(nu[idx], 0.0) / np.maximum(r[idx], 1e-300)
            self.curv_sh = sh[idx]
            self.counts = {"free": int(free.sum()), "cone": int(on_cone.sum()),
                           "top": int(top_only.sum() + top_cone.sum()),
                           "apex": int(apex_bind.sum())}
        self.u = U.ravel()
        self.Z = sp.csc_matrix((np.concatenate(vals) if vals else np.zeros(0),
                                (np.concatenate(rows) if rows else np.zeros(0, int),
                                 np.concatenate(cols) if cols else np.zeros(0, int))),
                               shape=(u.size, ncol))
        self.c = c

    def curvature(self, n: int) -> sp.csr_matrix:
        """The cone surface's curvature nu (I - s^ s^T) / |s| on the s components (n, n)."""
        c, idx = self.c, self.curv_pix
        if c == 1 or not idx.size:
            return sp.csr_matrix((n, n))
        d = c - 1
        rr, cc, vv = [], [], []
        for a in range(d):
            for b in range(d):
                rr.append(idx * c + 1 + a)
                cc.append(idx * c + 1 + b)
                vv.append(self.curv * ((a == b) - self.curv_sh[:, a] * self.curv_sh[:, b]))
        return sp.csr_matrix((np.concatenate(vv), (np.concatenate(rr), np.concatenate(cc))),
                             shape=(n, n))


def _truncate(K, u: np.ndarray, step: np.ndarray, free: np.ndarray) -> np.ndarray:
    """The step with each pixel's part scaled by the largest of 1, 1/2, 1/4, ... that keeps
    that pixel inside its set (a free pixel's Newton step along a direction of little
    curvature can overshoot its cone many times over; cut at the boundary it meets, the
    pixel is on that face next round)."""
    c = K.c
    U, S = u.reshape(-1, c), step.reshape(-1, c)
    scale = np.ones(U.shape[0])
    todo = np.any(S != 0, axis=1) & free
    for k in range(20):
        a = 0.5 ** k
        P = U[todo] + a * S[todo]
        ok = _inside(K, P)
        idx = np.flatnonzero(todo)
        scale[idx[ok]] = a
        todo[idx[ok]] = False
        if not todo.any():
            break
    scale[todo] = 0.0
    return (S * scale[:, None]).ravel()


def _inside(K, P: np.ndarray, slack: float = 1e-12) -> np.ndarray:
    t = P[:, 0]
    ok = (t >= -slack) & (t <= 1 + slack)
    if K.c > 1:
        ok &= np.linalg.norm(P[:, 1:], axis=1) <= K.rho * t + slack
    return ok


def _tv_hessian(w: np.ndarray, gn: np.ndarray, nonflat: np.ndarray, tv: float,
                delta: float) -> sp.csr_matrix:
    """Block diagonal Hessian of the non-flat groups' TV (2 G, 2 G), Huber-smoothed below
    ||w|| = ``delta``: tv (I - w^ w^T) / ||w|| above it, tv I / delta below."""
    ng = gn.size
    coef = np.divide(tv, np.maximum(gn, delta), out=np.zeros(ng), where=nonflat)
    outer = nonflat & (gn >= delta)
    wx = np.where(outer, w[0::2] / np.maximum(gn, 1e-300), 0.0)
    wy = np.where(outer, w[1::2] / np.maximum(gn, 1e-300), 0.0)
    i0, i1 = 2 * np.arange(ng), 2 * np.arange(ng) + 1
    rows = np.concatenate([i0, i0, i1, i1])
    cols = np.concatenate([i0, i1, i0, i1])
    vals = np.concatenate([coef * (1 - wx * wx), -coef * wx * wy, -coef * wx * wy,
                           coef * (1 - wy * wy)])
    return sp.csr_matrix((vals, (rows, cols)), shape=(2 * ng, 2 * ng))


def _newton_step(sc, u, G, p, flat, faces, D, DT, prox, delta=0.0):
    """(dq, mu, Z) of one round's Newton-KKT system (module docstring)."""
    tv = sc.tv_weight
    Z = faces.Z
    w = D @ u
    gn = group_norms(w)
    nonflat = ~flat & (gn > 0)
    pN = np.where(np.repeat(nonflat, 2),
                  tv * w / np.repeat(np.maximum(gn, max(delta, 1e-300)), 2), 0.0)
    # a group released from the flat set opens along its multiplier: its TV gradient is that
    # dual (on the circle), its direction held by a stiffness tv / delta_open across it
    opening = ~flat & (gn == 0) & (group_norms(p) > 0)
    w_open = np.where(np.repeat(opening, 2), p, 0.0)
    pN = np.where(np.repeat(opening, 2), project_groups(w_open, tv), pN)
    delta_open = 1e-3 * max(float(np.max(gn, initial=0.0)), 1e-300)
    DZ = (D @ Z).tocsr()
    QZ = np.asarray(Z.T @ sc.gram).T  # Q Z (n, n_free), Q symmetric
    H = 2.0 * np.asarray(Z.T @ QZ)
    H += (DZ.T @ _tv_hessian(w, gn, nonflat, tv, delta) @ DZ).toarray()
    if opening.any():
        H += (DZ.T @ _tv_hessian(w_open * delta_open / np.repeat(
            np.maximum(group_norms(w_open), 1e-300), 2), np.where(opening, delta_open, 0.0),
            opening, tv, 0.0) @ DZ).toarray()
    H += (Z.T @ faces.curvature(u.size) @ Z).toarray()
    H = 0.5 * (H + H.T)
    H[np.diag_indices_from(H)] += prox * max(float(np.max(np.diag(H), initial=0.0)), 1e-300)
    gq = np.asarray(Z.T @ (G + DT @ pN)).ravel()
    factor = sla.cho_factor(H, lower=True, check_finite=False)
    rows_F = np.column_stack([2 * np.flatnonzero(flat), 2 * np.flatnonzero(flat) + 1]).ravel()
    p_new = pN.copy()
    p_new[rows_F] = p[rows_F]  # rows between fixed pixels keep their multiplier
    C = DZ[rows_F]
    live = np.diff(C.indptr) > 0  # a flat row on which a free direction acts
    rows_F, C = rows_F[live], C[live].toarray()
    Hig = sla.cho_solve(factor, gq, check_finite=False)
    if rows_F.size:
        HiC = sla.cho_solve(factor, C.T, check_finite=False)
        S = C @ HiC
        S[np.diag_indices_from(S)] += 1e-12 * max(float(np.max(np.diag(S))), 1e-300)
        mu = np.linalg.lstsq(S, (D[rows_F] @ u) - C @ Hig, rcond=1e-12)[0]
        dq = -Hig - HiC @ mu
        p_new[rows_F] = mu
    else:
        dq = -Hig
    return dq, p_new  # p_new: unprojected (a flat group's multiplier may leave its disc)


def polish_tv(sc, u: np.ndarray, p: np.ndarray | None = None, flat: np.ndarray | None = None,
              *, rounds: int = 8, target: float = 0.0, eps: float = 1e-9,
              flat_tol: float = 1e-5, prox: float = 1e-13,
              deadline: float | None = None, huber: float = 1e-3, shrink: float = 0.3,
              join: float = 0.1, accept: float = 1e-10) -> PolishResult:
    """The best-certified of u and its active-set Newton polishes (module docstring), scaled
    units. ``u`` feasible (exactly projected: its faces are read with tolerance ``eps``);
    ``p`` its TV dual estimate (2 G,) or None; ``flat`` (G,) bool: the groups to start flat
    (default: ||D_g u|| <= ``flat_tol`` max_g ||D_g u||, or p strictly inside its disc).
    Stops at ``rounds``, at a certified gap <= ``target``, or past ``deadline``
    (time.perf_counter() value)."""
    t0 = time.perf_counter()
    K = sc.constraints
    tv = sc.tv_weight
    D = sp.csr_matrix(sc.tv_op)
    DT = sp.csr_matrix(D.T)
    u = np.asarray(u, float)
    n_g = D.shape[0] // 2
    gap0, f0 = certified_gap(sc, u, p, exact=False)
    best = PolishResult(u=u, p=p if p is not None else np.zeros(2 * n_g), gap=gap0)
    if K.name != "exact" and K.c > 1 or sc.n > POLISH_MAX_N or gap0 <= target:
        best.seconds = time.perf_counter() - t0
        return best
    gn = group_norms(D @ u)
    scale = max(float(gn.max(initial=0.0)), 1e-300)
    if flat is None:
        flat = gn <= flat_tol * scale
        if p is not None:
            flat |= (group_norms(p) < tv * (1 - 1e-6)) & (gn <= 1e-3 * scale)
    flat = np.asarray(flat, bool).copy()
    p_cur = project_groups(np.asarray(p, float), tv) if p is not None else \
        np.where(np.repeat(~flat & (gn > 0), 2),
                 tv * (D @ u) / np.repeat(np.maximum(gn, 1e-300), 2), 0.0)
    released = (np.zeros(u.size // K.c, bool),) * 2
    age = np.full(n_g, 2)  #: rounds since a group's flat state changed (hysteresis)
    stalled, f_s = 0, None
    for k in range(1, rounds + 1):
        if deadline is not None and time.perf_counter() > deadline:
            break
        G = _gradient(sc, u)
        faces = _Faces(K, u, G + DT @ p_cur, eps, released)
        u_s = faces.u
        if faces.Z.shape[1] == 0:
            break
        G_s = _gradient(sc, u_s)
        f_s = sc.objective(u_s) if f_s is None else f_s
        tv_s = float(np.sum(group_norms(D @ u_s)))
        scale_s = float(np.max(group_norms(D @ u_s), initial=0.0))
        # the exact Newton model first; a Huber-smoothed one (groups below delta quadratic)
        # when that step is cut short: near-flat groups overshoot zero in the exact model
        u_new, alpha, change = None, 0.0, np.inf
        for delta in (0.0, huber * shrink ** (k - 1) * scale_s):
            dq, p_try = _newton_step(sc, u_s, G_s, p_cur, flat, faces, D, DT, prox, delta)
            step = _truncate(K, u_s, np.asarray(faces.Z @ dq).ravel(), faces.free)
            a = 1.0
            for _ in range(30):  # the objective's change, without cancellation against y^T y
                cand = K.project(u_s + a * step)
                d = cand - u_s
                ch = float(d @ G_s) + float(d @ (sc.gram @ d)) + tv * (
                    float(np.sum(group_norms(D @ cand))) - tv_s)
                if ch <= accept * abs(f_s):
                    break
                a *= 0.5
            else:
                cand = None
            if cand is not None and ch < change:
                u_new, alpha, change, p_new = cand, a, ch, p_try
            if alpha >= 0.5 or not huber:
                break
        if u_new is None:
            best.history.append((k, best.gap, faces.Z.shape[1], int(flat.sum()), 0.0))
            break
        # the dual at the new point: p_N from its directions, p_F the flat multipliers
        w = D @ u_new
        gn = group_norms(w)
        nonflat2 = np.repeat(~flat & (gn > 0), 2)
        p_raw = np.where(nonflat2, tv * w / np.repeat(np.maximum(gn, 1e-300), 2), p_new)
        p_new = project_groups(p_raw, tv)
        gap, f_s = certified_gap(sc, u_new, p_new, exact=False)
        if gap > target:  # the duals the Newton system leaves free, chosen for the bound
            p_rep = None
            if gap <= 1e3 * max(target, 1e-12) and alpha == 1.0:  # near: worth a conic solve
                rows = np.flatnonzero(np.repeat(flat | (gn == 0), 2))
                p_rep = best_dual_on(sc, u_new, p_new, rows)
            if p_rep is None:
                p_rep = repair_dual(sc, u_new, p_new, eps)
            gap_rep, _ = certified_gap(sc, u_new, p_rep, exact=False)
            if gap_rep < gap:
                p_new, gap = p_rep, gap_rep
        best.history.append((k, gap, faces.Z.shape[1], int(flat.sum()), alpha))
        stalled = stalled + 1 if not gap < 0.5 * best.gap else 0
        if gap < best.gap:
            best.u, best.p, best.gap = u_new, p_new, gap
        best.rounds = k
        # a polish that is not converging quadratically from the start gives up early (the
        # structure it was handed is not yet the solution's: the run goes on)
        hopeless = k <= 3 and best.gap > gap0 * 10.0 ** (-k)
        if best.gap <= target or (stalled >= 2 and alpha < 1e-2) or stalled >= 4 or hopeless:
            break
        # the flat set: release groups whose multiplier leaves the disc, add closed groups;
        # a group that just changed keeps its state one round (no flip-flopping)
        mu_norm = group_norms(np.where(np.repeat(flat, 2), p_raw, 0.0))
        old = flat.copy()
        flat &= ~((mu_norm > tv * (1 + 1e-6)) & (age >= 2))
        flat |= (gn <= max(flat_tol * max(float(gn.max(initial=0.0)), 1e-300),
                           join * huber * shrink ** (k - 1) * scale_s)) & (age >= 2)
        age = np.where(flat != old, 0, age + 1)

        if K.c > 1:  # release the faces whose multiplier turned negative
            Gt = (_gradient(sc, u_new) + DT @ p_new).reshape(-1, K.c)
            Un = u_new.reshape(-1, K.c)
            rn = np.linalg.norm(Un[:, 1:], axis=1)
            nu = -np.sum(Un[:, 1:] * Gt[:, 1:], axis=1) / np.maximum(rn, 1e-300)
            cone_n = (rn >= K.rho * Un[:, 0] - eps) & (rn > eps)
            lam = -Gt[:, 0] + np.where(cone_n, K.rho * nu, 0.0)
            m_tol = 1e-7 * max(float(np.max(np.abs(Gt), initial=0.0)), 1e-300)
            released = ((nu < -m_tol) & cone_n, (lam < -m_tol) & (Un[:, 0] >= 1 - eps))
        u, p_cur = u_new, p_new
    best.seconds = time.perf_counter() - t0
    return best


__all__ = ["POLISH_MAX_N", "PolishResult", "certified_gap", "polish_tv", "repair_dual"]
