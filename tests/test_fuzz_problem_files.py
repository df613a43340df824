"""Fuzzing problem files (issue 16): random arrays, dtypes and shapes in every key, corrupt
CSR arrays, truncated and bit-flipped bytes, .npy and .mat oddities. Every case is one
ProblemFileError naming the file (and the key when one is at fault), or a documented
acceptance whose Problem is valid and evaluates to a finite objective. Negative or
out-of-range CSR indices never reach scipy (they used to abort the process).

Fast by default; ``--runslow`` runs a longer search.
"""

from __future__ import annotations

import io
import zipfile

import numpy as np
import pytest
import scipy.io as sio
import scipy.sparse as sp
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from polnlos_opt.problem import Problem
from polnlos_opt.problem.io import (CSR_KEYS, OPTIONAL_KEYS, REQUIRED_KEYS, ProblemFileError,
                                    load_problem, problem_arrays)

FAST = settings(max_examples=60, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])
SLOW = settings(max_examples=1000, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])
KEYS = sorted(set(REQUIRED_KEYS) | set(OPTIONAL_KEYS) - {"gram", "Aty", "lipschitz"})


def base_problem(sparse: bool = False) -> Problem:
    rng = np.random.default_rng(0)
    A = rng.random((6, 4))
    A[A < 0.3] = 0.0
    return Problem(A=sp.csr_matrix(A) if sparse else A, y=rng.random(6), n_components=1,
                   I_max=1.0, rho_max=0.6, lam=1e-3, tikhonov_diag=np.ones(4),
                   constraints="exact", image_shape=(2, 2), x_true=rng.random(4),
                   noise_std=np.full(6, 0.01), tv_weight=0.0)


def assert_clean(err: ProblemFileError, path, key: str | None = None) -> None:
    msg = str(err)
    assert str(path) in msg, msg
    assert "Traceback" not in msg and "\n" not in msg, msg
    if key is not None:
        named = [k for k in KEYS + ["A (row indices)", "unknown key", "missing"] if k in msg]
        assert named, msg


def assert_valid(p: Problem) -> None:
    """A documented acceptance: a problem every backend can be handed."""
    assert np.all(np.isfinite(p.y)) and p.y.shape == (p.m,)
    if sp.issparse(p.A):
        assert p.A.indices.min(initial=0) >= 0 and p.A.indices.max(initial=0) < p.n
        assert np.all(np.isfinite(p.A.data))
    else:
        assert np.all(np.isfinite(p.A))
    assert np.isfinite(p.objective(p.project(np.zeros(p.n))))


dtypes = st.sampled_from([np.float64, np.float32, np.float16, np.int8, np.int64, np.uint64,
                          np.uint8, np.complex128, np.bool_, np.dtype("<U3"), np.dtype("S3"),
                          np.dtype("M8[s]")])


@st.composite
def random_arrays(draw):
    dtype = np.dtype(draw(dtypes))
    shape = draw(hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=7))
    if dtype.kind in "fc":
        elements = st.floats(-1e6, 1e6) | st.sampled_from([np.nan, np.inf, -np.inf, 0.0, 1.0])
        if dtype.itemsize <= 4:
            elements = st.floats(-1e3, 1e3, width=16) | st.sampled_from([np.nan, np.inf, 1.0])
        return draw(hnp.arrays(dtype, shape, elements=elements))
    return draw(hnp.arrays(dtype, shape))


@st.composite
def key_mutations(draw):
    """(sparse, key, value): one key of the base problem replaced by a random array (or
    dropped with value None, or an unknown key added)."""
    sparse = draw(st.booleans())
    key = draw(st.sampled_from(KEYS + ["tv_wieght"]))
    value = draw(st.none() | random_arrays() | st.integers(-5, 10).map(np.int64)
                 | st.floats(allow_nan=True, allow_infinity=True).map(np.float64)
                 | st.sampled_from([np.str_("exact"), np.str_("1.0"), np.str_("{}")]))
    return sparse, key, value


