"""Problem export / import (``.npz``, and ``.mat`` for MATLAB users).

Schema (every array in the problem's own units, no hidden scaling): the file means exactly
    minimise ||A x - y||^2 + ls_offset + lam ||tikhonov_diag * x||^2 + tv_weight TV(x)
    subject to the constraint set
with x ordered pixel by pixel, s0 first, ``n_components`` per pixel, and TV(x) the isotropic
total variation (forward differences, Neumann boundary, pixels row-major on image_shape) of
each of the ``tv_components``, summed (:mod:`polnlos_opt.problem.regularisers`).

=================  ======================================================================
key                meaning
=================  ======================================================================
A                  dense (m, n) float64, or, for sparse A, the CSR arrays:
A_data, A_indices, A_indptr, A_shape
y                  (m,) measurements (ambient term already subtracted)
n_components       1, 3 or 4
I_max              upper bound of s0
rho_max            maximum degree of polarisation, (0, 1]
lam                Tikhonov weight (physical units)
tikhonov_diag      (n,) diagonal of Gamma
constraints        "exact" (box + Stokes cone) or "thesis" (see polnlos_opt.constraints)
image_shape        (rows, cols) of the monitor (required when tv_weight > 0)
tv_weight          optional TV weight (physical units), >= 0; absent = 0 (schema 1 files)
tv_components      optional (k,) int component indices carrying TV (0 = s0, 1 = s1, 2 = s2);
                   absent = (0,)
noise_std          optional (m,) per-entry noise std of y (used by the weight rules)
a_norm             optional ||A||_2 (saves a Lanczos run on load)
ls_offset          optional constant of the least-squares term, >= 0; absent = 0. A compressed
                   problem (A = S_k V_k^T, y = U_k^T y_full) stores ||y_full||^2 - ||y||^2
                   here and its truncation bound in meta_json["compression"]
x_true             optional (n,) ground truth
meta_json          optional JSON string of provenance (scene, model, seed, ...)
=================  ======================================================================

Reading (:func:`load_problem`) validates every array before any library sees it and raises
:class:`ProblemFileError` naming the file and the key: ``.npz`` headers are read first
(object arrays, i.e. pickles, are refused and never loaded; the declared sizes are checked
against the available memory), then the data (a truncated or CRC-corrupt member is an error,
not a traceback); ``.mat`` variables are listed first (cell, struct and object arrays are
refused). Numbers must be real: integer or floating arrays (float16/32 and integers are
converted to float64); complex, boolean and text arrays are refused, as are NaN and Inf.
Integer keys (``n_components``, ``image_shape``, ``tv_components``, ``schema_version``, the
CSR index arrays) accept integral floats (MATLAB stores doubles). Vectors may be stored as
(k,), (k, 1) or (1, k). The CSR arrays must satisfy the CSR invariants (``A_indptr`` of
length m + 1, starting at 0, non-decreasing, ending at nnz = len(A_indices) = len(A_data);
every index in [0, n)); unsorted indices are accepted and sorted, repeated (row, column)
entries are summed, as scipy does. A sparse ``A`` saved by MATLAB (a ``.mat`` sparse
variable) is accepted under the same checks. Documented defaults: ``constraints`` "exact",
``image_shape`` none, ``schema_version`` 1, ``tv_weight`` 0, ``tv_components`` (0,), no
``noise_std``, ``a_norm``, ``x_true`` or ``meta_json``, ``ls_offset`` 0. Any other key is
refused, so a misspelt key is never silently ignored. A file whose arrays would not fit in
memory when read (:func:`polnlos_opt.problem.memory.load_bytes`: the declared arrays, read once,
and the finiteness check's mask) is refused with the estimate before any data is read; solving
it is checked by the solver's caller (``polnlos solve``:
:func:`polnlos_opt.problem.memory.check_solve_memory`).
"""

from __future__ import annotations

import json
import math
import os
import zipfile
from pathlib import Path

import numpy as np
import scipy.io as sio
import scipy.sparse as sp

from forward.memory import InsufficientMemoryError, require_memory

from .core import Problem, ProblemError
from .memory import load_bytes

SCHEMA_VERSION = 2  #: 2 adds tv_weight, tv_components, noise_std, a_norm; 1 files still load

