"""Ensemble sampling of the posterior with emcee (affine-invariant stretch move).

Parameterisation (``param``); both keep every walker feasible:

* ``"reject"`` (default): walkers move in x itself, the log density is -inf outside the set
  and every walker starts strictly inside; a proposal that leaves is rejected. The stretch
  move stays affine invariant, which is what a strongly correlated (ill-conditioned LTM)
  posterior needs.
* ``"transform"`` (exact cone set or one unknown per pixel): walkers move in unconstrained z
  mapped into the open set, per pixel ``s0 = I_max sigmoid(z0)`` and, for c > 1 components,
  ``s = rho s0 tanh(|u|) u/|u|`` (u = z[1:], a radial map of R^(c-1) onto the open unit
  ball scaled by rho s0), with the log Jacobian
  ``log I_max + log sigmoid(z0) + log sigmoid(-z0) + (c-1) log(rho s0)
  + log sech^2|u| + (c-2) log(tanh|u| / |u|)`` added to the log density. Measured on the
  16-pixel known-angle posterior it is much worse than "reject" (acceptance 0.04 vs 0.26,
  tau about 1400 vs 500 steps): the map bends the posterior's linear correlations into
  curved ridges that affine-invariant moves cannot follow.

Run: >= 4 independent ensembles (``n_ensembles``), each of ``walkers >= 2 dim`` walkers started
at dispersed feasible points. Each ensemble runs in chunks (a short probe that measures the
step rate, then up to ``first_chunk`` steps, then half the steps so far, each cut to the time
left); stored steps
are thinned in place (every other one dropped, thinning doubled) to stay within a memory
budget. After each chunk tau is estimated (emcee's integrated autocorrelation time) on the
second half; burn-in is the larger of ``burn_taus`` tau and half the chain (a few tau alone
left walkers that started off a narrow posterior still contracting while R-hat looked fine),
and tau is re-estimated on the rest; the ensemble stops
when the kept length exceeds ``tau_rule`` tau and tau has changed by less than
``tau_tol``, or when its share of the time/step budget is spent. Kept draws are thinned by
tau / 2. Diagnostics (:mod:`.diagnostics`): acceptance fraction, tau and the N > 50 tau rule,
R-hat across ensembles, bulk/tail ESS with each walker a chain.

Refusal: a dimension above ``max_dim`` is refused (no sampling) unless ``force``; forced
runs are always flagged unreliable. The stretch move is known to give wrong means and
variances while its traces look converged beyond a few tens of dimensions (Huijser, Goodman
& Brewer 2015): the message names the sampler to use instead (cone-gibbs for polarised models, exact-hmc for
one unknown per pixel), or says to model no more than the
scene needs (known-angle model, a region of interest, a coarser monitor grid).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..solvers.base import Result, SolverOptions, trace_point
from .diagnostics import TAU_RULE, Diagnostics, assess, integrated_time
from .exact_hmc import ChainSet
from .posterior import Posterior, build_posterior
from .progress import Progress

NAME = "emcee"
MAX_DIM = 32  #: larger problems are refused unless forced (see the module docstring)
#: mean acceptance fraction outside this fails the run: below 0.2 walkers are stuck; the
#: usual upper bound 0.5 is not a failure of the stretch move in low dimension (about 0.8 in
#: one dimension), but acceptance near 1 means the ensemble has collapsed onto a point
ACCEPTANCE_RANGE = (0.2, 0.9)
PROBE_STEPS = 50  #: first chunk: measures the step rate so that later chunks fit the budget
MEMORY_BUDGET = 50e6  #: bytes of stored draws per ensemble


def dimension_advice(dim: int, max_dim: int, n_components: int | None = None) -> str:
    """Why emcee is refused at ``dim`` and what to use instead (the default sampler of the
    model: cone-gibbs for polarised models, exact-hmc for one unknown per pixel)."""
    if n_components is None:
        use = "--backend cone-gibbs (polarised models) or exact-hmc (one unknown per pixel)"
    else:
        use = "--backend " + ("cone-gibbs" if n_components > 1 else "exact-hmc")
    return (f"dimension {dim} > {max_dim}: the ensemble stretch move is unreliable here (wrong "
            f"means/variances while traces look converged); use {use}, or model "
            f"no more than the scene needs: the known-angle model (one unknown per pixel), a "
            f"region of interest, or a coarser monitor grid")


@dataclass
class EmceeSettings:
    n_ensembles: int = 4
    walkers: int | None = None  #: default max(2 dim, 16), rounded up to even
    param: str = "reject"  #: "reject" or "transform" (see the module docstring)
    max_steps: int = 200_000  #: per ensemble
    time_limit: float = 120.0  #: seconds for all ensembles together
    first_chunk: int = 500
    burn_taus: float = 3.0
    tau_rule: float = TAU_RULE
    tau_tol: float = 0.2  #: relative change of tau between checks accepted as stable
    max_dim: int = MAX_DIM
    force: bool = False
    seed: int = 0

    def __post_init__(self):
        if self.n_ensembles < 2:
            raise ValueError(f"n_ensembles: must be >= 2 (runs with < 4 are flagged), got "
                             f"{self.n_ensembles}")
        if self.param not in ("transform", "reject"):
            raise ValueError(f"param: must be 'reject' or 'transform', got {self.param!r}")
        if self.time_limit <= 0 or self.max_steps < 1:
            raise ValueError("time_limit and max_steps must be positive")


class FeasibleMap:
    """z in R^n -> x in the open Stokes set (exact cone, or the box for c = 1), with log|J|."""

    def __init__(self, post: Posterior):
        p = post.problem
        if p.n_components > 1 and p.constraints != "exact":
            raise ValueError("transform parameterisation needs the exact cone set; use param='reject'")
        self.c, self.I_max, self.rho = p.n_components, p.I_max, p.rho_max

    def forward(self, Z):
        """(X (N, n), log|dx/dz| (N,)) for Z (N, n)."""
        Z = np.atleast_2d(Z)
        N = Z.shape[0]
        B = Z.reshape(N, -1, self.c)
        z0 = B[..., 0]
        s0 = self.I_max * np.exp(-np.logaddexp(0, -z0))  # I_max sigmoid(z0)
        logj = math.log(self.I_max) - np.logaddexp(0, -z0) - np.logaddexp(0, z0)
        if self.c == 1:
            return s0.reshape(N, -1), logj.sum(axis=1)
        u = B[..., 1:]
        r = np.linalg.norm(u, axis=-1)
        th = np.tanh(r)
        ratio = np.where(r > 1e-8, th / np.maximum(r, 1e-300), 1.0 - r * r / 3)
        X = np.empty_like(B)
        X[..., 0] = s0
        X[..., 1:] = (self.rho * s0 * ratio)[..., None] * u
        log_sech2 = 2.0 * (math.log(2.0) - r - np.log1p(np.exp(-2.0 * r)))
        logj = logj + (self.c - 1) * np.log(self.rho * s0) + log_sech2 + (self.c - 2) * np.log(ratio)
        return X.reshape(N, -1), logj.sum(axis=1)

    def inverse(self, X):
        """Z for X strictly inside the set."""
        X = np.atleast_2d(X)
        N = X.shape[0]
        B = X.reshape(N, -1, self.c)
        t = np.clip(B[..., 0] / self.I_max, 1e-12, 1 - 1e-12)
        Z = np.empty_like(B)
        Z[..., 0] = np.log(t) - np.log1p(-t)
        if self.c > 1:
            w = B[..., 1:] / (self.rho * B[..., 0])[..., None]
            r = np.clip(np.linalg.norm(w, axis=-1), 0, 1 - 1e-12)
            scale = np.where(r > 1e-12, np.arctanh(r) / np.maximum(r, 1e-300), 1.0)
            Z[..., 1:] = w * scale[..., None]
        return Z.reshape(N, -1)


def _tau(rows: np.ndarray) -> float:
    """Largest integrated autocorrelation time (in stored rows) of rows (steps, walkers, n)."""
    if len(rows) <= 8:
        return np.inf
    return float(np.max(integrated_time(np.swapaxes(rows, 0, 1))))


@dataclass
class EmceeRun:
    """Kept draws: ``chains`` (ensembles, rows x walkers, n) for R-hat and summaries,
    ``walker_chains`` (ensembles x walkers, rows, n) for ESS, both in x."""

    chains: ChainSet
    walker_chains: np.ndarray
    diagnostics: Diagnostics
    settings: EmceeSettings
    info: dict = field(default_factory=dict)


def _refused(post: Posterior, settings: EmceeSettings, reason: str) -> EmceeRun:
    d = post.n
    empty = np.empty((settings.n_ensembles, 0, d))
    diag = Diagnostics(sampler=NAME, dim=d, n_chains=settings.n_ensembles, n_draws=0, seconds=0.0,
                       acceptance=float("nan"), tau=float("nan"), n_over_tau=float("nan"),
                       rhat_max=float("nan"), ess_bulk_min=float("nan"),
                       ess_tail_min=float("nan"), ess_per_second=float("nan"), reliable=False,
                       reasons=[reason], info={"refused": True})
    return EmceeRun(chains=ChainSet(chains=empty, seconds=0.0, sampler=NAME, acceptance=float("nan"),
                                    info={"refused": True}),
                    walker_chains=np.empty((0, 0, d)), diagnostics=diag, settings=settings,
                    info={"refused": True})


def sample(post: Posterior, settings: EmceeSettings | None = None, *,
           progress: bool = False) -> EmceeRun:
    """Sample ``post`` with independent emcee ensembles; see the module docstring.
    ``progress``: steps (all ensembles) on stderr, against the step budget."""
    import emcee

    settings = settings or EmceeSettings()
    d = post.n
    if d > settings.max_dim and not settings.force:
        advice = dimension_advice(d, settings.max_dim, post.problem.n_components)
        return _refused(post, settings, "refused: " + advice)
    pre_reasons = []
    if d > settings.max_dim:
        pre_reasons.append("forced past the limit: "
                           + dimension_advice(d, settings.max_dim, post.problem.n_components))
    W = settings.walkers or max(2 * d, 16)
    W += W % 2
    if W < 2 * d:
        raise ValueError(f"walkers: need >= 2 x dim = {2 * d}, got {W}")
    param = settings.param
    fmap = FeasibleMap(post) if param == "transform" else None
    target = post.target
    mu, P = target.mean, target.precision
    Ft, g = target.F.toarray().T, target.g
    qi, qw = target.quad_index, target.quad_weights

    def log_prob(Z):
        """Vectorised over walkers: Z (N, n) -> (N,)."""
        if fmap is not None:
            X, logj = fmap.forward(Z)
            D = X - mu
            return logj - 0.5 * np.sum((D @ P) * D, axis=1)
        D = Z - mu
        lp = -0.5 * np.sum((D @ P) * D, axis=1)
        inside = np.all(Z @ Ft + g >= 0.0, axis=1)
        if qi is not None:
            inside &= np.all((Z[:, qi] ** 2) @ qw >= 0.0, axis=1)
        lp[~inside] = -np.inf
        return lp

    rng = np.random.default_rng([settings.seed, 2])
    max_rows = max(100, int(MEMORY_BUDGET // (8 * W * d)))
    per_budget = settings.time_limit / settings.n_ensembles
    kept, accept, taus, lengths, stopped, step_counts = [], [], [], [], [], []
    bar = Progress(settings.n_ensembles * settings.max_steps, NAME, unit="step",
                   enabled=progress)
    t_all = time.perf_counter()
    for e in range(settings.n_ensembles):
        x0 = post.initial_points(rng, W)
        state = fmap.inverse(x0) if fmap is not None else x0
        rs = np.random.RandomState(int(rng.integers(2 ** 31)))
        rows, acc_counts, thin, steps = [], [], 1, 0
        tau_prev, chunk = np.inf, min(settings.first_chunk, PROBE_STEPS, settings.max_steps)
        t0 = time.perf_counter()
        reason = "max_steps"
        while True:
            n_store = max(1, chunk // thin)
            sampler = emcee.EnsembleSampler(W, d, log_prob, vectorize=True)
            sampler.random_state = rs.get_state()
            state = sampler.run_mcmc(state, n_store, thin_by=thin, progress=False,
                                     skip_initial_state_check=steps > 0)
            rs.set_state(sampler.random_state)
            rows.extend(sampler.get_chain())
            acc_counts.append(sampler.backend.accepted.mean() / n_store)
            steps += n_store * thin
            bar.update(n_store * thin, f"ensemble {e + 1}/{settings.n_ensembles}")
            while len(rows) > max_rows:
                rows = rows[1::2]
                thin *= 2
            X = np.asarray(rows)
            half = X[len(X) // 2:]
            tau_h = _tau(half)
            burn = min(max(int(math.ceil(settings.burn_taus * tau_h)) if np.isfinite(tau_h)
                           else 0, len(X) // 2), len(X) - 1)
            rest = X[burn:]
            tau_k = _tau(rest)
            ok = (len(rest) > settings.tau_rule * tau_k
                  and abs(tau_k - tau_prev) < settings.tau_tol * tau_k)
            tau_prev = tau_k
            elapsed = time.perf_counter() - t0
            if ok:
                reason = "converged"
                break
            if steps >= settings.max_steps:
                break
            if elapsed >= per_budget:
                reason = "time_limit"
                break
            rate = steps / max(elapsed, 1e-9)
            chunk = int(min(max(steps // 2, settings.first_chunk - steps),
                            settings.max_steps - steps, max((per_budget - elapsed) * rate, 1)))
            chunk = max(chunk, thin)
        t_step = max(1, int(tau_k // 2)) if np.isfinite(tau_k) else 1
        kept.append(rest[::t_step])
        taus.append(tau_k * thin)
        lengths.append(len(rest) * thin)
        accept.append(float(np.mean(acc_counts)))
        stopped.append(reason)
        step_counts.append(steps)
    seconds = time.perf_counter() - t_all
    budget = sum(r == "time_limit" for r in stopped)
    bar.close(f"the {settings.time_limit:g} s budget ended before {budget} of "
              f"{settings.n_ensembles} ensembles converged" if budget else None)
    n_rows = min(len(k) for k in kept)
    kept = [k[len(k) - n_rows:] for k in kept]
    if fmap is not None:
        kept = [fmap.forward(k.reshape(-1, d))[0].reshape(k.shape) for k in kept]
    per_ensemble = np.stack([k.reshape(-1, d) for k in kept])
    walker_chains = np.concatenate([np.swapaxes(k, 0, 1) for k in kept])
    worst = int(np.argmax(np.asarray(taus) / np.asarray(lengths)))
    reasons = pre_reasons + [f"ensemble {i} stopped at its {r} budget before converging"
                             for i, r in enumerate(stopped) if r != "converged"]
    info = {"walkers": W, "param": param, "stopped": stopped, "tau_per_ensemble": taus,
            "kept_steps_per_ensemble": lengths, "steps_per_ensemble": step_counts, "acceptance_per_ensemble": accept,
            "draws_per_ensemble": int(per_ensemble.shape[1])}
    diag = assess(NAME, per_ensemble, seconds, tau=np.array([taus[worst]]),
                  chain_length=lengths[worst], ess_chains=walker_chains,
                  acceptance=float(np.mean(accept)), acceptance_range=ACCEPTANCE_RANGE,
                  truth=post.problem.x_true, reasons=reasons, tau_rule=settings.tau_rule, info=info)
    return EmceeRun(chains=ChainSet(chains=per_ensemble, seconds=seconds, sampler=NAME,
                                    acceptance=float(np.mean(accept)), info=info),
                    walker_chains=walker_chains, diagnostics=diag, settings=settings, info=info)


# --- solver-interface backend: the posterior mean -------------------------------------------

def supports(problem):
    if problem.has_tv:
        return False, ("emcee: samples the Gaussian (Tikhonov) posterior only; a TV prior is not "
                       "implemented")
    if problem.n > MAX_DIM:
        return False, dimension_advice(problem.n, MAX_DIM, problem.n_components)
    return True, ""


def solve(problem, options: SolverOptions) -> Result:
    """Posterior mean (not the MAP) by :func:`sample`; status ``optimal`` only when every
    convergence check passed (which says nothing of the intervals' coverage: see
    ``info["diagnostics"]["calibration"]``).

    ``info`` holds the diagnostics, sigma, the posterior standard deviation per unknown and
    the draws (``chains`` per ensemble for R-hat, ``ess_chains`` per walker for ESS).

    ``options.time_limit`` is the sampling budget, ``options.max_iter`` the steps per
    ensemble (``iterations`` reports the most any ensemble took); ``options.extra`` may set ``sigma`` and any :class:`EmceeSettings` field.
    """
    extra = dict(options.extra)
    sigma = extra.pop("sigma", None)
    t0 = time.perf_counter()
    post = build_posterior(problem, sigma)
    build = time.perf_counter() - t0
    from .langevin import sampling_budget

    settings = EmceeSettings(time_limit=sampling_budget(options.time_limit, build),
                             max_steps=options.max_iter, **extra)
    run = sample(post, settings)
    diag = run.diagnostics
    if run.info.get("refused"):
        status = "unsupported"
        x = np.full(problem.n, np.nan)
    else:
        x = run.chains.flat.mean(axis=0)
        stops = run.info["stopped"]
        status = ("optimal" if diag.reliable else "time_limit" if "time_limit" in stops
                  else "max_iter" if "max_steps" in stops else "failed")
    return Result(backend=NAME, x=x, status=status,
                  iterations=int(max(run.info.get("steps_per_ensemble", [0]))), build_seconds=build,
                  solve_seconds=diag.seconds,
                  trace=trace_point(problem, x, diag.seconds) if options.trace else [],
                  message=f"posterior mean (not the MAP); converged={diag.converged}: {diag.reason}",
                  info={"diagnostics": diag.as_dict(), "sigma": post.sigma,
                        "sigma_source": post.sigma_source, "chains": run.chains.chains,
                        "ess_chains": run.walker_chains,
                        "posterior_std": run.chains.flat.std(axis=0) if run.chains.flat.size
                        else np.full(problem.n, np.nan)})
