"""Hostile files end to end through the CLI (issue 16): each is exactly one ``error:`` line
on stderr, exit status 2, no traceback and no native crash (negative CSR indices used to
abort the process with exit 134/139)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from forward.scene import SCENE_DIR
from polnlos_opt.problem import Problem
from polnlos_opt.problem.io import problem_arrays

ROOT = Path(__file__).resolve().parents[1]


def sparse_arrays() -> dict:
    rng = np.random.default_rng(1)
    A = rng.random((6, 4))
    A[A < 0.4] = 0.0
    import scipy.sparse as sp

    return problem_arrays(Problem(A=sp.csr_matrix(A), y=rng.random(6), n_components=1, I_max=1.0,
                                  rho_max=0.6, lam=1e-3, tikhonov_diag=np.ones(4),
                                  constraints="exact", image_shape=(2, 2)))


def write_case(tmp_path: Path, case: str) -> list[str]:
    """The CLI arguments of one hostile input, written into ``tmp_path``."""
    tiny = (SCENE_DIR / "tiny.toml").read_text()
    if case in ("negative indices", "indices = n", "truncated npz", "complex A"):
        arrays = sparse_arrays()
        path = tmp_path / "P.npz"
        if case == "negative indices":
            arrays["A_indices"] = -1 - arrays["A_indices"]
        elif case == "indices = n":
            arrays["A_indices"][-1] = 4
        elif case == "complex A":
            for k in ("A_data", "A_indices", "A_indptr", "A_shape"):
                arrays.pop(k)
            arrays["A"] = np.ones((6, 4)) * (1 + 1j)
        np.savez(path, **arrays)
        if case == "truncated npz":
            path.write_bytes(path.read_bytes()[:700])
        return ["solve", "--problem", str(path)]
    if case == "plain npy":
        np.save(tmp_path / "A.npy", np.eye(3))
        return ["solve", "--problem", str(tmp_path / "A.npy")]
    scene = tmp_path / "S.toml"
    if case == "empty scene":
        scene.write_text("")
    elif case == "infinite occluder":
        scene.write_text(tiny + "\n[occluder]\ncenter = [-0.15, 0.0, 0.2]\nnormal = [0.6, 0.0, -0.8]"
                                "\nup = [0.0, 1.0, 0.0]\nwidth = inf\nheight = 0.08\n")
    elif case == "LTM beyond memory":
        scene.write_text(tiny.replace("rows = 8", "rows = 1000").replace("cols = 8", "cols = 1000")
                         .replace("pixel_pitch = 0.03", "pixel_pitch = 0.0002")
                         .replace("patches = [12, 12]", "patches = [1000, 1000]"))
    elif case == "non-UTF-8 benchmark":
        bench = tmp_path / "B.toml"
        bench.write_bytes('name = "caf\xe9"\n'.encode("latin-1"))
        return ["bench", str(bench), "--list"]
    else:
        raise KeyError(case)
    return ["ltm", "--scene", str(scene)]


def run_cli(args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "polnlos_opt.cli", *args], capture_output=True,
                          text=True, timeout=120, cwd=ROOT)


def check_one_error_line(r: subprocess.CompletedProcess, name: str) -> None:
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert "Traceback" not in r.stderr, r.stderr[-2000:]
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr[-2000:]
    assert name in lines[0], lines[0]


FAST_CASES = [("negative indices", "A_indices"), ("empty scene", "S.toml"),
              ("LTM beyond memory", "available memory")]
SLOW_CASES = [("truncated npz", "P.npz"), ("indices = n", "A_indices"), ("complex A", "complex"), ("plain npy", "A.npy"),
              ("infinite occluder", "occluder.width"), ("non-UTF-8 benchmark", "B.toml")]


@pytest.mark.parametrize("case, name", FAST_CASES)
def test_cli_hostile_input_is_one_error_line(tmp_path, case, name):
    check_one_error_line(run_cli(write_case(tmp_path, case)), name)


@pytest.mark.slow
@pytest.mark.parametrize("case, name", SLOW_CASES)
def test_cli_hostile_input_is_one_error_line_more(tmp_path, case, name):
    check_one_error_line(run_cli(write_case(tmp_path, case)), name)


@pytest.mark.slow
def test_cli_negative_indices_never_crash_natively(tmp_path):
    """The issue saw exit 134/139 in 5 of 8 runs: eight runs, eight clean exits 2."""
    args = write_case(tmp_path, "negative indices")
    codes = [run_cli(args).returncode for _ in range(8)]
    assert codes == [2] * 8

