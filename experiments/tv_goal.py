"""Issue 21's goal: the default weight rule (quasi-optimality) for TV on s0, on converged search
solves, against the oracle; glossy-close, noise 1e-3 plus camera noise, one seed per image.

The same path as ``polnlos solve --regulariser tv`` (:func:`~polnlos_opt.problem.regularisation.
choose_weight` over :class:`~polnlos_opt.solvers.weight_search.WeightSearch` on the default TV
grid), except that each search solve is capped by iterations (``--max-iter``, certified gap
1e-4) instead of wall time, so a loaded machine cannot leave the curve inexact. Writes
``tv_goal.json`` into ``--out``.
"""

from __future__ import annotations

import json
import sys
import time

import forward
from polnlos_opt.problem.spec import ProblemSpec
from polnlos_opt.problem.regularisation import DEFAULT_GRIDS, choose_weight
from polnlos_opt.problem.weights import reweighted
from polnlos_opt.solvers.weight_search import WeightSearch

from common import RESULTS, parser, write_text


def main(argv=None) -> int:
    ap = parser(__doc__.splitlines()[0])
    ap.set_defaults(scene="glossy-close", out=str(RESULTS / "tv"))
    ap.add_argument("--images", default="smiley,bar")
    ap.add_argument("--noise", type=float, default=1e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-iter", type=int, default=20000)
    args = ap.parse_args(argv)
    scene = forward.load_scene("glossy-close-tiny" if args.quick else args.scene)
    grid = (1e-6, 1e-4, 3) if args.quick else DEFAULT_GRIDS["tv_weight"]
    rows = []
    for image in [i for i in args.images.split(",") if i]:
        t0, c0 = time.perf_counter(), time.process_time()
        p = ProblemSpec(scene, model="linear", image=image, noise=args.noise, seed=args.seed,
                        regulariser="tv", weight=grid[1], lam=1e-7).build()
        search = WeightSearch("tv_weight", time_limit=1e6, max_iter=args.max_iter)
        rule = choose_weight(p, "tv_weight", "quasi-optimality", search, grid)
        oracle = choose_weight(p, "tv_weight", "oracle", search, grid)
        rows.append({"image": image, "rule_weight": rule.weight,
                     "rule_error": reweighted(p, "tv_weight", rule.weight).relative_error(rule.x),
                     "oracle_weight": oracle.weight, "oracle_error": min(oracle.errors),
                     "weights": rule.weights, "criterion": rule.summary()["criterion"],
                     "errors": oracle.errors, "statuses": search.statuses(),
                     "wall_seconds": time.perf_counter() - t0,
                     "cpu_seconds": time.process_time() - c0})
        print(f"{image}: rule {rule.weight:.3g} err {rows[-1]['rule_error']:.4f}; oracle "
              f"{oracle.weight:.3g} err {rows[-1]['oracle_error']:.4f}", flush=True)
    write_text(json.dumps({"scene": scene.name, "noise": args.noise, "seed": args.seed,
                           "rows": rows}, indent=1) + "\n", __import__("pathlib").Path(args.out)
               / "tv_goal.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
