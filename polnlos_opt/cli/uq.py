"""``polnlos uq``: sample a scene's reconstruction posterior and answer two separate questions.

1. Did the sampler converge? ``converged`` (with ``reason``) from R-hat across independent
   chains, bulk/tail ESS, the chain length in autocorrelation times tau, acceptance.
2. Do the intervals contain the truth? ``coverage_90`` and ``calibration``: the fraction of
   the true unknowns inside their 90% highest-density intervals (one-sided where the interval
   reaches a constraint bound, so a black pixel's s0 = 0 can be covered), against nominal.
   A low coverage from a converged sampler means the posterior (prior or noise model) does
   not match how the data were made, not that the sampler failed.

Sampler (``--backend``, alias ``--sampler``; default: skrock above 1000 unknowns
(glossy-close: 2700), else
cone-gibbs for polarised models, exact-hmc for one unknown per pixel, the measured faster
ones). The Langevin samplers (skrock, myula, mala) run a pilot first and refuse, with the
projection, a run that cannot converge within ``--time-limit``; an unconverged run's intervals
are labelled as such, never printed as credible intervals. ``--out`` writes the uncertainty
maps (posterior mean, std, 90% interval width, where the truth falls outside its interval). Runs longer than a few seconds show progress on stderr,
and a run whose budget ends before convergence says so there in one line. ``--out`` is
checked (created, writable) before sampling starts.

``--extrapolate`` (skrock, myula): two coupled runs at Moreau-Yosida widths W and 2 W and
their Richardson-Romberg summaries 2 S(W) - S(2 W) (mean, std, credible intervals; no draws),
which cancel the MY bias to first order (:mod:`polnlos_opt.uq.extrapolate`); ``converged``
only when both runs converged.

``--backend map-region`` samples nothing: Pereyra's (2017) MAP-based approximate credible
region from a certified MAP of the same posterior, with local intervals of s0 per pixel or
``--superpixel`` B x B superpixel (:mod:`polnlos_opt.uq.map_region`), written as the same
files (maps, coverage table, summary) and labelled "approximate (MAP-based, Pereyra 2017),
conservative by construction"; its ``converged`` is null, and no interval is printed from a
MAP whose certificate fails.

Exit status 0 when the sampler converged (map-region: the MAP was certified and the region
computed), 1 when it ran (or was refused) but did not; the exit status says nothing about
calibration. Bad input raises ValueError (the main CLI
prints it as one ``error:`` line, status 2).
"""

from __future__ import annotations


import numpy as np

from ..uq import DEFAULT_SAMPLES, LANGEVIN_SAMPLERS, REGION_METHODS, SAMPLERS
from .common import COUNT, POSITIVE, SECONDS, AliasAction, command, number, writable_dir
from .jsonio import print_json
from .output import print_rule, rule_fields, write_rule
from .problem_args import add_data_args, add_regulariser_args, add_scene_args, spec_of_args
from .uq_output import write_extrapolated_outputs, write_outputs, write_region_outputs

#: the samplers ``--extrapolate`` applies to (unadjusted: their draws carry the MY bias)
EXTRAPOLATED_SAMPLERS = ("skrock", "myula")

UQ_TIME_LIMIT = 300.0  #: s: the sampling budget when --time-limit is not given
#: what an unadjusted Langevin run's intervals carry besides Monte Carlo error
UNADJUSTED_NOTE = ("unadjusted Langevin sampler: its draws follow the Moreau-Yosida "
                   "regularised posterior with a step bias; both biases are measured against "
                   "exact samplers in results/uq/samplers.md")

#: convergence of the sampler, then calibration of its intervals: two separate answers
CONVERGENCE_KEYS = ("ess_per_second", "acceptance", "tau", "n_over_tau", "rhat_max")
KEYS = CONVERGENCE_KEYS + ("converged", "coverage_90", "calibrated")