#: keys a problem file must hold (besides A or its CSR arrays)
REQUIRED_KEYS = ("y", "n_components", "I_max", "rho_max", "lam", "tikhonov_diag")
#: the CSR arrays of a sparse A (all four, or none)
CSR_KEYS = ("A_data", "A_indices", "A_indptr", "A_shape")
#: optional keys; ``gram``, ``Aty``, ``lipschitz`` are the harness cache's precomputed
#: quadratic form (:mod:`polnlos_opt.bench.cache`), read there
OPTIONAL_KEYS = ("A", *CSR_KEYS, "constraints", "image_shape", "schema_version", "meta_json",
                 "tv_weight", "tv_components", "noise_std", "a_norm", "x_true", "ls_offset",
                 "gram", "Aty", "lipschitz")
_MAX_INT = 2 ** 62  #: integers beyond this are refused before any cast
_NPY_MAGIC = b"\x93NUMPY"
_MAT_CLASSES = {"double", "single", "int8", "uint8", "int16", "uint16", "int32", "uint32",
                "int64", "uint64", "logical", "char", "sparse"}
_MAT_ITEMSIZE = {"double": 8, "single": 4, "int8": 1, "uint8": 1, "int16": 2, "uint16": 2,
                 "int32": 4, "uint32": 4, "int64": 8, "uint64": 8, "logical": 1, "char": 4}


class ProblemFileError(ProblemError):
    """A problem file that cannot be read or breaks the schema; the message names the file
    and the key."""


class ProblemFileTooLarge(ProblemFileError, InsufficientMemoryError):
    """A problem file whose arrays (or quadratic form) would not fit in memory."""


def problem_arrays(p: Problem) -> dict:
    out = {"y": p.y, "n_components": np.int64(p.n_components), "I_max": np.float64(p.I_max),
           "rho_max": np.float64(p.rho_max), "lam": np.float64(p.lam),
           "tikhonov_diag": p.tikhonov_diag, "constraints": np.str_(p.constraints),
           "image_shape": np.asarray(p.image_shape, dtype=np.int64),
           "schema_version": np.int64(SCHEMA_VERSION),
           "meta_json": np.str_(json.dumps(p.meta, default=str)),
           "tv_weight": np.float64(p.tv_weight),
           "tv_components": np.asarray(p.tv_components, dtype=np.int64)}
    if p.noise_std is not None:
        out["noise_std"] = np.asarray(p.noise_std, dtype=np.float64)
    if p.a_norm_given is not None:
        out["a_norm"] = np.float64(p.a_norm_given)
    if p.ls_offset:
        out["ls_offset"] = np.float64(p.ls_offset)
    if p.op.sparse:
        A = sp.csr_matrix(p.A)
        out.update(A_data=A.data, A_indices=A.indices, A_indptr=A.indptr,
                   A_shape=np.asarray(A.shape, dtype=np.int64))
    else:
        out["A"] = np.asarray(p.A, dtype=np.float64)
    if p.x_true is not None:
        out["x_true"] = p.x_true
    return out


def save_problem(p: Problem, path: str | Path) -> Path:
    """Write ``path`` (.npz or .mat) atomically (temporary file, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = problem_arrays(p)
    tmp = path.with_name(path.name + ".tmp")
    if path.suffix not in (".mat", ".npz"):
        raise ProblemError(f"out: problem files end in .npz or .mat, got {path.name!r}")
    with open(tmp, "wb") as f:
        if path.suffix == ".mat":
            sio.savemat(f, arrays, do_compression=True)
        else:
            np.savez(f, **arrays)
    os.replace(tmp, path)
    return path



def _preview(a) -> str:
    text = repr(a.ravel()[:3].tolist()) if isinstance(a, np.ndarray) else repr(a)
    return text if len(text) < 80 else text[:77] + "..."


def _dtype_problem(a: np.ndarray) -> str | None:
    """Why an array's dtype cannot hold real numbers, or None if it can."""
    dt = a.dtype
    if dt.hasobject:
        return ("an object array (a MATLAB cell or struct array, or pickled Python objects) "
                "is not accepted; store a numeric array")
    if dt.kind == "c":
        return "complex values are not accepted (the imaginary part would be lost)"
    if dt.kind in "US":
        return f"expected numbers, got text {_preview(a)}"
    if dt.kind == "b":
        return f"expected numbers, got booleans {_preview(a)}"
    if dt.kind not in "fiu":
        return f"expected a real numeric array, got dtype {dt}"
    return None


