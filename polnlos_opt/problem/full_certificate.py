"""The certificate of a compressed problem's answer on the FULL problem, from the operator's
matvecs (no n x n matrix, A never stored).

A compressed problem (:func:`polnlos_opt.problem.assemble.compressed_problem`) replaces the
LTM A by its rank-k factor; its own certificate (:func:`.certificate.certify`) bounds the gap
on that compressed objective only. The full problem is

    F(x) = ||A x - y||^2 + lam ||d * x||^2 over the Stokes set K (y the full data),

and :func:`certify_full` bounds F(x) - F* for the returned x with one streaming pass over A's
blocks (:func:`forward.compress.stream_products`: A x and A^T (A x - y) together). The bound
is the partial Fenchel dual at the dual point z = 2 (A x - y) (the data term dualised, the
Tikhonov term and K kept): for every z,

    F* >= D(z) = -z^T y - ||z||^2 / 4 + sum_pixels min_{x_i in K_i} (h_i^T x_i + lam d_i^2 x_i^2),
    h = A^T z,

and at z = 2 (A x - y) the gap F(x) - D(z) is the sum of the per-pixel terms
phi_i(x_i) - min_{K_i} phi_i (phi_i = h_i^T x_i + lam d_i^2 x_i^2), each >= 0 for a feasible
x: no cancellation against y^T y. Each pixel's minimum is closed form for the exact Stokes
cone and the box (one unknown per pixel) with a Tikhonov weight on s0 and one weight on the
polarisation (s0-only or every component). It is never looser than the Frank-Wolfe bound
(the linearised Tikhonov term; by convexity), which is used instead for the thesis set. It is
first order in how far x is from the full optimum where the compressed problem's faces
differ from the full one's (measured at 16 x 16 and 32 x 32 glossy-close, linear model, the
default rank rule: partial dual 1.4e-5 / 3.4e-6 against a true full gap of 9e-8 / 3e-7, the
Frank-Wolfe bound 5e-4 / 4e-4): a compressed answer is certified on the full problem at the
low tier, seldom at the mid tier; its own certificate on the compressed objective is a
second, named verdict.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np

from .certificate import pixel_support_terms
from .verdict import GAP_FLOOR


@dataclass
class FullCertificate:
    """The full problem's objective at x, a dual bound d <= F* and the certified gap."""

    objective: float  #: F(x) = ||A x - y||^2 + lam ||d x||^2, problem units
    bound: float  #: d <= F*, problem units
    certified_gap: float  #: (F(x) - d) / max(F(x), GAP_FLOOR y^T y), dimensionless
    kind: str  #: "partial dual" (Tikhonov and K kept) or "Frank-Wolfe" (linearised)
    compressed_objective: float  #: f_c(x) of the compressed problem, problem units
    max_violation: float  #: of x, relative to I_max
    passes: int  #: streaming passes over A's blocks
    seconds: float  #: wall time of the certificate, s

    def as_dict(self) -> dict:
        return asdict(self)


class FullProblemUnavailable(ValueError):
    """The full problem cannot be evaluated (no scene or full data, or a TV problem); the
    message says why."""


