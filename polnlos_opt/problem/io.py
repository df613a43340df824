"""Problem export / import (``.npz``, and ``.mat`` for MATLAB users).

Schema (every array in the problem's own units, no hidden scaling): the file means exactly
    minimise ||A x - y||^2 + lam ||tikhonov_diag * x||^2 + tv_weight TV(x)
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
x_true             optional (n,) ground truth
meta_json          optional JSON string of provenance (scene, model, seed, ...)
=================  ======================================================================
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import scipy.io as sio
import scipy.sparse as sp

from .core import Problem, ProblemError

SCHEMA_VERSION = 2  #: 2 adds tv_weight, tv_components, noise_std, a_norm; 1 files still load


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
    if sp.issparse(p.A):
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
    if path.suffix == ".mat":
        with open(tmp, "wb") as f:
            sio.savemat(f, arrays, do_compression=True)
    elif path.suffix == ".npz":
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
    else:
        raise ProblemError(f"out: problem files end in .npz or .mat, got {path.name!r}")
    os.replace(tmp, path)
    return path


def _scalar(d, key, kind):
    if key not in d:
        raise ProblemError(f"problem file: missing key {key!r}")
    v = np.asarray(d[key]).ravel()
    if v.size != 1:
        raise ProblemError(f"problem file: {key!r} must be a scalar")
    return kind(v[0])


def load_problem(path: str | Path) -> Problem:
    """Read a problem written by :func:`save_problem` (or by anyone following the schema)."""
    path = Path(path)
    if not path.exists():
        raise ProblemError(f"problem file {str(path)!r} does not exist")
    try:
        if path.suffix == ".mat":
            d = sio.loadmat(path, squeeze_me=True)
        else:
            with np.load(path, allow_pickle=False) as z:
                d = {k: z[k] for k in z.files}
    except (ValueError, OSError) as e:
        raise ProblemError(f"problem file {path}: unreadable ({e})") from None
    if "A" in d:
        A = np.asarray(d["A"], dtype=float)
        if A.ndim != 2:
            raise ProblemError("problem file: 'A' must be 2-D")
    elif "A_data" in d:
        shape = tuple(int(s) for s in np.asarray(d["A_shape"]).ravel())
        A = sp.csr_matrix((np.asarray(d["A_data"], float).ravel(),
                           np.asarray(d["A_indices"]).ravel(), np.asarray(d["A_indptr"]).ravel()),
                          shape=shape)
    else:
        raise ProblemError("problem file: needs 'A' or 'A_data', 'A_indices', 'A_indptr', 'A_shape'")
    for key in ("y", "tikhonov_diag"):
        if key not in d:
            raise ProblemError(f"problem file: missing key {key!r}")
    meta = {}
    if "meta_json" in d:
        try:
            meta = json.loads(str(d["meta_json"]))
        except json.JSONDecodeError:
            meta = {}
    x_true = np.asarray(d["x_true"], float).ravel() if "x_true" in d else None
    shape = tuple(int(s) for s in np.asarray(d.get("image_shape", [])).ravel())
    version = _scalar(d, "schema_version", int) if "schema_version" in d else 1
    if version > SCHEMA_VERSION:
        raise ProblemError(f"problem file: schema_version {version} is newer than this "
                           f"reader's {SCHEMA_VERSION}")
    tv_weight = _scalar(d, "tv_weight", float) if "tv_weight" in d else 0.0
    tv_components = (tuple(int(k) for k in np.asarray(d["tv_components"]).ravel())
                     if "tv_components" in d else (0,))
    noise_std = np.asarray(d["noise_std"], float).ravel() if "noise_std" in d else None
    a_norm = _scalar(d, "a_norm", float) if "a_norm" in d else None
    return Problem(A=A, y=np.asarray(d["y"], float).ravel(),
                   n_components=_scalar(d, "n_components", int), I_max=_scalar(d, "I_max", float),
                   rho_max=_scalar(d, "rho_max", float), lam=_scalar(d, "lam", float),
                   tikhonov_diag=np.asarray(d["tikhonov_diag"], float).ravel(),
                   constraints=str(np.asarray(d.get("constraints", "exact")).ravel()[0]),
                   image_shape=shape, x_true=x_true, meta=meta, a_norm_given=a_norm,
                   noise_std=noise_std, tv_weight=tv_weight, tv_components=tv_components)
