"""The output folder's caches: light-transport matrices and prepared problems.

Per (scene, model) one *prepare* task builds the LTM once (``cache/ltm/<ltm_key>.npz``,
keyed and checked by ``Scene.ltm_hash()``, model and frames, so every black level and noise
draw of a scene reuses it, and a rerun loads it) and every problem on it, with its
quadratic form Q = A_hat^T A_hat + lam D^2, A_hat^T y, ||A||_2 and the Lipschitz constant
(``cache/problems/<key>.npz``). These are problem data, as P and q are in qpbenchmark:
computed once and not timed. All writes are atomic (temporary file, then rename). A cache
file that is missing, truncated, CRC-corrupt, foreign (other keys, shapes or dtypes) or holds
non-finite numbers counts as missing and is rebuilt, never a traceback: :func:`load_ltm`
checks every array of an LTM file, :func:`cached_problem_info` the CRC of every member of a
problem file and its keys (the worker's :func:`load_cached_problem` then validates every
array, :func:`polnlos_opt.problem.io.load_problem`).
"""

from __future__ import annotations

import json
import zipfile
import zlib
from pathlib import Path

import numpy as np

from ..outputs import save_arrays

#: what a truncated, corrupt or foreign ``.npz`` raises on load
_UNREADABLE = (OSError, ValueError, KeyError, EOFError, IndexError, TypeError,
               zipfile.BadZipFile, zlib.error)
#: members every cached problem file holds
_PROBLEM_MEMBERS = ("y", "n_components", "I_max", "rho_max", "lam", "tikhonov_diag")


class CacheFileError(ValueError):
    """A cache file whose arrays do not fit the problem; the message names the file."""


def save_cached_problem(p, path: Path, *, quadratic_form: bool = True) -> dict:
    """Write problem ``p`` with ||A||_2 and (``quadratic_form``) its scaled Q, A_hat^T y and
    Lipschitz constant, atomically; returns :func:`problem_info`."""
    from ..problem.io import problem_arrays

    arrays = problem_arrays(p)
    arrays["a_norm"] = np.float64(p.a_norm)
    if quadratic_form:
        sc = p.scaled
        arrays.update(gram=sc.gram, Aty=sc.Aty, lipschitz=np.float64(sc.lipschitz))
    save_arrays(path, arrays)
    return problem_info(path)


def load_cached_problem(path: Path):
    """The :class:`Problem` of ``path`` with whichever of ||A||_2, Q, A_hat^T y and L the
    file holds already in its caches (the rest is computed on first use)."""
    from ..problem.io import load_problem

    p = load_problem(path)
    with np.load(path, allow_pickle=False) as z:
        if "a_norm" in z.files:
            p.use_precomputed(a_norm=float(z["a_norm"]))
        if "gram" in z.files:
            gram = _finite_array(z, "gram", (p.n, p.n), path)
            Aty = _finite_array(z, "Aty", (p.n,), path)
            lipschitz = float(_finite_array(z, "lipschitz", (), path))
            if not lipschitz > 0:
                raise CacheFileError(f"cache file {path}: lipschitz: must be > 0, got {lipschitz}")
            p.use_precomputed(gram=gram, Aty=Aty, lipschitz=lipschitz)
    return p


def _finite_array(z, key: str, shape: tuple, path) -> np.ndarray:
    """Member ``key`` of an open ``.npz``: float of ``shape``, finite; CacheFileError if not."""
    if key not in z.files:
        raise CacheFileError(f"cache file {path}: {key}: missing")
    a = z[key]
    if a.dtype.kind != "f" or a.shape != shape or not np.all(np.isfinite(a)):
        raise CacheFileError(f"cache file {path}: {key}: expected finite floats of shape {shape}, "
                             f"got {a.dtype} {a.shape}")
    return a


