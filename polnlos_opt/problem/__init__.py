"""The reconstruction problem and its independent checks: one definition for every backend.

``core``: :class:`Problem` (objective, gradient, violations, optimality, gaps, image metrics,
scaling); ``operator``: the data operator A (dense, sparse or compressed); ``constraints``:
Stokes constraint sets with exact projections; ``verdict``: tiers and the success rule;
``io``: problem files; ``assemble``: the one path from a scene (or from
photographs) to a :class:`Problem`. Names load on first use, so the light ``verdict`` can be
imported without scipy.
"""

from forward.lazy import lazy_getattr

_EXPORTS = {
    "ConstraintSet": "constraints", "StokesCone": "constraints",
    "ThesisConstraints": "constraints", "make_constraints": "constraints",
    "Problem": "core", "ProblemError": "core", "ScaledProblem": "core",
    "tikhonov_weights": "core", "DataOperator": "operator", "spectral_norm": "operator",
    "GAP_FLOOR": "verdict", "TIERS": "verdict", "relative_gap_value": "verdict",
    "success_flags": "verdict",
}

__all__ = sorted(_EXPORTS)


__getattr__ = lazy_getattr(__name__, _EXPORTS)
