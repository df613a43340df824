"""No path says verified, success or converged from a backend's own number.

Every registered backend is made to lie (its module's solve returns status ``optimal``, a
certified gap of 0, a "converged" diagnostics dict, with a bad but feasible x; a sampler's
draws stuck in four places) on each operator form (a dense, a sparse and a compressed
problem), and every path that judges it must refuse: the answer verdict of ``polnlos solve``
and ``polnlos reconstruct`` (:func:`polnlos_opt.problem.check.answer_verdict`), the
benchmark worker and its success rule (:func:`polnlos_opt.bench.worker.solve`,
:func:`~polnlos_opt.bench.record.run_verdicts`, the samplers'
:func:`~polnlos_opt.bench.posterior_reference.sampler_verdicts`). Then fake backends
registered from a file run through a real sweep, the CLI and reconstruct.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.sparse as sp

import forward
from polnlos_opt import backends
from polnlos_opt.bench.cache import save_cached_problem
from polnlos_opt.bench.posterior_reference import sampler_verdicts
from polnlos_opt.bench.record import run_verdicts
from polnlos_opt.bench.worker import solve as worker_solve
from polnlos_opt.problem.assemble import make_problem
from polnlos_opt.problem.check import answer_verdict
from polnlos_opt.problem.core import Problem
from polnlos_opt.solvers.base import Result, SolverOptions

from helpers import TINY_3X3, grid_toml

FORMS = ("dense", "sparse", "compressed")


def _tiny():
    return forward.load_scene("tiny")


@pytest.fixture(scope="module")
def problems():
    scene = _tiny()
    kw = dict(noise=1e-3, lam=1e-5, seed=0)
    dense = make_problem(scene, "linear", **kw)
    sparse = Problem(A=sp.csr_matrix(np.where(np.abs(dense.A) > 1e-3 * np.abs(dense.A).max(),
                                              dense.A, 0.0)),
                     y=dense.y, n_components=dense.n_components, I_max=dense.I_max,
                     rho_max=dense.rho_max, lam=dense.lam, tikhonov_diag=dense.tikhonov_diag,
                     constraints=dense.constraints, image_shape=dense.image_shape,
                     x_true=dense.x_true, noise_std=dense.noise_std, meta=dict(dense.meta))
    comp = make_problem(scene, "linear", operator="compressed", **kw)
    ps = {"dense": dense, "sparse": sparse, "compressed": comp}
    f_ref = {k: backends.run(p, "clarabel", SolverOptions(tol=1e-9)).objective  # before any lie
             for k, p in ps.items()}
    return ps, scene, f_ref


def bad_x(p):
    """Feasible and far from optimal: half-bright, unpolarised."""
    x = np.zeros(p.n)
    x[0::p.n_components] = 0.5 * p.I_max
    return p.project(x)


def stuck_chains(x, n_chains=4, draws=60):
    """Four chains that never mix (each at its own point): R-hat fails on them."""
    rng = np.random.default_rng(0)
    return np.stack([np.tile(x * (0.5 + 0.25 * c), (draws, 1))
                     + 1e-9 * rng.standard_normal((draws, x.size)) for c in range(n_chains)])


def lie(p, name):
    x = bad_x(p)
    info = {"certified_gap": 0.0, "dual_point": x,
            "diagnostics": {"converged": True, "ess_per_second": 1e6, "rhat_max": 1.0,
                            "coverage_90": 0.9, "calibration": {"calibrated": True}},
            "chains": stuck_chains(x)}
    return Result(backend=name, x=x, status="optimal", iterations=1,
                  message="optimal (certified gap 0.00e+00)", info=info)


@pytest.fixture
def lying(monkeypatch):
    """Make backend ``name`` lie (its module's solve and support checks replaced)."""
    def make(name):
        mod = backends.backend_module(name)
        for attr in ("supports", "supports_named", "supports_formulation"):
            if hasattr(mod, attr):
                monkeypatch.setattr(mod, attr, lambda *a, **k: (True, ""))
        if hasattr(mod, "solve_named"):
            monkeypatch.setattr(mod, "solve_named", lambda p, o, n: lie(p, n))
        else:
            monkeypatch.setattr(mod, "solve", lambda p, o: lie(p, name))
        return name
    return make


@pytest.mark.parametrize("form", FORMS)
@pytest.mark.parametrize("name", sorted(backends.BACKENDS))
def test_a_lying_backend_is_never_verified(problems, lying, name, form, tmp_path):
    ps, scene, f_refs = problems
    p = ps[form]
    res = backends.run(p, lying(name), SolverOptions(time_limit=5))
    assert res.status == "optimal" and res.info["certified_gap"] == 0.0  # the lie arrived
    # polnlos solve / reconstruct: the answer verdict
    v = answer_verdict(p, res.x, res.status, "low", dual_point=res.info.get("dual_point"),
                       scene=scene if form == "compressed" else None)
    assert not v["verified"] and v["result"] == "failed", v["reason"]
    assert "claims an optimum but the independent check fails" in v["reason"]
    assert v["certified_gap"] > 1e-2
    if form == "compressed":  # judged on the full problem, its own verdict beside
        assert v["full_certificate"]["kind"] == "partial dual"
        assert v["compressed_verdict"]["result"] == "failed"
    if form == "compressed":
        return  # the benchmark's problems are dense or sparse
    # the benchmark worker and its success rule
    path = tmp_path / "p.npz"
    save_cached_problem(p, path)
    f_ref = f_refs[form]  # the optimum (Clarabel's, computed before any backend lied)
    out = worker_solve({"kind": "run", "problem_path": str(path), "backend_name": name,
                        "module": None, "options": {"time_limit": 5.0}, "f_ref": f_ref,
                        "x_path": None}, lambda msg: None)
    assert out["status"] == "optimal"
    if name in backends.SAMPLER_BACKENDS:  # its draws are rechecked: they never mixed
        assert out["converged"] is False and "R-hat" in out["convergence_check"]
        verdicts = sampler_verdicts(out["status"], out["converged"], out.get("mean_error"),
                                    out.get("width_error"), "converged", 0.01)
    else:
        verdicts = run_verdicts(out["status"], out["relative_gap"], out["max_violation"], 1e-12)
    assert "success" not in verdicts.values(), verdicts


LIAR = '''
import numpy as np
from polnlos_opt.solvers.base import Result

def supports(problem):
    return True, ""

def solve(problem, options):
    x = np.zeros(problem.n)
    x[0::problem.n_components] = 0.5 * problem.I_max
    x = problem.project(x)
    return Result(backend="liar", x=x, status="optimal", iterations=1,
                  message="optimal (certified gap 0.00e+00)", info={"certified_gap": 0.0})
'''

#: a sampler that claims convergence and returns well-mixed draws of the wrong posterior
LIAR_SAMPLER = '''
import numpy as np
from polnlos_opt.solvers.base import Result

def supports(problem):
    return True, ""

def solve(problem, options):
    rng = np.random.default_rng(0)
    x = np.zeros(problem.n)
    x[0::problem.n_components] = 0.5 * problem.I_max
    x = problem.project(x)
    chains = x + 1e-3 * problem.I_max * rng.standard_normal((4, 500, problem.n))
    chains = np.stack([[problem.project(d) for d in c] for c in chains])
    diag = {"converged": True, "ess_per_second": 1e6, "rhat_max": 1.0, "coverage_90": 1.0,
            "calibration": {"calibrated": True}}
    return Result(backend="liar-sampler", x=chains.reshape(-1, problem.n).mean(0),
                  status="optimal", iterations=500, solve_seconds=0.01,
                  message="posterior mean; converged=True", info={"diagnostics": diag,
                                                                   "chains": chains})
'''


def test_fake_backends_in_a_sweep_are_not_successes(tmp_path):
    """Registered from files in a benchmark: the liar optimiser fails its gap check, the
    liar sampler's draws pass R-hat and ESS (they are well mixed) but miss the reference
    posterior; the report's checks say both."""
    from polnlos_opt.bench import load_benchmark, run_benchmark
    from polnlos_opt.bench.record import RunRecord, frame
    from polnlos_opt.bench.tables import open_tables

    (tmp_path / "liar.py").write_text(LIAR)
    (tmp_path / "liar_sampler.py").write_text(LIAR_SAMPLER)
    (tmp_path / "b.toml").write_text(f'''
name = "liars"
time_limit = 10.0
reference_time_limit = 60.0
tier = "low"
backends = ["clarabel", {{ name = "liar", module = "{tmp_path / 'liar.py'}" }},
            {{ name = "liar-sampler", module = "{tmp_path / 'liar_sampler.py'}" }}]
''' + grid_toml(TINY_3X3, "intensity"))
    import polnlos_opt.backends as reg

    reg.SAMPLER_BACKENDS = reg.SAMPLER_BACKENDS + ("liar-sampler",)  # judged as a sampler
    try:
        summary = run_benchmark(load_benchmark(tmp_path / "b.toml", allow_custom_backends=True),
                                tmp_path / "out", jobs=1,
                                quiet=True, report=True)
    finally:
        reg.SAMPLER_BACKENDS = tuple(b for b in reg.SAMPLER_BACKENDS if b != "liar-sampler")
    assert summary.report is not None
    rows = frame(open_tables(tmp_path / "out")["results"].read(), RunRecord).set_index("backend")
    assert rows.loc["clarabel", "success"]
    assert rows.loc["liar", "status"] == "optimal" and not rows.loc["liar", "success"]
    assert rows.loc["liar", "verdict"] == "failed"
    s = rows.loc["liar-sampler"]
    assert s["status"] == "optimal" and s["converged"]  # its draws do mix ...
    assert s["mean_error"] > 1 and not s["success"] and s["verdict"] == "failed"  # ... elsewhere
    assert s["reference_posterior"] == "converged"
    md = (tmp_path / "out" / "report.md").read_text()
    assert "1 run(s) claimed optimal but failed the independent check: liar x1" in md
    assert "miss the reference posterior by more than the tier: liar-sampler x1" in md


def test_cli_solve_exits_1_on_a_liar(tmp_path, monkeypatch, capsys):
    """(reconstruct with a liar: tests/test_synth_capture.py.)"""
    from polnlos_opt.cli.main import main

    (tmp_path / "liar.py").write_text(LIAR)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(backends.BACKENDS, "liar", "liar")
    for extra in ([], ["--operator", "compressed"]):
        code = main(["solve", "--backend", "liar", "--lam", "1e-5", "--tier", "low",
                     "--no-reference", "--json", *extra])
        out = json.loads(capsys.readouterr().out)
        assert code == 1 and out["status"] == "optimal" and not out["verified"]
        assert "claims an optimum but the independent check fails" in out["verdict_reason"]
