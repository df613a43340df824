"""Exact draws from truncated Gaussians, numba kernels for :mod:`.cone_gibbs`: 1-D normals on
an interval (Robert 1995: normal rejection when the interval holds the mode and is wide,
uniform rejection when narrow, a shifted exponential proposal in a tail), the certified lower
bound of a quadratic over a ball and the exponentially tilted draw on a ball (the proposals of
the per-pixel polarisation step), and the small triangular solves those steps use. Randomness
is numba's generator (seeded by the caller).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def trunc_pos(a, b):
    """Standard normal truncated to [a, b], 0 <= a < b <= inf (Robert 1995)."""
    lam = 0.5 * (a + np.sqrt(a * a + 4.0))
    if lam * (b - a) < 1.0:
        while True:
            z = a + (b - a) * np.random.random()
            if np.random.random() <= np.exp(-0.5 * (z * z - a * a)):
                return z
    while True:
        z = a + np.random.exponential(1.0) / lam
        if z <= b and np.random.random() <= np.exp(-0.5 * (z - lam) ** 2):
            return z


@njit(cache=True)
def trunc_std(a, b):
    """Standard normal truncated to [a, b] (a < b; either may be infinite)."""
    if a >= 0.0:
        return trunc_pos(a, b)
    if b <= 0.0:
        return -trunc_pos(-b, -a)
    if b - a >= 2.5:
        while True:
            z = np.random.standard_normal()
            if a <= z <= b:
                return z
    while True:
        z = a + (b - a) * np.random.random()
        if np.random.random() <= np.exp(-0.5 * z * z):
            return z


@njit(cache=True)
def trunc_normal(m, s, lo, hi):
    """N(m, s^2) truncated to [lo, hi]; lo when the interval is empty or a point."""
    if not hi > lo:
        return lo
    z = m + s * trunc_std((lo - m) / s, (hi - m) / s)
    return min(max(z, lo), hi)


@njit(cache=True)
def ball_min_lower(qe, Ue, m, R):
    """(c_min, z_star): c_min a lower bound of min over |z| <= R of (z - m)^T Q (z - m),
    Q = Ue diag(qe) Ue^T: the Lagrangian dual sum_i nu qe_i m_i^2 / (qe_i + nu) - nu R^2 at a
    bisected nu >= 0 (valid at any nu); z_star = (Q + nu)^-1 Q m, about the minimiser."""
    k = m.shape[0]
    mm = np.zeros(k)
    for i in range(k):
        for j in range(k):
            mm[i] += Ue[j, i] * m[j]
    norm_m = np.sqrt(np.sum(mm * mm))
    if norm_m <= R:
        return 0.0, m.copy()
    lo, hi = 0.0, np.max(qe) * norm_m / max(R, 1e-300)
    for _ in range(60):  # the dual's derivative |z(nu)|^2 - R^2 decreases in nu
        nu = 0.5 * (lo + hi)
        s2 = 0.0
        for i in range(k):
            z = qe[i] * mm[i] / (qe[i] + nu)
            s2 += z * z
        if s2 > R * R:
            lo = nu
        else:
            hi = nu
    nu = lo
    val = -nu * R * R
    zs = np.zeros(k)
    for i in range(k):
        val += nu * qe[i] * mm[i] * mm[i] / (qe[i] + nu)
        w = qe[i] * mm[i] / (qe[i] + nu)
        for j in range(k):
            zs[j] += Ue[j, i] * w
    return max(val, 0.0), zs


@njit(cache=True)
def tilted_ball(gamma, R, z):
    """z (k,) drawn from exp(-gamma . z) on the ball |z| <= R by rejection; False if rejected.
    With e = gamma / |gamma| and u = e . z + R: u ~ Gamma((k+1)/2, rate |gamma|) on [0, 2R],
    kept with probability ((2R - u) / 2R)^((k-1)/2); the rest of z uniform in the
    perpendicular (k-1)-ball of radius sqrt(R^2 - (u - R)^2)."""
    k = z.shape[0]
    g = np.sqrt(np.sum(gamma * gamma))
    e = -gamma / g
    u = np.random.gamma(0.5 * (k + 1), 1.0 / g)
    if u > 2.0 * R or np.random.random() > ((2.0 * R - u) / (2.0 * R)) ** (0.5 * (k - 1)):
        return False
    tau = R - u  # along -gamma: the mass sits where e . z is near +R
    nrm = 0.0
    for j in range(k):
        z[j] = np.random.standard_normal()
    proj = np.sum(z * e)
    for j in range(k):
        z[j] -= proj * e[j]
        nrm += z[j] * z[j]
    rad = np.sqrt(max(R * R - tau * tau, 0.0))
    if k > 1 and nrm > 0.0:
        scale = rad * np.random.random() ** (1.0 / (k - 1)) / np.sqrt(nrm)
    else:
        scale = 0.0
    for j in range(k):
        z[j] = tau * e[j] + scale * z[j]
    return True


@njit(cache=True)
def forward_sub(Lc, z):
    """Solve Lc y = z (Lc lower triangular)."""
    n = z.shape[0]
    y = np.empty(n)
    for i in range(n):
        acc = z[i]
        for j in range(i):
            acc -= Lc[i, j] * y[j]
        y[i] = acc / Lc[i, i]
    return y


@njit(cache=True)
def back_sub_t(Lc, z):
    """Solve Lc^T y = z (Lc lower triangular)."""
    n = z.shape[0]
    y = np.empty(n)
    for i in range(n - 1, -1, -1):
        acc = z[i]
        for j in range(i + 1, n):
            acc -= Lc[j, i] * y[j]
        y[i] = acc / Lc[i, i]
    return y
