"""Issue 11: total variation beside Tikhonov, weights by the discrepancy principle and the
oracle, and the certified speed of admm against Clarabel on TV problems; one run.

Data: ``make_problem(scene, "linear", noise, seed)`` (full Mueller physics on a finer grid
through the scene's camera, plus Gaussian noise ``noise``). Configurations on the same data:

* ``thesis``: the thesis's recipe, Tikhonov on s0, thesis constraints, ``admm-thesis``;
* ``tikhonov``: Tikhonov on s0, exact Stokes cone, ``admm``;
* ``tv-s0``: isotropic TV on s0 (lam = ``--tv-lam``), exact cone, ``admm``;
* ``tv-s012``: TV on s0, s1 and s2 with one weight.

Each weight is chosen twice: by the discrepancy principle (:mod:`polnlos_opt.problem.weights`,
noise std only) and by the oracle (best s0 error over every weight solved: a half-decade log
grid plus the rule's own evaluations), both reported. Cost: every solve of one
configuration is memoised by weight; the weight search runs at certified gap ``--search-tol``
(default 1e-4: the residual and the error move by far less than the bracket); TV solves of
``admm`` reuse one factorisation (``reuse_factor``: only the TV weight changes) and start
from the solution of the nearest weight already solved (``x0``, the TV dual from its
gradient), the grid is solved from the largest weight down. Speed: admm
and Clarabel on the TV problem at the rule's weight, each to a certified gap of 1e-6 (admm)
/ its reference tolerance (Clarabel, certified on the full objective), and IPOPT (TV epigraph,
tol 1e-8, its certified gap computed afterwards), times in seconds (build included), and
``admm`` with its previous TV defaults (spectral factor of Q, Anderson 5, alpha 1.6, adapt
every 10) in the same run; the 1-minute load average is recorded (the machine is shared).
Rule study (:func:`rule_study`): TV on s0 over ``--rule-seeds`` and ``--rule-scenes``, each
seed its own data, weights on a log grid (``--rule-grid``) by the discrepancy principle,
quasi-optimality and the L-curve corner (:mod:`polnlos_opt.problem.weights`; the last two
need neither the truth nor the noise level), each against the oracle over every weight
solved; solves capped at ``--rule-time-limit`` seconds (statuses recorded).
``--sections`` picks the parts. Writes ``tv_regularisers.{csv,md,png}`` (configs),
``tv_speed.json`` (speed) and ``tv_rules.{csv,json}`` (rules) into ``--out``.
"""

from __future__ import annotations

import json
import os
import sys
import time

import numpy as np

import forward
from polnlos_opt import backends as solvers
from polnlos_opt.problem.spec import ProblemSpec
from polnlos_opt.problem.weights import (discrepancy_weight, lcurve_weight,
                                         quasi_optimal_weight, reweighted, weight_curve)

from common import image_grid, markdown_table, write_table, write_text, parser

CONFIGS = {  # name -> (backend, constraints, weight kind, TV components)
    "thesis": ("admm-thesis", "thesis", "lam", None),
    "tikhonov": ("admm", "exact", "lam", None),
    "tv-s0": ("admm", "exact", "tv_weight", ("s0",)),
    "tv-s012": ("admm", "exact", "tv_weight", ("s0", "s1", "s2")),
}


def _certified(problem, res) -> float:
    """The independent certified gap of a result (problem.certificate.certify, the backend's
    TV dual only as a hint it checks itself); NaN without a finite x."""
    from polnlos_opt.problem.certificate import certify

    if not np.all(np.isfinite(res.x)):
        return float("nan")
    return certify(problem, res.x, tv_dual=res.info.get("tv_dual")).certified_gap