def add_parsers(subparsers) -> None:
    """Register the ``uq`` command on an argparse ``add_subparsers()`` object."""
    s = command(subparsers, "uq",
                "posterior sampling and calibrated credible intervals",
                "Sample a scene's reconstruction posterior (truncated Gaussian: the Tikhonov "
                "prior, the camera's noise, the Stokes cone) and answer two separate questions: "
                "did the sampler converge (R-hat, bulk and tail ESS, chain length in "
                "autocorrelation times), and do its credible intervals contain the truth "
                "(coverage against nominal).",
                UQ_EPILOG,
                cmd_uq,
                json_help="print the summary as one line of strict JSON (NaN as null)")
    add_scene_args(s, "uq")
    methods = SAMPLERS + REGION_METHODS
    s.add_argument("--backend", choices=methods, default=None, metavar="SAMPLER",
                   help=f"the backend, a sampler ({', '.join(methods)}); default: skrock "
                        f"(preconditioned "
                        f"SK-ROCK) above 1000 unknowns, else cone-gibbs for polarised models "
                        f"(linear, full), exact-hmc for one unknown per pixel (known-angle, "
                        f"intensity); mala is the Metropolis-adjusted Langevin sampler, myula "
                        f"the plain MY Langevin; map-region is no sampler: Pereyra's (2017) "
                        f"MAP-based approximate credible region from a certified MAP, with "
                        f"local intervals of s0 (seconds; approximate and conservative by "
                        f"construction)")
    s.add_argument("--sampler", choices=methods, dest="backend", action=AliasAction,
                   canonical="--backend {value}", help="alias of --backend")
    s.add_argument("--superpixel", type=number(int, min=1), default=1, metavar="B",
                   help="map-region: local intervals per B x B superpixel (the superpixel "
                        "set to one value; default 1: per pixel)")
    s.add_argument("--samples", type=COUNT, default=None, metavar="N",
                   help=f"cone-gibbs / exact-hmc: draws per chain (default "
                        f"{DEFAULT_SAMPLES['cone-gibbs']} / {DEFAULT_SAMPLES['exact-hmc']}); "
                        f"emcee: maximum steps per ensemble (default 200000; it stops earlier "
                        f"once N > 50 tau); skrock / myula / mala: steps per chain after "
                        f"warm-up (default: as many as the pilot projects)")
    s.add_argument("--chains", type=number(int, min=2), default=None,
                   help="independent chains / ensembles (>= 2; default 4, and 16 for the "
                        "Langevin samplers skrock, myula, mala, whose chains share each pass "
                        "over the Gram's eigenvectors)")
    add_data_args(s, "uq")
    s.add_argument("--sigma", type=POSITIVE, default=None,
                   help="absolute noise std assumed by the likelihood (default: the simulated one)")
    add_regulariser_args(s, "uq")
    s.add_argument("--weak-prior-std", type=POSITIVE, default=10.0,
                   help="std (units of I_max) of the weak Gaussian prior on the components the "
                        "Tikhonov term leaves free (s1, s2): polarised models only; on the cone "
                        "(|s| <= rho s0 <= rho I_max) it is nearly flat, a modelling choice; "
                        "exact HMC's bounces grow in proportion to it (about 3200 per draw at "
                        "1, 9200 at 3 on the tiny scene's linear model), cone-gibbs's do not")
    s.add_argument("--time-limit", type=SECONDS, default=None, metavar="SECONDS",
                   help=f"wall-clock limit of the sampler, s, > 0 (when given, each "
                        f"weight-rule search solve is capped by it too) (default: "
                        f"{UQ_TIME_LIMIT:g})")
    s.add_argument("--my-width", type=POSITIVE, default=None, metavar="W",
                   help="skrock / myula / mala: Moreau-Yosida width sqrt(lam) in units of "
                        "I_max (default 0.03); smaller is less biased and slower (measured on "
                        "the tiny scene: 0.03 -> 19%% wider 90%% intervals than the exact "
                        "sampler, 0.01 -> 7%% at 0.6x the ESS/s; results/uq/samplers.md)")
    s.add_argument("--extrapolate", action="store_true",
                   help="skrock / myula: remove the Moreau-Yosida bias to first order by "
                        "Richardson-Romberg extrapolation over two coupled runs at MY widths "
                        "W and 2 W (summaries 2 S(W) - S(2 W): mean, std, intervals; no "
                        "draws) at 1.6x the sampling time of one skrock run (2x for "
                        "myula); measured against a converged exact sampler "
                        "(results/uq/bias_glossy16.md, bias_tiny.md): the 90%% interval "
                        "widths' bias 1.7%% against 8.6%% for one run on the 16 x 16 "
                        "glossy-close's linear model, 4.6%% against 19%% on the tiny scene")
    s.add_argument("--force", action="store_true",
                   help="emcee: sample even above its dimension limit (flagged unreliable)")
    s.add_argument("--out", default=None, metavar="DIR",
                   help="write summary.json, posterior maps, corner and trace plots, coverage table")


