"""Proximal Langevin samplers for posteriors of 10^3 to 10^4 unknowns: MYULA, SK-ROCK, MALA.

All three move the chains of :class:`~.langevin_target.LangevinTarget` (pi_lam: the posterior
with the Stokes set and a TV prior through Moreau-Yosida envelopes of their proximal maps, the
exact cone projection and the TV prox), preconditioned by M = (A^T A / sigma^2 + delta I)^-1
from the Gram's eigendecomposition. Step sizes are in M-metric units, where the Gaussian
part's curvature is about 1 and the MY terms' is 1 / (delta lam) (``target.lipschitz``, L):

* ``myula`` (Durmus, Moulines & Pereyra 2018): x' = x + h M grad log pi_lam(x)
  + sqrt(2 h) M^(1/2) xi with h = ``MYULA_STEP`` / L. Unadjusted: its draws carry a step bias
  besides the MY bias, both measured (results/uq/samplers.md).
* ``skrock`` (Pereyra, Vargas & Zygalakis 2020): the stabilised s-stage Runge-Kutta-Chebyshev
  step (damping eta = 0.05) with s gradients per step and a stable step up to
  l_s / L, l_s = (s - 1/2)^2 (2 - 4 eta / 3) - 3/2, so the step is set by the accuracy wanted
  in the Gaussian directions (``SKROCK_STEP``) and the stiff MY term only sets s. Unadjusted.
* ``mala``: the same preconditioned drift as MYULA as a proposal, accepted or rejected by
  Metropolis-Hastings on pi_lam: asymptotically exact for pi_lam (its distance to the
  posterior pi is the MY bias, measured against the exact cone-gibbs). The step adapts during
  warm-up towards acceptance ``MALA_ACCEPT`` (Robbins-Monro on log h), then stays fixed.

A run (:func:`sample`): ``n_chains`` chains from dispersed feasible starts, batched (one matrix
product serves every chain), warm-up, then a **pilot** that measures the sampler's own cost
per step and its integrated autocorrelation time tau (worst unknown). From these the run
projects the steps the checks need (chain length > 50 tau and bulk ESS >= 400 over the chains)
and, when that does not fit the time budget, stops there and says so (``info["refused"]``,
with the projection) instead of printing intervals from a run that cannot converge. Otherwise
it runs that long (kept draws thinned to about tau / 4 per row) and is diagnosed by the same
checks as every sampler (:func:`~.diagnostics.assess`).

Draws: the chain's states projected onto the Stokes set (a chain of pi_lam wanders up to
about sqrt(lam) outside it). Measured on the tiny scene against cone-gibbs (MY width 0.03):
projecting cuts the bias of the 90% interval widths from 36% to 20% and of the means from
4.3% to 2.9% of the exact interval width (results/uq/samplers.md); every draw is feasible.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..solvers.base import Result, SolverOptions, trace_point
from .diagnostics import (MIN_ESS, RHAT_MAX, TAU_RULE, Diagnostics, assess, ess,
                          integrated_time, rhat)
from .exact_hmc import ChainSet
from .langevin_target import LangevinTarget
from .progress import Progress

SAMPLERS = ("myula", "skrock", "mala")
MYULA_STEP = 1.0  #: h = MYULA_STEP / L (Durmus et al.'s gamma <= 1 / L)
SKROCK_STEP = 0.5  #: SK-ROCK step in M-metric units (the Gaussian directions' curvature ~1)
SKROCK_ETA = 0.05
#: stages are chosen so that l_s >= SKROCK_MARGIN h L: at the edge of the stability interval
#: (the smallest s with l_s >= h L) the chains diverged on the tiny scene (16 and 24 stages),
#: with 13-19% to spare they did not
SKROCK_MARGIN = 1.5
MALA_ACCEPT = 0.574  #: target acceptance of MALA's step adaptation
WARMUP_STEPS = {"myula": 2000, "skrock": 100, "mala": 2000}
PILOT_STEPS = {"myula": 3000, "skrock": 150, "mala": 3000}
WARMUP_CONTRACTION = 15.0  #: warm-up >= this / h steps: a start's offset shrinks by e^-15
#: fractions of the time budget warm-up and pilot may take at most (the pilot's projection
#: must come early enough to refuse a run before most of the budget is spent)
WARMUP_SHARE, PILOT_SHARE = 0.2, 0.15
#: BLAS threads while sampling: the products are skinny (a few dozen rows against V), and two
#: threads on a loaded 2-core machine measured 283 ms per drift against 20 ms for one
BLAS_THREADS = 1
DEFAULT_CHAINS = 16  #: chains share every pass over V (memory-bound), so 16 cost about 2 x 4
#: standard deviations of F the worst unknown's R-hat sits up: 4 for the worst of 10^3
#: Gaussian statistics, doubled because arviz's rank R-hat is the larger of the bulk and the
#: folded (tail) one, whose draws mix more slowly (measured on the tiny scene: skrock at 364
#: steps per chain gave R-hat 1.018 where 4 predicted 1.008)
RHAT_SIGMAS = 8.0
#: kept rows per chain at most (thinning beyond tau / 4 when longer): the diagnostics' cost
#: and memory grow with the rows (arviz's per-unknown loop took 55 s on 16 x 1000 x 900
#: draws; the vectorised ones, :mod:`.rank_diagnostics`, about 5 x less)
MAX_ROWS = 400
SAFETY = 1.2  #: projected steps are SAFETY x what the measured tau says
#: after the projected steps the convergence checks run on the chains, and chains that fail
#: them are continued (at most this many times) by what their own tau asks: a short pilot
#: underestimates it (measured on the benchmark's glossy-close intensity problem: pilot tau
#: 2.9 steps, the chains' C N / bulk ESS 50 steps, R-hat 1.04 after the projected run)
MAX_EXTENSIONS = 2


def steps_needed(tau: float, n_chains: int) -> float:
    """Steps per chain the convergence checks need at integrated autocorrelation time tau:
    the larger of TAU_RULE tau, bulk ESS >= MIN_ESS over the chains (ESS = N C / tau), and
    R-hat <= RHAT_MAX for the worst of thousands of unknowns: with M = 2 C split chains of
    effective size n each, R-hat - 1 is about (F - 1) / (2 n), F ~ chi2_(M-1) / (M-1), and
    the worst of ~10^3 unknowns sits ``RHAT_SIGMAS`` standard deviations up (F - 1 =
    RHAT_SIGMAS sqrt(2 / (M-1))); kept at 80% of the allowance."""
    M = 2 * n_chains
    n_split = RHAT_SIGMAS * math.sqrt(2 / (M - 1)) / (2 * 0.8 * (RHAT_MAX - 1))
    return max(TAU_RULE * tau, tau * MIN_ESS / n_chains, 2 * tau * n_split)


def skrock_stages(h: float, L: float, eta: float = SKROCK_ETA) -> int:
    """Smallest s with stable step l_s / L >= ``SKROCK_MARGIN`` h."""
    need = SKROCK_MARGIN * h * L
    s = 0.5 + math.sqrt((need + 1.5) / (2 - 4 * eta / 3))
    return max(2, int(math.ceil(s)))


def _chebyshev(s: int, w0: float):
    """T_0..T_s(w0) and T_s'(w0)."""
    T = [1.0, w0]
    U = [1.0, 2 * w0]
    for _ in range(2, s + 1):
        T.append(2 * w0 * T[-1] - T[-2])
        U.append(2 * w0 * U[-1] - U[-2])
    return T, s * U[s - 1]


