"""The occluder's position from the photograph: a profile-likelihood search over its position.

For a candidate position p of the occluder (the seat corner of :mod:`forward.periscopy`'s
chair, their frame) the LTM A(p) is rebuilt (:func:`forward.build_ltm`, the compiled kernel)
and every channel's data are fitted by Tikhonov least squares with the background
eliminated (:mod:`forward.fit`); the criterion is the Gaussian profile likelihood

    J(p) = sum_c RSS_c(p) / sigma_c^2,   sigma_c^2 = RSS_c / (m' - df_c) at the start,

(-2 log L up to a constant, each channel weighed by its own noise level estimated from its
residual; weights and noise levels fixed per stage at the GCV choice at the stage's start).
The stages (:func:`localise_occluder`), none of which uses the ground truth or the
tape-measured position (that enters only the comparison):

1. grids (:data:`GRID_STAGES`): 5 cm steps over a box (default the authors' own search box,
   the file's ``xhatvals`` / ``yhatvals`` / ``zhatvals``: x 0.30-0.60, y 0.35-0.65,
   z 0.125-0.275 m) on a coarse discretisation (3 x 3 blocks per unknown, the wall binned
   6 x 6), then 1.25 cm steps over +-2.5 cm around the best (2 x 2 blocks, wall / 3);
2. Nelder-Mead from the best grid point on the full monitor (the wall binned ``wall_bin``);
3. the Hessian of J at the optimum by central differences: the covariance 2 H^-1, the
   statistical uncertainty were the residual white noise. It is not: model error dominates
   (and the block sampling biases the depth, see results/periscopy.md), so the per-channel
   estimates (one Newton step of each channel's own J_c from the joint optimum) are reported
   too, and the experiment adds the spread over model variants.

The authors (``table_S1.m``, ``occluderposgridsearch.m``) search a coarse grid and then
coordinates one at a time, maximising the energy of the data projected on the leading
singular vectors of A(p).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .fit import Spectrum, background_basis, gram, orthonormal, project_out, tikhonov_fit
from .ltm import build_ltm

#: the authors' search box for this capture (the file's xhatvals, yhatvals, zhatvals), m
AUTHORS_BOX = ((0.30, 0.60), (0.35, 0.65), (0.125, 0.275))


@dataclass
class OccluderEstimate:
    """The estimated seat corner (their frame, m), its uncertainty and how it was found."""

    ll: np.ndarray
    covariance: np.ndarray  #: 2 H^-1 of J (3, 3), m^2
    per_channel: np.ndarray  #: (channels, 3) each channel's own estimate (Newton step)
    objective: float  #: J at the estimate
    evaluations: int
    seconds: float
    stages: list = field(default_factory=list)

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(np.maximum(np.diag(self.covariance), 0.0))

    def as_dict(self, measured=None) -> dict:
        out = {"ll": self.ll.tolist(), "std_profile_likelihood": self.std.tolist(),
               "covariance": self.covariance.tolist(),
               "per_channel": self.per_channel.tolist(),
               "channel_spread": self.per_channel.std(axis=0, ddof=1).tolist()
               if len(self.per_channel) > 1 else None,
               "objective": self.objective, "evaluations": self.evaluations,
               "seconds": self.seconds, "stages": self.stages}
        if measured is not None:
            d = self.ll - np.asarray(measured, float)
            out.update(measured=list(map(float, measured)), error=d.tolist(),
                       distance=float(np.linalg.norm(d)))
        return out


def _binned(capture, b: int) -> np.ndarray:
    """The channels' data averaged over b x b samples (n_channels, (n / b)^2)."""
    n = capture.scene.camera.patches[0]
    if n % b:
        raise ValueError(f"wall_bin: {b} must divide the {n} samples per side")
    k = n // b
    return capture.measurements.reshape(-1, k, b, k, b).mean(axis=(2, 4)).reshape(
        capture.n_channels, -1)


