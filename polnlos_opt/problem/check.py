"""The independent verdict on an answer x at an accuracy tier: the one place that says
"verified", shared by ``polnlos solve`` and ``polnlos reconstruct``.

Never the backend's own number: the gap comes from a certified reference (its objective and
its certificate, computed by :func:`polnlos_opt.bench.reference.certified_reference`) or from
the answer's own certificate (:func:`.certificate.certify`, the reduced-Newton
:func:`.certificate.polish` where it fits, and any dual point a backend offers as a hint: a
dual bound holds at every point, so a hint can tighten it but never make it wrong).

A compressed problem (:attr:`Problem.compressed`) is judged on the FULL problem: ``verified``
means its full-problem certificate (:func:`.full_certificate.certify_full`, the operator's
matvecs in one streaming pass, no n x n matrix) is within the tier; the verdict on the
compressed objective is the second, named field ``compressed_verdict``. Where the full
problem cannot be certified at the tier the result is ``unverifiable`` and says so.
"""

from __future__ import annotations

import numpy as np

from .verdict import TIERS, relative_gap_value, tier_verdicts

#: a wide (compressed) problem with more unknowns is not polished: its n x n reduced Hessian
#: would not fit (19 GB at n = 49,152)
POLISH_MAX_WIDE_N = 20_000


def _hint(p, dual_point):
    """A backend's dual point as a usable hint (problem units, finite, shape (n,)) or None."""
    if dual_point is None:
        return None
    v = np.asarray(dual_point, float).reshape(-1)
    return v if v.shape == (p.n,) and np.all(np.isfinite(v)) else None


def own_certified_gap(p, x, *, tv_dual=None, dual_point=None, polish_it: bool = True) -> float:
    """The answer's own certified relative gap on ``p``'s objective: the best dual bound of
    the Frank-Wolfe point, the partial dual at 2 (A x - y), a hinted dual point (with TV:
    :func:`.certificate.certify_at` at the hint and the TV dual) and (where
    it fits, and ``polish_it``) the polish; the bound is floored at 0 (f* >= 0: a sum of
    squares and norms)."""
    from .certificate import certify, certify_at, polish

    f = p.objective(x)
    bounds = [certify(p, x, tv_dual=tv_dual).bound]
    if not p.has_tv:  # the partial dual at 2 (A x - y): never looser than Frank-Wolfe's
        bounds.append(partial_dual_bound(p, x))
    hint = _hint(p, dual_point)
    if hint is not None and (not p.has_tv or tv_dual is not None):  # the Lagrangian bound
        bounds.append(certify_at(p, x, hint, tv_dual).bound)  # at (v, p); without TV: certify's
    if polish_it and not (p.m < p.n and p.n > POLISH_MAX_WIDE_N):  # it forms an n x n matrix
        bounds.append(polish(p, p.project(x))[1].bound)
    return relative_gap_value(f, max(max(bounds), 0.0), p.yty)


def partial_dual_bound(p, x) -> float:
    """The partial Fenchel dual bound d <= f* of ``p``'s own objective at the dual point
    2 (A x - y) (the data term dualised, the Tikhonov term and the Stokes set kept:
    :mod:`.full_certificate`), problem units; -inf where its per-pixel minimum is not closed
    form (then the Frank-Wolfe bound stands)."""
    from .full_certificate import _partial_terms

    x = np.asarray(x, float)
    h = 2.0 * p.op.rmatvec(p.A @ x - p.y)
    w = float(p.lam) * np.asarray(p.tikhonov_diag, float) ** 2
    terms, _ = _partial_terms(p, h, x, w)
    if terms is None:
        return float("-inf")
    return p.objective(x) - float(np.sum(np.asarray(terms, np.longdouble)))


def _judge(p, x, status: str, tier: str, reference, own_gap: float, viol: float) -> dict:
    """The verdict on ``p``'s own objective (dense, or the compressed one)."""
    tol = TIERS[tier]
    f = p.objective(x)
    if reference is not None and reference.get("status") == "optimal":
        gap = relative_gap_value(f, reference["objective"], p.yty)
        ref_cert = reference["certified_gap"]
        basis = (f"relative gap {gap:.2e} to the certified reference (its certified gap "
                 f"{ref_cert:.1e}, from {reference['source']})")
    else:
        gap, ref_cert = own_gap, 0.0
        basis = f"certified gap {own_gap:.2e} of the answer itself (dual bound, no reference)"
    result = tier_verdicts(status, gap, viol, ref_cert)[tier]
    if result == "unverifiable" and tier_verdicts(status, own_gap, viol, 0.0)[tier] == "success":
        # the answer's own certified gap is within the tier: that is a certificate itself
        gap, basis, result = own_gap, (f"certified gap {own_gap:.2e} of the answer itself (dual "
                                       f"bound; the reference's certified gap {ref_cert:.1e} is "
                                       f"looser)"), "success"
    if result == "success":
        reason = f"verified at the {tier} tier (tol {tol:g}): {basis}, max violation {viol:.1e}"
    elif result == "unverifiable":
        reason = (f"unverifiable at the {tier} tier (tol {tol:g}): the reference's certified gap "
                  f"{ref_cert:.1e} is looser than the tier")
    else:
        reason = _failed_reason(status, tier, tol, [(basis, gap)], viol)
    return {"result": result, "reason": reason, "relative_gap": gap, "certified_gap": own_gap}


