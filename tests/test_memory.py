"""Memory estimates against measured peak RSS, the checks that use them, admm's factor of
A^T A alone, and the reference's own time budget.

The peak-RSS tests run :mod:`polnlos_opt.bench.memory_probe` in a fresh process (one step
after the other, the peak mark reset before each) and fail when an estimated peak (resident
set before the step + the step's estimate) is more than 25% off the measured one: on a 16 x 16
grid by default, a 30 x 30 grid (with the reference) under --runslow.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import forward
from forward import memory as fmem
from polnlos_opt.bench import reference as bref
from forward.regrid import regridded_scene
from polnlos_opt.problem import memory as est
from polnlos_opt.problem.assemble import make_problem
from polnlos_opt.problem.memory import check_problem_memory, problem_memory
from polnlos_opt.solvers import SolverOptions, admm, run

ROOT = Path(__file__).resolve().parent.parent
TOLERANCE = 0.25


def probe(rows: int, patches: int, steps: str, file: Path) -> list[dict]:
    out = subprocess.run([sys.executable, "-m", "polnlos_opt.bench.memory_probe", "--rows",
                          str(rows), "--patches", str(patches), "--steps", steps, "--file",
                          str(file)], capture_output=True, text=True, cwd=ROOT, timeout=1800)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])["steps"]


def assert_within(steps: list[dict]) -> None:
    for s in steps:
        estimated = s["rss_before"] + s["estimate_bytes"]
        assert abs(estimated / s["peak_rss"] - 1) <= TOLERANCE, (
            f"{s['step']}: estimated peak {estimated / 1e6:.1f} MB (+{s['estimate_bytes'] / 1e6:.1f})"
            f" against measured {s['peak_rss'] / 1e6:.1f} MB (+{s['increment_bytes'] / 1e6:.1f})")


needs_proc = pytest.mark.skipif(not fmem.reset_peak_rss(), reason="needs /proc/self/clear_refs")


@needs_proc
def test_estimates_hold_on_a_small_grid(tmp_path):
    file = tmp_path / "P.npz"
    assert_within(probe(16, 21, "build,admm,clarabel,export", file))
    assert_within(probe(16, 21, "load", file))


@needs_proc
@pytest.mark.slow
def test_estimates_hold_on_a_medium_grid(tmp_path):
    file = tmp_path / "P.npz"
    assert_within(probe(30, 40, "build,admm,reference", file))
    assert_within(probe(30, 40, "build,clarabel,export", file))
    assert_within(probe(30, 40, "load", file))


def test_rss_probes_measure_an_allocation():
    if not fmem.reset_peak_rss():
        pytest.skip("needs /proc/self/clear_refs")
    before = fmem.rss_bytes()
    a = np.ones(2 ** 24)  # 128 MiB, touched
    assert fmem.peak_rss_bytes() - before >= 0.9 * a.nbytes
    del a


def test_export_path_never_counts_the_quadratic_form():
    scene = regridded_scene(forward.load_scene("glossy-close"), 96, patches=128)
    m, n = est.problem_shape(scene, "linear")
    export = problem_memory(scene, "linear")["total_bytes"]
    solve = problem_memory(scene, "linear", "admm", reference=True)["total_bytes"]
    assert export < 8 * m * n * 1.2 < solve
    assert solve >= 8 * m * n + 8 * n * n


def test_a_grid_that_fits_for_export_but_not_for_solve(monkeypatch):
    scene = regridded_scene(forward.load_scene("glossy-close"), 40, patches=53)
    build = problem_memory(scene, "linear")["total_bytes"]
    solve = problem_memory(scene, "linear", "clarabel", reference=True)["total_bytes"]
    monkeypatch.setattr(fmem, "available_bytes", lambda: int((build + solve) / 2 / fmem.HEADROOM))
    check_problem_memory(scene, "linear")  # export: fits
    with pytest.raises(fmem.InsufficientMemoryError, match="clarabel"):
        check_problem_memory(scene, "linear", "clarabel", reference=True)


def test_solve_refuses_before_building(monkeypatch, capsys):
    from polnlos_opt.cli.main import main

    monkeypatch.setattr(fmem, "available_bytes", lambda: 10 ** 6)
    assert main(["solve", "--scene", "tiny", "--backend", "admm"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: scene 'tiny'") and "admm" in err and "available" in err


# --- admm: the factor of A^T A alone ------------------------------------------------------
class _Scaled:
    def __init__(self, A, lam, d):
        from polnlos_opt.problem.operator import DataOperator

        self.A, self.lam, self.d, self.n = A, lam, d, A.shape[1]
        self.op = DataOperator(A)  # what admm.data_factor asks of a problem since main's 63b5aa5


@pytest.mark.parametrize("diag_kind", ["s0", "many"])
def test_data_factor_solver_is_exact_for_every_rho(diag_kind):
    rng = np.random.default_rng(2)
    A = rng.normal(size=(20, 45)) / 5  # A^T A of rank 20 of 45
    d = (np.where(np.arange(45) % 3 == 0, 1.0, 0.0) if diag_kind == "s0"
         else rng.uniform(0.5, 2.0, 45))
    sc = _Scaled(A, 1e-2, d)
    Fp, perm = admm.data_factor(sc, 1e-13)
    assert Fp.shape == (45, 20)
    F = np.empty_like(Fp)
    F[perm] = Fp
    np.testing.assert_allclose(F @ F.T, A.T @ A, atol=1e-12)
    solver = admm.DataFactorSolver(Fp, perm, sc.lam * d ** 2)
    assert (solver.grams is None) == (diag_kind == "many")
    Q = A.T @ A + np.diag(sc.lam * d ** 2)
    v = rng.normal(size=45)
    for rho in (1e-4, 1e-2, 1.0, 1e3):
        exact = np.linalg.solve(2 * Q + rho * np.eye(45), v)
        np.testing.assert_allclose(solver.solve(v, rho), exact, rtol=1e-7,
                                   atol=1e-9 * np.abs(exact).max())
    assert solver.factorisations == 4
    assert solver.quad(v) == pytest.approx(v @ Q @ v, rel=1e-10)
    assert admm.data_factor(sc, 1e-13)[0] is Fp  # cached on the problem


def test_admm_default_factors_data_alone_and_forms_no_q():
    scene = forward.load_scene("tiny")
    p = make_problem(scene, "linear", noise=0.01, seed=1)
    res = run(p, "admm", SolverOptions(tol=1e-9))
    old = run(make_problem(scene, "linear", noise=0.01, seed=1), "admm",
              SolverOptions(tol=1e-9, extra={"factor": "lowrank-q"}))
    assert res.status == old.status == "optimal"
    assert "gram" not in p.scaled.__dict__
    assert res.info["rank"] < old.info["rank"]  # the Tikhonov diagonal no longer lifts it
    assert p.relative_gap(res.x, old.objective) == pytest.approx(0.0, abs=1e-8)


# --- the reference's own budget -------------------------------------------------------------
def test_reference_budget_scales_with_the_problem():
    small = bref.reference_time_limit(100, 50)
    assert small == bref.REFERENCE_MIN_SECONDS
    m48, n48 = 3 * 64 ** 2, 3 * 48 ** 2
    assert bref.reference_time_limit(m48, n48) > 3 * 207  # Clarabel alone took 207 s there
    assert bref.reference_time_limit(2 * m48, 2 * n48) > bref.reference_time_limit(m48, n48)


def test_reference_states_its_budget_and_stops_at_its_target():
    p = make_problem(forward.load_scene("tiny"), "linear", noise=0.01, seed=2)
    ref = bref.certified_reference(p, target=1e-7)
    assert ref["time_limit"] == bref.reference_time_limit(p.m, p.n)
    assert ref["status"] == "optimal" and ref["certified_gap"] <= 1e-7


def test_own_certificate_verifies_when_the_reference_is_looser():
    from polnlos_opt.cli.solve import solve_verdict

    p = make_problem(forward.load_scene("tiny"), "linear", noise=0.01, seed=2)
    res = run(p, "admm", SolverOptions(tol=1e-10, extra={"eps_abs": 0.0, "eps_rel": 0.0}))
    loose = {"status": "optimal", "objective": res.objective * (1 + 1e-5), "bound": None,
             "certified_gap": 1e-5, "source": "test"}
    v = solve_verdict(p, res, "mid", reference=loose)
    assert v["verified"] and "of the answer itself" in v["reason"]
    assert v["certified_gap"] <= 1e-6


# --- the experiments (seconds-long versions) ------------------------------------------------
@needs_proc
def test_bench_memory_quick(tmp_path):
    out = subprocess.run([sys.executable, "experiments/bench_memory.py", "--quick", "--out",
                          str(tmp_path)], capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    rows = (tmp_path / "memory.csv").read_text().splitlines()
    assert rows[0].startswith("grid,") and len(rows) == 4  # build, export, load
    assert "within 25%" in out.stdout and (tmp_path / "memory.md").stat().st_size > 0


def test_bench_blas_threads_quick(tmp_path):
    out = subprocess.run([sys.executable, "experiments/bench_blas_threads.py", "--quick", "--out",
                          str(tmp_path)], capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = (tmp_path / "blas_threads.csv").read_text().splitlines()
    assert len(lines) == 10 and "ratio_2_over_1" in lines[0]
