"""The certificate of a TV answer with its dual (:func:`certified_gap`, the bound the verdict
computes from a backend's ``tv_dual``), and the choice of the dual where the problem leaves it
free (:func:`repair_dual`). Scaled units (:class:`~polnlos_opt.problem.core.ScaledProblem`)."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..problem.core import dual_gap, support_function
from ..problem.regularisers import group_norms, project_groups
from ..problem.verdict import GAP_FLOOR


def certified_gap(sc, u: np.ndarray, p: np.ndarray | None, *,
                  exact: bool = True) -> tuple[float, float]:
    """(certified relative gap, f_hat(u)) of a feasible u with the TV dual p (projected onto
    the discs): :func:`polnlos_opt.problem.core.dual_gap` relative to max(f, GAP_FLOOR y^T y),
    the certificate the verdict computes from a backend's ``tv_dual``; inf for no p.
    ``exact`` False: the same bound with the gradient 2 (Q u - b) from the problem's dense Q
    (one n x n product instead of two with A; differs by rounding, ~1e-16 of |Q u| per
    entry), for the checks inside a run."""
    if p is None or not np.all(np.isfinite(p)):
        return float("inf"), sc.objective(u)
    if exact or "gram" not in sc.__dict__ or not sc.has_tv:
        gap, f = dual_gap(sc, u, p)
    else:
        gap, f = _dual_gap_q(sc, u, project_groups(np.asarray(p, float), sc.tv_weight))
    return gap / max(f, GAP_FLOOR * sc.yty, np.finfo(float).tiny), f


def _dual_gap_q(sc, u, p) -> tuple[float, float]:
    """:func:`polnlos_opt.problem.core.dual_gap` with grad g = 2 (Q u - b) (p in its discs)."""
    Qu = sc.gram @ u
    G = 2.0 * (Qu - sc.Aty)
    Du = sc.tv_op @ u
    tv_val = float(np.sum(group_norms(Du)))
    f = float(u @ Qu) - 2.0 * float(sc.Aty @ u) + sc.yty + sc.tv_weight * tv_val
    v = -G - np.asarray(sc.tv_op.T @ p).ravel()
    tv_bracket = max(sc.tv_weight * tv_val - float(p @ Du), 0.0)
    return support_function(sc.constraints, v) - float(v @ u) + tv_bracket, f


def _gradient(sc, u) -> np.ndarray:
    """grad g(u) = 2 (Q u - b) (scaled units)."""
    return 2.0 * (sc.gram @ u - sc.Aty)


def repair_dual(sc, u: np.ndarray, p: np.ndarray, eps: float = 1e-9) -> np.ndarray:
    """p with its free part re-chosen to minimise the certificate at u (scaled units).

    Where u is flat between fixed pixels (both at the apex of their cone, or both at a bound
    of a box model: a black region), a TV group's dual does not enter the stationarity of
    any free direction and may be any point of its disc; the certificate then asks of each
    fixed pixel i only a sign, (op^T p)_i + slack_i >= c_i (c_i = rho ||grad_s g|| - grad_t g
    at an apex, -grad g at a lower bound, the reverse at an upper one), slack_i its support
    term. This chooses those groups' p (the rows of op acting on fixed pixels only, where
    op u = 0) by a small conic program, min sum slack over the discs (Clarabel: its absolute
    accuracy on an optimum near zero is what the certificate needs), the rest of p kept."""
    import clarabel

    K, tv = sc.constraints, sc.tv_weight
    c = K.c
    D = sp.csr_matrix(sc.tv_op)
    U = u.reshape(-1, c)
    t = U[:, 0]
    if c == 1:
        low, high = t <= eps, t >= 1 - eps
    else:
        low = (t <= eps) & (np.linalg.norm(U[:, 1:], axis=1) <= eps)
        high = np.zeros_like(low)
    fixed = low | high
    if not fixed.any():
        return p
    # rows of op acting on fixed pixels' s0 only, with (op u)_row = 0
    pix_of = D.indices // c  # the pixel of each stored entry
    comp_of = D.indices % c
    rows = np.repeat(np.arange(D.shape[0]), np.diff(D.indptr))
    bad = np.zeros(D.shape[0], bool)
    np.logical_or.at(bad, rows, ~fixed[pix_of] | (comp_of != 0))
    free = ~bad & (np.abs(D @ u) == 0) & (np.diff(D.indptr) > 0)
    if not free.any():
        return p
    G = _gradient(sc, u)
    Gp = G.reshape(-1, c)
    rest = np.asarray(D.T @ np.where(free, 0.0, p)).reshape(-1, c)[:, 0]
    touched = np.zeros(U.shape[0], bool)
    touched[pix_of[np.repeat(free, np.diff(D.indptr))]] = True
    pix = np.flatnonzero(touched & fixed)
    if c == 1:
        sign = np.where(low[pix], 1.0, -1.0)  # low: -(v) <= slack; high: v <= slack
        rhs = sign * (-Gp[pix, 0] - rest[pix])
    else:
        sign = np.ones(pix.size)
        rhs = K.rho * np.linalg.norm(Gp[pix, 1:], axis=1) - Gp[pix, 0] - rest[pix]
    fr = np.flatnonzero(free)
    k, m = fr.size, pix.size
    # (op^T p)_pix for the free rows: sign * Dt_free p + slack >= rhs  ->  -(...) - slack <= -rhs
    DtF = sp.csr_matrix(D[fr].T)[pix * c]
    A_lin = sp.hstack([-sp.diags(sign) @ DtF, -sp.identity(m)], format="csc")
    b_lin = -rhs
    A_slack = sp.hstack([sp.csc_matrix((m, k)), -sp.identity(m)], format="csc")
    # discs: both rows of a group free -> SOC(3); one free -> |p| <= sqrt(tv^2 - other^2)
    grp = fr // 2
    blocks, b_blocks, cones = [A_lin, A_slack], [b_lin, np.zeros(m)], \
        [clarabel.NonnegativeConeT(2 * m)]
    col = {r: j for j, r in enumerate(fr)}
    soc_rows, box_rows, box_b = [], [], []
    for g in np.unique(grp):
        r0, r1 = 2 * g, 2 * g + 1
        if r0 in col and r1 in col:
            soc_rows.append([None, col[r0], col[r1]])
        else:
            j = col[r0] if r0 in col else col[r1]
            other = p[r1] if r0 in col else p[r0]
            box_rows.append(j)
            box_b.append(np.sqrt(max(tv * tv - other * other, 0.0)))
    if box_rows:
        e = sp.csc_matrix((np.ones(len(box_rows)), (np.arange(len(box_rows)), box_rows)),
                          shape=(len(box_rows), k + m))
        blocks += [e, -e]
        b_blocks += [np.asarray(box_b), np.asarray(box_b)]
        cones.append(clarabel.NonnegativeConeT(2 * len(box_rows)))
    for r in soc_rows:  # (tv, p_a, p_b) in SOC: -[0; e_a; e_b] x + s = [tv; 0; 0]
        e = sp.csc_matrix(([-1.0, -1.0], ([1, 2], [r[1], r[2]])), shape=(3, k + m))
        blocks.append(e)
        b_blocks.append(np.array([tv, 0.0, 0.0]))
        cones.append(clarabel.SecondOrderConeT(3))
    A = sp.vstack(blocks, format="csc")
    b = np.concatenate(b_blocks)
    q = np.concatenate([np.zeros(k), np.ones(m)])
    out = _free_duals_lp(p, fr, k, q, A, b, cones, tv)
    return p if out is None else out



def best_dual_on(sc, u: np.ndarray, p: np.ndarray, rows: np.ndarray) -> np.ndarray | None:
    """p with its entries ``rows`` (of op) chosen to minimise the certificate at u, the rest
    kept (scaled units; s0-TV: op acts on s0 only), or None when the conic program fails.

    With v = grad g(u) + op^T p, the certificate is sum_i gap_i + [tv TV(u) - p^T op u], where
    per pixel gap_i = sigma_Ki(-v_i) + v_i^T u_i = max(v_i^T u_i, v_i^T u_i - v_t,i +
    rho ||v_s,i||) (the apex and the top vertex of the pixel's triangle of (t, ||s||); for a box
    model: max(v u, v u - v)). As a conic program in (p_rows, gap) with gap_i >= both terms
    (linear and second-order cone rows) and p in its discs, min sum gap + the TV bracket (linear
    in p) has its optimum near zero: unlike :func:`polnlos_opt.problem.core.best_tv_dual`,
    whose objective sigma_K(...) is large and differs from the gap by a constant, Clarabel's
    absolute accuracy is the certificate's. ``rows``: typically the flat groups' (their
    multipliers are not unique where the flat constraints form cycles, and the Newton system's
    least-norm choice can leave the discs) and those between fixed pixels."""
    import clarabel

    K, tv = sc.constraints, sc.tv_weight
    c, rho = K.c, K.rho
    D = sp.csr_matrix(sc.tv_op)
    rows = np.unique(np.asarray(rows, np.int64))
    if not rows.size:
        return p
    DF = D[rows]
    pix_cols = np.unique(DF.indices)
    if np.any(pix_cols % c != 0):  # TV on s1, s2 too: not this program
        return None
    pix = pix_cols // c
    U = u.reshape(-1, c)
    G = _gradient(sc, u).reshape(-1, c)
    fixed_p = p.copy()
    fixed_p[rows] = 0.0
    base_t = (G[:, 0] + np.asarray(D.T @ fixed_p).reshape(-1, c)[:, 0])[pix]  # v_t w/o rows
    Dt = sp.csr_matrix(DF.T)[pix * c]  # (pixels, rows): v_t = base_t + Dt p_rows
    k, m = rows.size, pix.size
    vu_const = base_t * U[pix, 0] + (np.sum(G[pix, 1:] * U[pix, 1:], axis=1) if c > 1 else 0.0)
    # gap_i >= v_i.u_i = vu_const_i + u_t,i (Dt p)_i: s = gap - u_t Dt p - vu_const >= 0
    A1 = sp.hstack([sp.diags(U[pix, 0]) @ Dt, -sp.identity(m)], format="csc")
    b1 = -vu_const
    blocks, rhs, cones = [A1], [b1], [clarabel.NonnegativeConeT(m)]
    # gap_i - v.u_i + v_t,i >= rho ||v_s,i||: with w_i = gap_i - vu_i + v_t,i affine
    coef_p = sp.diags(1.0 - U[pix, 0]) @ Dt  # d(v_t - v.u)/dp = (1 - u_t) Dt
    const = base_t - vu_const
    if c == 1:
        A2 = sp.hstack([-coef_p, -sp.identity(m)], format="csc")
        blocks.append(A2)
        rhs.append(const)
        cones.append(clarabel.NonnegativeConeT(m))
    else:
        d = c - 1
        for i in range(m):  # (w_i, rho v_s,i) in SOC(c): w_i affine, v_s constant
            row = sp.hstack([-coef_p[i], -sp.csc_matrix(([1.0], ([0], [i])), shape=(1, m))],
                            format="csc")
            blocks.append(sp.vstack([row, sp.csc_matrix((d, k + m))], format="csc"))
            rhs.append(np.concatenate([[const[i]], rho * G[pix[i], 1:]]))
            cones.append(clarabel.SecondOrderConeT(c))
    # discs over the groups of the rows (a group's other row, if not free, fixed)
    col = {r: j for j, r in enumerate(rows)}
    for g in np.unique(rows // 2):
        r0, r1 = 2 * g, 2 * g + 1
        if r0 in col and r1 in col:
            e = sp.csc_matrix(([-1.0, -1.0], ([1, 2], [col[r0], col[r1]])), shape=(3, k + m))
            blocks.append(e)
            rhs.append(np.array([tv, 0.0, 0.0]))
            cones.append(clarabel.SecondOrderConeT(3))
        else:
            j = col[r0] if r0 in col else col[r1]
            other = p[r1] if r0 in col else p[r0]
            bound = np.sqrt(max(tv * tv - other * other, 0.0))
            e = sp.csc_matrix(([1.0, -1.0], ([0, 1], [j, j])), shape=(2, k + m))
            blocks.append(e)
            rhs.append(np.array([bound, bound]))
            cones.append(clarabel.NonnegativeConeT(2))
    A = sp.vstack(blocks, format="csc")
    b = np.concatenate(rhs)
    Du_rows = np.asarray(DF @ u).ravel()
    q = np.concatenate([-Du_rows, np.ones(m)])  # the TV bracket's -p^T op u, and sum gap
    return _free_duals_lp(p, rows, k, q, A, b, cones, tv)


def _free_duals_lp(p, rows, k: int, q, A, b, cones, tv):
    """``p`` with its ``rows`` set to the first ``k`` entries of Clarabel's solution of the
    linear conic program min q^T z, A z + s = b, s in ``cones`` (tight tolerances), projected
    onto the TV dual groups; None when Clarabel does not solve it."""
    import clarabel

    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_feas = 1e-14
    settings.tol_gap_rel = 1e-12
    n = len(q)
    sol = clarabel.DefaultSolver(sp.csc_matrix((n, n)), q, A, b, cones, settings).solve()
    if str(sol.status) not in ("Solved", "AlmostSolved"):
        return None
    out = p.copy()
    out[rows] = np.asarray(sol.x, float)[:k]
    return project_groups(out, tv)


__all__ = ["best_dual_on", "certified_gap", "repair_dual"]

