"""What both admm drivers share (:mod:`.admm` for Tikhonov problems, :mod:`.admm_tv` for TV):
the registry name, the exact projection onto the constraint set, the scaled start point and
type-II Anderson acceleration."""

from __future__ import annotations

import numpy as np

from ..problem.constraints import project_thesis_set

NAME = "admm"


def projector(constraints):
    """The exact projection onto the constraint set (a function of one flat vector)."""
    if constraints.name == "thesis" and constraints.c > 1:
        c, rho, t_max = constraints.c, constraints.rho, constraints.I_max
        return lambda u: project_thesis_set(u, c, rho, t_max)
    return constraints.project


def start_point(problem, x0, project) -> np.ndarray:
    """Scaled start: zero, or the warm start ``x0`` (problem units) projected onto K."""
    n = problem.n
    if x0 is None:
        return np.zeros(n)
    x0 = np.asarray(x0, float).reshape(-1)
    if x0.shape != (n,) or not np.all(np.isfinite(x0)):
        raise ValueError(f"x0: expected {n} finite entries, got shape {x0.shape}")
    return project(problem.to_scaled(x0))


class Anderson:
    """Type-II Anderson acceleration of a fixed-point map s -> g(s), memory ``m``.

    ``extrapolate(s, g)`` records the pair and returns g - dG gamma, gamma the least-squares
    fit of the latest residual g - s by the residual differences (Walker & Ni 2011).
    """

    def __init__(self, memory: int):
        if memory < 1:
            raise ValueError(f"anderson: memory must be >= 1, got {memory}")
        self.m = memory
        self.reset()

    def reset(self):
        self.S, self.G = [], []

    def extrapolate(self, s: np.ndarray, g: np.ndarray) -> np.ndarray:
        self.S.append(s)
        self.G.append(g)
        if len(self.S) > self.m + 1:
            self.S.pop(0)
            self.G.pop(0)
        if len(self.S) < 2:
            return g
        G = np.array(self.G)
        F = G - np.array(self.S)
        gamma = np.linalg.lstsq(np.diff(F, axis=0).T, F[-1], rcond=1e-12)[0]
        out = g - gamma @ np.diff(G, axis=0)
        return out if np.all(np.isfinite(out)) else g