def mutated(key, value, sparse=False) -> dict:
    """The arrays of the base problem with ``key`` set to ``value`` (None: removed)."""
    arrays = problem_arrays(base_problem(sparse))
    if value is None:
        arrays.pop(key, None)
    else:
        arrays[key] = value
    return arrays


def check_load(path, key) -> None:
    """The file loads into a valid problem, or is rejected with an error naming ``key``."""
    try:
        p = load_problem(path)
    except ProblemFileError as e:
        assert_clean(e, path, key)
        event("rejected with a named error")
        return
    assert_valid(p)
    event("documented acceptance")


def check_key_case(path, sparse, key, value):
    with open(path, "wb") as f:
        np.savez(f, **mutated(key, value, sparse))  # pickles object arrays: the reader refuses
    check_load(path, key)


@FAST
@given(key_mutations())
def test_fuzz_problem_keys(tmp_path, case):
    check_key_case(tmp_path / "P.npz", *case)


@pytest.mark.slow
@SLOW
@given(key_mutations())
def test_fuzz_problem_keys_long(tmp_path, case):
    check_key_case(tmp_path / "P.npz", *case)


def check_mat_key_case(path, key, value):
    try:
        sio.savemat(path, mutated(key, value))
    except Exception:  # a value MATLAB files cannot hold (datetime, ...): nothing to read
        assume(False)
    check_load(path, key)


@FAST
@given(key_mutations())
def test_fuzz_problem_keys_mat(tmp_path, case):
    check_mat_key_case(tmp_path / "P.mat", *case[1:])


@pytest.mark.slow
@SLOW
@given(key_mutations())
def test_fuzz_problem_keys_mat_long(tmp_path, case):
    check_mat_key_case(tmp_path / "P.mat", *case[1:])


@st.composite
def csr_mutations(draw):
    """Corrupt CSR arrays: indices (negative, >= n, huge), indptr, shape, dtypes."""
    A = base_problem(True).A
    data, indices, indptr = A.data.copy(), A.indices.astype(np.int64), A.indptr.astype(np.int64)
    shape = np.array(A.shape, dtype=np.int64)
    target = draw(st.sampled_from(["indices", "indptr", "shape", "data", "lengths"]))
    ints = st.integers(-2 ** 40, 2 ** 40) | st.integers(-3, 8)
    if target == "indices" and indices.size:
        i = draw(st.integers(0, indices.size - 1))
        indices[i] = draw(ints)
    elif target == "indptr":
        i = draw(st.integers(0, indptr.size - 1))
        indptr[i] = draw(ints)
    elif target == "shape":
        shape = np.array(draw(st.lists(ints, min_size=0, max_size=3)), dtype=np.int64)
    elif target == "data":
        data = draw(random_arrays())
    else:
        indices = indices[: draw(st.integers(0, indices.size))]
    return {"A_data": data, "A_indices": indices, "A_indptr": indptr, "A_shape": shape}


def check_csr_case(path, csr):
    arrays = problem_arrays(base_problem(True))
    arrays.update(csr)
    np.savez(path, **arrays)
    try:
        p = load_problem(path)
    except ProblemFileError as e:
        assert_clean(e, path, "A")
        event("rejected with a named error")
        return
    assert_valid(p)
    event("documented acceptance")


@FAST
@given(csr_mutations())
def test_fuzz_csr_arrays(tmp_path, csr):
    check_csr_case(tmp_path / "S.npz", csr)


@pytest.mark.slow
@SLOW
@given(csr_mutations())
def test_fuzz_csr_arrays_long(tmp_path, csr):
    check_csr_case(tmp_path / "S.npz", csr)


def problem_bytes(suffix: str, sparse: bool = False) -> bytes:
    buf = io.BytesIO()
    arrays = problem_arrays(base_problem(sparse))
    if suffix == ".mat":
        sio.savemat(buf, arrays, do_compression=True)
    else:
        np.savez_compressed(buf, **arrays) if sparse else np.savez(buf, **arrays)
    return buf.getvalue()


