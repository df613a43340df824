"""Stokes / Mueller algebra of the polarised Cook-Torrance shader (thesis eqs 3.3-3.10).

Conventions (chosen here, tested in ``tests/test_mueller.py``):

* A Stokes frame is ``(x, y = k x x, k)``, right-handed, ``k`` the propagation direction.
  Stokes vectors are ``(s0, s1, s2, s3)`` with ``s1 > 0`` for light polarised along ``x``.
* ``rotator(theta)`` is thesis eq 3.9. It maps the Stokes vector written in a frame to the
  same light written in a frame whose x axis is turned by ``+theta`` about ``k``.
  Angles are signed (computed with ``atan2`` or, equivalently, from the unnormalised
  cosine/sine pair), never with the quadrant-losing ``arctan`` of eq 3.10.
* Fresnel amplitude coefficients (incidence angle ``i``, transmission angle ``t``, relative
  index ``n``)::

      rs = (cos i - n cos t) / (cos i + n cos t)
      rp = (n cos i - cos t) / (n cos i + cos t)

  so ``rp = 0`` at Brewster's angle, ``rs * rp = -R`` at normal incidence and both tend to
  ``-1`` at grazing incidence.
* ``fresnel_mueller`` is written in the *s-first* frame (x along the s axis,
  ``s = L x V``) with the textbook factor 1/2::

      [[a, b, 0, 0], [b, a, 0, 0], [0, 0, c, 0], [0, 0, 0, c]],
      a = (Rs + Rp)/2,  b = (Rs - Rp)/2,  c = rs rp

  ``c < 0`` below Brewster's angle: the reversed propagation flips the frame's y axis, so
  s2 and s3 change sign at normal incidence. ``fresnel_mueller_thesis`` is eq 3.8 as
  printed (p-first, no 1/2, ``2 rs rp``), kept for the ``frames="thesis"`` shortcut.
* ``beckmann_D`` is normalised, ``int D(alpha) cos(alpha) d omega = 1`` over the hemisphere;
  the thesis's eq 3.6 omits the ``1/pi``, so eq 3.5's ``D G / (pi (N.L)(N.V))`` equals
  ``beckmann_D * G / ((N.L)(N.V))`` here: the specular term is numerically the thesis's.

All functions broadcast over leading array dimensions; angles are in radians.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "rotator",
    "fresnel_coefficients",
    "fresnel_mueller",
    "fresnel_mueller_thesis",
    "beckmann_D",
    "shadowing_G",
    "smith_G1_beckmann",
]


def rotator(theta) -> np.ndarray:
    """Stokes frame rotation Rot(theta) (eq 3.9), shape (..., 4, 4); theta in radians."""
    theta = np.asarray(theta, dtype=float)
    c, s = np.cos(2 * theta), np.sin(2 * theta)
    out = np.zeros(theta.shape + (4, 4))
    out[..., 0, 0] = 1.0
    out[..., 3, 3] = 1.0
    out[..., 1, 1] = c
    out[..., 1, 2] = s
    out[..., 2, 1] = -s
    out[..., 2, 2] = c
    return out


def fresnel_coefficients(cos_i, n: float):
    """Fresnel amplitude coefficients (rs, rp) for incidence cosine ``cos_i`` and index ``n``.

    ``cos_i`` in [0, 1] (clipped); ``n`` > 1 is the wall's index relative to air.
    """
    ci = np.clip(np.asarray(cos_i, dtype=float), 0.0, 1.0)
    sin_t2 = (1.0 - ci * ci) / (n * n)
    ct = np.sqrt(np.maximum(1.0 - sin_t2, 0.0))
    rs = (ci - n * ct) / (ci + n * ct)
    rp = (n * ci - ct) / (n * ci + ct)
    return rs, rp


def fresnel_abc(cos_i, n: float):
    """The three distinct entries (a, b, c) of the s-first Fresnel Mueller matrix."""
    rs, rp = fresnel_coefficients(cos_i, n)
    Rs, Rp = rs * rs, rp * rp
    return 0.5 * (Rs + Rp), 0.5 * (Rs - Rp), rs * rp


def fresnel_mueller(cos_i, n: float) -> np.ndarray:
    """Fresnel reflection Mueller matrix in the s-first frame, shape (..., 4, 4)."""
    a, b, c = fresnel_abc(cos_i, n)
    out = np.zeros(np.shape(a) + (4, 4))
    out[..., 0, 0] = out[..., 1, 1] = a
    out[..., 0, 1] = out[..., 1, 0] = b
    out[..., 2, 2] = out[..., 3, 3] = c
    return out


def fresnel_mueller_thesis(cos_i, n: float) -> np.ndarray:
    """Eq 3.8 as printed: p-first frame, no factor 1/2, ``2 rs rp``; shape (..., 4, 4)."""
    rs, rp = fresnel_coefficients(cos_i, n)
    Rs, Rp = rs * rs, rp * rp
    out = np.zeros(np.shape(rs) + (4, 4))
    out[..., 0, 0] = out[..., 1, 1] = Rp + Rs
    out[..., 0, 1] = out[..., 1, 0] = Rp - Rs
    out[..., 2, 2] = out[..., 3, 3] = 2.0 * rs * rp
    return out


def beckmann_D(cos_alpha, m: float):
    """Normalised Beckmann distribution of microfacet normals (eq 3.6 divided by pi).

    ``cos_alpha`` = N.H in (0, 1]; ``m`` > 0 the rms slope. Units: 1/sr.
    """
    c2 = np.square(np.clip(np.asarray(cos_alpha, dtype=float), 1e-12, 1.0))
    tan2 = (1.0 - c2) / c2
    return np.exp(-tan2 / (m * m)) / (np.pi * m * m * c2 * c2)


def shadowing_G(n_dot_h, n_dot_v, n_dot_l, v_dot_h):
    """Cook-Torrance geometric attenuation (eq 3.7), in [0, 1] for front-facing geometry."""
    vh = np.maximum(np.asarray(v_dot_h, dtype=float), 1e-12)
    g = np.minimum(2.0 * n_dot_h * n_dot_v / vh, 2.0 * n_dot_h * n_dot_l / vh)
    return np.clip(g, 0.0, 1.0)


def smith_G1_beckmann(cos_theta, m: float):
    """Smith masking of one direction for Beckmann slopes ``m``: Walter et al. (2007)'s rational
    approximation (< 0.35% error), the form Mitsuba 3 uses; ``cos_theta`` = N.w in (0, 1].
    The pplastic wall's G is ``smith_G1_beckmann(N.L) * smith_G1_beckmann(N.V)``."""
    c = np.clip(np.asarray(cos_theta, dtype=float), 1e-12, 1.0)
    s = np.sqrt(np.maximum(1.0 - c * c, 0.0))
    with np.errstate(divide="ignore"):
        a = np.where(s > 0, c / (m * np.maximum(s, 1e-300)), np.inf)
    a = np.minimum(a, 1.6)
    g = (3.535 * a + 2.181 * a * a) / (1.0 + 2.276 * a + 2.577 * a * a)
    return np.where(a >= 1.6, 1.0, g)
