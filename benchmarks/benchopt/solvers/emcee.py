"""polnlos-opt's sampler ``emcee``: ensemble sampling with emcee (affine-invariant stretch move,
walkers kept in the Stokes set). Run once with the default benchmark's options and scheduling;
judged against the reference posterior (:class:`benchmark_utils.sampling.SamplerSolver`)."""

from benchmark_utils.sampling import SamplerSolver


class Solver(SamplerSolver):
    name = "emcee"
    backend = "emcee"
