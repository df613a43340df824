"""Dataset tiny-3x3: the tiny scene with a 3 x 3 monitor seen as 8 x 8 patches (27 unknowns
linear, 9 intensity): the default benchmark's sampler scene, where every sampler runs and an
exact sampler gives the reference posterior in seconds (``polnlos bench default``'s scene
tiny-3x3; parameters in :class:`benchmark_utils.datasets.HarnessDataset`)."""

from benchmark_utils.datasets import HarnessDataset


class Dataset(HarnessDataset):
    name = "tiny-3x3"
    label = "tiny-3x3"
    parameters = {**HarnessDataset.parameters, "model": ["linear", "intensity"]}
