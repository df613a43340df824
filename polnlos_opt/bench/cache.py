"""The output folder's caches: light-transport matrices and prepared problems.

Per (scene, model) one *prepare* task builds the LTM once (``cache/ltm/<ltm_key>.npz``,
keyed and checked by ``Scene.ltm_hash()``, model and frames, so every black level and noise
draw of a scene reuses it, and a rerun loads it) and every problem on it, with its
quadratic form Q = A_hat^T A_hat + lam D^2, A_hat^T y, ||A||_2 and the Lipschitz constant
(``cache/problems/<key>.npz``). These are problem data, as P and q are in qpbenchmark:
computed once and not timed. All writes are atomic (temporary file, then rename); an
unreadable or mismatching LTM file is rebuilt.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np

#: what a truncated, corrupt or foreign ``.npz`` raises on load
_UNREADABLE = (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile)


def _save_npz(path: Path, arrays: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        np.savez(f, **arrays)
    os.replace(tmp, path)


def save_cached_problem(p, path: Path, *, quadratic_form: bool = True) -> dict:
    """Write problem ``p`` with ||A||_2 and (``quadratic_form``) its scaled Q, A_hat^T y and
    Lipschitz constant, atomically; returns :func:`problem_info`."""
    from ..problem.io import problem_arrays

    arrays = problem_arrays(p)
    arrays["a_norm"] = np.float64(p.a_norm)
    if quadratic_form:
        sc = p.scaled
        arrays.update(gram=sc.gram, Aty=sc.Aty, lipschitz=np.float64(sc.lipschitz))
    _save_npz(Path(path), arrays)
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
            p.use_precomputed(gram=z["gram"], Aty=z["Aty"], lipschitz=float(z["lipschitz"]))
    return p


def problem_info(path: Path) -> dict:
    """Sizes of a problem file: n, m, n_components, image_rows, image_cols."""
    with np.load(path, allow_pickle=False) as z:
        shape = z["image_shape"].tolist() if "image_shape" in z.files else []
        A_shape = z["A"].shape if "A" in z.files else tuple(z["A_shape"].tolist())
        return {"n": int(A_shape[1]), "m": int(A_shape[0]), "n_components": int(z["n_components"]),
                "image_rows": int(shape[0]) if shape else 0,
                "image_cols": int(shape[1]) if len(shape) > 1 else 0}


def cached_problem_info(path: Path) -> dict | None:
    """:func:`problem_info` of a cached problem, or None if missing or unreadable (rebuild)."""
    try:
        return problem_info(path) if Path(path).exists() else None
    except _UNREADABLE:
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
                    or str(z["frames"]) != frames or z["matrix"].shape != shape):
                return None
            matrix, offset = z["matrix"], z["offset"]
    except _UNREADABLE:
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
    _save_npz(Path(path), {"matrix": ltm.dense(), "offset": ltm.offset,
                           "scene_hash": np.str_(ltm.scene_hash), "model": np.str_(model),
                           "frames": np.str_(frames)})
    return ltm
