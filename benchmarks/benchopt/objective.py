"""The polarised NLOS reconstruction problem of polnlos-opt, as a benchopt objective.

    minimise  f(x) = ||A x - y||^2 + ls_offset + lam ||tikhonov_diag * x||^2 + tv_weight TV(x)
    subject to, per pixel (x ordered pixel by pixel, s0 first, n_components per pixel),
              0 <= s0 <= I_max and ||(s1, s2[, s3])||_2 <= rho_max s0   (constraints "exact")

TV(x) is the isotropic total variation (forward differences, zero at the last row and column)
of the ``tv_components`` images of shape ``image_shape``; ``constraints = "thesis"`` is the
thesis's looser set (|s1| <= rho_max s0, ||s|| <= s0). Everything is in the problem's units.

``evaluate_result(x)`` computes, with the project's one definition of each
(:class:`polnlos_opt.problem.core.Problem`, :mod:`polnlos_opt.problem.verdict`):
``value`` f(x); ``relative_gap`` (f(x) - f_ref) / max(|f_ref|, 1e-9 y^T y) to the certified
reference of the problem (the harness's reference pipeline, cached; its own certified gap is
``reference_certified_gap``); ``max_violation`` relative to I_max; ``relative_error`` and
``psnr`` of the s0 image against the true image; ``tier`` the tightest accuracy tier the point
passes (gap and violation within 1e-3 / 1e-6 / 1e-9, the tier verifiable by the reference's
certificate: "high", "mid", "low", "none", or "unverifiable" when its gap passes a tier the
reference cannot certify; :func:`polnlos_opt.bench.benchopt_table.tier_reached`) and
``tier_level`` the same as 3 / 2 / 1 / 0 (NaN unverifiable). A benchopt point is a point, not a
solver's claim: the tier is the independent check alone. ``reference_value`` (f_ref),
``problem_key`` and ``scenario`` (the harness's key and scenario of the problem) link the
points to ``polnlos bench``'s runs (:mod:`polnlos_opt.bench.benchopt_table`).

A sampler's result (``run_once``, :mod:`benchmark_utils.sampling`) also carries its draws
(``chains`` (C, N, n), ``ess_chains``) and its claim (``status``): x is its posterior mean, and
its point is judged as the harness judges a sampler run, against the problem's reference
posterior: ``converged`` (1 / 0, R-hat and ESS recomputed from the draws), ``mean_error`` and
``width_error`` (posterior stds; relative 90% widths), ``reference_mc_error``, and ``tier`` the
tightest sampler tier (0.3 / 0.1 / 0.03) whose verdict is a success
(:func:`polnlos_opt.bench.posterior_reference.sampler_verdicts`). An optimiser's point has NaN
there and ``claimed_status`` "".

Solvers receive (``get_objective``) the plain arrays of the problem (``A`` (m, n) ndarray,
``y`` (m,), ``lam``, ``tikhonov_diag`` (n,), ``n_components``, ``I_max``, ``rho_max``,
``constraints``, ``ls_offset``, ``tv_weight``, ``tv_components``, ``image_shape``), enough to
solve it with nothing of ours, and ``problem``, the project's Problem object, ``scene_label``
and ``model`` (the harness's scene label and model), for the thin wrappers over its backends. ``get_result`` returns ``dict(x=...)``, x of shape (n,); the
wrappers add ``backend_seconds`` (the harness's ``seconds`` of the run, NaN inside a run),
reported as ``backend_seconds``.
"""

import math

import numpy as np
from benchopt import BaseObjective

from benchmark_utils.problems import certified_reference, code_fingerprint
from benchmark_utils.sampling import judge_sample
from polnlos_opt.bench.benchopt_table import (OBJECTIVE_NAME, tier_level, tier_reached,
                                              tightest_tier)
from polnlos_opt.problem.verdict import relative_gap_value


#: the keys of a sampler's check, NaN (and claimed_status "") for an optimiser's point
NO_SAMPLE = dict(claimed_status="", converged=math.nan, mean_error=math.nan,
                 width_error=math.nan, reference_mc_error=math.nan)


def _number(v) -> float:
    return float(v) if v is not None else math.nan


class Objective(BaseObjective):
    name = OBJECTIVE_NAME  # "polnlos"
    url = "https://github.com/polnlos-opt/polnlos-opt"
    requirements = []  # the project itself: `make install` (or pip install -e '.[test]')
    min_benchopt_version = "1.10"
    #: ``benchopt test`` runs the solvers on the tiny dataset (seconds per solve)
    test_config = {"dataset": {"name": "tiny"}}

    def skip(self, problem, key, scenario, scene_label, model, missing=None):
        """A dataset whose data are absent (the real photograph's file) is skipped, saying why."""
        return (True, missing) if missing else (False, None)

    def set_data(self, problem, key, scenario, scene_label, model, missing=None):
        self.problem, self.key, self.scenario = problem, key, scenario
        self.scene_label, self.model = scene_label, model
        self.reference = certified_reference(problem, key)

    def _get_state(self):
        return {"code": code_fingerprint()}  # in benchopt's cache key: the code's version

    def __setstate__(self, state):
        pass  # the fingerprint only keys the cache; set_data rebuilds the rest

    def get_objective(self):
        p = self.problem
        A = p.A.toarray() if hasattr(p.A, "toarray") else np.asarray(p.A)
        return dict(A=A, y=p.y, lam=p.lam, tikhonov_diag=p.tikhonov_diag,
                    n_components=p.n_components, I_max=p.I_max, rho_max=p.rho_max,
                    constraints=p.constraints, ls_offset=p.ls_offset, tv_weight=p.tv_weight,
                    tv_components=tuple(p.tv_components), image_shape=tuple(p.image_shape),
                    problem=p, scene_label=self.scene_label, model=self.model)

    def evaluate_result(self, x, backend_seconds=math.nan, chains=None, ess_chains=None,
                        status=None):
        p, ref = self.problem, self.reference
        x = np.asarray(x, dtype=float)
        cert = _number(ref.get("certified_gap"))
        f_ref = _number(ref.get("objective")) if ref.get("status") == "optimal" else math.nan
        link = dict(reference_certified_gap=cert, reference_value=f_ref, problem_key=self.key,
                    scenario=self.scenario, backend_seconds=float(backend_seconds),
                    **NO_SAMPLE)
        sampled = None
        if status is not None:  # a sampler's run: judged on its draws (benchmark_utils.sampling)
            sampled = judge_sample(p, self.key, chains, ess_chains, status)
            link.update(claimed_status=str(status), **{k: sampled[k] for k in NO_SAMPLE
                                                       if k in sampled})
        if x.shape != (p.n,) or not np.all(np.isfinite(x)):  # a failed solve: benchopt
            return dict(value=math.nan, relative_gap=math.nan, max_violation=math.nan,
                        relative_error=math.nan, psnr=math.nan, tier="none",
                        tier_level=math.nan, **link)  # calls it diverged
        f, violation = p.objective(x), p.max_violation(x)
        gap = relative_gap_value(f, f_ref if math.isfinite(f_ref) else None, p.yty)
        tier = tier_reached(gap, violation, cert) if sampled is None else \
            tightest_tier(sampled["verdicts"])
        return dict(value=f, relative_gap=gap, max_violation=violation,
                    relative_error=p.relative_error(x), psnr=p.psnr(x), tier=tier,
                    tier_level=tier_level(tier), **link)

    def get_one_result(self):
        return dict(x=np.zeros(self.problem.n))  # feasible: every constraint set holds 0