@st.composite
def damaged_bytes(draw):
    suffix = draw(st.sampled_from([".npz", ".mat"]))
    raw = bytearray(problem_bytes(suffix, sparse=draw(st.booleans())))
    how = draw(st.sampled_from(["truncate", "flip", "both"]))
    if how in ("truncate", "both"):
        raw = raw[: draw(st.integers(0, len(raw) - 1))]
    if how in ("flip", "both") and raw:
        for _ in range(draw(st.integers(1, 4))):
            i = draw(st.integers(0, len(raw) - 1))
            raw[i] ^= draw(st.integers(1, 255))
    return suffix, bytes(raw)


def check_bytes_case(tmp_path, suffix, raw):
    path = tmp_path / f"D{suffix}"
    path.write_bytes(raw)
    try:
        p = load_problem(path)
    except ProblemFileError as e:
        assert_clean(e, path)
        event("rejected with a named error")
        return
    assert_valid(p)  # a flip in a byte nothing reads (zip comment, padding)
    event("documented acceptance")


@FAST
@given(damaged_bytes())
def test_fuzz_damaged_bytes(tmp_path, case):
    check_bytes_case(tmp_path, *case)


@pytest.mark.slow
@SLOW
@given(damaged_bytes())
def test_fuzz_damaged_bytes_long(tmp_path, case):
    check_bytes_case(tmp_path, *case)