def problem_info(path: Path) -> dict:
    """Sizes of a problem file (n, m, n_components, image_rows, image_cols) and its
    regulariser and weight as its meta records them (regulariser, weight_rule, weight,
    weight_rule_seconds; empty / None in files without them)."""
    with np.load(path, allow_pickle=False) as z:
        shape = z["image_shape"].tolist() if "image_shape" in z.files else []
        A_shape = z["A"].shape if "A" in z.files else tuple(z["A_shape"].tolist())
        try:
            meta = json.loads(str(z["meta_json"])) if "meta_json" in z.files else {}
        except json.JSONDecodeError:
            meta = {}
        meta = meta if isinstance(meta, dict) else {}
        return {"n": int(A_shape[1]), "m": int(A_shape[0]), "n_components": int(z["n_components"]),
                "image_rows": int(shape[0]) if shape else 0,
                "image_cols": int(shape[1]) if len(shape) > 1 else 0,
                "regulariser": str(meta.get("regulariser", "")),
                "weight_rule": str(meta.get("weight_rule", "")),
                "weight": _float_or_none(meta.get("weight_relative")),
                "weight_rule_seconds": _float_or_none(meta.get("weight_rule_seconds"))}


def _float_or_none(v):
    try:
        return float(v)
    except (TypeError, ValueError):
        return None


def cached_problem_info(path: Path) -> dict | None:
    """:func:`problem_info` of a cached problem, or None if missing, truncated, CRC-corrupt
    or without the problem's keys (then it is rebuilt)."""
    if not Path(path).is_file():
        return None
    try:
        with zipfile.ZipFile(path) as zf:
            members = {n[:-4] for n in zf.namelist() if n.endswith(".npy")}
            if zf.testzip() is not None or not set(_PROBLEM_MEMBERS) <= members \
                    or not ({"A"} <= members or {"A_data", "A_shape"} <= members):
                return None
        return problem_info(path)
    except _UNREADABLE:
        return None


def read_json_or_none(path: Path):
    """The JSON value of a cache file, or None if it is missing, truncated or not JSON (a
    reference outcome written before a crash: the sweep then recomputes it)."""
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None


def load_ltm(scene, model: str, frames: str, path: Path):
    """The LTM cached at ``path`` if it was built for this scene's ``ltm_hash()``, model
    and frames with the expected shape; None if missing, unreadable or built for another."""
    import forward

    if not Path(path).exists():
        return None
    n_in, n_out = forward.model_shape(scene, model)
    shape = (scene.camera.n_patches * n_out, scene.monitor.n_pixels * n_in)
    try:
        with np.load(path, allow_pickle=False) as z:
            if (str(z["scene_hash"]) != scene.ltm_hash() or str(z["model"]) != model
                    or str(z["frames"]) != frames):
                return None
            matrix, offset = z["matrix"], z["offset"]
    except _UNREADABLE:
        return None
    if (matrix.shape != shape or matrix.dtype != np.float64 or offset.shape != (shape[0],)
            or offset.dtype != np.float64 or not np.all(np.isfinite(matrix))
            or not np.all(np.isfinite(offset))):
        return None
    return forward.LTM(matrix=matrix, model=model, n_in=n_in, n_out=n_out,
                       n_patches=scene.camera.n_patches, n_pixels=scene.monitor.n_pixels,
                       frames=frames, offset=offset, build_seconds=0.0,
                       scene_hash=scene.ltm_hash())


def load_or_build_ltm(scene, model: str, frames: str, path: Path):
    """The cached LTM of ``path`` (:func:`load_ltm`), or a new one built and cached there."""
    import forward

    ltm = load_ltm(scene, model, frames, path)
    if ltm is not None:
        return ltm
    ltm = forward.build_ltm(scene, model, frames=frames)
    save_arrays(path, {"matrix": ltm.dense(), "offset": ltm.offset,
                       "scene_hash": np.str_(ltm.scene_hash), "model": np.str_(model),
                       "frames": np.str_(frames)})
    return ltm