UQ_EPILOG = """examples:
  polnlos uq --scene tiny                      # polarised model, cone-gibbs, seconds
  polnlos uq --scene tiny --model known-angle --backend exact-hmc --json
  polnlos uq --scene tiny --out uq-tiny/       # posterior maps, corner and trace plots
  polnlos uq --scene glossy-close --backend map-region --superpixel 5 --out uq/  # seconds
  polnlos uq --scene glossy-close --extrapolate --out uq/  # skrock, MY bias extrapolated away
exit status: 0 converged (map-region: the MAP certified and the region computed), 1 ran (or
was refused) but did not converge, 2 bad input."""




def _check(args, sampler) -> None:
    """``--extrapolate`` refused unless ``sampler`` (None: not chosen yet) is unadjusted."""
    if getattr(args, "extrapolate", False) and sampler not in (None,) + EXTRAPOLATED_SAMPLERS:
        raise ValueError(f"--extrapolate: only the unadjusted samplers "
                         f"{', '.join(EXTRAPOLATED_SAMPLERS)} carry a Moreau-Yosida bias to "
                         f"extrapolate away; the sampler here is {sampler}")


def run(args) -> tuple[dict, object]:
    """Build the problem and posterior, sample, and return (summary dict, UQRun)."""
    from functools import partial

    from ..solvers.weight_search import SEARCH_WALL_GUARD, WeightSearch
    from ..uq import build_posterior, default_sampler, posterior_spec, run_uq
    from ..uq.emcee_sampler import EmceeSettings
    from ..uq.posterior import likelihood_problem

    _check(args, args.backend)
    if args.out:
        writable_dir("--out", args.out)
    search = partial(WeightSearch, time_limit=args.time_limit or SEARCH_WALL_GUARD)
    args.time_limit = args.time_limit or UQ_TIME_LIMIT
    if getattr(args, "superpixel", 1) != 1 and args.backend not in REGION_METHODS:
        raise ValueError(f"--superpixel {args.superpixel}: only --backend map-region has "
                         f"superpixels (a sampler's intervals are per unknown)")
    spec = spec_of_args(args, "uq")
    if spec.noise == 0 and not spec.effective_camera_noise and spec.data != "capture":
        raise ValueError("--noise: must be > 0 for uncertainty quantification without "
                         "--camera-noise (noise-free data have no posterior to sample)")
    spec = posterior_spec(spec)
    scene, name, seed = spec.resolved_scene, spec.regulariser, spec.seed
    # a TV prior without --backend goes to the default sampler for TV (skrock)
    takes_tv = args.backend in REGION_METHODS + LANGEVIN_SAMPLERS or (
        args.backend is None and name.startswith("tv"))
    if name != "tikhonov" and not takes_tv:
        raise ValueError(f"--regulariser {name}: the posterior's prior is Gaussian, Tikhonov on "
                         f"s0 (and a weak prior on the other components); use tikhonov, or "
                         f"--backend one of {', '.join(REGION_METHODS + LANGEVIN_SAMPLERS)} "
                         f"(they take any regulariser, TV included)")
    problem = spec.build(search=search)
    sampler = args.backend or default_sampler(problem.n_components, problem.n, problem.has_tv)
    _check(args, sampler)  # the default sampler (a named one: checked above)
    if sampler in REGION_METHODS + LANGEVIN_SAMPLERS:  # they take the likelihood's problem
        sampled, likelihood = likelihood_problem(problem, args.sigma)
    if sampler in REGION_METHODS:
        return run_region(args, scene, problem, sampled, likelihood)
    if getattr(args, "extrapolate", False):
        return run_extrapolated(args, scene, problem, sampled, likelihood, sampler, seed)
    if sampler in LANGEVIN_SAMPLERS:  # no dense covariance: the Gram's eigenvectors only
        from ..uq.langevin_target import LangevinTarget

        width = {} if getattr(args, "my_width", None) is None else {"my_width": args.my_width}
        post = LangevinTarget(sampled, args.sigma, weak_prior_std=args.weak_prior_std, **width)
    else:
        post = build_posterior(problem, args.sigma, weak_prior_std=args.weak_prior_std)
        likelihood = post.likelihood
    emcee_settings = None
    if sampler == "emcee":
        emcee_settings = EmceeSettings(n_ensembles=args.chains or 4, seed=seed,
                                       time_limit=args.time_limit, force=args.force,
                                       max_steps=args.samples or 200_000)
    res = run_uq(post, sampler, n_samples=args.samples, n_chains=args.chains,
                 seed=seed, time_limit=args.time_limit, emcee_settings=emcee_settings,
                 progress=getattr(args, "progress", True))
    if problem.x_true is not None and res.chains.flat.shape[0] > 0:
        lower, upper = problem.constraint_set.entry_bounds(problem.n)
        res.diagnostics.calibrate(res.chains.flat, problem.x_true, lower, upper)
    diag = res.diagnostics.as_dict()
    if problem.x_true is not None and res.chains.flat.shape[0] == 0:
        diag["calibration"] = {"interval": diag["calibration"].get("interval"), "checked": False,
                               "calibrated": None, "meaning": "the truth is known (simulated "
                               "scene) but the sampler returned no draws to judge"}
    if not diag["converged"] and diag["calibration"].get("checked"):
        diag["calibration"]["meaning"] = ("NOT CONVERGED: these intervals come from chains "
                                          "that failed the convergence checks and are not "
                                          "credible intervals of the posterior; "
                                          + diag["calibration"]["meaning"])
    if sampler in ("skrock", "myula"):
        diag["info"]["bias"] = UNADJUSTED_NOTE
    diag["calibrated"] = diag["calibration"].get("calibrated")
    summary = {k: diag[k] for k in KEYS}
    summary.update({"reason": diag["reason"], "sampler": sampler, "scene": scene.name,
                    "scene_hash": scene.content_hash(), "model": problem.meta["model"],
                    "unknowns": problem.n, "sigma": post.sigma, "sigma_source": post.sigma_source,
                    "likelihood": likelihood,
                    "prior": "tikhonov + tv" if problem.has_tv else "tikhonov",
                    "n_chains": diag["n_chains"], "n_draws": diag["n_draws"],
                    "seconds": diag["seconds"], "ess_bulk_min": diag["ess_bulk_min"],
                    "ess_tail_min": diag["ess_tail_min"], "n_over_tau": diag["n_over_tau"],
                    "coverage": diag["coverage"], "calibration": diag["calibration"],
                    "interval": diag["calibration"]["interval"], "info": diag["info"],
                    **rule_fields(problem)})
    return summary, res


