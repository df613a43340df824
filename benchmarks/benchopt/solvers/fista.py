"""polnlos-opt's ``fista`` (registry backend, formulation dual-tv-prox): FISTA on the data term
with a warm-started dual (Beck-Teboulle) prox of TV and the cone and O'Donoghue-Candes
restarts, judged and polished like admm. Curve: its trace samples
(:class:`benchmark_utils.wrappers.CallbackSolver`). Not the outside ``fista-cone``, which uses
nothing of ours."""

from benchmark_utils.wrappers import CallbackSolver


class Solver(CallbackSolver):
    name = "fista"
    backend = "fista"
