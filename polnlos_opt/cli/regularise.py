"""The CLI's regulariser and weight flags (``--regulariser``, ``--weight``, ``--weight-grid``)
shared by solve, export-problem, uq and reconstruct: the problem of a command's flags with its
weight chosen by number or rule, and how the rule and a compressed problem are reported."""

from __future__ import annotations

import argparse
from pathlib import Path



def weight_type(text: str):
    """The argparse type of ``--weight``: a finite number >= 0 or a rule name."""
    from ..problem.regularisation import parse_weight

    try:
        return parse_weight(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix("weight: ")) from None


def weight_grid_type(text: str) -> tuple:
    """The argparse type of ``--weight-grid``: ``lo,hi,count``."""
    from ..problem.regularisation import parse_grid

    try:
        return parse_grid(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix("weight grid: ")) from None


def resolve_weight(args):
    """(regulariser name, weight: a number or a rule, lam beside TV or None) of the flags.

    ``--lam`` is the Tikhonov weight: with a Tikhonov regulariser it is the weight (given
    together with a different ``--weight``, CLIError), beside TV the small Tikhonov term
    (default :data:`~polnlos_opt.problem.regularisation.TV_LAM`). No weight given: the
    default rule."""
    from ..problem.regularisation import DEFAULT_RULE, regulariser

    name = getattr(args, "regulariser", None) or "tikhonov"
    if name == "tikhonov" and getattr(args, "tikhonov", "s0") == "identity":
        name = "tikhonov-all"
    kind = regulariser(name).kind
    lam, weight = getattr(args, "lam", None), getattr(args, "weight", None)
    if kind == "lam":
        if lam is not None and weight is not None and weight != lam:
            raise _cli_error()(f"--lam {lam:g} and --weight {weight}: both set the Tikhonov weight; "
                           f"give one")
        return name, (weight if weight is not None else lam if lam is not None
                      else DEFAULT_RULE), None
    return name, (weight if weight is not None else DEFAULT_RULE), lam


def problem_and_rule(args):
    """(problem, RuleOutcome or None) of a command's flags: the ``--problem`` file as it is
    (``--weight`` a number reweights its own regulariser), or the scene's problem with
    ``--regulariser`` at ``--weight`` (a rule is evaluated here, by admm search solves)."""
    from ..problem.io import load_problem
    from ..problem.assemble import make_problem
    from ..problem.regularisation import check_rule_possible

    if getattr(args, "problem", None):
        p = load_problem(args.problem)
        if getattr(args, "regulariser", None):
            raise _cli_error()("--regulariser: a problem file carries its own regulariser; "
                           "give --scene instead, or --weight to reweight the file's")
        weight = getattr(args, "weight", None)
        if weight is None:
            return p, None
        kind = "tv_weight" if p.has_tv else "lam"
        if isinstance(weight, str):
            check_rule_possible(weight, p)
            raise _cli_error()(f"--weight {weight}: a rule needs the problem built from --scene "
                           f"(a problem file is solved at its own weights)")
        from ..problem.weights import reweighted
        q = reweighted(p, kind, weight)
        q.meta.update(regulariser=q.meta.get("regulariser") or ("tv" if p.has_tv else "tikhonov"),
                      weight_rule="number", weight_relative=weight, weight_rule_seconds=0.0)
        return q, None
    from ..solvers.weight_search import regularised_problem

    name, weight, lam = resolve_weight(args)
    from .main import scene_of_args

    scene = scene_of_args(args)
    compression = {k: getattr(args, k) for k in ("rank", "rank_tol", "sketch_size")
                   if getattr(args, k, None) is not None}

    def build(**kw):
        return make_problem(scene, args.model, image=args.image, noise=args.noise,
                            camera_noise=args.camera_noise, seed=args.seed,
                            constraints=args.constraints, frames=args.frames,
                            data=args.data, subdivide=args.subdivide,
                            ltm_subdivide=args.ltm_subdivide,
                            mitsuba_spp=getattr(args, "spp", 512),
                            operator=getattr(args, "operator", "dense"),
                            compression=compression, **kw)

    # the search solves stop by iterations (a load-independent curve); --time-limit, when
    # given, caps each of them too, else only the hang guard does
    from ..solvers.weight_search import SEARCH_WALL_GUARD

    return regularised_problem(build, name, weight, lam=lam,
                               grid=getattr(args, "weight_grid", None),
                               time_limit=getattr(args, "time_limit", None) or SEARCH_WALL_GUARD)


def rule_fields(p, outcome) -> dict:
    """The regulariser and weight of ``p`` for text and --json output (the rule's curve
    when a rule chose the weight)."""
    return {"regulariser": p.meta.get("regulariser"),
            "weight_rule": p.meta.get("weight_rule"),
            "weight": p.meta.get("weight_relative"),
            "weight_rule_seconds": p.meta.get("weight_rule_seconds"),
            "rule": outcome.summary() if outcome is not None else None}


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
    from .jsonio import dumps

    rule = fields.get("rule")
    if rule is None:
        return []
    out = Path(out_dir)
    tmp = out / "weight_rule.json.tmp"
    tmp.write_text(dumps(fields, indent=1))  # NaN (a refused sampler's ESS) as null
    tmp.replace(out / "weight_rule.json")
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


def add_regulariser_args(s) -> None:
    """--regulariser, --weight, --weight-grid (shared by solve, export-problem, uq,
    reconstruct)."""
    from ..problem.regularisation import DEFAULT_GRIDS, DEFAULT_RULE, REGULARISERS, WEIGHT_RULES

    s.add_argument("--regulariser", choices=list(REGULARISERS), default=None,
                   help="; ".join(f"{k}: {v.description}" for k, v in REGULARISERS.items())
                        + " (default: tikhonov, or tikhonov-all with --tikhonov identity)")
    s.add_argument("--weight", type=weight_type, default=None, metavar="NUMBER|RULE",
                   help=f"the regulariser's weight, relative (as --lam): a number >= 0 or a "
                        f"rule evaluated on this problem: {', '.join(WEIGHT_RULES)} (oracle "
                        f"uses the ground truth: simulated scenes only). default: {DEFAULT_RULE} "
                        f"(or --lam when given); the chosen weight and the rule's curve are "
                        f"printed, and saved with --out")
    grids = "; ".join(f"{k} {lo:g},{hi:g},{n}" for k, (lo, hi, n) in DEFAULT_GRIDS.items())
    s.add_argument("--weight-grid", type=weight_grid_type, default=None, metavar="LO,HI,COUNT",
                   help=f"geometric grid of relative weights a rule tries (default: {grids})")


def _cli_error():
    """:class:`polnlos_opt.cli.main.CLIError` (imported late: main imports this module)."""
    from .main import CLIError

    return CLIError