def certify_full(problem, x, scene, *, y_full=None, frames: str | None = None,
                 chunk_bytes: int = 256 * 2 ** 20) -> FullCertificate:
    """The full-problem certificate of x for a compressed ``problem`` built from ``scene``
    (module docstring). ``y_full`` defaults to the problem's ``full_data``; ``frames`` to the
    problem's own. FullProblemUnavailable when it cannot be computed."""
    from forward.compress import stream_products

    if not problem.compressed:
        raise FullProblemUnavailable("not a compressed problem: its own certificate is the "
                                     "full problem's")
    if problem.has_tv:
        raise FullProblemUnavailable("a TV problem: the full problem's certificate covers "
                                     "Tikhonov problems")
    y_full = getattr(problem, "full_data", None) if y_full is None else y_full
    if y_full is None or scene is None:
        raise FullProblemUnavailable("the full problem is not available (a compressed problem "
                                     "file keeps neither the scene's LTM nor the full data)")
    meta = problem.meta
    if meta.get("scene_hash") and scene.content_hash() != meta["scene_hash"]:
        raise FullProblemUnavailable(f"scene {scene.name!r} is not the one the problem was "
                                     f"built from")
    x = problem._check_x(x)
    t0 = time.perf_counter()
    y_full = np.asarray(y_full, float)
    out = stream_products(scene, meta.get("model"), x, frames=frames or meta.get("frames", "exact"),
                          y_data=y_full, chunk_bytes=chunk_bytes)
    r = out["AX"][:, 0] - y_full
    h = 2.0 * out["AtR"][:, 0]  #: A^T z, z = 2 (A x - y)
    lam = float(problem.lam)
    d2 = np.asarray(problem.tikhonov_diag, float) ** 2
    F = float(r @ r) + lam * float(np.sum(d2 * x * x))
    terms, kind = _partial_terms(problem, h, x, lam * d2)
    if terms is None:  # the Frank-Wolfe bound: the Tikhonov term linearised too
        terms, kind = pixel_support_terms(problem.constraint_set, h + 2.0 * lam * d2 * x, x), \
            "Frank-Wolfe"
    gap = float(np.sum(np.asarray(terms, np.longdouble)))
    yty = float(y_full @ y_full)
    floor = max(F, GAP_FLOOR * yty, np.finfo(float).tiny)
    return FullCertificate(objective=F, bound=F - gap, certified_gap=gap / floor, kind=kind,
                           compressed_objective=problem.objective(x),
                           max_violation=problem.max_violation(x), passes=1,
                           seconds=time.perf_counter() - t0)


def _partial_terms(problem, h: np.ndarray, x: np.ndarray, w: np.ndarray):
    """Per pixel phi(x_i) - min_{K_i} phi, phi(v) = h_i^T v + w_i^T v^2 (w = lam d^2), closed
    form for the exact cone or the box with one weight on the polarisation; (None, "") when
    not closed form here (thesis set, unequal polarisation weights)."""
    c = problem.n_components
    H, X, W = (a.reshape(-1, c) for a in (h, x, w))
    if c > 1 and (problem.constraints != "exact" or np.any(W[:, 1:] != W[:, 1:2])):
        return None, ""
    t_max, rho = float(problem.I_max), float(problem.rho_max) if c > 1 else 0.0
    h0, w0 = H[:, 0], W[:, 0]
    hs = np.linalg.norm(H[:, 1:], axis=1) if c > 1 else np.zeros(len(h0))
    ws = W[:, 1] if c > 1 else np.zeros(len(h0))
    # min over the disc |s| <= rho s0 of hs.s + ws |s|^2: the unconstrained point
    # -hs / (2 ws) when inside, else on the circle (-rho s0 hs + ws rho^2 s0^2); psi(s0) adds
    # h0 s0 + w0 s0^2: convex and piecewise quadratic with the break b = hs / (2 ws rho)
    with np.errstate(divide="ignore", invalid="ignore"):
        brk = np.where(ws > 0, hs / (2.0 * ws * max(rho, 1e-300)), np.inf)

    def psi(s0):
        on_circle = s0 < brk
        inner = np.where(on_circle, -rho * s0 * hs + ws * rho * rho * s0 * s0,
                         -np.divide(hs * hs, 4.0 * ws, out=np.zeros_like(hs), where=ws > 0))
        return h0 * s0 + w0 * s0 * s0 + inner

    cands = [np.zeros_like(h0), np.full_like(h0, t_max), np.clip(brk, 0.0, t_max)]
    with np.errstate(divide="ignore", invalid="ignore"):
        a1 = w0 + ws * rho * rho  # piece s0 < brk: (h0 - rho hs) s0 + a1 s0^2
        s1 = np.where(a1 > 0, -(h0 - rho * hs) / (2.0 * a1), np.nan)
        s2 = np.where(w0 > 0, -h0 / (2.0 * w0), np.nan)  # piece s0 >= brk
    cands.append(np.clip(np.where(np.isfinite(s1), np.minimum(s1, brk), 0.0), 0.0, t_max))
    cands.append(np.clip(np.where(np.isfinite(s2), np.maximum(s2, np.minimum(brk, t_max)), 0.0),
                         0.0, t_max))
    low = np.min(np.stack([psi(s) for s in cands]), axis=0)
    phi = np.sum(H * X + W * X * X, axis=1)
    return phi - low, "partial dual"


__all__ = ["FullCertificate", "FullProblemUnavailable", "certify_full"]
