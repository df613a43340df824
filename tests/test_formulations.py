"""Formulation as a benchmark axis: benchmark files, the run record, streamed traces, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

import forward
from polnlos_opt import backends
from polnlos_opt.bench import BenchmarkError, benchmark_from_dict, execute_task, run_benchmark
from polnlos_opt.bench.cache import save_cached_problem
from polnlos_opt.cli.main import main as cli_main
from polnlos_opt.problem.assemble import make_problem

HANGING_BACKEND = '''
"""Samples a trace, then hangs until the harness kills it."""
import time
import numpy as np
from polnlos_opt.solvers.base import Tracer

NAME = "hanging"


def supports(problem):
    return True, ""


def solve(problem, options):
    tracer = Tracer(True)
    tracer.start()
    u = problem.to_scaled(problem.project(np.zeros(problem.n)))
    for k in range(1, 40):
        tracer.maybe(k, u)
    time.sleep(600)
'''


def _bench(backends_list, **kw):
    return {"name": "formulations", "time_limit": 10.0, "reference_time_limit": 60.0,
            "tier": "low", "backends": backends_list,
            "grid": {"scenes": [{"scene": "tiny", "label": "tiny-3x3",
                                 "monitor": {"rows": 3, "cols": 3, "pixel_pitch": 0.08},
                                 "camera": {"patches": [8, 8]}}],
                     "models": ["linear"], "images": ["smiley"], "black_levels": [0.0],
                     "noise_levels": [0.01], "lams": [1e-4], "constraints": ["exact"],
                     "seeds": [0]}, **kw}


def test_benchmark_entries_name_their_formulation():
    b = benchmark_from_dict(_bench(["ipopt", "ipopt:dense-squared",
                                    {"name": "nlopt", "label": "mma",
                                     "formulation": "mma-constrained"}]))
    got = {s.label: (s.name, s.formulation) for s in b.backends}
    assert got == {"ipopt": ("ipopt", "factor-perspective"),
                   "ipopt:dense-squared": ("ipopt", "dense-squared"),
                   "mma": ("nlopt", "mma-constrained")}
    assert all(s.options("low", b)["formulation"] == s.formulation for s in b.backends)
    every = benchmark_from_dict(_bench(["all"]))
    assert {s.name: s.formulation for s in every.backends} == {
        n: backends.formulations(n)[0] for n in backends.BACKENDS}


@pytest.mark.parametrize("entry, word", [("ipopt:sparse", "factor-perspective"),
                                         ({"name": "nlopt", "formulation": "lbfgs"},
                                          "lbfgs-polar"),
                                         ({"name": "nlopt", "formulation": 3}, "formulation")])
def test_unknown_formulation_in_a_benchmark_names_the_choices(entry, word):
    with pytest.raises(BenchmarkError, match=word):
        benchmark_from_dict(_bench([entry]))


def test_results_record_the_formulation(tmp_path):
    b = benchmark_from_dict(_bench(["ipopt:dense-squared", "nlopt"]))
    run_benchmark(b, tmp_path / "out", jobs=2, quiet=True)
    runs = pd.read_parquet(tmp_path / "out" / "results.parquet")
    got = dict(zip(runs["backend"], runs["formulation"]))
    assert got == {"ipopt:dense-squared": "dense-squared", "nlopt": "lbfgs-polar"}
    assert set(runs["backend_name"]) == {"ipopt", "nlopt"}
    assert all(json.loads(o)["formulation"] == f for o, f in zip(runs["options"],
                                                                   runs["formulation"]))


def test_a_killed_run_keeps_its_streamed_trace(tmp_path):
    """The worker streams trace samples: a run killed at its hard limit still has its curve."""
    p = make_problem(forward.load_scene("tiny"), "intensity", noise=0.01, lam=1e-4)
    path = tmp_path / "p.npz"
    save_cached_problem(p, path)
    module = tmp_path / "hanging.py"
    module.write_text(HANGING_BACKEND)
    res = execute_task({"kind": "run", "id": "hang", "problem_path": str(path),
                        "backend_name": "hanging", "module": str(module),
                        "options": {"time_limit": 0.5, "max_iter": 100, "tol": 1e-6,
                                    "trace": True, "verbose": False, "extra": {}},
                        "f_ref": None, "time_limit": 0.5, "hard_limit": 3.0, "x_path": None,
                        "log_path": str(tmp_path / "hang.log"), "threads": 1})
    assert res["status"] == "time_limit" and res["killed"]
    assert len(res["trace"]) >= 5 and "streamed" in res["message"]
    assert [t["k"] for t in res["trace"]] == list(range(len(res["trace"])))
    assert all(np.isfinite(t["objective"]) for t in res["trace"])


def test_cli_solve_takes_a_formulation(capsys):
    # 50 iterations stop it short (max_iter): exit 1, said so, whatever the formulation
    assert cli_main(["solve", "--backend", "nlopt:auglag-lbfgs", "--no-reference",
                     "--max-iter", "50", "--lam", "1e-5", "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["backend"] == "nlopt" and out["formulation"] == "auglag-lbfgs"
    assert out["status"] == "max_iter" and not out["verified"]
    assert "the solver stopped with max_iter" in out["verdict_reason"]
    assert cli_main(["solve", "--backend", "ipopt", "--formulation", "cubic"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --formulation") and "factor-perspective" in err
    assert cli_main(["solve", "--backend", "ipopt:dense-squared", "--formulation",
                     "factor-squared"]) == 2
    assert "contradicts" in capsys.readouterr().err


def test_cvxpy_missing_is_unsupported_with_the_instruction(monkeypatch):
    import importlib.util

    from polnlos_opt.solvers import cvxpy_solver

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "cvxpy" else real(name, *a))
    p = make_problem(forward.load_scene("tiny"), "intensity", noise=0.01, lam=1e-4)
    res = backends.run(p, "cvxpy:natural-scs")
    assert res.status == "unsupported" and "pip install" in res.message
    assert np.all(np.isnan(res.x))
    assert cvxpy_solver.supports(p)[0] is False