class Search:
    """Memoised solves of one base problem's reweightings (module docstring): ``search(p)``
    returns x of ``backend`` (its last iterate also at a limit: the search needs images)."""

    def __init__(self, backend: str, kind: str, tol: float, time_limit: float, max_iter: int):
        self.backend, self.kind = backend, kind
        self.tol, self.time_limit, self.max_iter = tol, time_limit, max_iter
        self.memo = {}  #: relative weight -> (x, status, seconds, iterations)

    def __call__(self, p) -> np.ndarray:
        w = float(f'{p.meta["lam_relative" if self.kind == "lam" else "tv_relative"]:.6g}')
        if w not in self.memo:
            extra = {}
            if self.backend == "admm" and p.has_tv:
                extra["reuse_factor"] = True
                if self.memo:
                    near = min(self.memo, key=lambda v: abs(np.log(v / w)))
                    extra["x0"] = self.memo[near][0]
            opts = solvers.SolverOptions(tol=self.tol, time_limit=self.time_limit,
                                         max_iter=self.max_iter, trace=False, extra=extra)
            res = solvers.run(p, self.backend, opts)
            self.memo[w] = (res.x, res.status, res.solve_seconds, res.iterations)
        return self.memo[w][0]

    def oracle(self, base) -> tuple[float, np.ndarray]:
        """(weight, x) with the best s0 error among every weight solved."""
        errs = {w: reweighted(base, self.kind, w).relative_error(v[0])
                for w, v in self.memo.items() if np.all(np.isfinite(v[0]))}
        w = min(errs, key=errs.get)
        return w, self.memo[w][0]


def run_configs(scene, image, args, grids, search, base, images) -> list[dict]:
    """The rows of every configuration (rule and oracle weight) on ``image``'s data."""
    search_tol, limit, rtol, max_iter = search
    rows = []
    for name, (backend, constraints, kind, comps) in CONFIGS.items():
        reg = {"regulariser": "tv-s012" if len(comps) > 1 else "tv", "weight": 1e-3,
               "lam": args.tv_lam} if comps else {"weight": 1e-4}
        p0 = ProblemSpec(scene, model="linear", image=image, noise=args.noise, seed=args.seed,
                         constraints=constraints, **reg).build()
        _ = p0.scaled.gram  # shared by every TV reweighting
        base[(image, name)] = p0
        grid = grids[kind]
        solve = Search(backend, kind, search_tol, limit, max_iter)
        t_conf = time.perf_counter()
        for w in sorted(grid, reverse=True):
            solve(reweighted(p0, kind, float(w)))
        rule = discrepancy_weight(p0, kind, solve, lo=1e-9 if kind == "lam" else 1e-7,
                                  hi=1e-1, rtol=rtol, grid_ratio=100.0 if args.quick else 10.0)
        w_or, x_or = solve.oracle(p0)
        seconds = time.perf_counter() - t_conf
        for how, w, x in (("discrepancy", rule.weight, rule.x), ("oracle", w_or, x_or)):
            p = reweighted(p0, kind, w)
            rows.append({"image": image, "config": name, "backend": backend, "constraints": constraints,
                         "weight_kind": kind, "weight_rule": how, "weight_relative": w,
                         "relative_error": p.relative_error(x), "psnr": p.psnr(x),
                         "residual_to_noise": float(np.sqrt(rule.residual_sq / rule.target_sq))
                         if how == "discrepancy" else float("nan"),
                         "solves": len(rule.evaluations) if how == "discrepancy" else len(solve.memo),
                         "config_seconds": seconds,
                         "statuses": ",".join(sorted({v[1] for v in solve.memo.values()}))})
            images[(image, name, how)] = p.image(x)
        print(f"{image} {name}: rule w={rule.weight:.3g} err={rows[-2]['relative_error']:.4f}  "
              f"oracle w={w_or:.3g} err={rows[-1]['relative_error']:.4f}", flush=True)
    return rows


RULES = ("discrepancy", "quasi-optimality", "l-curve")