def run_extrapolated(args, scene, problem, sampled, likelihood, sampler, seed):
    """``--extrapolate``: :func:`~polnlos_opt.uq.extrapolate.extrapolated_run` of the built
    problem (``sampled``: its ``likelihood``'s problem); (its summary, the samplers' keys:
    the worst of the two runs' checks, coverage of the extrapolated intervals; the
    :class:`~polnlos_opt.uq.extrapolate.Extrapolated`)."""
    from ..uq.diagnostics import INTERVAL_KIND
    from ..uq.extrapolate import extrapolated_run

    ex = extrapolated_run(sampled, sampler, my_width=getattr(args, "my_width", None),
                          sigma=args.sigma, weak_prior_std=args.weak_prior_std,
                          n_chains=args.chains, seed=seed, time_limit=args.time_limit,
                          n_steps=args.samples, progress=getattr(args, "progress", True))
    diags = [r.diagnostics for r in ex.runs]
    fine = ex.runs[0]
    converged = ex.converged and ex.info.get("combined", False)
    cal = ex.calibration()
    cal["interval"] = (f"Richardson-Romberg extrapolated {INTERVAL_KIND} (MY widths "
                       f"{ex.widths[0]:g}, {ex.widths[1]:g})")
    if not ex.info.get("combined"):
        cal.update(checked=False, calibrated=None, meaning="the coarse run returned no draws: "
                   "nothing extrapolated" if len(ex.runs) > 1 else "the fine run returned no "
                   "draws: nothing extrapolated")
    elif not converged and cal.get("checked"):
        cal["meaning"] = ("NOT CONVERGED: these intervals come from chains that failed the "
                          "convergence checks; " + cal["meaning"])
    worst = {"ess_bulk_min": min(d.ess_bulk_min for d in diags),
             "ess_tail_min": min(d.ess_tail_min for d in diags),
             "rhat_max": max(d.rhat_max for d in diags), "tau": max(d.tau for d in diags),
             "n_over_tau": min(d.n_over_tau for d in diags)}
    info = {"runs": [d.as_dict() for d in diags], "widths": list(ex.widths), **ex.info,
            "bias": "Richardson-Romberg extrapolation over two Moreau-Yosida widths: the MY "
                    "bias removed to first order, the step bias remains (both measured: "
                    "results/uq/bias_glossy16.md)"}
    for d in info["runs"]:
        d["info"].pop("raw_chains", None)
    summary = {"ess_per_second": worst["ess_bulk_min"] / ex.seconds if ex.seconds else None,
               "acceptance": 1.0, **worst, "converged": converged,
               "coverage_90": (ex.coverage or {}).get(0.9),
               "calibrated": cal.get("calibrated"), "reason": ex.reason,
               "sampler": f"{sampler} (extrapolated)", "scene": scene.name,
               "scene_hash": scene.content_hash(), "model": problem.meta["model"],
               "unknowns": problem.n, "sigma": fine.posterior.sigma,
               "sigma_source": fine.posterior.sigma_source, "likelihood": likelihood,
               "prior": "tikhonov + tv" if problem.has_tv else "tikhonov",
               "n_chains": diags[0].n_chains, "n_draws": diags[0].n_draws,
               "seconds": ex.seconds, "coverage": ex.coverage, "calibration": cal,
               "interval": cal["interval"], "info": info, **rule_fields(problem)}
    return summary, ex


