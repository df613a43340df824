"""Issue 21: where the glossy-close smiley's TV error floor (0.154-0.174, goal 0.15) comes from.

Each variant removes one candidate cause from the honest configuration (glossy-close, smiley,
linear model, TV on s0, lam 1e-7 beside it, camera noise plus Gaussian noise 1e-3 of the peak
s0, data from the full Mueller physics on a 2 x 2-finer grid):

* ``honest``: the configuration itself (the floor);
* ``noise-free``: the same physics data without camera or Gaussian noise;
* ``model-data``: y = A x_true + the same noise, A the inverting LTM (no model mismatch);
* ``model-data-noise-free``: y = A x_true exactly: what regularisation and the null space
  of A alone leave;
* ``fine-inversion``: the inverting LTM computed on the data's 2 x 2-finer grid (every
  sub-pixel and sub-patch, averaged back to the 30 x 30 unknowns and 40 x 40 patches as the
  simulation does: :func:`forward.fine_ltm.build_subdivided_ltm`), honest noise: the
  discretisation share of the mismatch removed (the model is then the data's own: an
  inverse crime, a measurement of the cause only);
* ``fine-inversion-noise-free``: the same without noise;
* ``tv-s012``: TV on s0, s1 and s2 (one weight), honest data;
* ``honest-data4``: ``honest`` with data simulated on a 4 x 4-finer grid;
* ``ltm-subdivide-2``: the model change tested honestly: the inverting LTM integrated over
  2 x 2 sub-pixels and sub-patches (:func:`forward.fine_ltm.build_subdivided_ltm`), the data
  from the 4 x 4-finer physics (so the model is not the data's own), honest noise;
* ``known-angle``: the polarisation direction shared by every pixel and known (the
  ``known-angle`` model: one unknown per pixel, s1 and s2 fixed multiples of s0), TV on s0,
  honest data. A model change, not a tuning: it uses what the scene states about the monitor.

For every variant and seed the TV weight is chosen by quasi-optimality (the toolkit's default
rule, no truth) and by the oracle (best s0 error over the grid, the truth's yardstick), on the
same grid (``--grid``, default 1e-8..1e-4, 9 weights), search solves by admm to a certified gap
1e-4 capped at ``--solve-time-limit`` s (statuses recorded). The model mismatch
||A x_true - y_clean|| / ||y_clean|| of each variant is recorded. Writes
``tv_floor.{csv,md}`` into ``--out`` (default results/tv/).
"""

from __future__ import annotations

import sys
import time

import numpy as np

import forward
from forward.select import select_model
from forward.fine_ltm import build_subdivided_ltm
from polnlos_opt.problem.assemble import assemble_problem, clean_physics_data
from polnlos_opt.problem.spec import ProblemSpec
from polnlos_opt.problem.regularisation import choose_weight, grid_weights, parse_grid
from polnlos_opt.problem.weights import reweighted
from polnlos_opt.solvers.weight_search import SEARCH_WALL_GUARD, WeightSearch

from common import RESULTS, markdown_table, parser, write_table, write_text

VARIANTS = ("honest", "noise-free", "model-data", "model-data-noise-free", "fine-inversion",
            "fine-inversion-noise-free", "tv-s012", "known-angle", "honest-data4",
            "ltm-subdivide-2")


def variant_problem(name: str, scene, image: str, seed: int, noise: float, tv_hi: float,
                    fine_ltm):
    """The base problem (TV weight ``tv_hi``) of variant ``name`` (module docstring)."""
    quiet = name.endswith("noise-free")
    spec = ProblemSpec(scene, model="linear", image=image, seed=seed,
                       noise=0.0 if quiet else noise, camera_noise=False if quiet else None,
                       weight=tv_hi, lam=1e-7,
                       regulariser="tv-s012" if name == "tv-s012" else "tv")
    if name == "known-angle":
        return spec.replace(model="known-angle").build()
    if name == "honest-data4":
        return spec.replace(subdivide=4).build()
    if name == "ltm-subdivide-2":
        return spec.replace(subdivide=4).build(ltm=fine_ltm)
    if name.startswith("model-data"):
        return spec.replace(data="model").build()
    honest = spec.build()
    if not name.startswith("fine-inversion"):
        return honest
    y_model_fine = fine_ltm.dense() @ honest.x_true
    p = assemble_problem(scene, select_model(scene, "linear"), fine_ltm, honest.y, lam=1e-7,
                         x_true=honest.x_true, noise_std=honest.noise_std,
                         meta={k: honest.meta[k] for k in ("image", "noise", "camera_noise",
                                                           "seed", "data")},
                         tv_weight=tv_hi, tv_components=("s0",))
    sim = clean_physics_data(scene, image, fine_ltm.n_out, 2, "exact")
    y_clean = sim.y_clean - sim.ambient
    p.meta["model_mismatch"] = float(np.linalg.norm(y_model_fine - y_clean)
                                     / np.linalg.norm(y_clean))
    return p


