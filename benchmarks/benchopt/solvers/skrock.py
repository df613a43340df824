"""polnlos-opt's sampler ``skrock``: the preconditioned SK-ROCK proximal Langevin sampler. Run
once with the default benchmark's options and scheduling; judged against the reference
posterior (:class:`benchmark_utils.sampling.SamplerSolver`)."""

from benchmark_utils.sampling import SamplerSolver


class Solver(SamplerSolver):
    name = "skrock"
    backend = "skrock"
