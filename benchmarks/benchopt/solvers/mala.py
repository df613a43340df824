"""polnlos-opt's sampler ``mala``: MALA, the Metropolis-adjusted proximal Langevin sampler. Run
once with the default benchmark's options and scheduling; judged against the reference
posterior (:class:`benchmark_utils.sampling.SamplerSolver`)."""

from benchmark_utils.sampling import SamplerSolver


class Solver(SamplerSolver):
    name = "mala"
    backend = "mala"
