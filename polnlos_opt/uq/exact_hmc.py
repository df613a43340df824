"""Exact Hamiltonian Monte Carlo for truncated Gaussians (Pakman & Paninski 2014).

Target: N(mu, Sigma) restricted to linear constraints F x + g >= 0 and per-pixel quadratic
constraints sum_j w_j x_j^2 >= 0 (the Stokes cone rho^2 s0^2 - |s|^2 >= 0 with s0 >= 0, or the
thesis set's s0^2 - |s|^2 >= 0). With the potential (x-mu)^T P (x-mu)/2 and the kinetic energy
v^T P v/2 (P = Sigma^-1; in whitened coordinates both are |.|^2/2) the motion between walls is
exactly harmonic,

    x(t) = mu + (x0 - mu) cos t + v sin t,     v ~ N(0, Sigma),

and it is simulated exactly: no step size, no rejection. Hit times:

* linear row h(t) = h0 + A cos t + B sin t = h0 + u cos(t - phi): the outward crossing is
  t = phi + arccos(-h0/u) (mod 2 pi), when u > |h0|;
* quadratic block q(t) = A0 + A1 cos t + B1 sin t + A2 cos 2t + B2 sin 2t (with w = e^{it},
  w^2 q is Pakman & Paninski's quartic). Its first downward root is found by safeguarded
  steps: |q''| <= r1 + 4 r2 (r1 = |(A1, B1)|, r2 = |(A2, B2)|) bounds how far q can fall, each
  step is the longest one proven root-free, so no crossing is skipped and the iteration
  converges quadratically to a simple root, from the inside. Blocks with A0 > r1 + r2 cannot
  be hit; the others are examined in order of their first safe step (a lower bound on their
  hit time) and the search stops when that bound exceeds the best hit so far.

At the first hit the velocity is reflected about the wall, v <- v - 2 (v.n)/(n^T Sigma n)
Sigma n with n the constraint's gradient (the whitened-coordinate reflection written in x; it
keeps v^T P v). Everything is vectorised over constraints and kept in x-space: after a bounce
only O(n + k) work (F Sigma is precomputed), plus one O(n^2) velocity draw per iteration.
Rounding cannot carry a trajectory out of the set: a linear wall the state touches (within
``WALL_TOL`` of its scale) or has passed by rounding is reflected at once when the velocity
leaves it; before, its outward crossing, just behind the state, was taken for the next one
a full arc later, and the trajectory ran on outside (24 of 13,200 scale steps of ``polnlos
uq --scene tiny`` ended outside and were rejected).
Trajectory length ``trajectory="random"`` (default): uniform in [pi/4, 3 pi/4]; ``"fixed"``:
pi/2 (an exact independent draw when no wall is hit). Measured integrated autocorrelation
time (worst unknown, known-angle posteriors): 2.6 vs 3.2 iterations on the 8 x 8 problem,
10.8 vs 14.7 on the 30 x 30 thesis problem, at the same cost per iteration.

A state that ends outside the set by more than ``tol`` (possible only through rounding at a
corner or a tangency) is counted in ``info["escapes"]`` and replaced by the previous state.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from numba import njit

from .diagnostics import Diagnostics, assess, integrated_time
from .posterior import Posterior, TruncatedGaussian
from .progress import Progress

NAME = "exact-hmc"
TWO_PI = 2.0 * np.pi
T_EPS = 1e-10  #: hits closer than this (in t) to the current wall contact are ignored
#: a linear wall within WALL_TOL (relative to |h0| + amplitude) of the state, or past it by
#: rounding, counts as touched: left outward it is reflected at once (never skipped)
WALL_TOL = 1e-12
QUAD_TOL = 1e-13  #: quadratic root accepted when q <= QUAD_TOL * (|A0| + r1 + r2)
MAX_ROOT_STEPS = 300  #: safeguarded root steps per block (reached only at near-tangency)


@dataclass
class ChainSet:
    """Samples of independent chains, (n_chains, n_draws, n), in the target's units."""

    chains: np.ndarray
    seconds: float  #: sampling wall time (all chains), setup excluded
    sampler: str
    setup_seconds: float = 0.0
    acceptance: float = 1.0
    info: dict = field(default_factory=dict)

    @property
    def flat(self) -> np.ndarray:
        return self.chains.reshape(-1, self.chains.shape[-1])


