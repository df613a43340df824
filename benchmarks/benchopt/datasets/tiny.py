"""Dataset tiny: the built-in tiny scene: an 8 x 8 monitor seen as 12 x 12 wall patches (192 unknowns in the linear model); seconds per solve (``polnlos bench default``'s scene tiny; parameters in
:class:`benchmark_utils.datasets.HarnessDataset`)."""

from benchmark_utils.datasets import HarnessDataset


class Dataset(HarnessDataset):
    name = "tiny"
    label = "tiny"
