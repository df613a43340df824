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
#: wall models of ``forward.scene.Wall.model`` (params[7])
WALL_CODES = {"thesis": 0, "pplastic": 1}
#: monitor polarisation frames of ``forward.scene.Monitor.polarisation_frame`` (params[8])
FRAME_CODES = {"projected": 0, "sheet": 1}
#: params[14:16]: the monitor's view-angle exponents (horizontal, vertical)
N_PARAMS = 16


@njit(cache=True, inline="always")
def _smith_g1_beckmann(cos_t, m):
    """Smith masking of one direction for Beckmann slopes ``m`` (Walter et al. 2007's rational
    approximation, < 0.35% error; the form Mitsuba 3 uses), for cos_t = N.w in (0, 1]."""
    sin2 = max(1.0 - cos_t * cos_t, 0.0)
    if sin2 <= 0.0:
        return 1.0
    a = cos_t / (m * math.sqrt(sin2))
    if a >= 1.6:
        return 1.0
    return (3.535 * a + 2.181 * a * a) / (1.0 + 2.276 * a + 2.577 * a * a)


@njit(cache=True, inline="always")
def _fresnel_abc(ci, n):
    """(a, b, c) = ((Rs + Rp)/2, (Rs - Rp)/2, rs rp) of dielectric reflection at incidence
    cosine ci (clipped to [0, 1])."""
    ci = min(max(ci, 0.0), 1.0)
    ct = math.sqrt(max(1.0 - (1.0 - ci * ci) / (n * n), 0.0))
    rs = (ci - n * ct) / (ci + n * ct)
    rp = (n * ci - ct) / (n * ci + ct)
    return 0.5 * (rs * rs + rp * rp), 0.5 * (rs * rs - rp * rp), rs * rp


@njit(cache=True, inline="always")
def _double_angle(c, s):
    n2 = c * c + s * s
    if n2 <= 0.0:
        return 1.0, 0.0
    return (c * c - s * s) / n2, 2.0 * c * s / n2