def _scene(capture, model, ll, wall_bin: int, monitor_bin: int = 1):
    """The capture's scene under ``model`` at ``ll``, its wall sampled ``wall_bin`` times
    coarser and its monitor split into blocks ``monitor_bin`` times larger (same screen)."""
    scene = capture.scene_for(model, ll)
    n = scene.camera.patches[0] // wall_bin
    scene = scene.with_changes(camera={"patches": (n, n)})
    if monitor_bin > 1:
        mo = scene.monitor
        width, height = mo.cols * mo.pixel_pitch, mo.rows * mo.pixel_pitch * mo.pixel_aspect
        rc, cc = -(-mo.rows // monitor_bin), -(-mo.cols // monitor_bin)
        scene = scene.with_changes(monitor={"rows": rc, "cols": cc, "pixel_pitch": width / cc,
                                            "pixel_aspect": (height / rc) / (width / cc),
                                            "samples": 1})
    return scene


class _Objective:
    """J(p) and the per-channel RSS_c(p) at fixed absolute weights (stages 2 and 3)."""

    def __init__(self, capture, model, wall_bin: int, lams, sigma2, monitor_bin: int = 1):
        self.capture, self.model, self.wall_bin = capture, model, wall_bin
        self.monitor_bin = monitor_bin
        self.Y = _binned(capture, wall_bin)
        self.lams, self.sigma2 = np.asarray(lams, float), np.asarray(sigma2, float)
        self.memo = {}

    def rss(self, ll) -> np.ndarray:
        """RSS_c at ``ll`` of every channel: one LTM, one Gram (updated for the background),
        one Cholesky factor per channel's weight."""
        from scipy.linalg import cho_factor, cho_solve

        key = tuple(np.round(np.asarray(ll, float), 9))
        if key not in self.memo:
            scene = _scene(self.capture, self.model, np.asarray(key), self.wall_bin,
                           self.monitor_bin)
            A = build_ltm(scene, "intensity").dense()
            Q = orthonormal(background_basis(scene, self.model.background))
            G = gram(A)
            if Q.shape[1]:
                W = A.T @ Q
                G -= W @ W.T
            Yp = project_out(Q, self.Y.T)  # (m, channels)
            B = A.T @ Yp
            out = []
            for c, lam in enumerate(self.lams):
                H = G.copy()
                H[np.diag_indices_from(H)] += lam
                x = cho_solve(cho_factor(H, lower=True, check_finite=False), B[:, c],
                              check_finite=False)
                # ||y~ - A~ x||^2 = y~^T y~ - 2 b^T x + x^T G~ x
                out.append(float(Yp[:, c] @ Yp[:, c] - 2.0 * B[:, c] @ x + x @ (G @ x)))
            self.memo[key] = np.maximum(np.asarray(out), 0.0)
        return self.memo[key]

    def __call__(self, ll) -> float:
        return float(np.sum(self.rss(ll) / self.sigma2))


def _gcv_point(capture, model, ll, wall_bin, monitor_bin, Y):
    scene = _scene(capture, model, ll, wall_bin, monitor_bin)
    A = build_ltm(scene, "intensity").dense()
    Q = orthonormal(background_basis(scene, model.background))
    spec = Spectrum.of(A, Q)
    fits = [tikhonov_fit(spec, A, Q, y) for y in Y]
    return spec, fits


#: the grid stages of :func:`localise_occluder`: (step m, half-width m or None for the whole
#: box, monitor_bin, wall_bin): 5 cm over the box on 3 x 3-block unknowns and a 21 x 21 wall,
#: then 1.25 cm over +-2.5 cm on 2 x 2-block unknowns and a 42 x 42 wall
GRID_STAGES = ((0.05, None, 3, 6), (0.0125, 0.025, 2, 3))


def _grid_stage(capture, model, centre, axes, monitor_bin, wall_bin):
    """The best point of the grid ``axes`` (3 arrays of coordinates) and its J, with the
    weights fixed at the GCV choice at ``centre`` on this stage's discretisation."""
    J = _fixed_objective(capture, model, centre, wall_bin, monitor_bin)
    pts = np.array(np.meshgrid(*axes, indexing="ij")).reshape(3, -1).T
    values = np.array([J(p) for p in pts])
    i = int(np.argmin(values))
    return pts[i], float(values[i]), len(pts), J


def _fixed_objective(capture, model, at, wall_bin, monitor_bin) -> _Objective:
    """J with each channel's weight and noise level from the GCV fit at ``at``."""
    Y = _binned(capture, wall_bin)
    spec, fits = _gcv_point(capture, model, at, wall_bin, monitor_bin, Y)
    s1 = float(spec.s2[0])
    return _Objective(capture, model, wall_bin, [f["lam_rel"] * s1 for f in fits],
                      [f["rss"] / max(spec.m_eff - f["df"], 1.0) for f in fits], monitor_bin)


def localise_occluder(capture, model=None, *, box=AUTHORS_BOX, stages=GRID_STAGES,
                      wall_bin: int = 2, hessian_step: float = 0.003, xatol: float = 5e-4,
                      max_evaluations: int = 120, log=None) -> OccluderEstimate:
    """The occluder's seat corner estimated from ``capture``'s photograph under ``model``
    (default the capture's own), by the stages of the module docstring: the grids
    ``stages`` (:data:`GRID_STAGES`; the first spans ``box``, (x, y, z) ranges in their frame,
    m), then Nelder-Mead on the full monitor (the wall binned ``wall_bin`` x ``wall_bin``),
    then the Hessian."""
    from scipy.optimize import minimize

    model = model or capture.model
    t0 = time.perf_counter()
    records, evaluations = [], 0
    best = np.array([np.mean(b) for b in box])
    for step, half, mb, wb in stages:
        t = time.perf_counter()
        if half is None:
            axes = [np.arange(lo, hi + step / 2, step) for lo, hi in box]
        else:
            axes = [c + np.arange(-half, half + step / 2, step) for c in best]
        best, value, n, _ = _grid_stage(capture, model, best, axes, mb, wb)
        evaluations += n
        records.append({"stage": "grid", "step": step, "points": n, "monitor_bin": mb,
                        "wall_bin": wb, "best": best.tolist(), "J": value,
                        "seconds": time.perf_counter() - t})
        if log:
            log(f"  grid {step * 100:g} cm ({n} points, {mb} x {mb} blocks per unknown, wall "
                f"/{wb}): best {np.round(best, 4).tolist()} ({time.perf_counter() - t:.0f} s)")
    t1 = time.perf_counter()
    J = _fixed_objective(capture, model, best, wall_bin, 1)
    simplex = best + np.vstack([np.zeros(3), 0.01 * np.eye(3)])
    res = minimize(J, best, method="Nelder-Mead",
                   options={"initial_simplex": simplex, "xatol": xatol, "fatol": 1e-3,
                            "maxfev": max_evaluations})
    ll = np.asarray(res.x, float)
    records.append({"stage": "Nelder-Mead", "start": best.tolist(), "end": ll.tolist(),
                    "evaluations": int(res.nfev), "converged": bool(res.success),
                    "weights": J.lams.tolist(),
                    "wall_bin": wall_bin, "seconds": time.perf_counter() - t1})
    if log:
        log(f"  Nelder-Mead: {res.nfev} evaluations, {np.round(ll, 4).tolist()} "
            f"({time.perf_counter() - t1:.0f} s)")
    # 3. central-difference Hessian of J and of each channel's J_c
    t2 = time.perf_counter()
    h = hessian_step
    E = np.eye(3) * h
    f0 = J.rss(ll) / J.sigma2
    grad = np.zeros((len(f0), 3))
    hess = np.zeros((len(f0), 3, 3))
    for i in range(3):
        fp, fm = J.rss(ll + E[i]) / J.sigma2, J.rss(ll - E[i]) / J.sigma2
        grad[:, i] = (fp - fm) / (2 * h)
        hess[:, i, i] = (fp - 2 * f0 + fm) / h ** 2
        for k in range(i):
            fpp = J.rss(ll + E[i] + E[k]) / J.sigma2
            fpm = J.rss(ll + E[i] - E[k]) / J.sigma2
            fmp = J.rss(ll - E[i] + E[k]) / J.sigma2
            fmm = J.rss(ll - E[i] - E[k]) / J.sigma2
            hess[:, i, k] = hess[:, k, i] = (fpp - fpm - fmp + fmm) / (4 * h * h)
    H = hess.sum(axis=0)
    try:
        cov = 2.0 * np.linalg.inv(H)
    except np.linalg.LinAlgError:
        cov = np.full((3, 3), np.nan)
    per = np.array([ll - np.linalg.lstsq(hc, gc, rcond=None)[0] for hc, gc in zip(hess, grad)])
    records.append({"stage": "Hessian", "step": h, "hessian": H.tolist(),
                    "positive_definite": bool(np.all(np.linalg.eigvalsh(H) > 0)),
                    "seconds": time.perf_counter() - t2})
    return OccluderEstimate(ll, cov, per, float(f0.sum()), evaluations + len(J.memo),
                            time.perf_counter() - t0, records)


__all__ = ["AUTHORS_BOX", "OccluderEstimate", "localise_occluder"]
