"""Blocked Gibbs sampler for the polarised posterior: exact HMC on the s0 block, exact
per-pixel draws of the polarisation given s0.

Target: the truncated Gaussian of :mod:`.posterior`, N(mu, P^-1) on the per-pixel Stokes set
(exact: |s| <= rho s0, 0 <= s0 <= I_max; thesis: |s| <= s0, |s1| <= rho s0, 0 <= s0 <= I_max;
s = (s1, ..., s_{c-1})). Exact HMC on all of x (:mod:`.exact_hmc`) bounces thousands of
times per draw on the linear model: the Gaussian is far wider than the cone in the poorly
measured s1, s2 directions (marginal std about 10 I_max, the weak prior, against a disc of
radius rho s0 <= rho I_max), so every harmonic trajectory crosses many cone walls. Here the
cone is never crossed by a trajectory; each iteration is a composition of exact conditional
updates, each of which leaves the posterior invariant:

1. **scale step** (every pixel's s0 | the normalised polarisation t_l = s_l / s0_l): x is
   linear in the scales, x_l = s0_l (1, t_l), and the cone is invariant under scaling, so
   no cone wall is in the way. The change of variables s = s0 t has Jacobian prod s0_l^(c-1);
   a slice variable u_l ~ U(0, s0_l^(c-1)) turns it into the lower bound
   s0_l >= u_l^(1/(c-1)), so s0 | t, u is a Gaussian (precision B^T P B, B the per-pixel
   (1, t_l) columns) truncated to a box: exact HMC (the box kernel
   :func:`~.exact_hmc._move_box`, trajectory length uniform in ``TRAJECTORY``), ``scale_steps`` times
   per iteration with fresh slice values (``SCALE_STEPS``). It moves the strongly
   correlated s0 image (the LTM's blur) as a whole, together with the polarisation that
   rides on it. Images of more than ``BLOCK_PIXELS`` pixels are moved tile by tile (square
   tiles of at most that many pixels on a grid shifted at random each iteration, each
   tile's scales given the rest): a Cholesky and inverse of the whole L x L matrix per
   iteration measured 6.1 s per iteration on the thesis scene (L = 900), tiles of 100
   pixels about 0.4 s on the same loaded machine (results/uq/README.md). Holding s fixed instead
   (s0 | s, box [|s|/rho, I_max]) was measured first: the mass sits near the cone surface
   (mean |s| / (rho s0) 0.8-0.95 on the tiny scene), every pixel's s0 is pinned at its
   wall, 2300-4600 bounces per iteration and tau about 100.
2. ``sweeps`` times, pixel by pixel:
   a. s0_l | rest: a 1-D Gaussian truncated to [lb_l, I_max], drawn exactly;
   b. s_l | s0_l, rest: a (c-1)-D Gaussian N(m, Q^-1) (Q the pixel's block of P) truncated to
      the ball |s| <= R = rho s0_l (thesis: R = s0_l, and the slab |s1| <= rho s0_l). Drawn
      exactly by rejection, cycling three proposals in rounds: the Gaussian itself (good
      when it is narrow against the ball); uniform in the ball, accepted with probability
      exp(-((z - m)^T Q (z - m) - c_min) / 2) (good when it is wide), where c_min is a
      certified lower bound of the quadratic over the ball (the Lagrangian dual of the
      trust-region problem at a bisected multiplier; weak duality makes any multiplier
      valid); and, when m lies outside the ball, exp(-gamma . z) on the ball (the tangent
      plane of the convex quadratic at the dual's point z*, a lower bound everywhere),
      accepted with exp(-(f(z) - tangent(z)) / 2) (good when the mass is a thin cap at the
      ball's edge nearest m). Each accepted proposal is an exact draw, so the first is. After
      ``PROPOSAL_ROUNDS`` rounds without one it falls back to one coordinate-wise Gibbs scan
      (each coordinate a 1-D truncated Gaussian on its chord of the ball): the probability of
      the fallback depends on the conditional only, not on the current s_l, so the mixture of
      the two kernels is still invariant. ``info["fallback_fraction"]`` reports how often.

1-D truncated normals (:mod:`.truncated`): Robert (1995): normal rejection when the interval holds the mode and
is wide, uniform rejection when narrow, a shifted exponential proposal in a tail. Randomness
is numba's generator, reseeded per chunk of ``CHUNK`` iterations from (seed, chain, chunk):
a run is reproducible and independent of timing. The running gradient r = P (x - mu) is
updated per coordinate (O(n)) and recomputed per chunk, so an iteration costs
O(n^2 (sweeps + 1) + L b^2 + bounces), b <= ``BLOCK_PIXELS`` the tile size (P is dense: the
LTM couples every pixel, so a per-pixel conditional costs O(n), not O(neighbours)). For one component per pixel (known-angle,
intensity models) step 1 is exact HMC on all of x and step 2b is absent.
"""

