"""Dataset glossy-close-tv: glossy-close with a 20 x 20 monitor of the same size seen as
30 x 30 patches, regularised by total variation of s0 (``polnlos bench default``'s TV scene).
``weight`` is the relative TV weight or the rule that picks it (default quasi-optimality on
1e-7..1e-4 at decade steps, as the default benchmark: admm search solves, run once when the
problem is built, never timed); the small Tikhonov term beside TV is the harness's
``TV_LAM``."""

from benchmark_utils.datasets import HarnessDataset


class Dataset(HarnessDataset):
    name = "glossy-close-tv"
    label = "glossy-close-tv"
    parameters = {"model": ["linear"], "black_level": [0.0], "noise": [1e-3], "seed": [0],
                  "weight": ["quasi-optimality"]}