class _Reader:
    """Validating accessors over the raw arrays of one file (``fail`` names the file)."""

    def __init__(self, path: Path, arrays: dict):
        self.path, self.d = path, arrays

    def fail(self, msg: str) -> ProblemFileError:
        return ProblemFileError(f"problem file {self.path}: {msg}")

    def numeric(self, key: str, *, integer: bool = False) -> np.ndarray:
        a = self.d[key]
        if sp.issparse(a):
            raise self.fail(f"{key}: expected a dense array, got a sparse matrix")
        a = np.asarray(a)
        why = _dtype_problem(a)
        if why:
            raise self.fail(f"{key}: {why}")
        if a.dtype.kind == "f":
            with np.errstate(over="ignore"):
                a = a.astype(np.float64, copy=False)  # float64 as read: no copy
            if not np.isfinite(a).all():  # only a failing array pays for the index search
                bad = np.flatnonzero(~np.isfinite(a))
                raise self.fail(f"{key}: contains NaN or Inf at {bad.size} entries "
                                f"(first flat index {bad[0]})")
        if not integer:
            return a.astype(np.float64, copy=False)
        if a.size and (a.min() < -_MAX_INT or a.max() > _MAX_INT):
            raise self.fail(f"{key}: integers out of range, got {_preview(a)}")
        if a.dtype.kind == "f" and np.any(a != np.round(a)):
            raise self.fail(f"{key}: expected integers, got {_preview(a)}")
        return a.astype(np.int64)

    def vector(self, key: str, *, integer: bool = False, length: int | None = None) -> np.ndarray:
        a = self.numeric(key, integer=integer)
        if a.ndim > 2 or (a.ndim == 2 and min(a.shape) > 1):
            raise self.fail(f"{key}: expected a vector, got an array of shape {a.shape}")
        a = a.ravel()
        if length is not None and a.size != length:
            raise self.fail(f"{key}: expected {length} entries, got {a.size}")
        return a

    def scalar(self, key: str, *, integer: bool = False):
        a = self.numeric(key, integer=integer)
        if a.size != 1:
            raise self.fail(f"{key}: expected a single number, got an array of shape {a.shape}")
        return int(a.ravel()[0]) if integer else float(a.ravel()[0])

    def string(self, key: str) -> str:
        a = self.d[key]
        if isinstance(a, str):
            return a
        a = np.asarray(a)
        if a.size == 1 and a.dtype.kind == "U":
            return str(a.ravel()[0])
        if a.size == 1 and a.dtype.kind == "S":
            try:
                return a.ravel()[0].decode("utf-8")
            except UnicodeDecodeError:
                raise self.fail(f"{key}: text is not valid UTF-8") from None
        raise self.fail(f"{key}: expected a string, got {a.dtype} array of shape {a.shape}")


def _compressed_arrays(r: _Reader, data, indices, indptr, n_major: int, n_minor: int,
                       names: tuple[str, str, str], axes: tuple[str, str]) -> None:
    """Check the CSR (or CSC) invariants; ``names`` of data, indices, indptr, ``axes`` the
    names of the major and minor dimension (rows, columns for CSR)."""
    kd, ki, kp = names
    major, minor = axes
    if indptr.size != n_major + 1:
        raise r.fail(f"{kp}: expected {major} + 1 = {n_major + 1} entries, got {indptr.size}")
    if indptr[0] != 0:
        raise r.fail(f"{kp}: must start at 0, got {indptr[0]}")
    if np.any(np.diff(indptr) < 0):
        first = int(np.flatnonzero(np.diff(indptr) < 0)[0])
        raise r.fail(f"{kp}: must be non-decreasing, decreases after entry {first}")
    if indices.size != data.size:
        raise r.fail(f"{ki}: {indices.size} entries but {kd} has {data.size}")
    if indptr[-1] != indices.size:
        raise r.fail(f"{kp}: ends at {indptr[-1]}, but nnz = len({ki}) = {indices.size}")
    if indices.size and (indices.min() < 0 or indices.max() >= n_minor):
        raise r.fail(f"{ki}: every index must be in [0, {n_minor}) ({minor}), got range "
                     f"[{indices.min()}, {indices.max()}]")


def _sparse_a(r: _Reader) -> sp.csr_matrix:
    missing = [k for k in CSR_KEYS if k not in r.d]
    if missing:
        raise r.fail(f"{', '.join(missing)}: missing; a sparse A needs all of "
                     f"{', '.join(CSR_KEYS)}")
    if "A" in r.d:
        raise r.fail("A: both a dense 'A' and the CSR arrays are present; keep one")
    shape = r.vector("A_shape", integer=True)
    if shape.size != 2 or shape.min() < 1:
        raise r.fail(f"A_shape: expected (m, n) with m, n >= 1, got {shape.tolist()}")
    m, n = (int(s) for s in shape)
    data = r.vector("A_data")
    indices = r.vector("A_indices", integer=True)
    indptr = r.vector("A_indptr", integer=True)
    _compressed_arrays(r, data, indices, indptr, m, n, ("A_data", "A_indices", "A_indptr"),
                       ("rows m", "columns n"))
    A = sp.csr_matrix((data, indices, indptr), shape=(m, n))
    A.sum_duplicates()
    return A