def rule_study(scene_names, seeds, args, grid, search) -> tuple[list[dict], dict]:
    """Rows (scene, seed, rule) of TV on s0 with the weight of each rule without the truth
    (:data:`RULES`) and the oracle (best error over every weight solved), and per scene and
    rule the mean / max over seeds of rule error / oracle error."""
    tol, limit, max_iter = search
    rows = []
    for scene_name in scene_names:
        scene = forward.load_scene(scene_name)
        for seed in seeds:
            t0 = time.perf_counter()
            p0 = ProblemSpec(scene, model="linear", image=args.rule_image, noise=args.noise,
                             seed=seed, regulariser="tv", weight=float(grid[-1]),
                             lam=args.tv_lam).build()
            _ = p0.scaled.gram
            solve = Search("admm", "tv_weight", tol, limit, max_iter)
            curve = weight_curve(p0, "tv_weight", solve, grid)
            choices = {
                "discrepancy": discrepancy_weight(p0, "tv_weight", solve, lo=float(grid[0]),
                                                  hi=float(grid[-1]), rtol=0.5,
                                                  grid_ratio=float(grid[1] / grid[0])),
                "quasi-optimality": quasi_optimal_weight("tv_weight", curve),
                "l-curve": lcurve_weight("tv_weight", curve)}
            w_or, x_or = solve.oracle(p0)
            err_or = reweighted(p0, "tv_weight", w_or).relative_error(x_or)
            statuses = ",".join(sorted({v[1] for v in solve.memo.values()}))
            for how, c in choices.items():
                err = reweighted(p0, "tv_weight", c.weight).relative_error(c.x)
                rows.append({"scene": scene_name, "seed": seed, "rule": how,
                             "weight_relative": c.weight, "relative_error": err,
                             "oracle_weight": w_or, "oracle_error": err_or,
                             "rule_over_oracle": err / err_or, "interior": c.bracketed,
                             "model_mismatch": p0.meta["model_mismatch"],
                             "solves": len(solve.memo), "statuses": statuses,
                             "seconds": time.perf_counter() - t0})
            print(f"rules {scene_name} seed {seed}: oracle w={w_or:.3g} err={err_or:.4f}; "
                  + "; ".join(f"{r['rule']} w={r['weight_relative']:.3g} "
                              f"x{r['rule_over_oracle']:.3f}" for r in rows[-len(RULES):]),
                  flush=True)
    summary = {}
    for scene_name in scene_names:
        for how in RULES:
            ratio = [r["rule_over_oracle"] for r in rows
                     if r["scene"] == scene_name and r["rule"] == how]
            summary[f"{scene_name}:{how}:mean_rule_over_oracle"] = float(np.mean(ratio))
            summary[f"{scene_name}:{how}:max_rule_over_oracle"] = float(np.max(ratio))
    return rows, summary


def main(argv=None) -> int:
    ap = parser(__doc__.splitlines()[0])
    ap.set_defaults(scene="glossy-close")
    ap.add_argument("--noise", type=float, default=1e-3)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--tv-lam", type=float, default=1e-7, help="relative lam beside TV")
    ap.add_argument("--speed-scene", default="thesis", help="scene of the admm/Clarabel timing")
    ap.add_argument("--speed-tv", type=float, default=1e-4,
                    help="relative TV weight of the timing when the configs section does not "
                         "run (otherwise the rule's weight of tv-s0 on the first image)")
    ap.add_argument("--images", default="smiley,bar",
                    help="comma-separated test images (forward.images.IMAGE_NAMES), each its own data")
    ap.add_argument("--search-tol", type=float, default=1e-4,
                    help="certified gap of each weight-search solve")
    ap.add_argument("--sections", default="configs,speed,rules",
                    help="comma-separated parts to run: configs (images x configurations), "
                         "speed (admm vs Clarabel), rules (weight rules over seeds)")
    ap.add_argument("--rule-scenes", default="glossy-close,thesis",
                    help="scenes of the weight-rule study")
    ap.add_argument("--rule-seeds", default="1,2,3,4,5", help="seeds of the weight-rule study")
    ap.add_argument("--rule-image", default="smiley", help="test image of the weight-rule study")
    ap.add_argument("--rule-grid", default="1e-7,1e-4,7",
                    help="lo,hi,count: the log grid of relative TV weights of the rule study")
    ap.add_argument("--rule-time-limit", type=float, default=30.0,
                    help="seconds per solve of the weight-rule study (statuses recorded)")
    args = ap.parse_args(argv)
    sections = {x.strip() for x in args.sections.split(",") if x.strip()}
    unknown = sections - {"configs", "speed", "rules"}
    if unknown:
        raise SystemExit(f"error: --sections: unknown {sorted(unknown)}")
    scene = forward.load_scene("glossy-close-tiny" if args.quick else args.scene)
    speed_scene = forward.load_scene("glossy-close-tiny" if args.quick else args.speed_scene)
    grids = {"lam": np.logspace(-9, -4, 3 if args.quick else 6),
             "tv_weight": np.logspace(-6, -3, 3 if args.quick else 7)}
    search_tol, limit, rtol, max_iter = ((1e-4, 5.0, 0.5, 500) if args.quick
                                         else (args.search_tol, 30.0, 0.1, 20000))
    out = __import__("pathlib").Path(args.out)
    t_start = time.perf_counter()
    w_tv = args.speed_tv
    if "configs" in sections:
        w_tv = run_configs_section(scene, args, grids, (search_tol, limit, rtol, max_iter), out,
                                   t_start)
    if "speed" in sections:
        speed = speed_section(speed_scene, args, w_tv)
        write_text(json.dumps(speed, indent=1) + "\n", out / "tv_speed.json")
    if "rules" in sections:
        scenes = ["glossy-close-tiny"] if args.quick else [
            x for x in args.rule_scenes.split(",") if x]
        seeds = [1, 2] if args.quick else [int(x) for x in args.rule_seeds.split(",") if x]
        lo, hi, count = args.rule_grid.split(",")
        grid = np.logspace(-6, -3, 4) if args.quick else np.logspace(
            np.log10(float(lo)), np.log10(float(hi)), int(count))
        rows, summary = rule_study(scenes, seeds, args, grid,
                                   (search_tol, 5.0 if args.quick else args.rule_time_limit,
                                    max_iter))
        for k, v in summary.items():
            print(f"{k}: {v:.4g}")
        write_table(rows, out / "tv_rules.csv")
        write_text(json.dumps({"grid": [float(g) for g in grid], "search_tol": search_tol,
                               "noise": args.noise, "image": args.rule_image,
                               "summary": summary, "rows": rows}, indent=1) + "\n",
                   out / "tv_rules.json")
    return 0