from __future__ import annotations

import time

import numpy as np
from numba import njit

from .diagnostics import Diagnostics, assess, integrated_time
from .exact_hmc import ChainSet, _move_box
from .posterior import Posterior
from .progress import Progress
from .truncated import back_sub_t, ball_min_lower, forward_sub, tilted_ball, trunc_normal

NAME = "cone-gibbs"
#: largest pixel block of one scale step (larger images: shifted tiles of at most this many
#: pixels, each an L_b x L_b factorisation instead of one of the whole image)
BLOCK_PIXELS = 100
CHUNK = 25  #: iterations per kernel call (the unit of reseeding, progress and time checks)
PROPOSAL_ROUNDS = 16  #: rounds of (Gaussian, uniform, tilted) proposals before the fallback
#: scale-step trajectories that fail (the bounce limit; a state outside the box by more than
#: ``tol``, which the kernel's wall rule no longer lets rounding cause) are rejected moves
#: (state kept); more than this fraction of them is a convergence failure
REJECTED_FRACTION = 1e-3
#: scale steps per iteration, each with fresh slice floors and a fresh velocity, and the range
#: of their trajectory lengths (uniform): the scale step is what moves the slowest (s0, s1)
#: mode of the tiny scene, and its floors (slice values, E = 2/3 s0 for c = 3) limit how far
#: one trajectory moves a dim pixel down. Measured there (4 x 2000 draws, CPU time, worst
#: bulk/tail ESS per CPU second): one step on [pi/4, 3pi/4] 71-80, two 95-98, two on
#: [pi/8, 3pi/8] 120-122 (170 bounces per iteration, as one long one), three 128, two on
#: [pi/16, 3pi/16] 62; more per-pixel sweeps left it as it was (70, 61)
SCALE_STEPS = 2
TRAJECTORY = (np.pi / 8, 3 * np.pi / 8)


