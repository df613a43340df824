"""Dataset thesis-32: the thesis scene (30 x 30 monitor 0.5 m from a matt laminate wall) seen as 32 x 32 patches: the LTM carries almost no image, so it ranks optimisers, not images (``polnlos bench default``'s scene thesis-32; parameters in
:class:`benchmark_utils.datasets.HarnessDataset`)."""

from benchmark_utils.datasets import HarnessDataset


class Dataset(HarnessDataset):
    name = "thesis-32"
    label = "thesis-32"
