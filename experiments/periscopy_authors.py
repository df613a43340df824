"""The authors' forward model of the computational-periscopy capture as their code writes it
(``simulate_A.m`` / ``simulate_block.m`` / ``simulate_occluder.m`` of Saunders et al. 2019),
re-implemented with numpy, matplotlib and scipy only (independent of ``forward/``): the forward
check of ``experiments/periscopy.py`` compares it with ours."""

from __future__ import annotations

import numpy as np


def authors_ltm(cap, ll, n_sub: int = 2, mirrored: bool = True) -> np.ndarray:
    """simulate_A.m with simulate_block.m and simulate_occluder.m, re-implemented: block mc
    spans (Mon_xdiscr(mc) - bs, Mon_xdiscr(mc)] (their linspace spacing), its n_sub x n_sub
    points at Mon_x - i bs / n_sub (one edge included), D^2 / r^4 per point, the view factor
    cos(atan(dz / D))^18 cos(atan(dx / D)) at the block centre with the wall's z order
    reversed as their code passes it (``mirrored``), shadows of the chair's convex parts
    by central projection onto the wall, tested at their poly2mask pixel centres."""
    from matplotlib.path import Path as Polygon

    from forward.periscopy import chair_rectangles

    g = cap.geometry
    D, (rows, cols), (bx, bz) = g["D"], g["blocks"], g["block_size"]
    (x0, z0), (w, h) = g["FOV_LLCorner"], g["FOV_size"]
    n = g["samples_per_side"]
    wx, wz = x0 + w * np.linspace(0, 1, n), z0 + h * np.linspace(0, 1, n)
    WX, WZ = np.meshgrid(wx, wz)  # rows: z ascending (their image before flipud)
    mask_x, mask_z = np.meshgrid(x0 + w * np.arange(1, n + 1) / n, z0 + h * np.arange(1, n + 1) / n)
    pts = np.column_stack([mask_x.ravel(), mask_z.ravel()])
    (xa, xb), (za, zb) = g["Mon_xdiscr_first_last"], g["Mon_zdiscr_first_last"]
    mon_x, mon_z = np.linspace(xa, xb, cols), np.linspace(za, zb, rows)
    parts = [np.asarray(_corners(r, D)) for r in chair_rectangles(cap.model.occluder, ll, D)]
    A = np.zeros((n, n, rows, cols))
    zz = wz[::-1] if mirrored else wz
    for mc in range(cols):
        for mr in range(rows):
            cx, cz = mon_x[mc] - bx / 2, mon_z[mr] - bz / 2
            mz = np.cos(np.arctan((cz - zz) / D)) ** 18
            mx = np.cos(np.arctan((cx - wx) / D))
            img = np.zeros((n, n))
            for i in range(n_sub):
                for j in range(n_sub):
                    lx, lz = mon_x[mc] - i * bx / n_sub, mon_z[mr] - j * bz / n_sub
                    inten = D ** 2 / ((WX - lx) ** 2 + (WZ - lz) ** 2 + D ** 2) ** 2
                    lit = np.ones(n * n, bool)
                    for P in parts:
                        t = D / P[:, 1]
                        proj = np.column_stack([lx + t * (P[:, 0] - lx), lz + t * (P[:, 2] - lz)])
                        lit &= ~Polygon(_hull(proj)).contains_points(pts, radius=1e-12)
                    img += inten * lit.reshape(n, n)
            A[:, :, mr, cols - 1 - mc] = (mz[:, None] * mx[None, :] * img)[::-1]
    return A.reshape(n * n, rows * cols)


def _corners(r, D) -> list:
    """A Rectangle of ours back in their frame: its four corners (x, y, z)."""
    c, nrm, up = (np.asarray(v, float) for v in (r.center, r.normal, r.up))
    right = np.cross(up, nrm)
    ours = [c + a * r.width / 2 * right + b * r.height / 2 * up for a, b in
            ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    return [np.array([p[0], D - p[2], p[1]]) for p in ours]


def _hull(p: np.ndarray) -> np.ndarray:
    from scipy.spatial import ConvexHull

    try:
        return p[ConvexHull(p).vertices]
    except Exception:  # a degenerate (edge-on) part projects to a line: no area
        return p[:2]
