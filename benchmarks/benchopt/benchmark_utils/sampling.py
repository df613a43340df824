"""The samplers of the registry as benchopt ``run_once`` solvers, judged as the harness judges
them: against the problem's reference posterior (:mod:`polnlos_opt.bench.posterior_reference`).

:func:`reference_posterior` is the harness's reference (an exact sampler run long: cone-gibbs
on polarised models, exact HMC on one unknown per pixel, to ESS 600 within the default
benchmark's ``posterior_time_limit``, with its
Monte Carlo error), cached per problem key in ``<cache>/posteriors/`` as the harness caches it
in its output folder; :func:`judge_sample` the harness's check of a run from the draws it
returned (:func:`~polnlos_opt.bench.posterior_reference.judge_draws`: R-hat and ESS recomputed,
mean and 90%-width errors against the reference) and its verdict per tier
(:func:`~polnlos_opt.bench.posterior_reference.sampler_verdicts`: the sampler's claim of
convergence AND the recheck AND both errors within the tier, unverifiable where the
reference's MC error is too large). Nothing of it is timed: the objective calls it in
``evaluate_result``.

:class:`SamplerSolver` runs one sampler backend once (``sampling_strategy = "run_once"``) with
the options and on the scenes and models the default benchmark schedules it on
(``polnlos bench default``: emcee and cone-gibbs on tiny-3x3, exact-hmc and skrock on the
intensity models of tiny-3x3 and glossy-close, myula and mala on tiny-3x3 intensity); its
result carries the draws for the objective to judge.
"""

from __future__ import annotations

import json
import math
import os
import time
from functools import lru_cache

import numpy as np
from benchopt import BaseSolver

from polnlos_opt import backends

from .problems import cache_root, fresh_copy
from .wrappers import supports

#: the tier the default benchmark judges at (its options: the backend's time limit)
HARNESS_TIER = "mid"


@lru_cache(maxsize=1)
def _default_backends() -> dict:
    from polnlos_opt.bench import load_benchmark

    bench = load_benchmark("default")
    return {b.name: (b, bench) for b in bench.backends}


def harness_schedule(backend: str):
    """(BackendSpec, Benchmark) of ``backend`` in the default benchmark, or (None, None)."""
    return _default_backends().get(backend, (None, None))


def reference_posterior(problem, key: str) -> tuple[dict, dict]:
    """(summary, arrays) of the harness's reference posterior of ``problem``, cached as
    ``<cache>/posteriors/<key>.{npz,json}`` (computed with the default benchmark's budget,
``posterior_time_limit``, and seed 0, as the harness computes it)."""
    from polnlos_opt.bench.posterior_reference import load_reference_arrays
    from polnlos_opt.bench.posterior_reference import reference_posterior as pipeline
    from polnlos_opt.bench.posterior_reference import save_reference

    folder = cache_root() / "posteriors"
    npz, meta = folder / f"{key}.npz", folder / f"{key}.json"
    if meta.is_file():
        try:
            summary = json.loads(meta.read_text())
            arrays = load_reference_arrays(npz) if summary.get("status") == "converged" else {}
            if summary.get("status") != "converged" or arrays:
                return summary, arrays or {}
        except (OSError, ValueError, KeyError):
            pass  # unreadable: computed again below
    _, bench = next(iter(_default_backends().values()))
    summary, arrays = pipeline(fresh_copy(problem), time_limit=bench.posterior_time_limit, seed=0)
    folder.mkdir(parents=True, exist_ok=True)
    if arrays and summary["status"] == "converged":
        save_reference(npz, arrays)
    tmp = folder / f"{key}.{os.getpid()}.tmp.json"
    tmp.write_text(json.dumps(summary, default=float))
    os.replace(tmp, meta)
    return summary, arrays if summary["status"] == "converged" else {}


def judge_sample(problem, key: str, chains, ess_chains, status: str) -> dict:
    """The harness's check of a sampler run (module docstring): ``converged`` (1.0 / 0.0),
    ``mean_error``, ``width_error``, ``reference_mc_error`` and ``verdicts`` (tier ->
    success / failed / unverifiable)."""
    from polnlos_opt.bench.posterior_reference import judge_draws, sampler_verdicts

    summary, arrays = reference_posterior(problem, key)
    chk = judge_draws(problem, chains, ess_chains, arrays or None)
    mc = summary.get("mc_error") if summary.get("status") == "converged" else None
    verdicts = sampler_verdicts(status, chk["converged"], chk.get("mean_error"),
                                chk.get("width_error"), summary.get("status", ""), mc)
    number = (lambda v: math.nan if v is None else float(v))
    return {"converged": float(bool(chk["converged"])), "mean_error": number(chk.get("mean_error")),
            "width_error": number(chk.get("width_error")), "reference_mc_error": number(mc),
            "verdicts": verdicts}


class SamplerSolver(BaseSolver):
    """A sampler backend run once with the default benchmark's options for it; its result
    is the posterior mean (``x``), the draws and the sampler's claim (``status``)."""

    backend = ""
    sampling_strategy = "run_once"
    parameters = {}
    requirements = []

    def skip(self, problem, scene_label="", model="", **objective):
        spec, _ = harness_schedule(self.backend)
        if spec is None:
            return True, f"{self.backend}: not in the default benchmark"
        if not spec.scheduled(scene_label, model):
            return True, (f"{self.backend}: the default benchmark runs it on scenes "
                          f"{list(spec.scenes) or 'all'}, models {list(spec.models) or 'all'} "
                          f"only (here {scene_label}, {model})")
        ok, reason = supports(problem, self.backend)
        return (False, None) if ok else (True, f"{self.backend}: {reason}")

    def set_objective(self, problem, **objective):
        self.problem = problem
        self.result = dict(x=np.zeros(problem.n))

    def pre_run_hook(self, stop_val):
        self.run_problem = fresh_copy(self.problem)
        self.result = dict(x=np.zeros(self.problem.n))

    def run(self, _):
        spec, bench = harness_schedule(self.backend)
        options = backends.SolverOptions(**spec.options(HARNESS_TIER, bench))
        t0 = time.perf_counter()
        res = backends.run(self.run_problem, self.backend, options)
        seconds = time.perf_counter() - t0
        info = res.info if isinstance(res.info, dict) else {}
        self.result = dict(x=res.x, backend_seconds=seconds, chains=info.get("chains"),
                           ess_chains=info.get("ess_chains"), status=res.status)

    def get_result(self):
        return self.result
