"""What the problem-building commands print and write beside their answer: the regulariser
and its weight (the rule's curve when a rule chose it: :func:`rule_fields`, :func:`print_rule`,
:func:`write_rule`) and what a compressed problem's verdict rests on
(:func:`compression_summary`)."""

from __future__ import annotations

from pathlib import Path



def rule_fields(p) -> dict:
    """The regulariser and weight of ``p`` for text and --json output (the rule's curve,
    ``meta["weight_rule_curve"]``, when a rule chose the weight)."""
    return {"regulariser": p.meta.get("regulariser"),
            "weight_rule": p.meta.get("weight_rule"),
            "weight": p.meta.get("weight_relative"),
            "weight_rule_seconds": p.meta.get("weight_rule_seconds"),
            "rule": p.meta.get("weight_rule_curve")}


def print_rule(fields: dict) -> None:
    """The chosen weight and, for a rule, its criterion over the weights tried."""
    if fields.get("regulariser") is None:
        return
    rule = fields.get("rule")
    if rule is None:
        print(f"regulariser {fields['regulariser']}, weight {fields['weight']:.4g} (given)")
        return
    print(f"regulariser {fields['regulariser']}, weight {rule['weight']:.4g} chosen by "
          f"{rule['label']} in {rule['seconds']:.1f} s ({rule['solves']} search solves, "
          f"{'interior' if rule['interior'] else 'AT AN END of the grid'}; statuses "
          f"{','.join(rule['statuses'])})")
    if any(st != "optimal" for st in rule["statuses"]):
        print("  warning: some search solves stopped at a limit: the criterion below is "
              "inexact (give a larger --time-limit, or none)")
    print(f"  {'weight':>10s}  {rule['rule']}: {rule['criterion_name']}")
    for w, c in zip(rule["weights"], rule["criterion"]):
        mark = "  <- chosen" if w == rule["weight"] else ""
        print(f"  {w:10.3g}  {'' if c is None else f'{c:.4g}'}{mark}")


def write_rule(out_dir, fields: dict) -> list:
    """weight_rule.json and weight_rule.png (the rule's criterion over the weights tried) in
    ``out_dir`` when a rule chose the weight; returns the paths written."""
    from ..problem.regularisation import plot_rule
    from ..outputs import atomic_write
    from .jsonio import dumps

    rule = fields.get("rule")
    if rule is None:
        return []
    out = Path(out_dir)
    atomic_write(out / "weight_rule.json", dumps(fields, indent=1))  # NaN (a sampler's ESS): null
    plot_rule(rule, out / "weight_rule.png",
              f"{fields['regulariser']}: {rule['label']}, chosen {rule['weight']:.3g}")
    return [str(out / "weight_rule.json"), str(out / "weight_rule.png")]


def compression_summary(p, verdict: dict | None = None) -> dict | None:
    """What a compressed problem's verdict rests on: rank, the a-posteriori bound, the
    compression's warning (a sketch capped by memory lowers the rank) and, from an
    independent ``verdict`` (:func:`polnlos_opt.problem.check.answer_verdict`), the bound on
    the full problem's gap and the norm bound beside it."""
    if not p.compressed:
        return None
    c = p.meta["compression"]
    out = {k: c.get(k) for k in ("method", "rank", "m", "n", "sketch_size", "rank_tol",
                                 "rank_resolved", "error_bound", "error_bound_relative",
                                 "error_estimate", "probability", "warning")}
    full = (verdict or {}).get("full_certificate") or {}
    if "full_gap" in full:
        out["full_gap_bound"] = full["full_gap"]
        out["norm_bound"] = full.get("norm_bound")
    return out
