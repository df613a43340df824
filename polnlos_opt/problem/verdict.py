"""The one definition of a relative gap, the accuracy tiers and the success rule.

Used by :class:`~polnlos_opt.problem.core.Problem`, every backend that stops on a gap, the
benchmark harness and the experiments, so a verdict means the same everywhere.
"""

from __future__ import annotations

import math

import numpy as np

#: relative gaps divide by max(|f_ref|, GAP_FLOOR * y^T y) so a near-zero optimum cannot blow up
GAP_FLOOR = 1e-9
#: qpbenchmark's tiers: tolerance on the relative gap and on the max violation (relative to I_max)
TIERS = {"low": 1e-3, "mid": 1e-6, "high": 1e-9}


def relative_gap_value(f: float, f_ref, yty: float) -> float:
    """(f - f_ref) / max(|f_ref|, GAP_FLOOR * yty); NaN without a finite f and f_ref.

    Negative means f is below the reference (the reference was not optimal).
    """
    if f_ref is None or not math.isfinite(f_ref) or not math.isfinite(f):
        return float("nan")
    return (f - f_ref) / max(abs(f_ref), GAP_FLOOR * yty, np.finfo(float).tiny)


def success_flags(status: str, gap, violation) -> dict:
    """qpbenchmark's rule at every tier: claimed optimal AND gap and violation within tol."""
    ok = status == "optimal" and gap is not None and violation is not None and \
        math.isfinite(gap) and math.isfinite(violation)
    return {t: bool(ok and gap <= tol and violation <= tol) for t, tol in TIERS.items()}


def tier_verdicts(status: str, gap, violation, certified_gap) -> dict:
    """Per tier: "success" (claimed optimal, gap and violation within tol), "failed", or
    "unverifiable" when the tier is tighter than the reference's certified gap (a gap to a
    reference is only known to within that reference's certificate). Without a certified
    reference every tier is "unverifiable"."""
    flags = success_flags(status, gap, violation)
    ok_cert = certified_gap is not None and math.isfinite(certified_gap)
    out = {}
    for tier, tol in TIERS.items():
        if not ok_cert or certified_gap > tol:
            out[tier] = "unverifiable"
        else:
            out[tier] = "success" if flags[tier] else "failed"
    return out


__all__ = ["GAP_FLOOR", "TIERS", "relative_gap_value", "success_flags", "tier_verdicts"]
