"""Dataset glossy-close: the thesis monitor 0.25 m from a gloss-enamelled panel, 40 x 40 patches: a blurred mirror image on the wall, recognisable Tikhonov reconstructions (2,700 unknowns) (``polnlos bench default``'s scene glossy-close; parameters in
:class:`benchmark_utils.datasets.HarnessDataset`)."""

from benchmark_utils.datasets import HarnessDataset


class Dataset(HarnessDataset):
    name = "glossy-close"
    label = "glossy-close"
