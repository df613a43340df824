"""Energy balance of a wall: its directional albedo under a radiometric convention.

The directional albedo of incidence L is the fraction of unpolarised light arriving along L
that the wall sends back into the hemisphere, ``int f00(L, V) (N.V) d omega_V``, with ``f00``
the (0, 0) entry of the per-pair Mueller block of ``forward._kernel`` divided by the pair's
geometric weight: for the thesis wall ``c_s gamma_s D G a(V.H) / ((N.L)(N.V)) + c_d gamma_d
eps_d``, for the pplastic wall Smith G replaces Cook-Torrance's and the diffuse term is
``c_d gamma_d eps_d (1 - a(N.L)) (1 - a(N.V))`` (a = (Rs + Rp) / 2). The convention's factors
(c_s, c_d) are (1, 1) for "thesis" and (1/4, 1/pi) for "physical"
(:func:`radiometric_factors`). A physical wall reflects at most what it receives:
:func:`max_albedo` <= 1, which ``forward.scene.validate_scene`` checks for physical scenes.

The specular integral is taken over half vectors (d omega_V = 4 (V.H) d omega_H) on a
Gauss-Legendre grid in tan(theta_H) / m, so narrow lobes (m = 0.05) are resolved.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from .errors import SceneError
from .mueller import beckmann_D, fresnel_abc, shadowing_G, smith_G1_beckmann

__all__ = ["CONVENTIONS", "INCIDENCE_DEG", "check_energy", "directional_albedo", "max_albedo",
           "radiometric_factors"]

#: incidence angles (degrees from the normal) at which the albedo is checked
INCIDENCE_DEG = tuple(float(t) for t in range(0, 90, 5))
_N_SLOPE, _N_AZIMUTH, _N_COS = 160, 96, 64


#: radiometric conventions: "physical" (normalised microfacet BRDF, Lambertian 1/pi) or
#: "thesis" (the thesis's printed terms)
CONVENTIONS = ("physical", "thesis")


def radiometric_factors(convention: str) -> tuple[float, float]:
    """(specular, diffuse) factors of a convention on the thesis's printed terms
    ``gamma_s D G / ((N.L)(N.V))`` and ``gamma_d eps_d``: 1 and 1 for ``"thesis"``; 1/4 (the
    normalised microfacet BRDF's ``D G / (4 (N.L)(N.V))``) and 1/pi (Lambertian) for
    ``"physical"``."""
    if convention == "thesis":
        return 1.0, 1.0
    if convention == "physical":
        return 0.25, 1.0 / np.pi
    raise ValueError(f"convention: must be one of {CONVENTIONS}, got {convention!r}")


def directional_albedo(wall, convention: str, incidence_deg: float) -> dict:
    """Albedo of ``wall`` (forward.scene.Wall) for unpolarised light at ``incidence_deg``:
    ``{"albedo", "specular", "diffuse"}`` (fractions of the incident power)."""
    c_s, c_d = radiometric_factors(convention)
    th = np.deg2rad(incidence_deg)
    L = np.array([np.sin(th), 0.0, np.cos(th)])
    x, wx = np.polynomial.legendre.leggauss(_N_SLOPE)
    x_max = 8.0
    t = 0.5 * x_max * (x + 1.0)  # tan(theta_H) / m
    wt = 0.5 * x_max * wx
    phi = (np.arange(_N_AZIMUTH) + 0.5) * 2 * np.pi / _N_AZIMUTH
    theta_h = np.arctan(wall.m * t)
    dtheta_dt = wall.m / (1.0 + (wall.m * t) ** 2)
    T, P = np.meshgrid(theta_h, phi, indexing="ij")
    H = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], axis=-1)
    d_omega = (wt * dtheta_dt)[:, None] * np.sin(T) * (2 * np.pi / _N_AZIMUTH)
    LH = H @ L
    V = 2 * LH[..., None] * H - L
    NV, NH, NL = V[..., 2], H[..., 2], L[2]
    ok = (NV > 1e-9) & (LH > 0)
    D = beckmann_D(NH, wall.m)
    if wall.model == "pplastic":
        G = smith_G1_beckmann(np.full_like(NV, NL), wall.m) * smith_G1_beckmann(np.clip(NV, 1e-12, 1), wall.m)
    else:
        G = shadowing_G(NH, NV, NL, LH)
    a, _, _ = fresnel_abc(LH, wall.n)
    integrand = np.where(ok, 4.0 * D * G * a * LH / max(NL, 1e-12), 0.0)
    specular = c_s * wall.gamma_s * float(np.sum(integrand * d_omega))
    rho = c_d * wall.gamma_d * wall.eps_d
    if wall.model == "pplastic":
        mu, wmu = np.polynomial.legendre.leggauss(_N_COS)
        mu = 0.5 * (mu + 1.0)
        a_out, _, _ = fresnel_abc(mu, wall.n)
        a_in, _, _ = fresnel_abc(NL, wall.n)
        # int (1 - a(N.V)) (N.V) d omega_V = 2 pi int_0^1 (1 - a(mu)) mu d mu
        diffuse = rho * (1.0 - float(a_in)) * 2 * np.pi * float(np.sum(0.5 * wmu * (1.0 - a_out) * mu))
    else:
        diffuse = rho * np.pi
    return {"albedo": specular + diffuse, "specular": specular, "diffuse": diffuse}


@lru_cache(maxsize=256)
def max_albedo(wall, convention: str) -> dict:
    """The largest directional albedo over :data:`INCIDENCE_DEG`, with its incidence angle."""
    best = None
    for deg in INCIDENCE_DEG:
        alb = directional_albedo(wall, convention, deg)
        if best is None or alb["albedo"] > best["albedo"]:
            best = {**alb, "incidence_deg": deg}
    return best


def check_energy(wall, convention: str) -> None:
    """Refuse (``forward.scene.SceneError`` naming the fields) a wall that reflects more than it
    receives under the physical convention; the thesis convention is exempt (it is labelled:
    its albedo, pi gamma_d eps_d + 4x the specular, is above 1 for most walls)."""
    if convention != "physical":
        return
    alb = max_albedo(wall, convention)
    if not alb["albedo"] <= 1.0 + 1e-6:
        raise SceneError(
            f"wall.gamma_s, wall.eps_d, wall.m: the wall reflects more light than it receives "
            f"under convention 'physical' (directional albedo {alb['albedo']:.4g} at "
            f"{alb['incidence_deg']:g} deg incidence: specular {alb['specular']:.4g} + diffuse "
            f"{alb['diffuse']:.4g}); lower gamma_s or eps_d, or label the scene "
            f"convention = \"thesis\"")