class ExactHMC:
    """Exact HMC on a :class:`~polnlos_opt.uq.posterior.TruncatedGaussian`."""

    def __init__(self, target: TruncatedGaussian, trajectory: str = "random",
                 max_bounces: int = 100_000, tol: float = 1e-8):
        if trajectory not in ("fixed", "random"):
            raise ValueError(f"trajectory: must be 'fixed' or 'random', got {trajectory!r}")
        t0 = time.perf_counter()
        self.t = target
        self.trajectory = trajectory
        self.max_bounces = int(max_bounces)
        self.tol = float(tol)
        self.mu = np.ascontiguousarray(target.mean, float)
        self.Sigma = np.ascontiguousarray(target.cov, float)
        self.R = target.cov_factor
        F = target.F.tocsr()
        F.sort_indices()
        self.F = F
        self.h0 = F @ self.mu + target.g
        self.G = np.ascontiguousarray((F @ self.Sigma).T)  #: (n, k): F Sigma e_i = G[i]
        if target.quad_index is None:
            self.qi = np.zeros((0, 1), np.int64)
            self.qw = np.zeros(1)
        else:
            self.qi = np.ascontiguousarray(target.quad_index, np.int64)
            self.qw = np.asarray(target.quad_weights, float)
        self.mMm = (self.mu[self.qi] ** 2) @ self.qw
        self.box = box_bounds(F, target.g, self.mu.size) if target.quad_index is None else None
        self.move(target.interior if target.interior is not None else self.mu,
                  np.zeros_like(self.mu), 0.0)  # compiles the kernel (or loads it) here
        self.setup_seconds = time.perf_counter() - t0

    def move(self, x, v, T):
        """Follow x(t) = mu + (x - mu) cos t + v sin t for time T with reflections.

        Returns (x(T), number of bounces, finished: False if max_bounces was reached).
        """
        a = np.ascontiguousarray(x - self.mu)
        b = np.ascontiguousarray(v, float).copy()
        if self.box is not None:  # one unknown per pixel: the box kernel
            nb, finished = _move_box(self.mu, a, b, float(T), self.box[0], self.box[1],
                                     self.Sigma, self.max_bounces)
        else:
            nb, finished = _move(self.mu, a, b, float(T), self.F.indptr, self.F.indices,
                                 self.F.data, self.h0, self.G, self.Sigma, self.qi, self.qw,
                                 self.mMm, self.max_bounces)
        return self.mu + a, nb, finished

    def sample(self, n_samples: int, *, n_chains: int = 4, warmup: int | None = None,
               seed: int = 0, x0: np.ndarray | None = None, time_limit: float | None = None,
               progress: bool = False) -> ChainSet:
        """``n_chains`` independent chains of ``n_samples`` draws after ``warmup`` iterations.

        x0 (n_chains, n): feasible starts (default: the target's interior point).
        ``time_limit`` (s, all chains together; each chain gets an equal share) stops early:
        the chains are then cut to a common length.
        """
        if n_samples < 1 or n_chains < 1:
            raise ValueError("n_samples and n_chains must be >= 1")
        warmup = max(20, n_samples // 10) if warmup is None else int(warmup)
        rng = np.random.default_rng(seed)
        n = self.t.n
        x0 = self.t.starts(x0, n_chains)
        out = np.empty((n_chains, n_samples, n))
        bounces = np.zeros((n_chains, warmup + n_samples), dtype=np.int64)
        escapes = stuck = 0
        done = n_samples
        bar = Progress(n_chains * (warmup + n_samples), NAME, enabled=progress)
        t0 = time.perf_counter()
        for ch in range(n_chains):
            t_chain = time.perf_counter()
            x = x0[ch].copy()
            for it in range(warmup + n_samples):
                T = np.pi / 2 if self.trajectory == "fixed" else rng.uniform(np.pi / 4, 3 * np.pi / 4)
                v = self.R @ rng.standard_normal(n)
                x_new, nb, finished = self.move(x, v, T)
                bounces[ch, it] = nb
                if not finished:
                    stuck += 1
                elif self.t.violation(x_new[None])[0] > self.tol:
                    escapes += 1
                else:
                    x = x_new
                if it >= warmup:
                    out[ch, it - warmup] = x
                bar.update(1, f"chain {ch + 1}/{n_chains}, {nb} bounces")
                if time_limit is not None and time.perf_counter() - t_chain > time_limit / n_chains:
                    done = min(done, max(it - warmup + 1, 0))
                    break
        seconds = time.perf_counter() - t0
        bar.close(f"the {time_limit:g} s budget ended after {done} of {n_samples} draws per "
                  f"chain, before the run was complete" if done < n_samples else None)
        if done < n_samples:
            out = out[:, :done]
        return ChainSet(chains=out, seconds=seconds, sampler=NAME, setup_seconds=self.setup_seconds,
                        acceptance=1.0,
                        info={"warmup": warmup, "trajectory": self.trajectory,
                              "bounces_per_iteration": float(bounces.mean()),
                              "max_bounces_seen": int(bounces.max(initial=0)), "escapes": escapes,
                              "stuck": stuck, "time_limited": done < n_samples})


@njit(cache=True)
def _trig_q(t, A0, A1, B1, A2, B2):
    """q(t) and q'(t) of a quadratic constraint along the trajectory."""
    c, s = np.cos(t), np.sin(t)
    c2, s2 = np.cos(2.0 * t), np.sin(2.0 * t)
    return (A0 + A1 * c + B1 * s + A2 * c2 + B2 * s2,
            -A1 * s + B1 * c - 2.0 * A2 * s2 + 2.0 * B2 * c2)


@njit(cache=True)
def _safe_step(q, dq, M2):
    """Largest h with q + dq h - M2 h^2 / 2 >= 0: no root of q in (t, t + h) since |q''| <= M2."""
    return (dq + np.sqrt(dq * dq + 2.0 * M2 * max(q, 0.0))) / M2


@njit(cache=True)
def _quad_first_root(A0, A1, B1, A2, B2, t_max):
    """Smallest t in (0, t_max] where q crosses zero downwards, or inf.

    Safeguarded stepping: each step is the largest one that the curvature bound
    |q''| <= r1 + 4 r2 proves root-free, so no crossing is ever skipped; near a simple root
    the steps converge quadratically, and the state stays inside (q >= 0).
    """
    r1, r2 = np.hypot(A1, B1), np.hypot(A2, B2)
    M2 = r1 + 4.0 * r2
    tol = QUAD_TOL * (abs(A0) + r1 + r2)
    t = 0.0
    for _ in range(MAX_ROOT_STEPS):
        q, dq = _trig_q(t, A0, A1, B1, A2, B2)
        if q <= tol and dq < 0.0:
            return max(t, 2.0 * T_EPS)
        t += _safe_step(q, dq, M2)
        if t > t_max:
            return np.inf
    return t


@njit(cache=True)
def _rotate(a, b, t):
    """(a, b) <- (a cos t + b sin t, b cos t - a sin t) in place: the exact Hamiltonian flow of
    a position offset a and velocity b over time t."""
    cs, sn = np.cos(t), np.sin(t)
    for i in range(a.shape[0]):
        a[i], b[i] = a[i] * cs + b[i] * sn, b[i] * cs - a[i] * sn


@njit(cache=True, inline="always")
def _wall_hit(h0, fa, fb, t_hit, left):
    """The first outward crossing t of one linear wall h(t) = h0 + fa cos t + fb sin t >= 0
    when it beats ``t_hit`` (else inf); 0.0 when the state is on the wall (or, by rounding,
    just past it) and leaving it: the reflection is now. Entering it, its next outward
    crossing is an arc on. |h'| <= u gives the lower bound h(0) / u on the hit time, which
    skips walls that cannot beat min(t_hit, left)."""
    u2 = fa * fa + fb * fb
    if u2 <= h0 * h0 and h0 > 0.0:
        return np.inf
    h_now = h0 + fa
    if h_now <= WALL_TOL * (abs(h0) + abs(fa) + abs(fb)):
        if fb < 0.0:
            return 0.0
        u = np.sqrt(u2)
        t = (np.arctan2(fb, fa) + np.arccos(min(max(-h0 / u, -1.0), 1.0))) % TWO_PI
        return t if T_EPS < t < t_hit else np.inf
    t_best = min(t_hit, left)
    if h_now * h_now >= t_best * t_best * u2:
        return np.inf
    u = np.sqrt(u2)
    t = (np.arctan2(fb, fa) + np.arccos(-h0 / u)) % TWO_PI
    return t if t < t_hit else np.inf


@njit(cache=True)
def _move(mu, a, b, T, indptr, indices, data, h0, G, Sigma, qi, qw, mMm, max_bounces):
    """The exact trajectory kernel (see the module docstring); updates a (= x - mu) and b
    (= velocity) in place to the state at time T. Returns (bounces, finished)."""
    n, k, L, c = mu.shape[0], h0.shape[0], qi.shape[0], qi.shape[1]
    Fa = np.zeros(k)
    Fb = np.zeros(k)
    for j in range(k):
        for p in range(indptr[j], indptr[j + 1]):
            Fa[j] += data[p] * a[indices[p]]
            Fb[j] += data[p] * b[indices[p]]
    Sg = np.empty(n)
    lower = np.empty(L)
    cand = np.empty(L, np.int64)
    coefs = np.empty((L, 5))
    left = T
    bounces = 0
    while True:
        # linear rows: outward crossing of h0 + u cos(t - phi) (:func:`_wall_hit`)
        t_hit, j_hit, is_quad = np.inf, -1, False
        for j in range(k):
            t = _wall_hit(h0[j], Fa[j], Fb[j], t_hit, left)
            if t < t_hit:
                t_hit, j_hit = t, j
                if t == 0.0:
                    break
        # quadratic blocks, examined in order of a lower bound on their hit time
        m = 0
        for l in range(L):
            aMa = bMb = aMb = mMa = mMb = 0.0
            for i in range(c):
                idx = qi[l, i]
                w = qw[i]
                aMa += w * a[idx] * a[idx]
                bMb += w * b[idx] * b[idx]
                aMb += w * a[idx] * b[idx]
                mMa += w * mu[idx] * a[idx]
                mMb += w * mu[idx] * b[idx]
            A0 = mMm[l] + 0.5 * (aMa + bMb)
            A1, B1, A2, B2 = 2.0 * mMa, 2.0 * mMb, 0.5 * (aMa - bMb), aMb
            r1, r2 = np.hypot(A1, B1), np.hypot(A2, B2)
            if A0 - r1 - r2 > 0.0:
                continue
            coefs[l, 0], coefs[l, 1], coefs[l, 2], coefs[l, 3], coefs[l, 4] = A0, A1, B1, A2, B2
            q0, dq0 = A0 + A1 + A2, B1 + 2.0 * B2
            lower[m] = _safe_step(q0, dq0, r1 + 4.0 * r2)
            cand[m] = l
            m += 1
        if m > 0:
            order = np.argsort(lower[:m])
            for o in range(m):
                if lower[order[o]] >= min(t_hit, left):
                    break
                l = cand[order[o]]
                t = _quad_first_root(coefs[l, 0], coefs[l, 1], coefs[l, 2], coefs[l, 3],
                                     coefs[l, 4], min(t_hit, left))
                if t < t_hit:
                    t_hit, j_hit, is_quad = t, l, True
        if t_hit > left:
            _rotate(a, b, left)
            return bounces, True
        _rotate(a, b, t_hit)
        _rotate(Fa, Fb, t_hit)
        # reflect b about the wall: b -= 2 (b.grad)/(grad^T Sigma grad) Sigma grad
        if is_quad:
            nz = c
        else:
            nz = indptr[j_hit + 1] - indptr[j_hit]
        idxs = np.empty(nz, np.int64)
        vals = np.empty(nz)
        for p in range(nz):
            if is_quad:
                idxs[p] = qi[j_hit, p]
                vals[p] = 2.0 * qw[p] * (mu[idxs[p]] + a[idxs[p]])
            else:
                idxs[p] = indices[indptr[j_hit] + p]
                vals[p] = data[indptr[j_hit] + p]
        Sg[:] = 0.0
        vg = 0.0
        for p in range(nz):
            Sg += vals[p] * Sigma[idxs[p]]
            vg += vals[p] * b[idxs[p]]
        den = 0.0
        for p in range(nz):
            den += vals[p] * Sg[idxs[p]]
        coef = 2.0 * vg / den
        for i in range(n):
            b[i] -= coef * Sg[i]
        for p in range(nz):
            Fb -= (coef * vals[p]) * G[idxs[p]]
        left -= t_hit
        bounces += 1
        if bounces >= max_bounces:
            return bounces, False


@njit(cache=True)
def _move_box(mu, a, b, T, lo, hi, Sigma, max_bounces):
    """:func:`_move` for a box lo <= x <= hi only (one wall pair per coordinate, either may
    be infinite): the walls' values are a and b themselves, so a bounce costs one scan of x
    and one rotation of (a, b) (no F a, F b to rotate, no F Sigma row to update: about half
    the work of the general kernel). The same hit rule, the wall rule included."""
    n = mu.shape[0]
    left = T
    bounces = 0
    while True:
        t_hit, j_hit = np.inf, -1
        for i in range(n):
            for side in range(2):
                if side == 0:  # x_i - lo_i = (mu_i - lo_i) + a_i cos t + b_i sin t >= 0
                    if lo[i] == -np.inf:
                        continue
                    t = _wall_hit(mu[i] - lo[i], a[i], b[i], t_hit, left)
                else:  # hi_i - x_i
                    if hi[i] == np.inf:
                        continue
                    t = _wall_hit(hi[i] - mu[i], -a[i], -b[i], t_hit, left)
                if t < t_hit:
                    t_hit, j_hit = t, i
                    if t == 0.0:
                        break
            if t_hit == 0.0:
                break
        if t_hit > left:
            _rotate(a, b, left)
            return bounces, True
        _rotate(a, b, t_hit)
        # reflect b about the wall (gradient s e_j): b -= 2 b_j / Sigma_jj Sigma[j]
        coef = 2.0 * b[j_hit] / Sigma[j_hit, j_hit]
        row = Sigma[j_hit]
        for i in range(n):
            b[i] -= coef * row[i]
        left -= t_hit
        bounces += 1
        if bounces >= max_bounces:
            return bounces, False


def box_bounds(F, g, n: int):
    """(lo, hi) (n,) when every row of F x + g >= 0 bounds one coordinate (the box of one
    unknown per pixel), else None: the general kernel is needed."""
    F = F.tocsr()
    if np.any(np.diff(F.indptr) != 1):
        return None
    lo, hi = np.full(n, -np.inf), np.full(n, np.inf)
    for i, v, c in zip(F.indices, F.data, np.asarray(g, float)):
        if v > 0:
            lo[i] = max(lo[i], -c / v)
        elif v < 0:
            hi[i] = min(hi[i], -c / v)
        else:
            return None
    return lo, hi


def sample_posterior(post: Posterior, n_samples: int, *, n_chains: int = 4, seed: int = 0,
                     warmup: int | None = None, trajectory: str = "random",
                     time_limit: float | None = None, progress: bool = False) -> ChainSet:
    """Exact HMC on ``post`` from dispersed feasible starts (one per chain)."""
    rng = np.random.default_rng([seed, 1])
    x0 = post.initial_points(rng, n_chains)
    return ExactHMC(post.target, trajectory=trajectory).sample(
        n_samples, n_chains=n_chains, warmup=warmup, seed=seed, x0=x0, time_limit=time_limit,
        progress=progress)


def diagnose(chains: ChainSet, truth: np.ndarray | None = None,
             bounds: tuple | None = None) -> Diagnostics:
    """Diagnostics of an exact-HMC run (acceptance is 1: nothing is ever rejected)."""
    reasons = []
    info = chains.info
    if info.get("escapes"):
        reasons.append(f"{info['escapes']} trajectories ended outside the set (rounding) and were "
                       f"replaced by the previous state")
    if info.get("stuck"):
        reasons.append(f"{info['stuck']} trajectories hit the bounce limit")
    notes = ["stopped at the time limit"] if info.get("time_limited") else []
    C, N, _ = chains.chains.shape
    tau = integrated_time(chains.chains) if N >= 8 else np.array([np.inf])
    return assess(NAME, chains.chains, chains.seconds, tau=tau, chain_length=N,
                  acceptance=1.0, truth=truth, reasons=reasons, notes=notes, info=dict(info),
                  bounds=bounds)