def main(argv=None) -> int:
    ap = parser(__doc__.splitlines()[0])
    ap.set_defaults(scene="glossy-close", out=str(RESULTS / "tv"))
    ap.add_argument("--image", default="smiley")
    ap.add_argument("--noise", type=float, default=1e-3)
    ap.add_argument("--seeds", default="1")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--grid", default="1e-8,1e-4,9", help="lo,hi,count of relative TV weights")
    ap.add_argument("--solve-time-limit", type=float, default=SEARCH_WALL_GUARD,
                    help="wall-clock guard per search solve (they stop by iterations)")
    args = ap.parse_args(argv)
    variants = [v for v in args.variants.split(",") if v]
    bad = sorted(set(variants) - set(VARIANTS))
    if bad:
        raise SystemExit(f"error: --variants: unknown {bad}; choose from {list(VARIANTS)}")
    scene = forward.load_scene("glossy-close-tiny" if args.quick else args.scene)
    seeds = [1] if args.quick else [int(s) for s in args.seeds.split(",") if s]
    grid = (1e-6, 1e-4, 3) if args.quick else parse_grid(args.grid)
    limit = 5.0 if args.quick else args.solve_time_limit
    out = __import__("pathlib").Path(args.out)
    fine_ltm = None
    if any(v.startswith("fine-inversion") or v == "ltm-subdivide-2" for v in variants):
        t = time.perf_counter()
        fine_ltm = build_subdivided_ltm(scene, "linear", 2)
        print(f"fine inversion LTM {fine_ltm.shape} in {time.perf_counter() - t:.0f} s", flush=True)
    rows = []
    t_all = time.perf_counter()
    for seed in seeds:
        for name in variants:
            t0 = time.perf_counter()
            p = variant_problem(name, scene, args.image, seed, args.noise, grid[1], fine_ltm)
            _ = p.scaled.gram
            search = WeightSearch("tv_weight", time_limit=limit)
            rule = choose_weight(p, "tv_weight", "quasi-optimality", search, grid)
            oracle = choose_weight(p, "tv_weight", "oracle", search, grid)
            err_rule = reweighted(p, "tv_weight", rule.weight).relative_error(rule.x)
            truth_res = float(np.sum((p.A @ p.x_true - p.y) ** 2))
            noise_energy = float(np.sum(p.noise_std ** 2)) if p.noise_std is not None else 0.0
            rows.append({"variant": name, "seed": seed, "model": p.meta["model"],
                         "data": p.meta.get("data"), "n": p.n,
                         "model_mismatch": p.meta["model_mismatch"],
                         "truth_residual_over_noise": truth_res / noise_energy
                         if noise_energy > 0 else float("nan"),
                         "oracle_weight": oracle.weight, "oracle_error": min(oracle.errors),
                         "rule_weight": rule.weight, "rule_error": err_rule,
                         "errors": " ".join(f"{e:.4f}" for e in oracle.errors),
                         "statuses": ",".join(search.statuses()),
                         "seconds": time.perf_counter() - t0})
            print(f"{name} seed {seed}: oracle {oracle.weight:.3g} err {min(oracle.errors):.4f}; "
                  f"quasi-opt {rule.weight:.3g} err {err_rule:.4f}; mismatch "
                  f"{p.meta['model_mismatch']:.2e}; {time.perf_counter() - t0:.0f} s "
                  f"{search.statuses()}", flush=True)
            write_table(rows, out / "tv_floor.csv")
    keys = ["variant", "seed", "model", "data", "model_mismatch", "truth_residual_over_noise",
            "oracle_weight", "oracle_error", "rule_weight", "rule_error", "statuses", "seconds"]
    fmt = {"model_mismatch": "{:.2e}", "truth_residual_over_noise": "{:.3f}",
           "oracle_weight": "{:.3g}", "oracle_error": "{:.4f}", "rule_weight": "{:.3g}",
           "rule_error": "{:.4f}", "seconds": "{:.0f}"}
    write_text(f"# TV error floor on {scene.name} ({args.image}), issue 21\n\n"
               f"Grid {', '.join(f'{w:.3g}' for w in grid_weights(grid))}; noise {args.noise:g} "
               f"plus camera noise where not noise-free; run took "
               f"{time.perf_counter() - t_all:.0f} s.\n\n" + markdown_table(rows, keys, fmt),
               out / "tv_floor.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