def run_region(args, scene, problem, sampled, likelihood) -> tuple[dict, object]:
    """The MAP-based region (:mod:`polnlos_opt.uq.map_region`) of the built problem
    (``sampled``: its ``likelihood``'s problem): its summary (the samplers' keys where they
    mean the same; ``converged`` is None: nothing was sampled) and the
    :class:`~polnlos_opt.uq.map_region.MapRegion`."""
    from ..uq.map_region import map_region

    region = map_region(sampled, args.sigma, weak_prior_std=args.weak_prior_std,
                        superpixel=args.superpixel, time_limit=args.time_limit)
    summary = region.summary()
    summary["likelihood"] = likelihood
    summary.update({"sampler": "map-region", "converged": None, "calibrated":
                    summary["calibration"].get("calibrated"), "scene": scene.name,
                    "scene_hash": scene.content_hash(), "model": problem.meta["model"],
                    "interval": summary["calibration"]["interval"], **rule_fields(problem)})
    return summary, region


def cmd_uq(args) -> int:
    import sys

    summary, res = run(args)
    region = summary["sampler"] in REGION_METHODS
    if not region:
        reason = summary["reason"]
        budget_hit = (summary["info"].get("time_limited") or "time limit" in reason
                      or "time_limit" in reason)
        if not summary["converged"] and budget_hit:
            print(f"uq: the {args.time_limit:g} s budget ended before the sampler converged "
                  f"({summary['reason']})", file=sys.stderr)
        problem = getattr(getattr(res, "posterior", None), "problem", None)
        summary["warnings"] = [w for w in (getattr(problem, "meta", None) or {}).get(
            "model_warnings", []) if w.startswith("compression:")]  # a capped sketch's rank
    if args.out:
        writer = (write_region_outputs if region else write_extrapolated_outputs
                  if summary["sampler"].endswith("(extrapolated)") else write_outputs)
        summary["written"] = writer(args.out, summary, res) + write_rule(args.out, summary)
    # exit 0: map-region, the MAP certified and the region computed; a sampler, converged
    status = 0 if (res.certified if region else summary["converged"]) else 1
    if args.json:
        print_json(summary)
        return status
    print(f"scene {summary['scene']} ({summary['scene_hash']}), model {summary['model']}, "
          f"{summary['unknowns']} unknowns, sigma {summary['sigma']:.3g} "
          f"({summary['sigma_source']}), likelihood: {summary['likelihood']}")
    print_rule(summary)
    if region and not _print_region(summary, res):
        return 1
    cal = summary["calibration"]
    if not region:
        for w in summary["warnings"]:
            print(f"  warning: {w}")
        print(f"sampler {summary['sampler']}: {summary['n_chains']} chains x "
              f"{summary['n_draws']} draws in {summary['seconds']:.2f} s")
        if summary["info"].get("bias"):
            print(f"  {summary['info']['bias']}")
        print("did the sampler converge?")
        for k in CONVERGENCE_KEYS:
            v = summary[k]
            print(f"  {k:15s} {'n/a' if v is None else f'{v:.4g}'}")
        print(f"  {'converged':15s} {str(summary['converged']).lower()} ({summary['reason']})")
        head = "" if summary["converged"] else " [NOT CONVERGED: indicative only]"
        print(f"do the intervals contain the truth?{head} ({cal['interval']} intervals)")
        for lev, row in (cal.get("levels") or {}).items():
            print(f"  coverage_{int(round(100 * lev)):<6d} {row['coverage']:.3f} (nominal "
                  f"{lev:g}, band +-{row['band']:.3f}{', LOW' if row['low'] else ''})")
    calibrated = "n/a" if cal["calibrated"] is None else str(cal["calibrated"]).lower()
    print(f"  {'calibrated':15s} {calibrated}: {cal['meaning']}")
    for p in summary.get("written", []):
        print(f"  wrote {p}")
    return status


