"""Why the benchmark's tiny-3x3 sampler runs are "calibrated: false" (issue 23): the likelihood
(one scalar sigma against the camera's per-entry noise, whitened), the truth on the set's
boundary (black level 0: the smiley's black pixels have s0 = 0 exactly) and the model
mismatch of honest data, separated.

The benchmark's tiny-3x3 problems (3 x 3 monitor, 8 x 8 patches, camera noise + 0.1% Gaussian,
relative Tikhonov 1e-5, exact set), for both models and black levels, with y from the full
physics (``data="physics"``, the benchmark's) or from the inverting LTM itself
(``data="model"``: no mismatch), each sampled by cone-gibbs (4 chains) under the scalar
sigma = rms(std) and under the whitened per-entry likelihood, over ``--seeds`` noise seeds:
coverage of the fixed truth by the 90% (and 50/95%) highest-density intervals, averaged over
seeds, and mean((A x_true - y) / std)^2 (1 when the noise model explains the residual of
the truth; the model mismatch adds to it).

Part 2: the likelihood alone, in closed form: x from the untruncated Gaussian prior,
y = A x + std e with the camera's per-entry std, z = (mu(y) - x) / sd per unknown over
``--replicates`` draws; mean z^2 is 1 for a calibrated Gaussian posterior.

    python experiments/calibration_tiny3x3.py [--seeds 8] [--draws 1500]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import forward  # noqa: E402
from common import dump_json, markdown_table, write_table, write_text  # noqa: E402
from polnlos_opt.problem.spec import ProblemSpec  # noqa: E402
from polnlos_opt.uq import build_posterior, run_uq  # noqa: E402
from polnlos_opt.uq.posterior import WEAK_PRIOR_STD  # noqa: E402

RESULTS = Path(__file__).resolve().parents[1] / "results" / "uq"


def tiny3x3(black_level: float) -> forward.Scene:
    """The benchmark's tiny-3x3 scene (polnlos_opt/bench/benchmarks/default.toml)."""
    return forward.load_scene("tiny").with_changes(
        monitor={"rows": 3, "cols": 3, "pixel_pitch": 0.08, "black_level": black_level},
        camera={"patches": (8, 8)})


def coverage_rows(seeds: int, draws: int) -> list[dict]:
    rows = []
    for model in ("linear", "intensity"):
        for bl in (0.0, 0.07):
            scene = tiny3x3(bl)
            for data in ("physics", "model"):
                spec = ProblemSpec(scene=scene, model=model, weight=1e-5, noise=0.001,
                                   camera_noise=True, data=data)
                problems = [spec.replace(seed=s).build() for s in range(seeds)]
                chi = float(np.mean([np.mean(((p.A @ p.x_true - p.y) / p.noise_std) ** 2)
                                     for p in problems]))
                for lik in ("scalar", "whitened"):
                    t0 = time.perf_counter()
                    covs, conv = [], 0
                    for p in problems:
                        post = build_posterior(p, p.meta["noise_sigma"] if lik == "scalar"
                                               else None)
                        res = run_uq(post, "cone-gibbs", n_samples=draws, seed=0)
                        d = res.diagnostics.as_dict()
                        covs.append([d["coverage"][lv] for lv in (0.5, 0.9, 0.95)])
                        conv += bool(d["converged"])
                    covs = np.array(covs)
                    row = {"model": model, "black_level": bl, "data": data, "likelihood": lik,
                           "seeds": seeds, "converged": conv, "coverage_50": covs[:, 0].mean(),
                           "coverage_90": covs[:, 1].mean(), "coverage_95": covs[:, 2].mean(),
                           "coverage_90_min": covs[:, 1].min(),
                           "coverage_90_max": covs[:, 1].max(), "residual_over_noise": chi,
                           "std_ratio": float(problems[0].noise_std.max()
                                              / problems[0].noise_std.min()),
                           "seconds": time.perf_counter() - t0}
                    rows.append(row)
                    print(row, flush=True)
    return rows


def closed_form_rows(replicates: int) -> list[dict]:
    rows = []
    for model in ("linear", "intensity"):
        p = ProblemSpec(scene=tiny3x3(0.07), model=model, weight=1e-05, noise=0.001,
                        camera_noise=True, seed=0, data="model").build()
        prior = p.lam * p.tikhonov_diag ** 2 / p.meta["noise_sigma"] ** 2
        prior = prior + np.where(prior == 0, 1.0 / (WEAK_PRIOR_STD * p.I_max) ** 2, 0.0)
        for lik, sigma in (("scalar", p.meta["noise_sigma"]), ("whitened", None)):
            rng = np.random.default_rng(0)
            post = build_posterior(p, sigma)
            X = rng.standard_normal((replicates, p.n)) / np.sqrt(prior)
            Y = X @ p.A.T + p.noise_std * rng.standard_normal((replicates, p.m))
            Yl = Y / p.noise_std if lik == "whitened" else Y
            MU = np.linalg.solve(post.target.precision,
                                 (Yl @ post.problem.A).T / post.sigma ** 2).T
            z2 = np.mean((MU - X) ** 2 / np.diag(post.target.cov), axis=0)
            rows.append({"model": model, "likelihood": lik, "replicates": replicates,
                         "mean_z2": float(z2.mean()), "min_z2": float(z2.min()),
                         "max_z2": float(z2.max()), "sd_of_mean_z2": float(np.sqrt(2 / replicates))})
            print(rows[-1], flush=True)
    return rows


def report(cov, closed, argv) -> str:
    return "\n".join([
        "# Calibration of the tiny-3x3 posteriors: likelihood, boundary truth, model mismatch", "",
        "`python experiments/calibration_tiny3x3.py " + " ".join(argv) + "` (load average "
        + ", ".join(f"{v:.1f}" for v in os.getloadavg()) + " at the end)", "",
        "## 1. Coverage of the fixed truth (cone-gibbs, mean over noise seeds)", "",
        "`residual_over_noise` = mean((A x_true - y) / std)^2: 1 when the noise model explains "
        "the truth's residual.", "",
        markdown_table(cov, ["model", "black_level", "data", "likelihood", "converged",
                             "coverage_50", "coverage_90", "coverage_95", "coverage_90_min",
                             "coverage_90_max", "residual_over_noise", "std_ratio"],
                       {k: "{:.3f}" for k in ("coverage_50", "coverage_90", "coverage_95",
                                              "coverage_90_min", "coverage_90_max",
                                              "residual_over_noise", "std_ratio")}),
        "## 2. The likelihood alone (closed form, Gaussian part, truth from the prior)", "",
        "mean over replicates of ((mu(y) - x) / sd)^2 per unknown; 1 is calibrated.", "",
        markdown_table(closed, list(closed[0]), {k: "{:.3f}" for k in (
            "mean_z2", "min_z2", "max_z2", "sd_of_mean_z2")})])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--draws", type=int, default=1500, help="cone-gibbs draws per chain")
    ap.add_argument("--replicates", type=int, default=4000, help="closed-form part")
    ap.add_argument("--out", default=str(RESULTS))
    argv = sys.argv[1:] if argv is None else list(argv)
    args = ap.parse_args(argv)
    cov = coverage_rows(args.seeds, args.draws)
    closed = closed_form_rows(args.replicates)
    out = Path(args.out)
    write_table(cov, out / "calibration_tiny3x3.csv")
    write_table(closed, out / "calibration_tiny3x3_closed_form.csv")
    dump_json({"coverage": cov, "closed_form": closed}, out / "calibration_tiny3x3.json")
    write_text(report(cov, closed, argv), out / "calibration_tiny3x3.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
