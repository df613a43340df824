"""``polnlos solve``: solve one problem with a backend and verify the answer independently
(the certified reference's gap and the violation at an accuracy tier: :func:`solve_verdict`)."""

from __future__ import annotations


from pathlib import Path

import numpy as np

from ..backends import BACKENDS
from ..outputs import pyplot, save_arrays, save_png
from .common import COUNT, SECONDS, add_tier_arg, command, number, writable_dir
from .jsonio import print_json
from .output import compression_summary, print_rule, rule_fields, write_rule
from .problem_args import add_problem_args, problem_of_args, spec_of_args


def _write_solution(out_dir, p, res) -> None:
    plt = pyplot()

    out = Path(out_dir)
    save_arrays(out / "x.npy", res.x)  # creates the folder
    shape = p.image_shape or (p.n_pixels, 1)
    panels = [("reconstruction (s0)", res.x[0::p.n_components].reshape(shape))]
    if p.x_true is not None:
        panels.insert(0, ("truth (s0)", p.x_true[0::p.n_components].reshape(shape)))
    fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 3.2), squeeze=False)
    for ax, (title, img) in zip(axes[0], panels):
        ax.imshow(np.nan_to_num(img), cmap="gray", vmin=0, vmax=p.I_max)
        ax.set_title(title)
        ax.axis("off")
    fig.suptitle(f"{res.backend}: {res.status}")
    fig.tight_layout()
    save_png(fig, out / "reconstruction.png", dpi=100)


SOLVE_EPILOG = """verdict: the solver's claim (status) is checked independently. The reference is
the best point with a certified gap on the full objective (Clarabel, then admm and a polish:
polnlos_opt.bench.reference); the answer's relative gap to it and its max violation must be
within the tier's tolerance (--tier: low 1e-3, mid 1e-6, high 1e-9), and the tier must not be
tighter than the reference's own certified gap (else "unverifiable"). Without a reference
(--no-reference) the answer's own certified gap (from a dual bound: never below the true gap) is
used. A compressed operator is verified on the full problem (a dual bound from one pass over
the LTM's blocks); its verdict on the compressed objective is printed beside it.
exit status: 0 verified at the tier; 1 ran but not verified (failed, unverifiable or not
claimed optimal); 2 bad input."""


def solve_verdict(p, res, tier: str, *, reference=None, scene=None) -> dict:
    """The independent verdict on ``res`` at ``tier``
    (:func:`polnlos_opt.problem.check.answer_verdict`: gap to the certified ``reference`` or
    the answer's own certificate, violation, ``verified`` and a sentence saying why; a
    compressed problem judged on the full problem of ``scene``). The backend's own numbers
    never enter it; a dual point it offers (``info["dual_point"]``) is a hint the certificate
    evaluates itself."""
    from ..problem.check import answer_verdict

    return answer_verdict(p, res.x, res.status, tier, reference=reference,
                          tv_dual=res.info.get("tv_dual"), dual_point=res.info.get("dual_point"),
                          scene=scene)


def reference_of(p, res, backend: str, tier: str, **kw) -> dict:
    """The certified reference of ``p`` (:func:`polnlos_opt.bench.reference.certified_reference`
    with ``kw``), certified to a tenth of ``tier``, a clarabel answer ``res`` its first
    candidate; without its point ``x``."""
    from ..bench.reference import certified_reference
    from ..problem.verdict import TIERS

    ref = certified_reference(p, clarabel_x=res.x if backend == "clarabel" else None,
                              clarabel_seconds=res.solve_seconds, target=TIERS[tier] / 10, **kw)
    ref.pop("x", None)
    return ref


