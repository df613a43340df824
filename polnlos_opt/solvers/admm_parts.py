"""What both admm drivers share (:mod:`.admm` for Tikhonov problems, :mod:`.admm_tv` for TV):
the registry name, the exact projection onto the constraint set, the scaled start point,
type-II Anderson acceleration and the penalty / acceleration step between iterations."""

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


def scaled_setup(problem):
    """(sc, b = A^T y, y^T y, n, K, P_K) of an admm run: the scaled problem's pieces."""
    sc = problem.scaled
    return sc, sc.Aty, sc.yty, sc.n, sc.constraints, projector(sc.constraints)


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


class NextState:
    """The next state of an ADMM map (a list of arrays, the primal blocks then the
    ``n_duals`` scaled duals) from the current one and its plain step: a penalty change by
    residual balance (duals rescaled by rho / rho+, the acceleration restarted), else a
    safeguarded Anderson step (rejected, back to the last plain step, when the residual
    grew more than ``anderson_guard`` x), else the plain step. ``counts`` gets
    ``rho_changes`` and ``anderson_rejected``."""

    def __init__(self, o: dict, n_duals: int, counts: dict):
        self.accel = Anderson(int(o["anderson"])) if o["anderson"] else None
        self.ratio, self.guard = o["adapt_ratio"], o["anderson_guard"]
        self.n_duals, self.counts = n_duals, counts
        self.fallback, self.res_prev = None, np.inf

    def __call__(self, state: list, step: list, rho: float, balance=None):
        """(next state, rho); ``balance`` = (prim, dual, y_abs, r_prim) on an adapt iteration."""
        if balance is not None:
            prim, dual, y_abs, r_prim = balance
            if prim > 0 and dual > 0 and y_abs > 0:
                new = float(np.clip(rho * np.sqrt(r_prim / (dual / y_abs)), 1e-10, 1e10))
                if new > self.ratio * rho or new < rho / self.ratio:
                    self.counts["rho_changes"] += 1
                    self.fallback, self.res_prev = None, np.inf
                    if self.accel is not None:
                        self.accel.reset()
                    k = len(step) - self.n_duals
                    return step[:k] + [w * (rho / new) for w in step[k:]], new
        if self.accel is None:
            return step, rho
        res = float(np.sqrt(sum(np.sum((b - a) ** 2) for a, b in zip(state, step))))
        if self.fallback is not None and res > self.guard * self.res_prev:
            self.accel.reset()
            self.counts["anderson_rejected"] += 1
            state, self.fallback, self.res_prev = self.fallback, None, np.inf
            return state, rho
        nxt = self.accel.extrapolate(np.concatenate(state), np.concatenate(step))
        self.fallback, self.res_prev = step, res
        return np.split(nxt, np.cumsum([a.size for a in state])[:-1]), rho
