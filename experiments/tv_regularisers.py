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
tol 1e-8, its certified gap computed afterwards), times in seconds (build included).
Writes ``tv_regularisers.{csv,md,png}`` into ``--out``.
"""

from __future__ import annotations

import sys
import time

import numpy as np

import forward
from polnlos_opt import backends as solvers
from polnlos_opt.problem.assemble import make_problem
from polnlos_opt.problem.weights import discrepancy_weight, reweighted

from common import markdown_table, save_figure, write_table, write_text, parser

CONFIGS = {  # name -> (backend, constraints, weight kind, TV components)
    "thesis": ("admm-thesis", "thesis", "lam", None),
    "tikhonov": ("admm", "exact", "lam", None),
    "tv-s0": ("admm", "exact", "tv_weight", ("s0",)),
    "tv-s012": ("admm", "exact", "tv_weight", ("s0", "s1", "s2")),
}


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
        key = (constraints, comps is not None)
        tv_kw = {"tv_weight": 1e-3, "tv_components": comps} if comps else {}
        p0 = make_problem(scene, "linear", image=image, noise=args.noise, seed=args.seed,
                          lam=args.tv_lam if comps else 1e-4, constraints=constraints, **tv_kw)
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


def main(argv=None) -> int:
    ap = parser(__doc__.splitlines()[0])
    ap.set_defaults(scene="glossy-close")
    ap.add_argument("--noise", type=float, default=1e-3)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--tv-lam", type=float, default=1e-7, help="relative lam beside TV")
    ap.add_argument("--speed-scene", default="thesis", help="scene of the admm/Clarabel timing")
    ap.add_argument("--images", default="smiley,bar",
                    help="comma-separated test images (forward.images.IMAGE_NAMES), each its own data")
    ap.add_argument("--search-tol", type=float, default=1e-4,
                    help="certified gap of each weight-search solve")
    args = ap.parse_args(argv)
    scene = forward.load_scene("glossy-close-tiny" if args.quick else args.scene)
    speed_scene = forward.load_scene("glossy-close-tiny" if args.quick else args.speed_scene)
    grids = {"lam": np.logspace(-9, -4, 3 if args.quick else 6),
             "tv_weight": np.logspace(-6, -3, 3 if args.quick else 7)}
    search_tol, limit, rtol, max_iter = ((1e-4, 5.0, 0.5, 500) if args.quick
                                         else (args.search_tol, 30.0, 0.1, 20000))
    base = {}
    rows, images = [], {}
    t_start = time.perf_counter()
    image_names = ["smiley"] if args.quick else [i for i in args.images.split(",") if i]
    for image in image_names:
        rows += run_configs(scene, image, args, grids, (search_tol, limit, rtol, max_iter),
                            base, images)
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

    # speed: admm vs Clarabel on the TV problem at the rule's weight
    w_tv = next(r["weight_relative"] for r in rows
                if r["config"] == "tv-s0" and r["weight_rule"] == "discrepancy")  # first image
    sp = make_problem(speed_scene, "linear", noise=args.noise, seed=args.seed, lam=args.tv_lam,
                      tv_weight=w_tv)
    _ = sp.scaled.gram
    ref = solvers.run(sp, "clarabel", solvers.SolverOptions(time_limit=600, trace=False))
    fast = solvers.run(sp, "admm", solvers.SolverOptions(tol=1e-6, time_limit=120, trace=False))
    speed = {"speed_scene": speed_scene.name, "speed_n": sp.n, "tv_relative": w_tv,
             "clarabel_status": ref.status, "clarabel_seconds": ref.solve_seconds + ref.build_seconds,
             "clarabel_certified_gap": ref.info.get("certified_gap"),
             "admm_status": fast.status, "admm_seconds": fast.solve_seconds + fast.build_seconds,
             "admm_certified_gap": fast.info.get("certified_gap"),
             "admm_gap_to_clarabel": sp.relative_gap(fast.x, ref.objective),
             "admm_iterations": fast.iterations}
    ip = solvers.run(sp, "ipopt", solvers.SolverOptions(tol=1e-8, time_limit=120, trace=False))
    speed.update({"ipopt_status": ip.status, "ipopt_seconds": ip.solve_seconds + ip.build_seconds,
                  "ipopt_certified_gap": sp.certified_gap(ip.x) if np.all(np.isfinite(ip.x))
                  else float("nan"), "ipopt_iterations": ip.iterations})
    speed["time_ratio_admm_to_clarabel"] = speed["admm_seconds"] / speed["clarabel_seconds"]
    for k, v in {**ratios, **speed}.items():
        print(f"{k}: {v:.4g}" if isinstance(v, float) else f"{k}: {v}")
    for r in rows:
        r.update(scene=scene.name, noise=args.noise, seed=args.seed)
    out = __import__("pathlib").Path(args.out)
    write_table(rows + [{"config": "speed", **speed}, {"config": "ratios", **ratios}],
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
                      for k, v in ratios.items())
          + f"\n\n## admm vs Clarabel on a TV problem (`{speed_scene.name}`, n = {sp.n})\n\n"
          + "\n".join(f"- {k}: {v:.4g}" if isinstance(v, float) else f"- {k}: {v}"
                      for k, v in speed.items()) + "\n")
    write_text(md, out / "tv_regularisers.md")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    pairs = [(image, how) for image in image_names for how in ("discrepancy", "oracle")]
    fig, axes = plt.subplots(len(pairs), len(CONFIGS) + 1,
                             figsize=(2.6 * (len(CONFIGS) + 1), 2.7 * len(pairs)), squeeze=False)
    for row_i, (image, how) in enumerate(pairs):
        truth = base[(image, "tikhonov")].image(base[(image, "tikhonov")].x_true)
        axes[row_i, 0].imshow(truth, cmap="gray", vmin=0, vmax=scene.monitor.I_max)
        axes[row_i, 0].set_title(f"truth ({image})", fontsize=8)
        for j, name in enumerate(CONFIGS, start=1):
            axes[row_i, j].imshow(images[(image, name, how)], cmap="gray", vmin=0,
                                  vmax=scene.monitor.I_max)
            axes[row_i, j].set_title(f"{name} ({how})\nerr {err[(image, name, how)]:.3f}",
                                     fontsize=8)
    for a in axes.ravel():
        a.set_xticks([]), a.set_yticks([])
    fig.tight_layout()
    save_figure(fig, out / "tv_regularisers.png")
    plt.close(fig)
    return 0


if __name__ == "__main__":
    sys.exit(main())
