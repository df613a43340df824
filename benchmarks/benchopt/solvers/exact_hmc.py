"""polnlos-opt's sampler ``exact-hmc``: exact Hamiltonian Monte Carlo for the truncated Gaussian
posterior (Pakman & Paninski 2014). Run once with the default benchmark's options and
scheduling; judged against the reference posterior
(:class:`benchmark_utils.sampling.SamplerSolver`)."""

from benchmark_utils.sampling import SamplerSolver


class Solver(SamplerSolver):
    name = "exact-hmc"
    backend = "exact-hmc"