def _print_region(summary: dict, region) -> bool:
    """The text of a map-region run between its head and its calibration; False when the MAP
    was not certified (no intervals are printed then)."""
    print(f"map-region: {summary['method']}; not a sampler, not a converged posterior")
    gap = summary["u_gap_bound"]
    print(f"  MAP from {summary['map_source']} (its own status: "
          f"{summary['map_backend_status']}) in {summary['map_seconds']:.2f} s; certified "
          f"bound U(x) - U* <= {gap:.3g}" if gap is not None and np.isfinite(gap) else
          f"  MAP from {summary['map_source']}: no certificate")
    print(f"  {'certified' if region.certified else 'NOT certified'}: {summary['reason']}")
    if not region.certified:
        return False
    per = "pixel" if region.superpixel == 1 else f"{region.superpixel} x {region.superpixel} superpixel"
    print(f"local credible intervals of s0 per {per} ({summary['seconds']:.2f} s in all):")
    for lev, row in summary["thresholds"].items():
        w = summary["widths"][lev]
        med = "n/a" if w["median"] is None else f"{w['median']:.4g}"
        cov = (summary.get("coverage") or {}).get(lev)
        print(f"  level {lev:g}: U <= U(MAP) + {row['margin']:.5g} (tau_alpha "
              f"{row['tau_alpha']:.4g}), median width {med}"
              + ("" if cov is None else f", truth inside {cov:.3f}")
              + (f", {row['empty']} empty" if row["empty"] else ""))
    return True
