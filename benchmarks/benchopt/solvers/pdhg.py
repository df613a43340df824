"""polnlos-opt's ``pdhg`` (registry backend, formulation diag-precond): preconditioned
primal-dual splitting for total variation (Chambolle-Pock with Pock-Chambolle diagonal steps and
over-relaxation), the data term through one cached factorisation, stopping on its certified
gap <= tol. Curve: its trace samples (:class:`benchmark_utils.wrappers.CallbackSolver`)."""

from benchmark_utils.wrappers import CallbackSolver


class Solver(CallbackSolver):
    name = "pdhg"
    backend = "pdhg"
