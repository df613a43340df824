"""An inversion LTM integrated over sub-pixels and sub-patches (the discretisation of
:func:`forward.simulate_data`, used as a model rather than as data).

:func:`build_ltm` samples the light transport once per (monitor pixel, wall patch) pair: at
the pixel's and the patch's centres. The wall's glossy lobe varies across a 1 cm pixel and a
1.25 cm patch, so that point sample is the largest part of the model mismatch on glossy-close
(results/tv_floor.md). :func:`build_subdivided_ltm` builds the LTM of the scene split
``subdivide`` x ``subdivide`` (:func:`forward.simulate.fine_scene`) and reduces it to the
scene's own unknowns and patches: a patch row is the mean of its sub-patches' rows, a pixel
column the sum of its sub-pixels' columns (every sub-pixel shows its pixel's radiance). The
result has the coarse LTM's shape and meaning; it costs ``subdivide**4`` times the coarse
LTM's memory while it is built (checked before allocating, as :func:`build_ltm` does).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .ltm import LTM, build_ltm, model_shape
from .scene import Scene
from .simulate import fine_scene


def build_subdivided_ltm(scene: Scene, model: str = "linear", subdivide: int = 2, *,
                         frames: str = "exact") -> LTM:
    """The ``model`` LTM of ``scene`` integrated over ``subdivide`` x ``subdivide`` sub-pixels
    and sub-patches (module docstring); ``subdivide`` = 1 is :func:`build_ltm` itself."""
    if isinstance(subdivide, bool) or not isinstance(subdivide, (int, np.integer)) or subdivide < 1:
        raise ValueError(f"ltm_subdivide: must be an integer >= 1, got {subdivide!r}")
    s = int(subdivide)
    coarse = build_ltm(scene, model, frames=frames)
    if s == 1:
        return coarse
    fine = build_ltm(fine_scene(scene, s), model, frames=frames).dense()
    n_in, n_out = model_shape(scene, model)
    nx, ny = scene.camera.patches
    rows, cols = scene.monitor.rows, scene.monitor.cols
    by_patch = fine.reshape(ny, s, nx, s, n_out, -1).mean(axis=(1, 3)).reshape(ny * nx * n_out, -1)
    del fine
    matrix = by_patch.reshape(-1, rows, s, cols, s, n_in).sum(axis=(2, 4)).reshape(
        by_patch.shape[0], rows * cols * n_in)
    return dataclasses.replace(coarse, matrix=np.ascontiguousarray(matrix), info={"subdivide": s})


__all__ = ["build_subdivided_ltm"]