def backend_and_formulation(backend: str, formulation: str | None) -> tuple[str, str]:
    """(registry name, named formulation) of ``--backend NAME[:FORMULATION]`` and its alias
    ``--formulation``; ValueError naming the choices (exit status 2). The aliases
    (``--formulation F``, :data:`polnlos_opt.solvers.ALIASES` such as ``nlopt-mma``) say on
    stderr what they stand for."""
    import sys

    from ..backends import resolve_formulation
    from ..solvers import ALIASES

    name, named = backend.partition(":")[::2]
    if name not in BACKENDS:
        raise ValueError(f"--backend: unknown {name!r}; choices: {', '.join(BACKENDS)}")
    if named and formulation and named != formulation:
        raise ValueError(f"--formulation: {formulation!r} contradicts --backend {backend}")
    try:
        resolved = resolve_formulation(name, named or formulation or "")
    except ValueError as e:
        raise ValueError(f"--formulation: {str(e).split(': ', 1)[1]}") from None
    if formulation and not named:
        print(f"note: --formulation {formulation} stands for --backend {name}:{formulation}",
              file=sys.stderr)
    if name in ALIASES:
        print(f"note: --backend {name} stands for --backend {ALIASES[name]} (the same run)",
              file=sys.stderr)
    return name, resolved


def cmd_solve(args) -> int:
    from .. import backends as solvers

    if args.out:
        writable_dir("--out", args.out)
    args.backend, formulation = backend_and_formulation(args.backend, args.formulation)
    from ..problem.memory import check_problem_memory, check_solve_memory

    spec = None if args.problem else spec_of_args(args, "solve")
    if spec is not None:  # refused before building anything: a problem that would not fit
        # in memory when built and solved with the backend (and the reference)
        check_problem_memory(spec.resolved_scene, spec.resolved_model, args.backend,
                             reference=args.reference, subdivide=spec.subdivide, data=spec.data)
    searches = []
    p = problem_of_args(args, "solve", spec, searches)
    if args.problem:
        check_solve_memory(p.m, p.n, args.backend, reference=args.reference,
                           field=f"problem file {args.problem}")
    if args.time_limit is None:
        from ..bench.reference import reference_time_limit

        args.time_limit = reference_time_limit(p.m, p.n)
    # start where the weight rule's search ended, with its shared factors
    extra = searches[-1].start_of(p, args.backend) if searches else {}
    opts = solvers.SolverOptions(tol=args.tol, max_iter=args.max_iter, time_limit=args.time_limit,
                                 formulation=formulation, extra=extra)
    res = solvers.run(p, args.backend, opts)
    reference = None
    if args.reference:
        clarabel = args.backend == "clarabel"
        # the answer is a known point: certified to a tenth of the tier, it is the reference
        known = [] if clarabel else [{
            "source": f"{args.backend} (the answer)", "x": res.x, "seconds": res.solve_seconds,
            "tv_dual": res.info.get("tv_dual"), "dual_point": res.info.get("dual_point")}]
        reference = reference_of(p, res, args.backend, args.tier,
                                 time_limit=args.reference_time_limit, known=known,
                                 clarabel_tv_dual=res.info.get("tv_dual") if clarabel else None)
    scene = spec.resolved_scene if p.compressed and spec is not None else None
    verdict = solve_verdict(p, res, args.tier, reference=reference, scene=scene)
    finite = np.all(np.isfinite(res.x))
    ev = p.evaluate(res.x) if finite else {}
    out = {"backend": args.backend, "formulation": res.formulation, "status": res.status,
           "claim": res.message,
           "verified": verdict["verified"], "verdict": verdict["result"],
           "verdict_reason": verdict["reason"], "tier": args.tier, "tier_tol": verdict["tol"],
           "objective": res.objective, "relative_gap": verdict["relative_gap"],
           "certified_gap": verdict["certified_gap"], "max_violation": ev.get("max_violation"),
           "optimality": ev.get("optimality"), "relative_error": ev.get("relative_error"),
           "psnr": ev.get("psnr"), "iterations": res.iterations,
           "build_seconds": res.build_seconds, "solve_seconds": res.solve_seconds,
           "time_limit": args.time_limit, "model": p.meta.get("model"), "n_unknowns": p.n, "constraints": p.constraints,
           "data": p.meta.get("data"), "model_mismatch": p.meta.get("model_mismatch"),
           "model_warnings": p.meta.get("model_warnings", []),
           "reference": verdict["reference"],
           "reference_status": reference["status"] if reference else None,
           **rule_fields(p),
           "operator": "compressed" if p.compressed else "dense",
           "compression": compression_summary(p, verdict),
           "compressed_verdict": verdict["compressed_verdict"],
           "full_certificate": verdict["full_certificate"]}
    if args.out and finite:
        _write_solution(args.out, p, res)
        out["out"] = args.out
    if args.out:
        out["rule_files"] = write_rule(args.out, rule_fields(p))
    if args.json:
        print_json(out)
    else:
        print_rule(out)
        print(f"{args.backend} ({res.formulation}): {res.status} ({res.message})")
        print(f"verdict: {verdict['reason']}")
        for k in ("objective", "relative_gap", "certified_gap", "max_violation", "optimality",
                  "relative_error", "psnr", "iterations", "build_seconds", "solve_seconds",
                  "time_limit", "model", "n_unknowns", "constraints", "data", "model_mismatch"):
            v = out[k]
            print(f"  {k:16s} {f'{v:.6g}' if isinstance(v, float) else v}")
        comp = out["compression"]
        if comp:
            print(f"  {'operator':16s} compressed, rank {comp['rank']} of A {comp['m']} x "
                  f"{comp['n']} ({comp['method']}); ||A - U S V^T|| <= "
                  f"{comp['error_bound_relative']:.2e} ||A|| with probability "
                  f"{comp['probability']:.10g}: the verdict is on the full problem")
            if out["compressed_verdict"]:
                print(f"  {'compressed':16s} {out['compressed_verdict']['reason']}")
        for w in out["model_warnings"]:
            print(f"  warning: {w}")
        if reference:
            print(f"  {'reference':16s} f {reference['objective']:.12g}, certified gap "
                  f"{reference['certified_gap']:.1e} ({reference['source']}), "
                  f"{reference['seconds']:.0f} s of its {reference['time_limit']:.0f} s budget")
        if out.get("out"):
            print(f"  wrote {out['out']}")
    return 0 if verdict["verified"] else 1