def _failed_reason(status, tier, tol, gaps, viol) -> str:
    why = []
    if status != "optimal":
        why.append(f"the solver stopped with {status}")
    why += [f"{basis} exceeds {tol:g}" for basis, gap in gaps if not (gap <= tol)]
    if not (viol <= tol):
        why.append(f"max violation {viol:.1e} exceeds {tol:g}")
    lead = ("NOT verified: the solver claims an optimum but the independent check fails"
            if status == "optimal" else "NOT verified")
    return f"{lead} at the {tier} tier: " + "; ".join(why)


def answer_verdict(p, x, status: str, tier: str, *, reference=None, tv_dual=None,
                   dual_point=None, scene=None) -> dict:
    """The independent verdict on the answer ``x`` (claimed ``status``) at ``tier``: gap to
    the certified ``reference`` (a :func:`~polnlos_opt.bench.reference.certified_reference`
    dict, or None: the answer's own certificate), violation, ``verified`` and the reason in
    words. A compressed problem is judged on the full problem (module docstring; ``scene``
    is the scene it was built from), with ``full_certificate`` and ``compressed_verdict``."""
    tol = TIERS[tier]
    x = np.asarray(x, float)
    ref_out = None if reference is None else {
        k: reference.get(k) for k in ("status", "objective", "bound", "certified_gap", "source",
                                      "seconds", "time_limit")}
    base = {"tier": tier, "tol": tol, "reference": ref_out, "full_certificate": None,
            "compressed_verdict": None}
    if x.shape != (p.n,) or not np.all(np.isfinite(x)):
        return {**base, "verified": False, "result": "failed",
                "reason": "the answer contains NaN or Inf" if x.shape == (p.n,) else
                f"the answer has shape {x.shape}, expected ({p.n},)",
                "relative_gap": None, "certified_gap": None, "max_violation": None}
    viol = p.max_violation(x)
    own_gap = own_certified_gap(p, x, tv_dual=tv_dual, dual_point=dual_point)
    judged = _judge(p, x, status, tier, reference, own_gap, viol)
    if not p.compressed:
        return {**base, "verified": judged["result"] == "success", "result": judged["result"],
                "reason": judged["reason"], "relative_gap": judged["relative_gap"],
                "certified_gap": own_gap, "max_violation": viol}
    full, full_gap, basis = full_problem_gap(p, x, own_gap, scene)
    if full_gap <= tol and status == "optimal" and viol <= tol:
        result = "success"
        reason = (f"verified on the full problem at the {tier} tier (tol {tol:g}): {basis}, max "
                  f"violation {viol:.1e}")
    elif status != "optimal" or not (viol <= tol) or judged["result"] == "failed":
        result = "failed"
        reason = _failed_reason(status, tier, tol, [(basis, full_gap)], viol)
        if judged["result"] == "failed":
            reason += f" (on the compressed objective: {judged['reason']})"
    else:
        result = "unverifiable"
        reason = (f"unverifiable on the full problem at the {tier} tier (tol {tol:g}): {basis} "
                  f"exceeds the tier; on the compressed objective: {judged['reason']}")
    return {**base, "verified": result == "success", "result": result, "reason": reason,
            "relative_gap": full_gap, "certified_gap": full_gap, "max_violation": viol,
            "full_certificate": full, "compressed_verdict": judged}


def full_problem_gap(p, x, own_gap: float, scene) -> tuple[dict, float, str]:
    """(record, bound on the full problem's relative gap, basis in words) of a compressed
    problem's answer: the smaller of the full-problem certificate (needs the scene and the
    full data) and the norm bound :func:`.certificate.full_problem_bound` of the independent
    compressed gap (probability >= 1 - 10^-n_test), either one when only it exists."""
    from .certificate import full_problem_bound
    from .full_certificate import FullProblemUnavailable, certify_full

    record = {}
    options = []
    try:
        cert = certify_full(p, x, scene)
        record.update(cert.as_dict())
        options.append((cert.certified_gap,
                        f"the full-problem certified gap {cert.certified_gap:.2e} ({cert.kind} "
                        f"bound, {cert.passes} pass over A's blocks)"))
    except FullProblemUnavailable as e:
        record["unavailable"] = str(e)
    norm = full_problem_bound(p, x, own_gap) if np.isfinite(own_gap) else None
    if norm is not None:
        record["norm_bound"] = norm["full_gap_bound"]
        record["norm_bound_probability"] = norm["probability"]
        options.append((norm["full_gap_bound"],
                        f"the norm bound {norm['full_gap_bound']:.2e} on the full gap (from the "
                        f"compressed certified gap {own_gap:.1e} and ||A - U S V^T|| <= "
                        f"{norm['error_bound']:.2e}, probability {norm['probability']:.10g})"))
    if not options:
        return record, float("inf"), (f"no bound on the full problem ({record.get('unavailable')})")
    gap, basis = min(options, key=lambda o: o[0])
    if "unavailable" in record:
        basis += f" (no full-problem certificate: {record['unavailable']})"
    record["full_gap"] = gap
    return record, gap, basis


__all__ = ["POLISH_MAX_WIDE_N", "answer_verdict", "full_problem_gap", "own_certified_gap",
           "partial_dual_bound"]
