"""The one data operator (polnlos_opt.problem.operator): PyLops-style dot tests for every kind,
and each method against the dense matrix it stands for."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from forward import load_scene
from polnlos_opt.problem.assemble import make_problem
from polnlos_opt.problem.operator import KINDS, DataOperator, spectral_norm


def dottest(op: DataOperator, rng, tol=1e-12) -> float:
    """|v^T (A u) - (A^T v)^T u| / (|v^T A u| + tiny) for random u (n,), v (m,) (PyLops's
    ``dottest``): the adjoint is the transpose to rounding."""
    u, v = rng.standard_normal(op.n), rng.standard_normal(op.m)
    lhs, rhs = float(v @ op.matvec(u)), float(op.rmatvec(v) @ u)
    err = abs(lhs - rhs) / max(abs(lhs), abs(rhs), np.finfo(float).tiny)
    assert err <= tol, (op, lhs, rhs)
    return err


@pytest.fixture(scope="module")
def compressed_problem():
    scene = load_scene("glossy-close").with_changes(
        monitor={"rows": 6, "cols": 6, "pixel_pitch": 0.05}, camera={"patches": (9, 9)})
    return make_problem(scene, "linear", operator="compressed", lam=1e-5, noise=1e-3,
                        camera_noise=False, seed=3,
                        compression={"rank_tol": 1e-2, "sketch_size": 64})


@pytest.fixture(scope="module")
def operators(compressed_problem):
    rng = np.random.default_rng(0)
    dense = rng.standard_normal((40, 12))
    sparse = sp.random(50, 15, density=0.2, random_state=1, format="csr")
    return {"dense": DataOperator(dense), "sparse": DataOperator(sparse),
            "compressed": compressed_problem.op}


@pytest.mark.parametrize("kind", KINDS)
def test_dot_test_holds_for_every_kind(operators, kind):
    op = operators[kind]
    assert op.kind == kind
    rng = np.random.default_rng(7)
    for _ in range(5):
        dottest(op, rng)


@pytest.mark.parametrize("kind", KINDS)
def test_methods_match_the_dense_matrix(operators, kind):
    op = operators[kind]
    M = op.dense()
    assert M.shape == op.shape == (op.m, op.n) and isinstance(M, np.ndarray)
    rng = np.random.default_rng(1)
    x, r = rng.standard_normal(op.n), rng.standard_normal(op.m)
    np.testing.assert_allclose(op.matvec(x), M @ x, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(op.rmatvec(r), M.T @ r, rtol=1e-12, atol=1e-12)
    X = sp.random(op.n, 4, density=0.5, random_state=2, format="csc")
    np.testing.assert_allclose(op.matmat(X), M @ X.toarray(), rtol=1e-12, atol=1e-12)
    G = op.gram()
    assert isinstance(G, np.ndarray) and G.shape == (op.n, op.n)
    np.testing.assert_allclose(G, M.T @ M, rtol=1e-12, atol=1e-12)
    assert x @ G @ x == pytest.approx(float(np.sum((M @ x) ** 2)), rel=1e-10)
    assert op.norm_estimate() == pytest.approx(np.linalg.norm(M, 2), rel=1e-10)
    w = rng.uniform(0.5, 2.0, op.m)
    S = op.row_scaled(w)
    assert sp.issparse(S) == op.sparse
    np.testing.assert_allclose(DataOperator(S).dense(), w[:, None] * M, rtol=1e-14)


@pytest.mark.parametrize("kind", KINDS)
def test_gram_eigen_reproduces_the_gram(operators, kind):
    op = operators[kind]
    V, s = op.gram_eigen(1e-12 * op.norm_estimate() ** 2)
    assert V.shape == (op.n, s.size) and s.size <= min(op.m, op.n)
    np.testing.assert_allclose(V.T @ V, np.eye(s.size), atol=1e-9)
    G = op.gram()
    np.testing.assert_allclose((V * s) @ V.T, G, atol=1e-9 * np.abs(G).max())


def test_nbytes_and_extended_blocks(operators):
    dense, sparse = operators["dense"], operators["sparse"]
    assert dense.nbytes == dense.matrix.nbytes
    A = sparse.matrix
    assert sparse.nbytes == A.data.nbytes + A.indices.nbytes + A.indptr.nbytes
    assert DataOperator(A.tocoo()).nbytes == sparse.nbytes  # counted as its CSR form
    blocks = list(dense.row_blocks(max_entries=5 * dense.n))
    assert [b[0] for b in blocks][:2] == [slice(0, 5), slice(5, 10)]
    assert all(b.dtype == np.longdouble for _, b in blocks) and dense.extended_dtype is np.longdouble
    np.testing.assert_array_equal(np.vstack([b for _, b in blocks]).astype(float), dense.matrix)
    assert [r for r, _ in sparse.row_blocks()] == [slice(0, sparse.m)]
    assert sparse.extended_dtype is float


def test_compressed_kind_is_the_problems_wide_factor(compressed_problem):
    p = compressed_problem
    op = p.op
    assert op.kind == "compressed" and op.wide and op.matrix is p.A
    assert p.scaled.op.kind == "compressed" and p.scaled.op.shape == op.shape
    assert p.a_norm == pytest.approx(spectral_norm(p.A), rel=1e-12)
    # the scaled Gram the backends use is the operator's Gram plus the Tikhonov diagonal
    sc = p.scaled
    np.testing.assert_allclose(sc.gram - np.diag(sc.lam * sc.d ** 2), sc.op.gram(), rtol=1e-12,
                               atol=1e-14)


def test_bad_input_refused():
    with pytest.raises(TypeError, match="2-D numpy array"):
        DataOperator(np.ones(3))
    assert DataOperator(sp.eye(3, format="csr"), compressed=True).kind == "sparse"
    with pytest.raises(ValueError, match="w: expected shape"):
        DataOperator(np.ones((3, 2))).row_scaled(np.ones(2))


#: modules that may still look at A's storage: the operator itself and the problem file
#: writer (a sparse A is stored as CSR arrays)
STORAGE_MODULES = {"polnlos_opt/problem/operator.py", "polnlos_opt/problem/io.py"}


def test_no_branch_on_a_type_outside_the_operator():
    """The problem, its checks, the backends, the samplers, the harness and the CLI ask the
    operator; none asks scipy whether A is sparse, or compares A's rows with its columns."""
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    branch = re.compile(r"issparse\((\w+\.)*A\)|\bA\.shape\[0\]\s*<\s*(\w+\.)*A\.shape\[1\]")
    found = []
    for path in sorted((root / "polnlos_opt").rglob("*.py")):
        rel = path.relative_to(root).as_posix()
        if rel in STORAGE_MODULES:
            continue
        for i, line in enumerate(path.read_text().splitlines(), 1):
            if branch.search(line):
                found.append(f"{rel}:{i}: {line.strip()}")
    assert not found, "branches on A's type (use problem.op):\n" + "\n".join(found)