class ConeGibbs:
    """The blocked sampler on a :class:`~.posterior.Posterior` (see the module docstring)."""

    def __init__(self, post: Posterior, *, sweeps: int = 1, block_pixels: int = BLOCK_PIXELS,
                 max_bounces: int = 100_000, tol: float = 1e-8,
                 scale_steps: int = SCALE_STEPS):
        if sweeps < 1:
            raise ValueError(f"sweeps: must be >= 1, got {sweeps}")
        if scale_steps < 1:
            raise ValueError(f"scale_steps: must be >= 1, got {scale_steps}")
        self.scale_steps = int(scale_steps)
        if block_pixels < 1:
            raise ValueError(f"block_pixels: must be >= 1, got {block_pixels}")
        self.block_pixels = int(block_pixels)
        t0 = time.perf_counter()
        problem, target = post.problem, post.target
        self.post, self.target = post, target
        self.c = c = int(problem.n_components)
        self.L = L = problem.n // c
        self.thesis = problem.constraints == "thesis" and c > 1
        self.rho = float(problem.rho_max)
        self.I_max = float(problem.I_max)
        self.sweeps, self.max_bounces, self.tol = int(sweeps), int(max_bounces), float(tol)
        self.P = np.ascontiguousarray(target.precision, float)
        self.mu = np.ascontiguousarray(target.mean, float)
        i0 = np.arange(L) * c
        self.i0 = i0
        shape = tuple(int(v) for v in (problem.image_shape or ()))
        self.ny, self.nx = shape if len(shape) == 2 and shape[0] * shape[1] == L else (1, L)
        k = max(c - 1, 1)
        self.Qinv = np.zeros((L, k, k))
        self.Lq = np.zeros((L, k, k))
        self.qe = np.ones((L, k))
        self.Ue = np.tile(np.eye(k), (L, 1, 1))
        if c > 1:
            for l in range(L):
                idx = i0[l] + 1 + np.arange(c - 1)
                Q = self.P[np.ix_(idx, idx)]
                Qi = np.linalg.inv(Q)
                self.Qinv[l] = 0.5 * (Qi + Qi.T)
                self.Lq[l] = np.linalg.cholesky(self.Qinv[l])
                self.qe[l], self.Ue[l] = np.linalg.eigh(Q)
        # compile (or load) the kernel on a throw-away copy of the interior point
        x = np.array(target.interior if target.interior is not None else self.mu, float)
        self._run_chunk(x, 1, 0)
        self.setup_seconds = time.perf_counter() - t0

    def _run_chunk(self, x: np.ndarray, n_iter: int, seed: int):
        """Advance ``x`` (n,) in place by ``n_iter`` iterations; returns (draws (n_iter, n),
        counters (6,): bounces, stuck, escapes, fallbacks, proposals, scale blocks)."""
        r = self.P @ (x - self.mu)
        return _chunk(x, r, self.P, self.mu, self.i0, self.c, self.rho, self.I_max,
                      self.thesis, n_iter, self.sweeps, seed, self.ny, self.nx,
                      self.block_pixels, self.Qinv, self.Lq, self.qe, self.Ue, self.max_bounces,
                      self.tol, PROPOSAL_ROUNDS, self.scale_steps)

    def sample(self, n_samples: int, *, n_chains: int = 4, warmup: int | None = None,
               seed: int = 0, x0: np.ndarray | None = None, time_limit: float | None = None,
               progress: bool = False) -> ChainSet:
        """``n_chains`` chains of ``n_samples`` kept draws after ``warmup`` iterations.

        The chains advance in turn, ``CHUNK`` iterations at a time, so a ``time_limit`` (s,
        all chains together) cuts them to a common length. x0 (n_chains, n) feasible starts.
        """
        if n_samples < 1 or n_chains < 1:
            raise ValueError("n_samples and n_chains must be >= 1")
        warmup = max(20, n_samples // 10) if warmup is None else int(warmup)
        n = self.mu.shape[0]
        x0 = self.target.starts(x0, n_chains)
        total = warmup + n_samples
        out = np.empty((n_chains, n_samples, n))
        counts = np.zeros(6, np.int64)
        seeds = np.random.SeedSequence([seed, 3])
        chunk_seeds = seeds.generate_state(n_chains * (total // CHUNK + 1) + 1, np.uint32)
        bar = Progress(n_chains * total, NAME, enabled=progress)
        t0 = time.perf_counter()
        done, chunk_no, time_limited = 0, 0, False
        while done < total:
            step = min(CHUNK, total - done)
            for ch in range(n_chains):
                draws, cnt = self._run_chunk(x0[ch], step,
                                             int(chunk_seeds[chunk_no * n_chains + ch]))
                counts += cnt
                keep_from = max(warmup - done, 0)
                if keep_from < step:
                    lo = done + keep_from - warmup
                    out[ch, lo:lo + step - keep_from] = draws[keep_from:]
            done += step
            chunk_no += 1
            iters = max(done * n_chains, 1)
            bar.update(step * n_chains, f"{counts[0] / iters:.1f} bounces/it")
            if time_limit is not None and time.perf_counter() - t0 > time_limit and done < total:
                time_limited = True
                break
        seconds = time.perf_counter() - t0
        kept = max(done - warmup, 0)
        bar.close(f"the {time_limit:g} s budget ended after {kept} of {n_samples} draws per "
                  f"chain, before the run was complete" if time_limited else None)
        out = out[:, :kept]
        iters = max(done * n_chains, 1)
        pix_updates = max(iters * self.sweeps * self.L, 1) if self.c > 1 else 1
        return ChainSet(chains=out, seconds=seconds, sampler=NAME, setup_seconds=self.setup_seconds,
                        acceptance=1.0,
                        info={"warmup": warmup, "sweeps": self.sweeps,
                              "scale_steps": self.scale_steps,
                              "block_pixels": self.block_pixels,
                              "scale_blocks_per_iteration": float(counts[5] / iters),
                              "bounces_per_iteration": float(counts[0] / iters),
                              "stuck": int(counts[1]), "escapes": int(counts[2]),
                              "fallback_fraction": float(counts[3] / pix_updates),
                              "proposals_per_pixel_update": float(counts[4] / pix_updates),
                              "time_limited": time_limited, "iterations_per_chain": done})


def sample_posterior(post: Posterior, n_samples: int, *, n_chains: int = 4, seed: int = 0,
                     warmup: int | None = None, sweeps: int = 1,
                     block_pixels: int = BLOCK_PIXELS, time_limit: float | None = None,
                     progress: bool = False) -> ChainSet:
    """The blocked sampler on ``post`` from dispersed feasible starts (one per chain)."""
    rng = np.random.default_rng([seed, 1])
    x0 = post.initial_points(rng, n_chains)
    return ConeGibbs(post, sweeps=sweeps, block_pixels=block_pixels).sample(n_samples, n_chains=n_chains, warmup=warmup,
                                                 seed=seed, x0=x0, time_limit=time_limit,
                                                 progress=progress)


def diagnose(chains: ChainSet, truth: np.ndarray | None = None) -> Diagnostics:
    """Diagnostics of a run (acceptance 1: every update is an exact conditional draw)."""
    info = chains.info
    reasons = []
    iters = max(info.get("iterations_per_chain", 0) * chains.chains.shape[0], 1)
    iters = max(int(round(iters * info.get("scale_blocks_per_iteration", 1.0))), 1)
    failed = info.get("escapes", 0) + info.get("stuck", 0)
    if failed > REJECTED_FRACTION * iters:
        reasons.append(f"{failed} of {iters} scale-step trajectories failed (escaped the set "
                       f"through rounding or hit the bounce limit) and were rejected")
    notes = ["stopped at the time limit"] if info.get("time_limited") else []
    C, N, _ = chains.chains.shape
    tau = integrated_time(chains.chains) if N >= 8 else np.array([np.inf])
    return assess(NAME, chains.chains, chains.seconds, tau=tau, chain_length=N,
                  acceptance=1.0, truth=truth, reasons=reasons, notes=notes, info=dict(info))


# --- kernels ---------------------------------------------------------------------------------

@njit(cache=True)
def _s0_lower(x, base, c, rho, thesis):
    """Smallest s0 the pixel's polarisation allows."""
    ss = 0.0
    for j in range(1, c):
        ss += x[base + j] * x[base + j]
    if thesis:
        return max(np.sqrt(ss), abs(x[base + 1]) / rho)
    return np.sqrt(ss) / rho


@njit(cache=True)
def _add_column(r, P, i, delta):
    """r += P[:, i] delta (P symmetric: row i)."""
    if delta != 0.0:
        row = P[i]
        for j in range(r.shape[0]):
            r[j] += row[j] * delta


@njit(cache=True)
def _quad(P, base, k, d):
    """d^T Q d with Q the pixel's polarisation block of P."""
    acc = 0.0
    for i in range(k):
        for j in range(k):
            acc += d[i] * P[base + 1 + i, base + 1 + j] * d[j]
    return acc


@njit(cache=True)
def _pixel_polarisation(x, r, P, base, k, R, W, thesis, Qinv, Lq, qe, Ue, rounds):
    """Exact draw of the pixel's s = x[base+1 : base+1+k] given the rest (module docstring).
    Returns (fallback used, proposals made)."""
    s = x[base + 1:base + 1 + k].copy()
    if R <= 0.0:
        for j in range(k):
            _add_column(r, P, base + 1 + j, -s[j])
            x[base + 1 + j] = 0.0
        return 0, 0
    m = s - Qinv @ r[base + 1:base + 1 + k]
    c_min, z_star = ball_min_lower(qe, Ue, m, R)
    outside = np.sum(m * m) > R * R
    gamma = np.zeros(k)
    f_star = 0.0
    if outside:  # tangent plane of the convex quadratic at z_star: f >= f* + 2 gamma.(z - z*)
        d = z_star - m
        f_star = _quad(P, base, k, d)
        for i in range(k):
            for j in range(k):
                gamma[i] += P[base + 1 + i, base + 1 + j] * d[j]
    z = np.empty(k)
    proposals = 0
    for _ in range(rounds):
        for kind in range(3):
            if kind == 2 and not outside:
                continue
            proposals += 1
            if kind == 0:  # the conditional Gaussian itself
                e = np.empty(k)
                for j in range(k):
                    e[j] = np.random.standard_normal()
                z[:] = m + Lq @ e
            elif kind == 1:  # uniform in the ball
                nrm = 0.0
                for j in range(k):
                    z[j] = np.random.standard_normal()
                    nrm += z[j] * z[j]
                z *= R * np.random.random() ** (1.0 / k) / np.sqrt(nrm)
            elif not tilted_ball(gamma, R, z):  # exp(-gamma.z) on the ball
                continue
            if np.sum(z * z) > R * R or (thesis and abs(z[0]) > W):
                continue
            if kind == 1:
                if np.random.random() > np.exp(-0.5 * (_quad(P, base, k, z - m) - c_min)):
                    continue
            elif kind == 2:
                gap = _quad(P, base, k, z - m) - f_star - 2.0 * np.sum(gamma * (z - z_star))
                if np.random.random() > np.exp(-0.5 * gap):
                    continue
            for j in range(k):
                _add_column(r, P, base + 1 + j, z[j] - s[j])
                x[base + 1 + j] = z[j]
            return 0, proposals
    # fallback: one coordinate-wise scan, each coordinate on its chord of the ball (and slab)
    for j in range(k):
        i = base + 1 + j
        rest = 0.0
        for jj in range(k):
            if jj != j:
                rest += x[base + 1 + jj] * x[base + 1 + jj]
        hw = np.sqrt(max(R * R - rest, 0.0))
        lo, hi = -hw, hw
        if thesis and j == 0:
            lo, hi = max(lo, -W), min(hi, W)
        p = P[i, i]
        new = trunc_normal(x[i] - r[i] / p, 1.0 / np.sqrt(p), lo, hi)
        _add_column(r, P, i, new - x[i])
        x[i] = new
    return 1, proposals


@njit(cache=True)
def _scale_blocks(L, ny, nx, block_pixels):
    """Pixel blocks of this iteration's scale step: all pixels when L <= block_pixels, else
    tiles of the (ny, nx) image of at most block_pixels pixels on a grid shifted by a random
    offset (drawn here: the partition never depends on the state, so each block's update
    and their composition leave the posterior invariant). Returns (order (L,), starts)."""
    if L <= block_pixels:
        starts = np.zeros(2, np.int64)
        starts[1] = L
        return np.arange(L), starts
    th = max(int(np.sqrt(block_pixels)), 1)
    tw = max(block_pixels // th, 1)
    oy, ox = np.random.randint(0, th), np.random.randint(0, tw)
    ntx = (nx + ox) // tw + 1
    label = np.empty(L, np.int64)
    for l in range(L):
        row, col = l // nx, l % nx
        label[l] = ((row + oy) // th) * ntx + (col + ox) // tw
    order = np.argsort(label, kind="mergesort")
    starts = [0]
    for q in range(1, L):
        if label[order[q]] != label[order[q - 1]]:
            starts.append(q)
    starts.append(L)
    return order, np.array(starts, np.int64)


@njit(cache=True)
def _scale_step(x, r, P, i0, c, I_max, pix, max_bounces, tol):
    """Step 1 on the pixels ``pix`` (nb,) given the rest: s0_b | t, with x_l = s0_l (1, t_l)
    and the slice variable u_l ~ U(0, s0_l^(c-1)) (the Jacobian of s = s0 t), is a Gaussian
    (precision B^T P B over the block, mean s0_b - (B^T P B)^-1 B^T r with r = P (x - mu))
    truncated to the box [s0_l U_l^(1/(c-1)), I_max], sampled by exact HMC; x and r are
    updated (O(n c nb)). Returns (bounces, outcome): 0 moved, 1 stuck at the bounce limit,
    2 escaped (rounding; state kept)."""
    nb = pix.shape[0]
    k = c - 1
    B = np.zeros((nb, c))
    s0 = np.empty(nb)
    for q in range(nb):
        base = i0[pix[q]]
        s0[q] = x[base]
        B[q, 0] = 1.0
        if s0[q] > 0.0:
            for j in range(1, c):
                B[q, j] = x[base + j] / s0[q]
    Pt = np.empty((nb, nb))
    for q in range(nb):
        bq = i0[pix[q]]
        for w in range(q, nb):
            bw = i0[pix[w]]
            acc = 0.0
            for a in range(c):
                row = P[bq + a]
                for b in range(c):
                    acc += B[q, a] * row[bw + b] * B[w, b]
            Pt[q, w] = acc
            Pt[w, q] = acc
    grad = np.zeros(nb)
    for q in range(nb):
        for a in range(c):
            grad[q] += B[q, a] * r[i0[pix[q]] + a]
    Lc = np.linalg.cholesky(Pt)
    step = back_sub_t(Lc, forward_sub(Lc, grad))
    mt = s0 - step
    St = np.linalg.inv(Pt)
    St = 0.5 * (St + St.T)
    lb = np.zeros(nb)
    if k > 0:
        for q in range(nb):
            lb[q] = s0[q] * np.random.random() ** (1.0 / k)
    z = np.empty(nb)
    for q in range(nb):
        z[q] = np.random.standard_normal()
    a = step.copy()
    b = back_sub_t(Lc, z)
    T = TRAJECTORY[0] + (TRAJECTORY[1] - TRAJECTORY[0]) * np.random.random()
    nbounce, finished = _move_box(mt, a, b, T, lb, np.full(nb, I_max), St, max_bounces)
    if not finished:
        return nbounce, 1
    worst = 0.0
    for q in range(nb):
        v = mt[q] + a[q]
        worst = max(worst, lb[q] - v, v - I_max)
    if worst > tol * I_max:
        return nbounce, 2
    for q in range(nb):
        v = min(max(mt[q] + a[q], lb[q]), I_max)
        base = i0[pix[q]]
        for j in range(c):
            new = v * B[q, j]
            _add_column(r, P, base + j, new - x[base + j])
            x[base + j] = new
    return nbounce, 0


@njit(cache=True)
def _chunk(x, r, P, mu, i0, c, rho, I_max, thesis, n_iter, sweeps, seed, ny, nx,
           block_pixels, Qinv, Lq, qe, Ue, max_bounces, tol, rounds, scale_steps):
    """``n_iter`` iterations from x (updated in place, r = P (x - mu) kept in step)."""
    np.random.seed(seed)
    n, L = x.shape[0], i0.shape[0]
    k = c - 1
    draws = np.empty((n_iter, n))
    counts = np.zeros(6, np.int64)
    for it in range(n_iter):
        # 1. the s0 scales at fixed normalised polarisation t = s / s0, block by block
        for _rep in range(scale_steps):
            order, starts = _scale_blocks(L, ny, nx, block_pixels)
            for blk in range(starts.shape[0] - 1):
                nb, outcome = _scale_step(x, r, P, i0, c, I_max,
                                          order[starts[blk]:starts[blk + 1]], max_bounces, tol)
                counts[0] += nb
                counts[5] += 1
                if outcome > 0:
                    counts[outcome] += 1
        # 2. per-pixel sweeps: s0_l | rest, then s_l | s0_l, rest
        for _ in range(sweeps):
            for l in range(L):
                i = i0[l]
                lo = _s0_lower(x, i, c, rho, thesis) if c > 1 else 0.0
                p = P[i, i]
                new = trunc_normal(x[i] - r[i] / p, 1.0 / np.sqrt(p), lo, I_max)
                _add_column(r, P, i, new - x[i])
                x[i] = new
                if c > 1:
                    R = (1.0 if thesis else rho) * x[i]
                    fb, props = _pixel_polarisation(x, r, P, i, k, R, rho * x[i], thesis,
                                                    Qinv[l], Lq[l], qe[l], Ue[l], rounds)
                    counts[3] += fb
                    counts[4] += props
        draws[it] = x
    return draws, counts
