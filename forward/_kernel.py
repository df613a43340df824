"""Compiled per-pair kernel of the LTM builder (numba): one fused pass per (patch, pixel).

The kernel computes each 4x4 Mueller block of ``forward.ltm`` in registers and writes the
model's n_out x n_in block straight into the output, so the build needs no scratch memory
beyond the output itself. It is parallel over wall patches.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

MODEL_CODES = {"full": 0, "linear": 1, "intensity": 2, "known-angle": 3}


@njit(cache=True, inline="always")
def _double_angle(c, s):
    n2 = c * c + s * s
    if n2 <= 0.0:
        return 1.0, 0.0
    return (c * c - s * s) / n2, 2.0 * c * s / n2


@njit(cache=True)
def _occluded(px, py, pz, dx, dy, dz, occ):
    """True when the segment from the patch (p) along d (to the pixel) hits the occluder."""
    if occ[0] == 0.0:
        return False
    cx, cy, cz = occ[1], occ[2], occ[3]
    nx, ny, nz = occ[4], occ[5], occ[6]
    denom = dx * nx + dy * ny + dz * nz
    if abs(denom) <= 1e-15:
        return False
    t = ((cx - px) * nx + (cy - py) * ny + (cz - pz) * nz) / denom
    if t <= 0.0 or t >= 1.0:
        return False
    rx = px + t * dx - cx
    ry = py + t * dy - cy
    rz = pz + t * dz - cz
    hu = abs(rx * occ[7] + ry * occ[8] + rz * occ[9])
    hr = abs(rx * occ[10] + ry * occ[11] + rz * occ[12])
    return hu <= occ[14] / 2 and hr <= occ[13] / 2


@njit(parallel=True, cache=True)
def fill_blocks(P, Vdir, xcV, xcam, Q, um, nm, params, occ, thesis, model, kvec, out):
    """Fill ``out`` (n_patches, n_out, n_pixels, n_in) with the model's Mueller blocks.

    P (V, 3) patch centres, Vdir (V, 3) unit directions to the camera, xcV (V, 3) = x_cam x V,
    xcam (3,) camera x axis, Q (L, 3) pixel centres, um / nm (3,) monitor right axis / normal,
    params = (A_pix, falloff, m, n, gamma_s, gamma_d eps_d, gamma_d eps_d delta_d),
    occ (15,) occluder description (occ[0] = 0: none), thesis: use the thesis frame shortcut,
    model: code from MODEL_CODES, kvec (4,) monitor Stokes direction for known-angle.
    """
    A_pix, falloff, m, n, gs, ed, edd = (params[0], params[1], params[2], params[3], params[4],
                                         params[5], params[6])
    nV = P.shape[0]
    nL = Q.shape[0]
    n_out = out.shape[1]
    n_in = out.shape[3]
    inv_pi_m2 = 1.0 / (math.pi * m * m)
    for v in prange(nV):
        px, py, pz = P[v, 0], P[v, 1], P[v, 2]
        vx, vy, vz = Vdir[v, 0], Vdir[v, 1], Vdir[v, 2]
        NV = vz
        M = np.zeros((4, 4))
        for l in range(nL):
            dx = Q[l, 0] - px
            dy = Q[l, 1] - py
            dz = Q[l, 2] - pz
            r2 = dx * dx + dy * dy + dz * dz
            r = math.sqrt(r2)
            lx, ly, lz = dx / r, dy / r, dz / r
            NL = lz
            cos_e = -(lx * nm[0] + ly * nm[1] + lz * nm[2])
            visible = NL > 0.0 and cos_e > 0.0 and NV > 0.0
            if visible and occ[0] != 0.0:
                visible = not _occluded(px, py, pz, dx, dy, dz, occ)
            if not visible:
                for i in range(n_out):
                    for j in range(n_in):
                        out[v, i, l, j] = 0.0
                continue
            w = A_pix * cos_e ** (1.0 + falloff) / r2 * NL
            hx, hy, hz = lx + vx, ly + vy, lz + vz
            hn = math.sqrt(hx * hx + hy * hy + hz * hz)
            NH = hz / hn
            VH = (hx * vx + hy * vy + hz * vz) / hn
            c2 = max(min(NH, 1.0), 1e-12) ** 2
            D = math.exp(-(1.0 - c2) / c2 / (m * m)) * inv_pi_m2 / (c2 * c2)
            vh = max(VH, 1e-12)
            G = min(1.0, 2.0 * NH * NV / vh, 2.0 * NH * NL / vh)
            G = max(G, 0.0)
            ci = min(max(VH, 0.0), 1.0)
            ct = math.sqrt(max(1.0 - (1.0 - ci * ci) / (n * n), 0.0))
            rs = (ci - n * ct) / (ci + n * ct)
            rp = (n * ci - ct) / (n * ci + ct)
            a = 0.5 * (rs * rs + rp * rp)
            b = 0.5 * (rs * rs - rp * rp)
            c = rs * rp
            spec = gs * D * G / (NL * NV)
            sx = ly * vz - lz * vy
            sy = lz * vx - lx * vz
            sz = lx * vy - ly * vx
            if sx * sx + sy * sy + sz * sz < 1e-24:
                ul = um[0] * lx + um[1] * ly + um[2] * lz
                sx, sy, sz = um[0] - ul * lx, um[1] - ul * ly, um[2] - ul * lz
            cin = sx * um[0] + sy * um[1] + sz * um[2]
            sin_ = (sx * (um[1] * lz - um[2] * ly) + sy * (um[2] * lx - um[0] * lz)
                    + sz * (um[0] * ly - um[1] * lx))
            Ci, Si = _double_angle(cin, sin_)
            Co, So = _double_angle(sx * xcam[0] + sy * xcam[1] + sz * xcam[2],
                                   sx * xcV[v, 0] + sy * xcV[v, 1] + sz * xcV[v, 2])
            if thesis:
                # Rot(-theta_p) R_f^(3.8) Rot(theta_p), theta_p = theta_in + 90 deg (the p-first
                # frame of eq 3.8) equals 2 Rot(-theta_in) R_f Rot(theta_in) in the s-first frame.
                f00, f01, f11, f22 = 2 * spec * a, 2 * spec * b, 2 * spec * a, 2 * spec * c
                Co, So = Ci, -Si
            else:
                f00, f01, f11, f22 = spec * a + ed, spec * b, spec * a + edd, spec * c + edd
            r1a, r1b = f11 * Ci, f11 * Si
            r2a, r2b = -f22 * Si, f22 * Ci
            M[0, 0] = f00
            M[0, 1] = f01 * Ci
            M[0, 2] = f01 * Si
            M[1, 0] = Co * f01
            M[1, 1] = Co * r1a + So * r2a
            M[1, 2] = Co * r1b + So * r2b
            M[2, 0] = -So * f01
            M[2, 1] = -So * r1a + Co * r2a
            M[2, 2] = -So * r1b + Co * r2b
            M[3, 3] = f22
            if thesis:
                M[0, 0] += ed
                M[1, 1] += edd
                M[2, 2] += edd
                M[3, 3] += edd
            if model == 3:
                for i in range(n_out):
                    acc = 0.0
                    for j in range(4):
                        acc += M[i, j] * kvec[j]
                    out[v, i, l, 0] = w * acc
            else:
                for i in range(n_out):
                    for j in range(n_in):
                        out[v, i, l, j] = w * M[i, j]


def occluder_array(occluder) -> np.ndarray:
    """Pack an optional ``forward.scene.Occluder`` for the kernel, shape (15,)."""
    occ = np.zeros(15)
    if occluder is None:
        return occ
    on = np.asarray(occluder.normal, float)
    on = on / np.linalg.norm(on)
    ou = np.asarray(occluder.up, float)
    ou = ou - (ou @ on) * on
    ou = ou / np.linalg.norm(ou)
    occ[0] = 1.0
    occ[1:4] = occluder.center
    occ[4:7] = on
    occ[7:10] = ou
    occ[10:13] = np.cross(ou, on)
    occ[13] = occluder.width
    occ[14] = occluder.height
    return occ
