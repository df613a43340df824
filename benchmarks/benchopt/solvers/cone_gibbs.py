"""polnlos-opt's sampler ``cone-gibbs``: blocked Gibbs sampling (exact HMC on the s0 block, exact
per-pixel draws of the polarisation given s0). Run once with the default benchmark's options
and scheduling; judged against the reference posterior
(:class:`benchmark_utils.sampling.SamplerSolver`)."""

from benchmark_utils.sampling import SamplerSolver


class Solver(SamplerSolver):
    name = "cone-gibbs"
    backend = "cone-gibbs"