def speed_section(speed_scene, args, w_tv) -> dict:
    """admm (defaults; and the previous TV defaults: spectral factor, Anderson, alpha 1.6,
    adapt every 10) beside Clarabel and IPOPT on one TV problem, one run, each to a certified
    gap of 1e-6 (Clarabel and IPOPT: their own tolerance, the certified gap recorded)."""
    sp = ProblemSpec(speed_scene, model="linear", noise=args.noise, seed=args.seed,
                     regulariser="tv", weight=w_tv, lam=args.tv_lam).build()
    _ = sp.scaled.gram
    ref = solvers.run(sp, "clarabel", solvers.SolverOptions(time_limit=600, trace=False))
    speed = {"speed_scene": speed_scene.name, "speed_n": sp.n, "tv_relative": w_tv,
             "clarabel_status": ref.status, "clarabel_seconds": ref.solve_seconds + ref.build_seconds,
             "clarabel_own_gap": ref.info.get("certified_gap"),  # the backend's claim
             "clarabel_certified_gap": _certified(sp, ref)}
    previous = {"tv_factor": "spectral", "alpha": 1.6, "adapt_every": 10, "anderson": 5}
    for name, extra in (("admm", {}), ("admm_previous_defaults", previous)):
        fast = solvers.run(sp, "admm", solvers.SolverOptions(tol=1e-6, time_limit=120,
                                                             trace=False, extra=extra))
        speed.update({f"{name}_status": fast.status,
                      f"{name}_seconds": fast.solve_seconds + fast.build_seconds,
                      f"{name}_own_gap": fast.info.get("certified_gap"),
                      f"{name}_certified_gap": _certified(sp, fast),
                      f"{name}_gap_to_clarabel": sp.relative_gap(fast.x, ref.objective),
                      f"{name}_iterations": fast.iterations,
                      f"{name}_factor_seconds": fast.info.get("factor_seconds"),
                      f"{name}_rank": fast.info.get("rank")})
    # --quick is a smoke run: IPOPT capped at 10 s there (it used 88 s of the default suite)
    ip = solvers.run(sp, "ipopt", solvers.SolverOptions(tol=1e-8, time_limit=10 if args.quick
                                                        else 120, trace=False))
    speed.update({"ipopt_status": ip.status, "ipopt_seconds": ip.solve_seconds + ip.build_seconds,
                  "ipopt_certified_gap": _certified(sp, ip), "ipopt_iterations": ip.iterations})
    speed["time_ratio_admm_to_clarabel"] = speed["admm_seconds"] / speed["clarabel_seconds"]
    speed["time_ratio_admm_previous_to_clarabel"] = (speed["admm_previous_defaults_seconds"]
                                                     / speed["clarabel_seconds"])
    speed["load_average_1min"] = os.getloadavg()[0]
    for k, v in speed.items():
        print(f"{k}: {v:.4g}" if isinstance(v, float) else f"{k}: {v}")
    return speed


