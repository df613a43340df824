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
2. response surfaces on the full monitor (the wall binned ``wall_bin``): J on 3 x 3 x 3
   points around the current estimate, a quadratic fitted, its minimum the next estimate
   (J is jagged on the millimetre scale, where shadow edges jump between sample points: a
   fitted quadratic averages over it where a local optimiser stops in a dent);
3. the last quadratic's Hessian: the covariance 2 H^-1, the statistical uncertainty were
   the residual white noise. It is not: model error dominates (results/periscopy.md), so
   each channel's own quadratic's minimum is reported too, and the experiment adds the
   spread over model variants.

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


def stage_bins(capture, monitor_bin: int, wall_bin: int) -> tuple[int, int]:
    """The bins a stage asks for, reduced for a small capture: at least 8 unknowns along
    the monitor's shorter side, and at least twice as many wall samples as unknowns."""
    mo, n = capture.scene.monitor, capture.scene.camera.patches[0]
    mb = max(1, min(monitor_bin, min(mo.rows, mo.cols) // 8))
    unknowns = -(-mo.rows // mb) * -(-mo.cols // mb)
    wb = max([d for d in range(1, wall_bin + 1) if n % d == 0 and (n // d) ** 2 >= 2 * unknowns]
             or [1])
    return mb, wb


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


def _quadratic_fit(points: np.ndarray, values: np.ndarray):
    """The least-squares quadratic q(p) = c + g.d + d^T H d / 2, d = p - mean(points), through
    (points (k, 3), values (k,)): (its minimiser or None when H is not positive definite,
    H, the rms misfit of the values)."""
    o = points.mean(axis=0)
    d = points - o
    iu = np.triu_indices(3)
    quad = np.stack([d[:, i] * d[:, j] * (0.5 if i == j else 1.0) for i, j in zip(*iu)], axis=1)
    M = np.column_stack([np.ones(len(d)), d, quad])
    coef, *_ = np.linalg.lstsq(M, values, rcond=None)
    g, h = coef[1:4], coef[4:]
    H = np.zeros((3, 3))
    H[iu] = h
    H = H + np.triu(H, 1).T
    rms = float(np.sqrt(np.mean((M @ coef - values) ** 2)))
    if not np.all(np.linalg.eigvalsh(H) > 0):
        return None, H, rms
    return o - np.linalg.solve(H, g), H, rms


def localise_occluder(capture, model=None, *, box=AUTHORS_BOX, stages=GRID_STAGES,
                      wall_bin: int = 2, spacing: float = 0.006, rounds: int = 3,
                      log=None) -> OccluderEstimate:
    """The occluder's seat corner estimated from ``capture``'s photograph under ``model``
    (default the capture's own), by the stages of the module docstring: the grids
    ``stages`` (:data:`GRID_STAGES`; the first spans ``box``, (x, y, z) ranges in their frame,
    m), then at most ``rounds`` response surfaces on the full monitor (the wall binned
    ``wall_bin`` x ``wall_bin``): J on a 3 x 3 x 3 grid of ``spacing`` around the current
    point, a quadratic fitted to it, its minimiser the next centre (clipped to the grid's
    reach). The discrete sample points of each block make J jagged on the scale of
    millimetres (every shadow edge jumps from sample to sample); a fitted quadratic averages
    over that where a local optimiser would stop in any dent. The last quadratic's Hessian is
    the curvature of the profile likelihood (covariance 2 H^-1); each channel's own quadratic
    gives its own estimate."""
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
        mb, wb = stage_bins(capture, mb, wb)
        best, value, n, _ = _grid_stage(capture, model, best, axes, mb, wb)
        evaluations += n
        records.append({"stage": "grid", "step": step, "points": n, "monitor_bin": mb,
                        "wall_bin": wb, "best": best.tolist(), "J": value,
                        "seconds": time.perf_counter() - t})
        if log:
            log(f"  grid {step * 100:g} cm ({n} points, {mb} x {mb} blocks per unknown, wall "
                f"/{wb}): best {np.round(best, 4).tolist()} ({time.perf_counter() - t:.0f} s)")
    wall_bin = stage_bins(capture, 1, wall_bin)[1]
    J = _fixed_objective(capture, model, best, wall_bin, 1)
    offsets = spacing * np.array(np.meshgrid(*[[-1, 0, 1]] * 3, indexing="ij")).reshape(3, -1).T
    centre = best
    for r in range(rounds):
        t = time.perf_counter()
        pts = centre + offsets
        per = np.array([J.rss(p) / J.sigma2 for p in pts])  # (27, channels)
        total = per.sum(axis=1)
        fit, H, rms = _quadratic_fit(pts, total)
        lo, hi = centre - 1.5 * spacing, centre + 1.5 * spacing
        nxt = pts[int(np.argmin(total))] if fit is None else np.clip(fit, lo, hi)
        moved = float(np.max(np.abs(nxt - centre)))
        records.append({"stage": "response surface", "round": r + 1, "centre": centre.tolist(),
                        "spacing": spacing, "minimum": None if fit is None else fit.tolist(),
                        "positive_definite": fit is not None, "misfit_rms": rms,
                        "J_range": float(np.ptp(total)), "wall_bin": wall_bin,
                        "seconds": time.perf_counter() - t})
        if log:
            log(f"  response surface {r + 1}: {np.round(nxt, 4).tolist()} (quadratic "
                f"{'fits' if fit is not None else 'not convex: best point'}, misfit rms "
                f"{rms:.3g} of a range {np.ptp(total):.3g}; {time.perf_counter() - t:.0f} s)")
        centre = nxt
        if moved < 0.5 * spacing:
            break
    # the estimate: the last fit's minimum (if convex and within reach), its curvature
    ll = centre
    try:
        cov = 2.0 * np.linalg.inv(H)
    except np.linalg.LinAlgError:
        cov = np.full((3, 3), np.nan)
    per_channel = []
    for c in range(per.shape[1]):
        m, _, _ = _quadratic_fit(pts, per[:, c])
        per_channel.append(np.clip(m, lo, hi) if m is not None else pts[int(np.argmin(per[:, c]))])
    records[-1]["hessian"] = H.tolist()
    return OccluderEstimate(np.asarray(ll, float), cov, np.asarray(per_channel),
                            float(J(ll)), evaluations + len(J.memo), time.perf_counter() - t0,
                            records)


__all__ = ["AUTHORS_BOX", "OccluderEstimate", "localise_occluder"]