@njit(cache=True, inline="always")
def _pow_half(r, e):
    """r ** (e / 2) for r >= 0, by multiplication (and one sqrt) for integer e <= 64."""
    k = int(e)
    if k != e or k > 64:
        return r ** (0.5 * e)
    out = math.sqrt(r) if k % 2 else 1.0
    for _ in range(k // 2):
        out *= r
    return out


@njit(cache=True, inline="always")
def _slab(p, d, lo, hi, t0, t1):
    """The slab test of one axis: the interval (t0, t1) of p + t d inside [lo, hi]."""
    if abs(d) <= 1e-15:
        return (t0, t1) if lo <= p <= hi else (1.0, 0.0)
    ta, tb = (lo - p) / d, (hi - p) / d
    if ta > tb:
        ta, tb = tb, ta
    return max(t0, ta), min(t1, tb)


@njit(cache=True, inline="always")
def _misses_box(px, py, pz, dx, dy, dz, occ):
    """True when the segment p + t d, 0 < t < 1, misses the occluder's bounding box
    (occ[0, 15:21] = x, y, z min / max of every rectangle)."""
    t0, t1 = _slab(px, dx, occ[0, 15], occ[0, 16], 0.0, 1.0)
    t0, t1 = _slab(py, dy, occ[0, 17], occ[0, 18], t0, t1)
    t0, t1 = _slab(pz, dz, occ[0, 19], occ[0, 20], t0, t1)
    return t0 > t1


@njit(cache=True)
def _occluded(px, py, pz, dx, dy, dz, occ):
    """True when the segment from the patch (p) along d (to the pixel) hits any rectangle of
    the occluder ``occ`` (K, 21): one row per rectangle (row 0 column 0 = 0: no occluder), the
    bounding box of all of them in row 0 (:func:`occluder_array`)."""
    if occ[0, 0] == 0.0:
        return False
    if occ.shape[0] > 1 and _misses_box(px, py, pz, dx, dy, dz, occ):
        return False
    for k in range(occ.shape[0]):
        cx, cy, cz = occ[k, 1], occ[k, 2], occ[k, 3]
        nx, ny, nz = occ[k, 4], occ[k, 5], occ[k, 6]
        denom = dx * nx + dy * ny + dz * nz
        if abs(denom) <= 1e-15:
            continue
        t = ((cx - px) * nx + (cy - py) * ny + (cz - pz) * nz) / denom
        if t <= 0.0 or t >= 1.0:
            continue
        rx = px + t * dx - cx
        ry = py + t * dy - cy
        rz = pz + t * dz - cz
        hu = abs(rx * occ[k, 7] + ry * occ[k, 8] + rz * occ[k, 9])
        hr = abs(rx * occ[k, 10] + ry * occ[k, 11] + rz * occ[k, 12])
        if hu <= occ[k, 14] / 2 and hr <= occ[k, 13] / 2:
            return True
    return False


@njit(cache=True, inline="always")
def _pair_block(M, v, l, px, py, pz, vx, vy, vz, xcV, xcam, Q, um, nm, params, occ, thesis):
    """The 4x4 Mueller block of (wall patch v, monitor pixel l) into ``M`` (entries the
    block never sets are left as they are: zero when ``M`` starts zeroed) and its geometric
    weight w (0.0 when the pair is invisible or occluded; ``M`` is then untouched)."""
    A_pix, falloff, m, n, gs, ed, edd = (params[0], params[1], params[2], params[3], params[4],
                                         params[5], params[6])
    pplastic = params[7] == 1.0
    sheet = params[8] == 1.0
    ax0, ax1, ax2, ca, sa = params[9], params[10], params[11], params[12], params[13]
    inv_pi_m2 = 1.0 / (math.pi * m * m)
    NV = vz
    dx = Q[l, 0] - px
    dy = Q[l, 1] - py
    dz = Q[l, 2] - pz
    r2 = dx * dx + dy * dy + dz * dz
    r = math.sqrt(r2)
    lx, ly, lz = dx / r, dy / r, dz / r
    NL = lz
    cos_e = -(lx * nm[0] + ly * nm[1] + lz * nm[2])
    visible = NL > 0.0 and cos_e > 0.0 and NV > 0.0
    if visible and occ[0, 0] != 0.0:
        visible = not _occluded(px, py, pz, dx, dy, dz, occ)
    if not visible:
        return 0.0
    # the common falloffs 0 and 1 without the library's pow (c^1 = c and c^2 = c c exactly)
    if falloff == 1.0:
        ce = cos_e * cos_e
    elif falloff == 0.0:
        ce = cos_e
    else:
        ce = cos_e ** (1.0 + falloff)
    w = A_pix * ce / r2 * NL
    eh, ev = params[14], params[15]
    if eh != 0.0 or ev != 0.0:
        # LCD view-angle profile: cos(theta_h)^eh cos(theta_v)^ev of the emission direction
        # k = -l, theta in the screen's horizontal (right, normal) and vertical (up, normal)
        # planes; cos^2 = (k.n)^2 / ((k.n)^2 + (k.a)^2) for a = right, up (up = n x right)
        kr = lx * um[0] + ly * um[1] + lz * um[2]
        ku = (lx * (nm[1] * um[2] - nm[2] * um[1]) + ly * (nm[2] * um[0] - nm[0] * um[2])
              + lz * (nm[0] * um[1] - nm[1] * um[0]))
        c2 = cos_e * cos_e
        w *= _pow_half(c2 / (c2 + kr * kr), eh) * _pow_half(c2 / (c2 + ku * ku), ev)
    if gs == 0.0 and edd == 0.0 and not pplastic:
        M[0, 0] = ed  # a purely diffuse, fully depolarising wall: diag(ed, 0, 0, 0)
        return w
    if sheet:
        # k = -l; t = k x A = A x l, b = k x t; reference x = cos(a) t - sin(a) b
        tx = ax1 * lz - ax2 * ly
        ty = ax2 * lx - ax0 * lz
        tz = ax0 * ly - ax1 * lx
        tn = math.sqrt(tx * tx + ty * ty + tz * tz)
        tx, ty, tz = tx / tn, ty / tn, tz / tn
        bx = tz * ly - ty * lz
        by = tx * lz - tz * lx
        bz = ty * lx - tx * ly
        ux, uy, uz = ca * tx - sa * bx, ca * ty - sa * by, ca * tz - sa * bz
    else:
        ux, uy, uz = um[0], um[1], um[2]
    hx, hy, hz = lx + vx, ly + vy, lz + vz
    hn = math.sqrt(hx * hx + hy * hy + hz * hz)
    NH = hz / hn
    VH = (hx * vx + hy * vy + hz * vz) / hn
    c2 = max(min(NH, 1.0), 1e-12) ** 2
    D = math.exp(-(1.0 - c2) / c2 / (m * m)) * inv_pi_m2 / (c2 * c2)
    vh = max(VH, 1e-12)
    if pplastic:
        G = _smith_g1_beckmann(NL, m) * _smith_g1_beckmann(NV, m)
    else:
        G = min(1.0, 2.0 * NH * NV / vh, 2.0 * NH * NL / vh)
        G = max(G, 0.0)
    a, b, c = _fresnel_abc(VH, n)
    spec = gs * D * G / (NL * NV)
    sx = ly * vz - lz * vy
    sy = lz * vx - lx * vz
    sz = lx * vy - ly * vx
    if sx * sx + sy * sy + sz * sz < 1e-24:
        ul = ux * lx + uy * ly + uz * lz
        sx, sy, sz = ux - ul * lx, uy - ul * ly, uz - ul * lz
    cin = sx * ux + sy * uy + sz * uz
    sin_ = (sx * (uy * lz - uz * ly) + sy * (uz * lx - ux * lz)
            + sz * (ux * ly - uy * lx))
    Ci, Si = _double_angle(cin, sin_)
    Co, So = _double_angle(sx * xcam[0] + sy * xcam[1] + sz * xcam[2],
                           sx * xcV[v, 0] + sy * xcV[v, 1] + sz * xcV[v, 2])
    if thesis:
        # Rot(-theta_p) R_f^(3.8) Rot(theta_p), theta_p = theta_in + 90 deg (the p-first
        # frame of eq 3.8) equals 2 Rot(-theta_in) R_f Rot(theta_in) in the s-first frame.
        f00, f01, f11, f22 = 2 * spec * a, 2 * spec * b, 2 * spec * a, 2 * spec * c
        Co, So = Ci, -Si
    elif pplastic:
        f00, f01, f11, f22 = spec * a, spec * b, spec * a, spec * c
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
    if pplastic and ed != 0.0:
        # Lambertian lobe between two Fresnel transmissions, depolarised in between:
        # ed * col_out(V) row_in(L), each in its own plane-of-incidence frame
        aL, bL, _ = _fresnel_abc(NL, n)
        aV, bV, _ = _fresnel_abc(NV, n)
        qx, qy = -ly, lx  # s_in ~ N x L (z = 0); any axis at normal incidence (b = 0)
        if qx * qx + qy * qy < 1e-24:
            qx, qy = 1.0, 0.0
        Ci2, Si2 = _double_angle(qx * ux + qy * uy,
                                 qx * (uy * lz - uz * ly) + qy * (uz * lx - ux * lz))
        ox, oy = -vy, vx
        if ox * ox + oy * oy < 1e-24:
            ox, oy = 1.0, 0.0
        Co2, So2 = _double_angle(ox * xcam[0] + oy * xcam[1],
                                 ox * xcV[v, 0] + oy * xcV[v, 1])
        rin = (1.0 - aL, -bL * Ci2, -bL * Si2)
        cout = (ed * (1.0 - aV), -ed * bV * Co2, ed * bV * So2)
        for i in range(3):
            for j in range(3):
                M[i, j] += cout[i] * rin[j]
    return w


@njit(parallel=True, cache=True)
def fill_blocks(P, Vdir, xcV, xcam, Q, um, nm, params, occ, thesis, model, kvec, out):
    """Fill ``out`` (n_patches, n_out, n_pixels, n_in) with the model's Mueller blocks.

    P (V, 3) patch centres, Vdir (V, 3) unit directions to the camera, xcV (V, 3) = x_cam x V,
    xcam (3,) camera x axis, Q (L S, 3) the pixels' sample points (S per pixel, pixel by
    pixel: S = 1 the centres; the block of a pixel is the sum over its S points, each
    weighted A_pix / S), um / nm (3,) monitor right axis / normal,
    params (N_PARAMS,) = (A_pix / S, falloff, m, n, specular weight, diffuse weight, diffuse
    pass-through weight, wall code (WALL_CODES), monitor frame code (FRAME_CODES), the sheet
    polariser's absorbing axis (3,), cos a, sin a of the polarisation angle a, the view-angle
    exponents (horizontal, vertical)), the weights
    with the radiometric convention's factors already applied (``forward.ltm._Geometry``);
    occ (K, 21) occluder rectangles (:func:`occluder_array`; occ[0, 0] = 0: none), thesis: use
    the thesis frame
    shortcut, model: code from MODEL_CODES, kvec (4,) monitor Stokes direction for known-angle.

    Wall code 0 is the thesis's polarised Cook-Torrance wall (Cook-Torrance G, a diffuse
    partial depolariser); code 1 the ``pplastic`` wall (Smith G, and a Lambertian lobe between
    two Fresnel transmissions: ``row_in = (T_a, T_b)`` in the frame s_in ~ N x L and
    ``col_out = (T_a, T_b)`` in s_out ~ N x V, T_a = 1 - a, T_b = -b). Frame code 1 replaces the
    monitor's reference axis (rows projected perpendicular to k) by the frame a tilted sheet
    polariser makes: transmission axis t = k x A (A the absorbing axis, Korger et al. 2013),
    turned back by -a about k so that the emitted Stokes vector stays ``kvec``.
    """
    nV = P.shape[0]
    n_out = out.shape[1]
    nL = out.shape[2]
    n_in = out.shape[3]
    n_sub = Q.shape[0] // nL
    for v in prange(nV):
        px, py, pz = P[v, 0], P[v, 1], P[v, 2]
        vx, vy, vz = Vdir[v, 0], Vdir[v, 1], Vdir[v, 2]
        M = np.zeros((4, 4))
        acc = np.zeros((4, 4))
        for l in range(nL):
            if n_sub == 1:
                w = _pair_block(M, v, l, px, py, pz, vx, vy, vz, xcV, xcam, Q, um, nm, params,
                                occ, thesis)
                B = M
            else:
                w = _sum_samples(M, acc, v, l, n_sub, px, py, pz, vx, vy, vz, xcV, xcam, Q, um,
                                 nm, params, occ, thesis)
                B = acc
            if w == 0.0:
                for i in range(n_out):
                    for j in range(n_in):
                        out[v, i, l, j] = 0.0
                continue
            if model == 3:
                for i in range(n_out):
                    a = 0.0
                    for j in range(4):
                        a += B[i, j] * kvec[j]
                    out[v, i, l, 0] = w * a
            else:
                for i in range(n_out):
                    for j in range(n_in):
                        out[v, i, l, j] = w * B[i, j]


@njit(cache=True, inline="always")
def _sum_samples(M, acc, v, l, n_sub, px, py, pz, vx, vy, vz, xcV, xcam, Q, um, nm, params, occ,
                 thesis):
    """acc = the sum of w M over pixel l's n_sub sample points Q[l n_sub + k]; returns 1.0
    (the weights are inside acc), or 0.0 when no sample point is visible."""
    for i in range(4):
        for j in range(4):
            acc[i, j] = 0.0
    hit = 0.0
    for k in range(n_sub):
        w = _pair_block(M, v, l * n_sub + k, px, py, pz, vx, vy, vz, xcV, xcam, Q, um, nm,
                        params, occ, thesis)
        if w != 0.0:
            hit = 1.0
            for i in range(4):
                for j in range(4):
                    acc[i, j] += w * M[i, j]
    return hit


@njit(parallel=True, cache=True)
def apply_blocks(P, Vdir, xcV, xcam, Q, um, nm, params, occ, thesis, kvec, x, out):
    """out[v, i] = sum_l w (M[v, l] @ kvec)[i] x[l] for every patch v (out (V, n_out)):
    the known-angle LTM times x without writing a block. Same arguments as
    :func:`fill_blocks` (x (L,), Q (L S, 3)); pixels with x[l] == 0 are skipped (their terms
    are exactly 0)."""
    nV = P.shape[0]
    nL = x.shape[0]
    n_sub = Q.shape[0] // nL
    n_out = out.shape[1]
    for v in prange(nV):
        px, py, pz = P[v, 0], P[v, 1], P[v, 2]
        vx, vy, vz = Vdir[v, 0], Vdir[v, 1], Vdir[v, 2]
        M = np.zeros((4, 4))
        acc = np.zeros(4)
        for l in range(nL):
            xl = x[l]
            if xl == 0.0:
                continue
            for k in range(n_sub):
                w = _pair_block(M, v, l * n_sub + k, px, py, pz, vx, vy, vz, xcV, xcam, Q, um,
                                nm, params, occ, thesis)
                if w == 0.0:
                    continue
                wx = w * xl
                for i in range(n_out):
                    s = 0.0
                    for j in range(4):
                        s += M[i, j] * kvec[j]
                    acc[i] += wx * s
        for i in range(n_out):
            out[v, i] = acc[i]


def occluder_array(occluder) -> np.ndarray:
    """Pack an optional ``forward.scene.Occluder`` for the kernel, shape (K, 21): one row per
    rectangle (the main one first, then ``parts``: flag, centre, normal, up, right, width,
    height), and in row 0's columns 15:21 the bounding box of them all (x, y, z min / max);
    a single zero row without an occluder."""
    if occluder is None:
        return np.zeros((1, 21))
    rects = occluder.rectangles()
    occ = np.zeros((len(rects), 21))
    corners = []
    for k, r in enumerate(rects):
        on = np.asarray(r.normal, float)
        on = on / np.linalg.norm(on)
        ou = np.asarray(r.up, float)
        ou = ou - (ou @ on) * on
        ou = ou / np.linalg.norm(ou)
        occ[k, 0] = 1.0
        occ[k, 1:4] = r.center
        occ[k, 4:7] = on
        occ[k, 7:10] = ou
        occ[k, 10:13] = np.cross(ou, on)
        occ[k, 13] = r.width
        occ[k, 14] = r.height
        half = np.cross(ou, on) * r.width / 2, ou * r.height / 2
        corners += [np.asarray(r.center, float) + a * half[0] + b * half[1]
                    for a in (-1, 1) for b in (-1, 1)]
    pts = np.asarray(corners)
    span = 1e-9 * max(1.0, float(np.abs(pts).max()))  # rounding margin of the slab test
    occ[0, 15:21] = np.column_stack([pts.min(axis=0) - span, pts.max(axis=0) + span]).ravel()
    return occ