def _matlab_sparse_a(r: _Reader, A) -> sp.csr_matrix:
    A = A.tocsc() if not isinstance(A, (sp.csc_matrix, sp.csc_array)) else A
    data = np.asarray(A.data)
    why = _dtype_problem(data)
    if why:
        raise r.fail(f"A: {why}")
    data = data.astype(np.float64)
    if not np.all(np.isfinite(data)):
        raise r.fail("A: contains NaN or Inf")
    indices, indptr = np.asarray(A.indices, np.int64), np.asarray(A.indptr, np.int64)
    m, n = A.shape
    _compressed_arrays(r, data, indices, indptr, n, m, ("A", "A (row indices)", "A (column pointers)"),
                       ("columns n", "rows m"))
    A = sp.csc_matrix((data, indices, indptr), shape=(m, n)).tocsr()
    A.sum_duplicates()
    return A


def _read_header(f, version):
    fmt = np.lib.format
    if version == (1, 0):
        return fmt.read_array_header_1_0(f)
    if version in ((2, 0), (3, 0)):  # 3.0 is 2.0 with a utf-8 header: ASCII for our dtypes
        return fmt.read_array_header_2_0(f)
    raise ValueError(f"unsupported .npy format version {version}")


def load_bytes_of_file(path: str | Path) -> int:
    """:func:`load_bytes` from a ``.npz`` file's headers (no data read)."""
    total, a_entries = 0, 0
    with zipfile.ZipFile(path) as zf:
        for info in zf.infolist():
            with zf.open(info) as f:
                shape, _, dtype = _read_header(f, np.lib.format.read_magic(f))
            size = math.prod(shape)
            total += size * dtype.itemsize
            if info.filename in ("A.npy", "A_data.npy"):
                a_entries = size
    return load_bytes(total, a_entries)


def _read_npz(path: Path) -> dict:
    """Every member of an ``.npz``: headers first (no pickles, sizes within memory), then data."""
    fail = _Reader(path, {}).fail
    try:
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as e:
        raise fail(f"unreadable, not a valid .npz (zip) file ({type(e).__name__}: {e})") from None
    with zf:
        headers = {}
        for info in zf.infolist():
            key = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
            if key in headers:
                raise fail(f"{key}: stored twice")
            try:
                with zf.open(info) as f:
                    shape, _, dtype = _read_header(f, np.lib.format.read_magic(f))
            except Exception as e:  # any malformed header of an untrusted file
                raise fail(f"{key}: unreadable, corrupt or not a numpy array "
                           f"({type(e).__name__}: {e})") from None
            if dtype.hasobject:
                raise fail(f"{key}: an object array (pickled Python objects) is not accepted; "
                           f"store a numeric array")
            headers[key] = (info, shape, dtype)
        total = sum(math.prod(shape) * dtype.itemsize for _, shape, dtype in headers.values())
        a_entries = max((math.prod(headers[k][1]) for k in ("A", "A_data") if k in headers),
                        default=0)
        require_memory(load_bytes(total, a_entries), "reading its arrays", f"problem file {path}",
                       hint="the declared array sizes do not fit", error=ProblemFileTooLarge)
        arrays = {}
        for key, (info, _, _) in headers.items():
            try:
                with zf.open(info) as f:
                    arrays[key] = np.lib.format.read_array(f, allow_pickle=False)
            except Exception as e:  # truncated, CRC error, zlib error, short read
                raise fail(f"{key}: unreadable, the file is truncated or corrupt "
                           f"({type(e).__name__}: {e})") from None
    return arrays