SOLVE_EXAMPLES = """
examples:
  polnlos solve                                   # tiny scene, 1% noise, Clarabel, verified
  polnlos solve --scene glossy-close --regulariser tv --backend admm --out out/  # weight by rule
  polnlos solve --scene glossy-close --backend admm --noise 1e-3 --lam 1e-5 --out out/
  polnlos solve --problem P.npz --backend ipopt --json"""


def add_parser(sub) -> None:
    """The ``solve`` command."""
    s = command(sub, "solve",
                "solve a scene's problem (or a problem file) with a backend and verify the "
                "answer independently",
                "Solve one problem (default: the tiny scene with 1% noise, seconds) and check "
                "the answer independently.",
                SOLVE_EPILOG + "\n" + SOLVE_EXAMPLES,
                cmd_solve)
    add_problem_args(s, "solve")
    s.add_argument("--problem", default=None, metavar="FILE",
                   help="solve a problem file (.npz/.mat) instead of building one from --scene")
    s.add_argument("--backend", default="clarabel", metavar="NAME[:FORMULATION]",
                   help="solver backend (README: Backends): " + ", ".join(BACKENDS)
                        + "; NAME:FORMULATION picks a named formulation (README: "
                          "Formulations; NAME alone: its best measured one)")
    s.add_argument("--formulation", default=None, metavar="NAME",
                   help="alias: --backend NAME --formulation F is --backend NAME:F")
    add_tier_arg(s, "mid")
    s.add_argument("--tol", type=number(float, min=0, max=1, min_open=True), default=1e-8,
                   help="the backend's own stopping tolerance, in (0, 1]")
    s.add_argument("--max-iter", type=COUNT, default=20000, help="iteration cap of the backend, >= 1")
    s.add_argument("--time-limit", type=SECONDS, default=None, metavar="SECONDS",
                   help="wall-clock limit of the backend, s, > 0 (default: scaled by the "
                        "problem like the reference's budget, at least 120 s; stated in the "
                        "output)")
    s.add_argument("--reference-time-limit", type=SECONDS, default=None, metavar="SECONDS",
                   help="budget of the certified reference, s, > 0 (default: its own, scaled by "
                        "the problem: polnlos_opt.bench.reference.reference_time_limit; stated "
                        "in the output)")
    s.add_argument("--no-reference", dest="reference", action="store_false",
                   help="skip the certified reference: the verdict then uses the answer's own "
                        "certified gap (default: the reference is computed)")
    s.add_argument("--out", default=None, metavar="DIR",
                   help="write x.npy and reconstruction.png into this folder")
