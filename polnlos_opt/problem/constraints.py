"""Per-pixel Stokes constraint sets: exact projection, the thesis's clipping, violations.

Unknowns are ordered pixel by pixel, s0 first, ``c`` components per pixel (1, 3 or 4).
For c = 1 (intensity, known-angle) both sets are the box 0 <= s0 <= I_max.

* :class:`StokesCone` (``"exact"``): 0 <= s0 <= I_max and |(s1, s2[, s3])| <= rho s0.
  Its Euclidean projection reduces to projecting (s0, |s|) onto the triangle
  {0 <= t <= I_max, 0 <= r <= rho t} (closed form, :func:`project_triangle`).
* :class:`ThesisConstraints` (``"thesis"``): our reading of the garbled thesis eq 3.12,
  ``-s0 rho <= s1 <= s0 rho`` and ``-s1^2 <= s2^2 <= s0^2 - s1^2``: the first bounds s1
  by rho s0, the second (its left side always holds) is the realisability bound
  s1^2 + s2^2 (+ s3^2) <= s0^2, i.e. degree of polarisation <= 1 (the thesis's "law of
  conservation of energy"), plus 0 <= s0 <= I_max. Convex, but looser than the cone in s2.
  :meth:`clip` is the thesis's "impose constraints" step (s0, then s1, then s2 (then s3)
  clipped into range one after another); :meth:`project` is the exact Euclidean projection
  (closed form over the set's faces, :func:`project_thesis_set`).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

#: pixels from which the projection runs the numba kernel (:mod:`._cone_kernel`); below,
#: the numpy closed form (no compilation or import cost for small problems)
KERNEL_MIN_PIXELS = 2048


def project_triangle(t, r, t_max: float, rho: float):
    """Euclidean projection of points (t, r >= 0) onto {0 <= t <= t_max, 0 <= r <= rho t}.

    Vectorised; returns (t', r'). Exact: the nearest of the three clamped edge projections
    for points outside, the point itself inside.
    """
    t = np.asarray(t, float)
    r = np.asarray(r, float)
    inside = (t >= 0) & (t <= t_max) & (r <= rho * t)
    # bottom edge r = 0, t in [0, t_max]
    tb = np.clip(t, 0.0, t_max)
    db = (t - tb) ** 2 + r ** 2
    # right edge t = t_max, r in [0, rho t_max]
    rr = np.clip(r, 0.0, rho * t_max)
    dr = (t - t_max) ** 2 + (r - rr) ** 2
    # slanted edge r = rho t, t in [0, t_max]
    ts = np.clip((t + rho * r) / (1 + rho * rho), 0.0, t_max)
    ds = (t - ts) ** 2 + (r - rho * ts) ** 2
    best_t = np.where(db <= dr, tb, t_max)
    best_r = np.where(db <= dr, 0.0, rr)
    best_d = np.minimum(db, dr)
    best_t = np.where(ds < best_d, ts, best_t)
    best_r = np.where(ds < best_d, rho * ts, best_r)
    return np.where(inside, t, best_t), np.where(inside, r, best_r)


def project_thesis_set(x, c: int, rho: float, t_max: float) -> np.ndarray:
    """Exact Euclidean projection onto the thesis set, closed form, vectorised over pixels.

    Set per pixel: 0 <= t <= t_max, |s1| <= rho t, |s| <= t (t = s0, s = (s1, s2[, s3])).
    By symmetry the projection keeps the signs of s1 and the direction of the rest, so it is
    the projection of p = (t, a = |s1|, b = |s2[, s3]|) onto T = {t <= t_max, a <= rho t,
    a^2 + b^2 <= t^2} (a, b >= 0). T is the union of its interior and the closures of three
    faces, each with an exact nearest point; the projection is the nearest of them:
    top (t = t_max: a disc cut by a <= rho t_max), slab (a = rho t: onto the plane, then onto
    the triangle |b| <= sqrt(1 - rho^2) t in it) and the cone patch (a^2 + b^2 = t^2 with
    polar angle >= arccos(rho): nearest generator angle, then the nearest point along it).
    """
    X = np.asarray(x, float).reshape(-1, c)
    t0, s1, rest = X[:, 0], X[:, 1], X[:, 2:]
    a0 = np.abs(s1)
    b0 = np.linalg.norm(rest, axis=1)
    r0 = np.hypot(a0, b0)
    inside = (t0 >= 0) & (t0 <= t_max) & (a0 <= rho * t0) & (r0 <= t0)
    # top face
    shrink = t_max / np.maximum(r0, t_max)
    da, db = a0 * shrink, b0 * shrink
    la, lb = np.full_like(a0, rho * t_max), np.clip(b0, 0.0, t_max * np.sqrt(1 - rho * rho))
    d_disc = np.where(da <= rho * t_max, (a0 - da) ** 2 + (b0 - db) ** 2, np.inf)
    d_line = (a0 - la) ** 2 + (b0 - lb) ** 2
    use_disc = d_disc <= d_line
    top = (np.full_like(t0, t_max), np.where(use_disc, da, la), np.where(use_disc, db, lb))
    d_top = (t0 - t_max) ** 2 + np.minimum(d_disc, d_line)
    # slab face: u = position along the generator (1, rho, 0) / h
    h = np.sqrt(1 + rho * rho)
    u = (t0 + rho * a0) / h
    us, bs = project_triangle(u, b0, h * t_max, np.sqrt(1 - rho * rho) / h)
    slab = (us / h, rho * us / h, bs)
    d_slab = (a0 - rho * t0) ** 2 / (h * h) + (u - us) ** 2 + (b0 - bs) ** 2
    # cone patch
    theta_p = np.arctan2(b0, a0)
    theta = np.maximum(theta_p, np.arccos(rho))
    tau = np.clip(0.5 * (t0 + r0 * np.cos(theta - theta_p)), 0.0, t_max)
    cone = (tau, tau * np.cos(theta), tau * np.sin(theta))
    d_cone = (t0 - tau) ** 2 + (a0 - cone[1]) ** 2 + (b0 - cone[2]) ** 2
    best = np.argmin(np.stack([d_top, d_slab, d_cone]), axis=0)
    t, a, b = (np.where(inside, p0, np.choose(best, [top[i], slab[i], cone[i]]))
               for i, p0 in enumerate((t0, a0, b0)))
    out = np.empty_like(X)
    out[:, 0] = t
    out[:, 1] = np.sign(s1) * a
    out[:, 2:] = rest * np.where(b0 > 0, b / np.maximum(b0, 1e-300), 0.0)[:, None]
    return out.ravel()


class ConstraintSet:
    """Per-pixel convex set; subclasses define projection, clipping and violations."""

    name = "abstract"

    def __init__(self, n_components: int, I_max: float, rho_max: float):
        if n_components not in (1, 3, 4):
            raise ValueError(f"n_components: must be 1, 3 or 4, got {n_components}")
        if not (I_max > 0 and np.isfinite(I_max)):
            raise ValueError(f"I_max: must be > 0 and finite, got {I_max}")
        if not (0 < rho_max <= 1):
            raise ValueError(f"rho_max: must be in (0, 1], got {rho_max}")
        self.c, self.I_max, self.rho = n_components, float(I_max), float(rho_max)

    def _split(self, x):
        X = np.asarray(x, float).reshape(-1, self.c)
        return X[:, 0], X[:, 1:]

    def project(self, x) -> np.ndarray:
        """The Euclidean projection of x (c = 1: the box; else the subclass's
        ``_project_polarised``)."""
        if self.c == 1:
            return np.clip(self._split(x)[0], 0.0, self.I_max)
        return self._project_polarised(x)

    def clip(self, x) -> np.ndarray:
        """s0 clipped into [0, I_max], then (c > 1) the subclass's ``_clip_polarisation``."""
        s0, s = self._split(x)
        s0 = np.clip(s0, 0.0, self.I_max)
        return s0 if self.c == 1 else self._clip_polarisation(s0, s)

    def violations(self, x) -> dict:
        """Largest violation of each kind, in the units of x (0 when satisfied): the s0 box,
        then (c > 1) the subclass's ``_polarisation_violations``."""
        s0, s = self._split(x)
        v = {"s0_lower": float(np.max(-s0, initial=0.0)),
             "s0_upper": float(np.max(s0 - self.I_max, initial=0.0))}
        if self.c > 1:
            v.update(self._polarisation_violations(s0, s))
        return v

    def support_lead(self, V: np.ndarray) -> np.ndarray:
        """Per pixel (rows of V, (n_pixels, c)): max over s0 = 1 of the pixel's set of V_i^T u_i,
        so sigma_Ki(V_i) = I_max max(lead_i, 0) (closed form, the subclass's ``_polarised_lead``
        for c > 1; V's dtype kept)."""
        return V[:, 0] if self.c == 1 else V[:, 0] + self._polarised_lead(V[:, 1:])

    def max_violation(self, x) -> float:
        return max(self.violations(x).values())

    def entry_bounds(self, n: int):
        """(lower, upper) per-entry bounds implied by the set, each shape (n,)."""
        lo = np.full((n // self.c, self.c), -np.inf)
        hi = np.full((n // self.c, self.c), np.inf)
        lo[:, 0], hi[:, 0] = 0.0, self.I_max
        if self.c > 1:
            lo[:, 1:], hi[:, 1:] = -self.I_max, self.I_max
        return lo.ravel(), hi.ravel()


class StokesCone(ConstraintSet):
    """0 <= s0 <= I_max and |(s1, s2[, s3])| <= rho_max s0 (the exact convex set)."""

    name = "exact"

    def _project_polarised(self, x) -> np.ndarray:
        X = np.ascontiguousarray(np.asarray(x, float).reshape(-1, self.c))
        if X.shape[0] < KERNEL_MIN_PIXELS:
            s0, s = X[:, 0], X[:, 1:]
            r = np.linalg.norm(s, axis=1)
            t_new, r_new = project_triangle(s0, r, self.I_max, self.rho)
            scale = np.where(r > 0, r_new / np.maximum(r, 1e-300), 0.0)
            return np.column_stack([t_new, s * scale[:, None]]).ravel()
        from ._cone_kernel import project_cone_rows

        out = np.empty_like(X)
        project_cone_rows(X, float(self.I_max), float(self.rho), out)
        return out.ravel()

    def _clip_polarisation(self, s0, s) -> np.ndarray:
        """Thesis-style reset into range: (s0 clipped) |s| shrunk radially to rho s0."""
        r = np.linalg.norm(s, axis=1)
        scale = np.where(r > self.rho * s0, self.rho * s0 / np.maximum(r, 1e-300), 1.0)
        return np.column_stack([s0, s * scale[:, None]]).ravel()

    def _polarisation_violations(self, s0, s) -> dict:
        return {"cone": float(np.max(np.linalg.norm(s, axis=1) - self.rho * s0, initial=0.0))}

    def _polarised_lead(self, G) -> np.ndarray:
        return self.rho * np.linalg.norm(G, axis=1)  # max of g.s over |s| <= rho


class ThesisConstraints(ConstraintSet):
    """0 <= s0 <= I_max, |s1| <= rho s0, s1^2 + s2^2 (+ s3^2) <= s0^2 (see module docstring)."""

    name = "thesis"

    def _clip_polarisation(self, s0, s) -> np.ndarray:
        s = s.copy()
        s[:, 0] = np.clip(s[:, 0], -self.rho * s0, self.rho * s0)
        used = s[:, 0] ** 2
        for k in range(1, s.shape[1]):
            lim = np.sqrt(np.maximum(s0 ** 2 - used, 0.0))
            s[:, k] = np.clip(s[:, k], -lim, lim)
            used = used + s[:, k] ** 2
        return np.column_stack([s0, s]).ravel()

    def _project_polarised(self, x) -> np.ndarray:
        """Exact Euclidean projection (closed form, :func:`project_thesis_set`)."""
        return project_thesis_set(np.asarray(x, float), self.c, self.rho, self.I_max)

    def _polarisation_violations(self, s0, s) -> dict:
        return {"s1_bound": float(np.max(np.abs(s[:, 0]) - self.rho * s0, initial=0.0)),
                "dop_bound": float(np.max(np.linalg.norm(s, axis=1) - s0, initial=0.0))}

    def _polarised_lead(self, G) -> np.ndarray:
        """max of g.s over |s1| <= rho, |s| <= 1."""
        rho, g1 = self.rho, np.abs(G[:, 0])
        g_all = np.linalg.norm(G, axis=1)
        g_rest = np.linalg.norm(G[:, 1:], axis=1)
        return np.where(g1 <= rho * g_all, g_all, rho * g1 + np.sqrt(1 - rho * rho) * g_rest)


CONSTRAINT_SETS = {"exact": StokesCone, "thesis": ThesisConstraints}


def make_constraints(name: str, n_components: int, I_max: float, rho_max: float) -> ConstraintSet:
    if name not in CONSTRAINT_SETS:
        raise ValueError(f"constraints: must be one of {sorted(CONSTRAINT_SETS)}, got {name!r}")
    return CONSTRAINT_SETS[name](n_components, I_max, rho_max)


def support_function(constraints: ConstraintSet, v) -> float:
    """sigma_K(v) = max over u in K of v^T u (closed form per pixel; units of v times x)."""
    lead = constraints.support_lead(np.asarray(v).reshape(-1, constraints.c))
    return float(constraints.I_max * np.sum(np.maximum(lead, 0.0)))


def conic_constraints(n_components: int, n_pixels: int, rho: float, constraints: str):
    """(C, h, cones) with C u + s = h, s in cones (Clarabel cone objects), describing the
    scaled constraint set (I_max = 1): the s0 box (nonnegative rows), for the thesis set
    |s1| <= rho s0 (two nonnegative rows), and per pixel (rho s0, s) (exact) or (s0, s)
    (thesis) in a second-order cone. Column order: x's."""
    import clarabel

    c, L = n_components, n_pixels
    n = c * L
    s0 = np.arange(L) * c
    rows, cols, vals, h = [], [], [], []
    r = 0
    rows += list(range(r, r + L)); cols += list(s0); vals += [-1.0] * L; h += [0.0] * L; r += L
    rows += list(range(r, r + L)); cols += list(s0); vals += [1.0] * L; h += [1.0] * L; r += L
    cones = [clarabel.NonnegativeConeT(2 * L)]
    if c > 1 and constraints == "thesis":
        for sign in (1.0, -1.0):
            rows += list(range(r, r + L)) * 2
            cols += list(s0 + 1) + list(s0)
            vals += [sign] * L + [-rho] * L
            h += [0.0] * L
            r += L
        cones = [clarabel.NonnegativeConeT(4 * L)]
    if c > 1:
        lead = 1.0 if constraints == "thesis" else rho
        for l in range(L):
            rows += list(range(r, r + c))
            cols += list(range(l * c, l * c + c))
            vals += [-lead] + [-1.0] * (c - 1)
            h += [0.0] * c
            r += c
        cones += [clarabel.SecondOrderConeT(c)] * L
    C = sp.csc_matrix((vals, (rows, cols)), shape=(r, n))
    return C, np.asarray(h, float), cones