def _read_mat(path: Path) -> dict:
    """Every variable of a ``.mat``: listed first (no cells, structs or objects), then read."""
    fail = _Reader(path, {}).fail
    try:
        entries = sio.whosmat(path)
    except Exception as e:  # any malformed MAT file
        raise fail(f"unreadable, not a valid .mat file ({type(e).__name__}: {e})") from None
    total = 0
    for name, shape, cls in entries:
        if cls not in _MAT_CLASSES:
            raise fail(f"{name}: a MATLAB {cls} array is not accepted; store a numeric array "
                       f"or a string")
        total += math.prod(shape) * _MAT_ITEMSIZE.get(cls, 0)
    require_memory(load_bytes(total, total // 8), "reading its arrays", f"problem file {path}",
                   hint="the declared array sizes do not fit", error=ProblemFileTooLarge)
    try:
        d = sio.loadmat(path, squeeze_me=True, chars_as_strings=True)
    except Exception as e:  # truncated or corrupt data after a readable directory
        raise fail(f"unreadable, the file is truncated or corrupt ({type(e).__name__}: {e})") from None
    return {k: v for k, v in d.items() if not k.startswith("__")}


def _read_arrays(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            magic = f.read(8)
    except OSError as e:
        raise ProblemFileError(f"problem file {path}: unreadable ({e})") from None
    if path.suffix == ".mat":
        return _read_mat(path)
    if magic.startswith(_NPY_MAGIC):
        raise ProblemFileError(f"problem file {path}: a single .npy array, not a problem; a "
                               f"problem file is an .npz (or .mat) holding the keys "
                               f"{', '.join(REQUIRED_KEYS)} and A (or the CSR arrays)")
    if path.suffix != ".npz" and not magic.startswith(b"PK"):
        raise ProblemFileError(f"problem file {path}: unreadable, problem files are .npz or .mat")
    return _read_npz(path)


def load_problem(path: str | Path) -> Problem:
    """Read a problem written by :func:`save_problem` (or by anyone following the schema),
    validating every key first (module docstring); :class:`ProblemFileError` names the
    file and the key."""
    path = Path(path)
    if not path.exists():
        raise ProblemFileError(f"problem file {str(path)!r} does not exist")
    if not path.is_file():
        raise ProblemFileError(f"problem file {str(path)!r} is not a file")
    r = _Reader(path, _read_arrays(path))
    d = r.d
    unknown = sorted(set(d) - set(REQUIRED_KEYS) - set(OPTIONAL_KEYS))
    if unknown:
        raise r.fail(f"unknown key(s) {unknown}; allowed: {sorted(REQUIRED_KEYS + OPTIONAL_KEYS)}")
    missing = [k for k in REQUIRED_KEYS if k not in d]
    if missing:
        raise r.fail(f"missing key(s) {missing}")
    if "A" in d and sp.issparse(d["A"]):
        A = _matlab_sparse_a(r, d["A"])
    elif "A" in d and not any(k in d for k in CSR_KEYS):
        A = r.numeric("A")
        if A.ndim != 2:
            raise r.fail(f"A: must be 2-D, got shape {A.shape}")
    elif any(k in d for k in CSR_KEYS):
        A = _sparse_a(r)
    else:
        raise r.fail("A: missing; needs 'A' or 'A_data', 'A_indices', 'A_indptr', 'A_shape'")
    m, n = A.shape
    version = r.scalar("schema_version", integer=True) if "schema_version" in d else 1
    if version < 1:
        raise r.fail(f"schema_version: must be >= 1, got {version}")
    if version > SCHEMA_VERSION:
        raise r.fail(f"schema_version: {version} is newer than this reader's {SCHEMA_VERSION}")
    meta = {}
    if "meta_json" in d:
        try:
            meta = json.loads(r.string("meta_json"))
        except json.JSONDecodeError as e:
            raise r.fail(f"meta_json: not valid JSON ({e})") from None
        if not isinstance(meta, dict):
            raise r.fail(f"meta_json: expected a JSON object, got {type(meta).__name__}")
    shape = ()
    if "image_shape" in d:
        shape = tuple(int(s) for s in r.vector("image_shape", integer=True))
        if shape and (len(shape) != 2 or min(shape) < 1 or max(shape) > n):
            raise r.fail(f"image_shape: expected (rows, cols) with 1 <= rows, cols <= n, "
                         f"got {list(shape)}")
    n_components = r.scalar("n_components", integer=True)
    kw = dict(A=A, y=r.vector("y", length=m), n_components=n_components,
              I_max=r.scalar("I_max"), rho_max=r.scalar("rho_max"), lam=r.scalar("lam"),
              tikhonov_diag=r.vector("tikhonov_diag", length=n),
              constraints=r.string("constraints") if "constraints" in d else "exact",
              image_shape=shape, meta=meta,
              x_true=r.vector("x_true", length=n) if "x_true" in d else None,
              a_norm_given=r.scalar("a_norm") if "a_norm" in d else None,
              noise_std=r.vector("noise_std", length=m) if "noise_std" in d else None,
              tv_weight=r.scalar("tv_weight") if "tv_weight" in d else 0.0,
              ls_offset=r.scalar("ls_offset") if "ls_offset" in d else 0.0,
              tv_components=(tuple(int(k) for k in r.vector("tv_components", integer=True))
                             if "tv_components" in d else (0,)))
    try:
        return Problem(**kw)
    except ProblemError as e:
        raise r.fail(str(e)) from None
