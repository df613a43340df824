"""The reconstruction problem and its independent checks: one definition for every backend.

``core``: :class:`Problem` (objective, gradient, violations, optimality, gaps, image metrics,
scaling); ``constraints``: Stokes constraint sets with exact projections; ``verdict``: tiers
and the success rule; ``io``: problem files; ``assemble``: the one path from a scene (or from
photographs) to a :class:`Problem`.
"""

from .constraints import ConstraintSet, StokesCone, ThesisConstraints, make_constraints
from .core import Problem, ProblemError, ScaledProblem, spectral_norm, tikhonov_weights

from .verdict import GAP_FLOOR, TIERS, relative_gap_value, success_flags

__all__ = ["GAP_FLOOR", "TIERS", "relative_gap_value", "success_flags", "ConstraintSet", "Problem", "ProblemError", "ScaledProblem", "StokesCone",
           "ThesisConstraints", "make_constraints", "spectral_norm", "tikhonov_weights"]
