"""A solver written against the benchopt objective alone (numpy, nothing of polnlos-opt):
projected gradient with Nesterov momentum (FISTA, Beck & Teboulle 2009) and adaptive restart
(O'Donoghue & Candes 2015, the gradient test), on

    f(x) = ||A x - y||^2 + lam ||d * x||^2,  per pixel 0 <= s0 <= I_max, ||s|| <= rho s0.

The projection onto the per-pixel set is exact: by symmetry it keeps the direction of
s = (s1, s2[, s3]) and projects (s0, ||s||) onto the triangle {0 <= t <= I_max,
0 <= r <= rho t}, the nearest of its three clamped edge projections for a point outside.
The step is 1 / L with L = 2 ||A^T A + lam diag(d^2)||_2 by power iteration (the Gram
matrix is formed once, inside the timed run: each step is then one n x n product).

It handles what the Tikhonov problem with the exact Stokes cone needs; TV problems and the
thesis's constraint set are skipped.
"""

import numpy as np
from benchopt import BaseSolver
from benchopt.stopping_criterion import SufficientProgressCriterion


def project_triangle(t, r, t_max, rho):
    """Nearest point of {0 <= t <= t_max, 0 <= r <= rho t} to each (t, r), r >= 0."""
    inside = (t >= 0) & (t <= t_max) & (r <= rho * t)
    candidates = []
    tb = np.clip(t, 0.0, t_max)  # bottom edge r = 0
    candidates.append((tb, np.zeros_like(r)))
    rr = np.clip(r, 0.0, rho * t_max)  # right edge t = t_max
    candidates.append((np.full_like(t, t_max), rr))
    ts = np.clip((t + rho * r) / (1.0 + rho * rho), 0.0, t_max)  # slanted edge r = rho t
    candidates.append((ts, rho * ts))
    dist = np.stack([(t - ct) ** 2 + (r - cr) ** 2 for ct, cr in candidates])
    best = np.argmin(dist, axis=0)
    t_new = np.choose(best, [c[0] for c in candidates])
    r_new = np.choose(best, [c[1] for c in candidates])
    return np.where(inside, t, t_new), np.where(inside, r, r_new)


def project_stokes(x, n_components, t_max, rho):
    """Euclidean projection of x (pixel by pixel, s0 first) onto the Stokes set."""
    if n_components == 1:
        return np.clip(x, 0.0, t_max)
    X = x.reshape(-1, n_components)
    t, s = X[:, 0], X[:, 1:]
    r = np.linalg.norm(s, axis=1)
    t_new, r_new = project_triangle(t, r, t_max, rho)
    scale = np.divide(r_new, r, out=np.zeros_like(r), where=r > 0)
    out = np.empty_like(X)
    out[:, 0] = t_new
    out[:, 1:] = s * scale[:, None]
    return out.ravel()


def spectral_norm_sym(Q, iterations=500, rtol=1e-10):
    """Largest eigenvalue of a symmetric positive semidefinite Q by power iteration."""
    v = np.random.default_rng(0).standard_normal(Q.shape[0])
    v /= np.linalg.norm(v)
    value = 0.0
    for _ in range(iterations):
        w = Q @ v
        new = float(np.linalg.norm(w))
        if new == 0.0:
            return 0.0
        v = w / new
        if abs(new - value) <= rtol * new:
            return new
        value = new
    return value


class Solver(BaseSolver):
    name = "fista-cone"
    sampling_strategy = "callback"
    stopping_criterion = SufficientProgressCriterion(strategy="callback")  # benchopt's default
    requirements = []

    def skip(self, A, y, lam, tikhonov_diag, n_components, I_max, rho_max, constraints,
             tv_weight, **rest):
        if tv_weight > 0:
            return True, "fista-cone: no proximal map of TV here (Tikhonov problems only)"
        if constraints != "exact":
            return True, "fista-cone: projects onto the exact Stokes cone only"
        return False, None

    def set_objective(self, A, y, lam, tikhonov_diag, n_components, I_max, rho_max,
                      constraints, **rest):
        self.A, self.y, self.lam, self.d2 = A, y, lam, np.asarray(tikhonov_diag) ** 2
        self.c, self.t_max, self.rho = n_components, I_max, rho_max
        self.x = np.zeros(A.shape[1])

    def run(self, callback):
        A, y = self.A, self.y
        Q = A.T @ A
        Q[np.diag_indices_from(Q)] += self.lam * self.d2
        b = A.T @ y
        step = 1.0 / (2.0 * 1.01 * spectral_norm_sym(Q))  # 1% margin on the power estimate
        x = np.zeros(A.shape[1])
        z, t = x.copy(), 1.0
        self.x = x
        while callback():
            grad = 2.0 * (Q @ z - b)
            x_new = project_stokes(z - step * grad, self.c, self.t_max, self.rho)
            if np.dot(z - x_new, x_new - x) > 0:  # momentum against the descent: restart
                t = 1.0
            t_new = 0.5 * (1.0 + np.sqrt(1.0 + 4.0 * t * t))
            z = x_new + ((t - 1.0) / t_new) * (x_new - x)
            x, t = x_new, t_new
            self.x = x

    def get_result(self):
        return dict(x=self.x)