class Kernel:
    """One sampler's step on a :class:`LangevinTarget` (batched over chain rows)."""

    def __init__(self, target: LangevinTarget, name: str, step: float | None = None,
                 stages: int | None = None):
        if name not in SAMPLERS:
            raise ValueError(f"sampler: must be one of {SAMPLERS}, got {name!r}")
        self.t, self.name = target, name
        L = target.lipschitz
        if name == "myula":
            self.h = MYULA_STEP / L if step is None else float(step)
            self.grads_per_step = 1
        elif name == "skrock":
            self.h = SKROCK_STEP if step is None else float(step)
            self.s = stages or skrock_stages(self.h, L)
            self.grads_per_step = self.s
            w0 = 1 + SKROCK_ETA / self.s ** 2
            T, dT = _chebyshev(self.s, w0)
            self.w0, self.w1, self.T = w0, T[self.s] / dT, T
        else:
            self.h = 1.0 / L if step is None else float(step)
            self.grads_per_step = 1
        if not self.h > 0:
            raise ValueError(f"step: must be > 0, got {self.h}")
        target.fast = name != "mala"  # MALA's energies need float64 products
        self.accepted = 0
        self.proposed = 0
        self._cache = None

    def step(self, X: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        t, h = self.t, self.h
        Z = t.sqrt_precondition(rng.standard_normal(X.shape))
        if self.name == "myula":
            return X + h * t.drift(X)[0] + math.sqrt(2 * h) * Z
        if self.name == "skrock":
            s, w0, w1, T = self.s, self.w0, self.w1, self.T
            mu1, nu1, k1 = w1 / w0, s * w1 / 2, s * w1 / w0
            noise = math.sqrt(2 * h) * Z
            X_prev, X_cur = X, X + mu1 * h * t.drift(X + nu1 * noise)[0] + k1 * noise
            for j in range(2, s + 1):
                mu = 2 * w1 * T[j - 1] / T[j]
                nu = 2 * w0 * T[j - 1] / T[j]
                X_prev, X_cur = X_cur, mu * h * t.drift(X_cur)[0] + nu * X_cur + (1 - nu) * X_prev
            return X_cur
        # MALA on pi_lam
        if self._cache is None or self._cache[0] is not X:
            self._cache = (X, *t.drift(X, with_energy=True))
        _, MG, E = self._cache
        Y = X + h * MG + math.sqrt(2 * h) * Z
        MGy, Ey = t.drift(Y, with_energy=True)
        fwd = t.metric_norm2(Y - X - h * MG)
        bwd = t.metric_norm2(X - Y - h * MGy)
        log_a = -(Ey - E) - (bwd - fwd) / (4 * h)
        acc = np.log(rng.uniform(size=X.shape[0])) < log_a
        self.accepted += int(acc.sum())
        self.proposed += X.shape[0]
        self.last_accept = np.exp(np.minimum(log_a, 0.0))
        Xn = np.where(acc[:, None], Y, X)
        self._cache = (Xn, np.where(acc[:, None], MGy, MG), np.where(acc, Ey, E))
        return Xn

    @property
    def acceptance(self) -> float:
        return self.accepted / self.proposed if self.proposed else 1.0


def _run(kernel, X, n_steps, rng, thin, deadline, bar=None, adapt=False):
    """Advance X by up to n_steps, stopping at ``deadline`` (checked every step); keeps every
    ``thin``-th state (0: none). ``adapt``: Robbins-Monro on MALA's log step towards
    ``MALA_ACCEPT``. Returns (X, kept rows, steps done)."""
    rows, done = [], 0
    log_h = math.log(kernel.h)
    while done < n_steps:
        X = kernel.step(X, rng)
        done += 1
        if adapt:
            log_h += (float(np.mean(kernel.last_accept)) - MALA_ACCEPT) / math.sqrt(done + 10)
            kernel.h = math.exp(log_h)
            kernel._cache = None
        if thin and done % thin == 0:
            rows.append(X.copy())
        if bar is not None and done % 10 == 0:
            bar.update(10 * X.shape[0])
        if deadline is not None and time.perf_counter() > deadline:
            break
    return X, rows, done


def sample(target: LangevinTarget, sampler: str, *, n_chains: int = DEFAULT_CHAINS, seed: int = 0,
           time_limit: float = 300.0, n_steps: int | None = None, step: float | None = None,
           stages: int | None = None, warmup: int | None = None, pilot: int | None = None,
           progress: bool = False, x0: np.ndarray | None = None,
           thin: int | None = None) -> ChainSet:
    """Chains of ``sampler`` on ``target`` (module docstring). ``n_steps`` per chain after
    warm-up (None: the pilot's projection); ``time_limit`` (s) covers warm-up, pilot and run;
    ``thin`` keeps every thin-th state (None: from the pilot's tau; a coupled second run
    passes the first's, :mod:`.extrapolate`).
    The unprojected chain states come back too (``info["raw_chains"]``): convergence is
    judged on them (a projected draw of a pixel pinned at a bound never moves)."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=BLAS_THREADS, user_api="blas"):
        return _sample(target, sampler, n_chains=n_chains, seed=seed, time_limit=time_limit,
                       n_steps=n_steps, step=step, stages=stages, warmup=warmup, pilot=pilot,
                       progress=progress, x0=x0, thin=thin)


def _sample(target, sampler, *, n_chains, seed, time_limit, n_steps, step, stages, warmup,
            pilot, progress, x0, thin=None) -> ChainSet:
    if n_chains < 2:
        raise ValueError(f"n_chains: must be >= 2 (4 for a trusted R-hat), got {n_chains}")
    if not time_limit > 0:
        raise ValueError(f"time_limit: must be > 0, got {time_limit}")
    if thin is not None and int(thin) < 1:
        raise ValueError(f"thin: must be >= 1, got {thin}")
    rng = np.random.default_rng([seed, 23])
    kernel = Kernel(target, sampler, step, stages)
    X = target.dispersed_starts(rng, n_chains) if x0 is None else np.array(x0, float)
    if warmup is None:  # the Gaussian directions contract like (1 - h)^steps in the M-metric
        warmup = max(WARMUP_STEPS[sampler], int(math.ceil(WARMUP_CONTRACTION / kernel.h)))
    pilot = PILOT_STEPS[sampler] if pilot is None else int(pilot)
    t0 = time.perf_counter()
    deadline = t0 + time_limit
    bar = Progress(n_chains * (warmup + pilot), sampler, unit="step", enabled=progress)
    X, _, w_done = _run(kernel, X, warmup, rng, 0, t0 + WARMUP_SHARE * time_limit, bar,
                        adapt=sampler == "mala")
    kernel.accepted = kernel.proposed = 0
    t_pilot = time.perf_counter()
    X, rows, p_done = _run(kernel, X, pilot, rng, 1, t_pilot + PILOT_SHARE * time_limit, bar)
    sec_per_step = (time.perf_counter() - t_pilot) / max(p_done, 1)
    info = {"step": kernel.h, "grads_per_step": kernel.grads_per_step, "warmup": w_done,
            "pilot": p_done, "seconds_per_step": sec_per_step, "lam": target.lam,
            "delta": target.delta, "rank": target.k, "lipschitz": target.lipschitz}
    if sampler == "skrock":
        info["stages"] = kernel.s
    pilot_chains = np.stack(rows, axis=1) if rows else np.empty((n_chains, 0, target.n))
    tau = (float(np.nanmax(integrated_time(pilot_chains))) if p_done >= 32
           else float("inf"))
    info["pilot_tau"] = tau
    if not np.isfinite(tau):
        tau = float(p_done)  # the pilot could not even measure tau: treat it as the pilot
    need = int(math.ceil(SAFETY * steps_needed(tau, n_chains)))
    elapsed = time.perf_counter() - t0
    projected = elapsed + max(need - p_done, 0) * sec_per_step
    info["projected_steps"], info["projected_seconds"] = need, projected
    total = need if n_steps is None else int(n_steps)
    thin = max(1, int(tau // 4), int(math.ceil(total / MAX_ROWS))) if thin is None else int(thin)
    if n_steps is None and projected > time_limit:
        bar.close(f"refused after its pilot: converging needs about {need} steps "
                  f"per chain (tau {tau:.0f} measured over {p_done} pilot steps), projected "
                  f"{projected:.0f} s > the {time_limit:g} s budget")
        info.update(refused=True, time_limited=False, iterations_per_chain=w_done + p_done)
        return ChainSet(chains=np.empty((n_chains, 0, target.n)),
                        seconds=time.perf_counter() - t0, sampler=sampler,
                        acceptance=kernel.acceptance, info=info)
    bar.total = n_chains * (w_done + max(total, p_done))
    t_run = time.perf_counter()
    X, more, m_done = _run(kernel, X, max(total - p_done, 0), rng, thin, deadline, bar)
    if m_done:
        sec_per_step = (time.perf_counter() - t_run) / m_done
    extensions, checked, stacked = [], None, None
    while n_steps is None and p_done + m_done >= total and len(extensions) < MAX_EXTENSIONS:
        # extend-and-recheck: R-hat and bulk ESS on the chains so far; when they fail, the
        # chains' own tau (C N / bulk ESS: it counts the chains' disagreement, which the
        # pilot's within-chain estimate misses) says how much longer they must run
        kept_rows = rows[thin - 1::thin] + more
        if len(kept_rows) < 32:
            break
        stacked = np.stack(kept_rows, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            r_max = float(np.nanmax(rhat(stacked)))
            bulk = float(np.nanmin(ess(stacked, "bulk")))
        if r_max < RHAT_MAX and bulk >= MIN_ESS:
            checked = {"rhat_max": r_max, "ess_bulk_min": bulk, "rows": len(kept_rows)}
            break
        done = p_done + m_done
        tau_run = thin * n_chains * len(kept_rows) / bulk if bulk > 0 else float("inf")
        if not np.isfinite(tau_run):
            break
        extra = max(int(math.ceil(SAFETY * steps_needed(tau_run, n_chains))) - done, done // 2)
        if time.perf_counter() + extra * sec_per_step > deadline:
            extensions.append({"tau": tau_run, "rhat": r_max, "ess_bulk": bulk, "steps": 0,
                               "needs": done + extra, "reason": "no budget left"})
            break
        bar.total += n_chains * extra
        X, again, e_done = _run(kernel, X, extra, rng, thin, deadline, bar)
        more += again
        m_done += e_done
        total = done + extra
        extensions.append({"tau": tau_run, "rhat": r_max, "ess_bulk": bulk, "steps": e_done})
    seconds = time.perf_counter() - t0
    raw = rows[thin - 1::thin] + more
    kept = [target.project(r) for r in raw]
    time_limited = p_done + m_done < total
    bar.close(f"the {time_limit:g} s budget ended after {p_done + m_done} of {total} steps "
              f"per chain" if time_limited else None)
    chains = np.stack(kept, axis=1) if kept else np.empty((n_chains, 0, target.n))
    info.update(refused=False, time_limited=time_limited, thin=thin, extensions=extensions,
                checked=checked,
                iterations_per_chain=w_done + p_done + m_done, steps_kept=p_done + m_done)
    if stacked is None or stacked.shape[1] != len(raw):  # the recheck's stack, when current
        stacked = np.stack(raw, axis=1) if raw else chains
    info["raw_chains"] = stacked
    return ChainSet(chains=chains, seconds=seconds, sampler=sampler, acceptance=kernel.acceptance,
                    info=info)


def refusal_reason(info: dict, time_limit: float | None = None) -> str:
    budget = f" > the {time_limit:g} s budget" if time_limit else ""
    return (f"refused after a pilot of {info['pilot']} steps: tau {info['pilot_tau']:.0f} "
            f"steps measured, {info['seconds_per_step'] * 1e3:.1f} ms per step, so "
            f"converging needs about {info['projected_steps']} steps per chain, projected "
            f"{info['projected_seconds']:.0f} s{budget}")


def diagnose(chains: ChainSet, target: LangevinTarget, truth=None,
             time_limit: float | None = None) -> Diagnostics:
    """The shared checks (:func:`~.diagnostics.assess`) on the chain states (R-hat, ESS, tau),
    coverage on the reported projected draws; a refused run fails with its projection, a
    MALA run also on its acceptance (0.2 to 0.9)."""
    info = {k: v for k, v in chains.info.items() if k != "raw_chains"}
    raw = chains.info.get("raw_chains", chains.chains)
    C, N, d = chains.chains.shape
    reasons = []
    if info.get("refused"):
        reasons.append(refusal_reason(info, time_limit))
    notes = ["stopped at the time limit"] if info.get("time_limited") else []
    short = [e for e in info.get("extensions") or [] if e.get("reason")]
    if short:
        reasons.append(f"rechecked after the projected steps: the chains' own tau "
                       f"({short[-1]['tau']:.0f} steps, the pilot measured "
                       f"{info.get('pilot_tau', float('nan')):.0f}) asks for about "
                       f"{short[-1]['needs']} steps per chain, beyond the budget")
    if N < 4:
        return Diagnostics(sampler=chains.sampler, dim=d, n_chains=C, n_draws=N,
                           seconds=chains.seconds, acceptance=chains.acceptance,
                           tau=float("nan"), n_over_tau=float("nan"), rhat_max=float("nan"),
                           ess_bulk_min=float("nan"), ess_tail_min=float("nan"),
                           ess_per_second=float("nan"), reliable=False,
                           reasons=reasons or [f"too few draws ({N})"], notes=notes,
                           info=info)
    tau = integrated_time(raw) if N >= 8 else np.array([np.inf])
    p = target.problem
    bounds = p.constraint_set.entry_bounds(p.n)
    acc_range = (0.2, 0.9) if chains.sampler == "mala" else None
    # the recheck's R-hat and bulk ESS, when computed on these same raw rows
    checked = info.get("checked") if "raw_chains" in chains.info else None
    diag = assess(chains.sampler, raw, chains.seconds, tau=tau, chain_length=N,
                  acceptance=chains.acceptance, acceptance_range=acc_range, truth=None,
                  reasons=reasons, notes=notes, info=info, bounds=bounds,
                  checked=checked if checked and checked["rows"] == raw.shape[1] else None)
    if truth is not None:  # coverage from the reported (projected) draws
        diag.calibrate(chains.flat, truth, *bounds)
    return diag


# --- solver-interface backends: the posterior mean -------------------------------------------

def sampling_budget(time_limit: float, spent: float) -> float:
    """What a backend's sampler may use of ``time_limit`` after ``spent`` seconds of set-up
    (the Gram's eigendecomposition, the posterior), keeping 10% + 2 s for the diagnostics
    (arviz over every unknown): the harness kills a run at its time limit plus a grace."""
    return max(0.9 * time_limit - spent - 2.0, 0.05 * time_limit)


def chains_result(name: str, problem, options: SolverOptions, cs: ChainSet, diag, *,
                  build: float, sigma: float, empty_status: str) -> Result:
    """A sampler backend's :class:`Result` from its draws ``cs``: the posterior mean as x
    (NaN and ``empty_status`` without draws), status ``optimal`` only when every convergence
    check passed (else ``time_limit`` when the budget cut the chains, ``failed``); ``info``
    holds the diagnostics, sigma, the draws (``chains``), the per-unknown std and 90%
    interval."""
    from .diagnostics import credible_interval

    flat = cs.flat
    info = {"diagnostics": diag.as_dict(), "sigma": sigma, "chains": cs.chains}
    if flat.shape[0] == 0:
        x, status = np.full(problem.n, np.nan), empty_status
    else:
        x = flat.mean(axis=0)
        status = "optimal" if diag.reliable else ("time_limit" if cs.info.get("time_limited")
                                                  else "failed")
        lo, hi = credible_interval(flat, 0.9, *problem.constraint_set.entry_bounds(problem.n))
        info.update(posterior_std=flat.std(axis=0), lower_90=lo, upper_90=hi)
    return Result(backend=name, x=x, status=status,
                  iterations=int(cs.info.get("iterations_per_chain", 0)), build_seconds=build,
                  solve_seconds=cs.seconds,
                  trace=trace_point(problem, x, cs.seconds) if options.trace else [],
                  message=f"posterior mean (not the MAP); converged={diag.converged}: "
                          f"{diag.reason}", info=info)


def supports_named(problem, name: str):
    """Any problem (both constraint sets, Tikhonov and TV priors) whose noise std is known
    (the likelihood needs it; options.extra["sigma"] cannot be seen here)."""
    from .posterior import noise_sigma

    if noise_sigma(problem) is None:
        return False, (f"{name}: the noise std is not known from the problem (meta noise_sigma "
                       f"or a simulated scene); the posterior (Tikhonov or TV prior) needs it")
    return True, ""


def solve_named(problem, options: SolverOptions, name: str) -> Result:
    """Posterior mean (not the MAP) of ``name``; status ``optimal`` only when every
    convergence check passed; ``info`` holds the diagnostics, the draws (``chains``) and the
    per-unknown std and 90% interval. ``options.extra`` may set ``sigma``, ``n_chains``, ``step``, ``stages``."""
    extra = dict(options.extra)
    t0 = time.perf_counter()
    target = LangevinTarget(problem, extra.pop("sigma", None))
    build = time.perf_counter() - t0
    budget = sampling_budget(options.time_limit, build)
    cs = sample(target, name, n_chains=int(extra.pop("n_chains", DEFAULT_CHAINS)),
                time_limit=budget, step=extra.pop("step", None),
                stages=extra.pop("stages", None), seed=int(extra.pop("seed", 0)))
    diag = diagnose(cs, target, problem.x_true, budget)
    return chains_result(name, problem, options, cs, diag, build=build, sigma=target.sigma,
                         empty_status="time_limit" if cs.info.get("refused") else "failed")