def run_configs_section(scene, args, grids, search, out, t_start) -> float:
    """The images x configurations table and figure (module docstring); returns the rule's
    TV weight of tv-s0 on the first image (the weight the speed section times)."""
    search_tol = search[0]
    base = {}
    rows, images = [], {}
    image_names = ["smiley"] if args.quick else [i for i in args.images.split(",") if i]
    for image in image_names:
        rows += run_configs(scene, image, args, grids, search, base, images)
    err = {(r["image"], r["config"], r["weight_rule"]): r["relative_error"] for r in rows}
    ratios = {}
    for image in image_names:
        mine = [r for r in rows if r["image"] == image]
        best = min(mine, key=lambda r: r["relative_error"])
        best_rule = min((r for r in mine if r["weight_rule"] == "discrepancy"),
                        key=lambda r: r["relative_error"])
        thesis = err[(image, "thesis", "oracle")]
        ratios.update({
            f"{image}:thesis_oracle_error": thesis,
            f"{image}:best_error": best["relative_error"],
            f"{image}:best_config": f"{best['config']}/{best['weight_rule']}",
            f"{image}:best_over_thesis_oracle": best["relative_error"] / thesis,
            f"{image}:rule_over_oracle_tv_s0": err[(image, "tv-s0", "discrepancy")]
            / err[(image, "tv-s0", "oracle")],
            f"{image}:rule_over_oracle_tikhonov": err[(image, "tikhonov", "discrepancy")]
            / err[(image, "tikhonov", "oracle")],
            f"{image}:best_rule_config": best_rule["config"],
            f"{image}:best_rule_error": best_rule["relative_error"],
            f"{image}:best_rule_over_thesis_oracle": best_rule["relative_error"] / thesis,
            f"{image}:best_rule_over_its_oracle": best_rule["relative_error"]
            / err[(image, best_rule["config"], "oracle")],
        })

    for r in rows:
        r.update(scene=scene.name, noise=args.noise, seed=args.seed)
    write_table(rows + [{"config": "ratios", **ratios}],
                out / "tv_regularisers.csv")
    keys = ["image", "config", "backend", "weight_rule", "weight_relative", "relative_error", "psnr",
            "residual_to_noise", "solves"]
    fmt = {"weight_relative": "{:.3g}", "relative_error": "{:.4f}", "psnr": "{:.2f}",
           "residual_to_noise": "{:.3f}"}
    md = (f"# Total variation vs Tikhonov (issue 11)\n\nScene `{scene.name}`, images "
          f"{', '.join(f'`{i}`' for i in image_names)} (each its own data), linear model, "
          f"noise {args.noise:g} plus camera noise, seed {args.seed}; data from the full "
          f"Mueller physics on a 2x2-finer grid. Weights: discrepancy principle (noise std "
          f"only) and oracle (best s0 error over every weight solved: half-decade grids "
          f"lam {grids['lam'][0]:g}..{grids['lam'][-1]:g}, TV {grids['tv_weight'][0]:g}.."
          f"{grids['tv_weight'][-1]:g}, plus the rule's evaluations); search solves to "
          f"certified gap {search_tol:g}, lam beside TV {args.tv_lam:g}. Run took "
          f"{time.perf_counter() - t_start:.0f} s.\n\n"
          + markdown_table(rows, keys, fmt) + "\n## Ratios\n\n"
          + "\n".join(f"- {k}: {v:.4g}" if isinstance(v, float) else f"- {k}: {v}"
                      for k, v in ratios.items()) + "\n")
    write_text(md, out / "tv_regularisers.md")
    grid = []
    for image in image_names:
        truth = base[(image, "tikhonov")].image(base[(image, "tikhonov")].x_true)
        grid += [[(f"truth ({image})", truth)]
                 + [(f"{name} ({how})\nerr {err[(image, name, how)]:.3f}",
                     images[(image, name, how)]) for name in CONFIGS]
                 for how in ("discrepancy", "oracle")]
    image_grid(grid, out / "tv_regularisers.png", panel=(2.6, 2.7), vmax=scene.monitor.I_max)
    return next(r["weight_relative"] for r in rows
                if r["config"] == "tv-s0" and r["weight_rule"] == "discrepancy")




if __name__ == "__main__":
    sys.exit(main())