def test_every_truncation_of_a_small_file(tmp_path):
    """All prefixes of a sparse .npz, in steps: none is accepted, none raises anything else."""
    raw = problem_bytes(".npz", sparse=True)
    n = 0
    for cut in range(0, len(raw), max(1, len(raw) // 150)):
        path = tmp_path / "T.npz"
        path.write_bytes(raw[:cut])
        with pytest.raises(ProblemFileError) as e:
            load_problem(path)
        assert_clean(e.value, path)
        n += 1
    assert n >= 100


@pytest.mark.parametrize("case, field", [
    ("negative indices", "A_indices"), ("index = n", "A_indices"), ("no A_shape", "A_shape"),
    ("complex A", "A"), ("string I_max", "I_max"), ("string n_components", "n_components"),
    ("pickled y", "y"), ("plain npy", "single .npy"), ("mat cell", "cell"),
    ("indptr not at 0", "A_indptr"), ("indptr short", "A_indptr"), ("bad meta", "meta_json"),
    ("misspelt key", "unknown key"), ("negative image_shape", "image_shape"),
    ("huge declared array", "memory"), ("crc", "corrupt"),
])
def test_problem_classes_of_the_issue(tmp_path, case, field):
    arrays = problem_arrays(base_problem(True))
    path = tmp_path / "C.npz"
    n = arrays["A_shape"][1]
    edits = {
        "negative indices": lambda: arrays.update(A_indices=-1 - arrays["A_indices"]),
        "index = n": lambda: arrays["A_indices"].__setitem__(0, n),
        "no A_shape": lambda: arrays.pop("A_shape"),
        "complex A": lambda: (arrays.update(A=arrays["A_data"][:4].reshape(2, 2) * 1j),
                              [arrays.pop(k) for k in CSR_KEYS]),
        "string I_max": lambda: arrays.update(I_max=np.str_("1.0")),
        "string n_components": lambda: arrays.update(n_components=np.str_("1")),
        "pickled y": lambda: arrays.update(y=np.array([1.0, "a"], dtype=object)),
        "indptr not at 0": lambda: arrays.update(A_indptr=arrays["A_indptr"] + 1),
        "indptr short": lambda: arrays.update(A_indptr=arrays["A_indptr"][:-1]),
        "bad meta": lambda: arrays.update(meta_json=np.str_("{not json")),
        "misspelt key": lambda: arrays.update(tv_wieght=np.float64(1.0)),
        "negative image_shape": lambda: arrays.update(image_shape=np.array([-2, -2])),
    }
    if case in edits:
        edits[case]()
        np.savez(path, **arrays)
    elif case == "plain npy":
        path = tmp_path / "A.npy"
        np.save(path, np.eye(3))
    elif case == "mat cell":
        path = tmp_path / "C.mat"
        cell = np.empty((1, 2), dtype=object)
        cell[0, 0], cell[0, 1] = np.eye(2), np.ones(2)
        sio.savemat(path, {**problem_arrays(base_problem()), "A": cell})
    elif case == "huge declared array":
        arrays.pop("x_true")
        np.savez(path, **arrays)
        with zipfile.ZipFile(path, "a") as zf:  # a header claiming 10^15 float64 values
            hdr = io.BytesIO()
            np.lib.format.write_array_header_1_0(hdr, {"descr": "<f8", "fortran_order": False,
                                                       "shape": (10 ** 15,)})
            zf.writestr("x_true.npy", hdr.getvalue())
    elif case == "crc":
        raw = bytearray(problem_bytes(".npz"))
        raw[raw.find(b"y.npy") + 200] ^= 0x55
        path.write_bytes(bytes(raw))
    with pytest.raises(ProblemFileError, match=field) as e:
        load_problem(path)
    assert_clean(e.value, path)


def test_documented_acceptances(tmp_path):
    """float32 / integer arrays, (k, 1) vectors, integral-float integers (MATLAB doubles),
    unsorted and repeated CSR entries, a MATLAB sparse A."""
    p = base_problem(True)
    arrays = problem_arrays(p)
    order = np.arange(arrays["A_indptr"][1])[::-1]
    arrays["A_indices"][: order.size] = arrays["A_indices"][order]
    arrays["A_data"][: order.size] = arrays["A_data"][order]
    arrays.update(y=arrays["y"].astype(np.float32)[:, None], n_components=np.float64(1.0),
                  tikhonov_diag=np.ones(4, dtype=np.int8))
    np.savez(tmp_path / "ok.npz", **arrays)
    q = load_problem(tmp_path / "ok.npz")
    np.testing.assert_allclose(q.A.toarray(), p.A.toarray())
    assert q.A.has_sorted_indices and q.n_components == 1
    np.testing.assert_allclose(q.y, p.y, rtol=1e-6)
    mat = problem_arrays(base_problem())
    mat["A"] = sp.csc_matrix(p.A)
    sio.savemat(tmp_path / "ok.mat", mat)
    np.testing.assert_allclose(load_problem(tmp_path / "ok.mat").A.toarray(), p.A.toarray())


@FAST
@given(st.binary(max_size=300), st.sampled_from([".npz", ".mat", ".npy", ".bin"]))
def test_fuzz_random_bytes(tmp_path, raw, suffix):
    assume(suffix != ".npz" or not raw.startswith(b"PK"))
    path = tmp_path / f"R{suffix}"
    path.write_bytes(raw)
    with pytest.raises(ProblemFileError) as e:
        load_problem(path)
    assert_clean(e.value, path)


def test_npy_format_3_members_load_like_format_1(tmp_path):
    """numpy writes format 3.0 (a utf-8 header) for some dtypes; such a file is a valid problem."""
    from polnlos_opt.problem.io import save_problem
    p = base_problem()
    save_problem(p, tmp_path / "v1.npz")
    with zipfile.ZipFile(tmp_path / "v1.npz") as src, \
            zipfile.ZipFile(tmp_path / "v3.npz", "w") as dst:
        for info in src.infolist():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.load(src.open(info)), version=(3, 0))
            dst.writestr(info.filename, buf.getvalue())
    a, b = load_problem(tmp_path / "v1.npz"), load_problem(tmp_path / "v3.npz")
    assert np.array_equal(a.A, b.A) and np.array_equal(a.y, b.y) and a.lam == b.lam
