"""Finite differences on the monitor grid and isotropic total variation (TV).

Pixels are numbered row-major on the image grid (rows, cols): pixel p = i * cols + j, the
order of :meth:`Problem.image`. The gradient of one image v (P = rows * cols values) is the
forward difference with Neumann boundary (the difference leaving the grid is 0):

    (D v)_p = (v[i+1, j] - v[i, j],  v[i, j+1] - v[i, j])     (0 on the last row / column)

stored pixel-major, the two differences of pixel p in rows 2p, 2p+1 of D (2P, P). Isotropic
TV is TV(v) = sum_p ||(D v)_p||_2 (units of v). On a Stokes vector x (n = P c, pixel by pixel,
``c`` components) TV acts on a chosen tuple of components (0 = s0, 1 = s1, 2 = s2), one image
each; :func:`tv_operator` stacks their gradients into one sparse (2 P k, n) matrix whose
consecutive row pairs are the groups of the TV sum. ||D||_2^2 <= 8.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import scipy.sparse as sp

#: names of the components TV may act on, by index in a pixel's Stokes vector
COMPONENT_NAMES = ("s0", "s1", "s2")


def _difference_1d(size: int) -> sp.csr_matrix:
    """(size, size) forward difference with a zero last row (Neumann boundary)."""
    if size == 1:
        return sp.csr_matrix((1, 1))
    main = -np.ones(size)
    main[-1] = 0.0
    return sp.diags([main, np.ones(size - 1)], [0, 1], shape=(size, size), format="csr")


@lru_cache(maxsize=32)
def gradient_operator(image_shape: tuple) -> sp.csr_matrix:
    """D (2P, P) of the module docstring for an image of ``image_shape`` = (rows, cols)."""
    rows, cols = (int(s) for s in image_shape)
    d_rows = sp.kron(_difference_1d(rows), sp.identity(cols), format="csr")  # along i
    d_cols = sp.kron(sp.identity(rows), _difference_1d(cols), format="csr")  # along j
    P = rows * cols
    perm = np.empty(2 * P, dtype=np.int64)  # interleave: row 2p = d_rows p, 2p + 1 = d_cols p
    perm[0::2], perm[1::2] = np.arange(P), P + np.arange(P)
    D = sp.vstack([d_rows, d_cols], format="csr")[perm]
    D.eliminate_zeros()
    return D


@lru_cache(maxsize=32)
def _tv_operator(image_shape: tuple, n_components: int, components: tuple) -> sp.csr_matrix:
    D = gradient_operator(image_shape)
    P = D.shape[1]
    blocks = []
    for k in components:
        select = sp.csr_matrix((np.ones(P), (np.arange(P), np.arange(P) * n_components + k)),
                               shape=(P, P * n_components))
        blocks.append(D @ select)
    return sp.vstack(blocks, format="csr")


def tv_operator(image_shape, n_components: int, components) -> sp.csr_matrix:
    """The stacked gradient (2 P k, n) of the ``components`` of x (module docstring)."""
    return _tv_operator(tuple(int(s) for s in image_shape), int(n_components),
                        tuple(int(k) for k in components))


def group_norms(Dx: np.ndarray) -> np.ndarray:
    """||(D x)_g||_2 of each consecutive pair of Dx, shape (len(Dx) // 2,)."""
    return np.hypot(Dx[0::2], Dx[1::2])


def total_variation(x: np.ndarray, op: sp.spmatrix) -> float:
    """sum_g ||(op x)_g||_2: the isotropic TV of the selected components (units of x)."""
    return float(np.sum(group_norms(op @ np.asarray(x, float))))


def project_groups(p: np.ndarray, radius: float) -> np.ndarray:
    """Each consecutive pair of p projected onto the disc of ``radius`` (the TV dual set)."""
    norms = np.repeat(group_norms(p), 2)
    return p * (radius / np.maximum(norms, radius))


def shrink_groups(v: np.ndarray, threshold: float) -> np.ndarray:
    """Group soft-thresholding: the prox of threshold * sum_g ||v_g||_2 (pairs of v)."""
    norms = np.repeat(group_norms(v), 2)
    return v * np.maximum(1.0 - threshold / np.maximum(norms, 1e-300), 0.0)


def tv_subgradient(x: np.ndarray, op: sp.spmatrix) -> np.ndarray:
    """op^T g with g_p = (op x)_p / ||(op x)_p|| where that is nonzero, 0 elsewhere: the
    gradient of TV where it exists and the minimum-norm-free choice 0 on flat groups."""
    Dx = op @ np.asarray(x, float)
    norms = np.repeat(group_norms(Dx), 2)
    g = np.where(norms > 0, Dx / np.maximum(norms, 1e-300), 0.0)
    return np.asarray(op.T @ g).ravel()


def parse_components(components, n_components: int) -> tuple:
    """TV components as a sorted tuple of indices from names ("s0", ...) or integers.

    Raises ValueError naming ``tv_components`` for an unknown name, a duplicate, an empty
    choice or a component the model does not have.
    """
    if isinstance(components, str):
        components = [c.strip() for c in components.split(",") if c.strip()]
    out = []
    for c in components:
        if isinstance(c, str):
            if c not in COMPONENT_NAMES:
                raise ValueError(f"tv_components: unknown component {c!r}; "
                                 f"choose from {COMPONENT_NAMES}")
            c = COMPONENT_NAMES.index(c)
        c = int(c)
        if not 0 <= c < min(n_components, len(COMPONENT_NAMES)):
            raise ValueError(f"tv_components: component {c} does not exist in a "
                             f"{n_components}-component model (s3 carries no TV)")
        out.append(c)
    if not out:
        raise ValueError("tv_components: choose at least one component")
    if len(set(out)) != len(out):
        raise ValueError(f"tv_components: duplicate component in {tuple(components)}")
    return tuple(sorted(out))


__all__ = ["COMPONENT_NAMES", "gradient_operator", "group_norms", "parse_components", "project_groups",
           "shrink_groups", "total_variation", "tv_operator", "tv_subgradient"]
