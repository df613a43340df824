"""Plain scalar reference of the per-pair Mueller blocks and the LTM (tests only).

Written independently of ``forward.ltm``'s vectorised algebra: one wall patch and one monitor
pixel at a time, python floats and explicit 4x4 matrix products, frames built from their axes
and angles taken with ``math.atan2``.  It follows the definitions of ``forward/ltm.py``'s
docstring and ``/work/shared/docs/model.md``:

    M[v, l] = w * Rot(theta_out) (gamma_s spec R_f + gamma_d R_d) Rot(theta_in)      "exact"
    M[v, l] = w * (Rot(-theta_p) gamma_s spec R_f^(3.8) Rot(theta_p) + gamma_d R_d)  "thesis"
    (theta_p = theta_in + 90 deg: the angle to the p axis, eq 3.8 being p-first)

    spec = D G / ((N.L)(N.V))   (D normalised Beckmann, so this is eq 3.5's D G / (pi ...))
    w    = A_pix cos(theta_e)**(1 + falloff) / r**2 * (L.N) cos(t_h)**e_h cos(t_v)**e_v,
           0 if invisible or occluded (by any rectangle of the occluder); t_h, t_v the
           emission direction's angles in the screen's horizontal and vertical planes

* k_in = -L, source frame x = monitor right axis made perpendicular to k_in, y = k_in x x;
* s = normalise(L x V); theta_in = atan2(s.y_src, s.x_src) (the angle about k_in that turns
  the source x onto s);
* k_out = V, camera x = camera right axis made perpendicular to V; theta_out = the angle about
  V that turns s onto the camera x: atan2(x_cam.(V x s), x_cam.s);
* Rot(t) maps Stokes in a frame to the frame whose x is turned by +t (thesis eq 3.9).

Only scalar helpers of ``forward.mueller`` (Fresnel amplitudes, Beckmann D, shadowing G) and the
scene's geometry accessors are used.
"""

from __future__ import annotations

import math

import numpy as np

from forward.mueller import beckmann_D, fresnel_coefficients, shadowing_G

N_WALL = (0.0, 0.0, 1.0)


# --- tiny vector helpers on python floats -------------------------------------------------------

def _v(a):
    return [float(a[0]), float(a[1]), float(a[2])]


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _sub(a, b):
    return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]


def _add(a, b):
    return [a[0] + b[0], a[1] + b[1], a[2] + b[2]]


def _scale(a, t):
    return [a[0] * t, a[1] * t, a[2] * t]


def _norm(a):
    return math.sqrt(_dot(a, a))


def _unit(a):
    n = _norm(a)
    return [a[0] / n, a[1] / n, a[2] / n]


def _perp(x, k):
    """x made perpendicular to the unit vector k and normalised."""
    return _unit(_sub(x, _scale(k, _dot(x, k))))


# --- Mueller matrices --------------------------------------------------------------------------

def rot(theta: float) -> np.ndarray:
    """Thesis eq 3.9, written out."""
    c, s = math.cos(2.0 * theta), math.sin(2.0 * theta)
    return np.array([[1.0, 0.0, 0.0, 0.0],
                     [0.0, c, s, 0.0],
                     [0.0, -s, c, 0.0],
                     [0.0, 0.0, 0.0, 1.0]])


def fresnel_s_first(rs: float, rp: float) -> np.ndarray:
    """Fresnel Mueller matrix in the s-first frame (textbook, with the 1/2)."""
    Rs, Rp = rs * rs, rp * rp
    a, b, c = 0.5 * (Rs + Rp), 0.5 * (Rs - Rp), rs * rp
    return np.array([[a, b, 0.0, 0.0], [b, a, 0.0, 0.0], [0.0, 0.0, c, 0.0], [0.0, 0.0, 0.0, c]])


def fresnel_thesis(rs: float, rp: float) -> np.ndarray:
    """Thesis eq 3.8 as printed (p-first, no 1/2, 2 rs rp)."""
    Rs, Rp = rs * rs, rp * rp
    return np.array([[Rp + Rs, Rp - Rs, 0.0, 0.0], [Rp - Rs, Rp + Rs, 0.0, 0.0],
                     [0.0, 0.0, 2 * rs * rp, 0.0], [0.0, 0.0, 0.0, 2 * rs * rp]])


def diffuse(eps_d: float, delta_d: float) -> np.ndarray:
    d = eps_d * delta_d
    return np.diag([eps_d, d, d, d])


# --- geometry ------------------------------------------------------------------------------------

def occluded(scene, P, Q) -> bool:
    """True if the open segment P -> Q crosses any rectangle of the scene's occluder."""
    o = scene.occluder
    return o is not None and any(_crosses(r, P, Q) for r in o.rectangles())


def _crosses(o, P, Q) -> bool:
    on = _unit(_v(o.normal))
    ou = _perp(_v(o.up), on)
    orr = _cross(ou, on)
    oc = _v(o.center)
    d = _sub(Q, P)
    den = _dot(d, on)
    if abs(den) < 1e-15:
        return False
    t = _dot(_sub(oc, P), on) / den
    if not (0.0 < t < 1.0):
        return False
    hit = _sub(_add(P, _scale(d, t)), oc)
    return abs(_dot(hit, ou)) <= o.height / 2 and abs(_dot(hit, orr)) <= o.width / 2


def pair_angles(scene, v: int, l: int):
    """(theta_in, theta_out) of patch v and pixel l, radians, from atan2 of the frame axes."""
    P = _v(scene.camera.patch_centers()[v])
    Q = _v(scene.monitor.pixel_centers()[l])
    cam = _v(scene.camera.position)
    L = _unit(_sub(Q, P))
    V = _unit(_sub(cam, P))
    s_raw = _cross(L, V)
    if _norm(s_raw) < 1e-12:  # plane of incidence undefined: any s perpendicular to L works
        s_raw = _perp(_v(scene.monitor.axes[0]), L)
    s = _unit(s_raw)
    k_in = _scale(L, -1.0)
    x_src = _perp(_v(scene.monitor.axes[0]), k_in)
    y_src = _cross(k_in, x_src)
    theta_in = math.atan2(_dot(s, y_src), _dot(s, x_src))
    k_out = V
    x_cam = _perp(_v(scene.camera.axes[0]), k_out)
    y_s = _cross(k_out, s)
    theta_out = math.atan2(_dot(x_cam, y_s), _dot(x_cam, s))
    return theta_in, theta_out


def pair_weight(scene, v: int, l: int) -> float:
    """w = sigma_l (L.N) * visible (0 if invisible or occluded)."""
    P = _v(scene.camera.patch_centers()[v])
    Q = _v(scene.monitor.pixel_centers()[l])
    cam = _v(scene.camera.position)
    d = _sub(Q, P)
    r = _norm(d)
    L = _scale(d, 1.0 / r)
    V = _unit(_sub(cam, P))
    nm = _v(scene.monitor.axes[2])
    NL, NV = _dot(L, N_WALL), _dot(V, N_WALL)
    cos_e = -_dot(L, nm)
    if NL <= 0 or NV <= 0 or cos_e <= 0 or occluded(scene, P, Q):
        return 0.0
    mo = scene.monitor
    right, up = _v(mo.axes[0]), _v(mo.axes[1])
    k = _scale(L, -1.0)  # emission direction, pixel to patch
    t_h = math.atan2(_dot(k, right), cos_e)  # angle in the screen's horizontal plane
    t_v = math.atan2(_dot(k, up), cos_e)  # and in its vertical plane
    e_h, e_v = mo.view_exponents
    view = math.cos(t_h) ** e_h * math.cos(t_v) ** e_v
    area = mo.pixel_pitch * (mo.pixel_pitch * mo.pixel_aspect)
    return area * cos_e ** (1.0 + mo.falloff) / (r * r) * NL * view


def pair_block(scene, v: int, l: int, frames: str = "exact") -> np.ndarray:
    """The 4x4 Mueller block M[v, l]."""
    w = pair_weight(scene, v, l)
    if w == 0.0:
        return np.zeros((4, 4))
    wall = scene.wall
    P = _v(scene.camera.patch_centers()[v])
    Q = _v(scene.monitor.pixel_centers()[l])
    cam = _v(scene.camera.position)
    L = _unit(_sub(Q, P))
    V = _unit(_sub(cam, P))
    H = _unit(_add(L, V))
    NL, NV, NH, VH = _dot(L, N_WALL), _dot(V, N_WALL), _dot(H, N_WALL), _dot(V, H)
    D = float(beckmann_D(NH, wall.m))
    G = float(shadowing_G(NH, NV, NL, VH))
    rs, rp = (float(x) for x in fresnel_coefficients(_dot(L, H), wall.n))
    spec = D * G / (NL * NV)
    Rd = diffuse(wall.eps_d, wall.delta_d)
    t_in, t_out = pair_angles(scene, v, l)
    if frames == "exact":
        inner = wall.gamma_s * spec * fresnel_s_first(rs, rp) + wall.gamma_d * Rd
        M = rot(t_out) @ inner @ rot(t_in)
    elif frames == "thesis":
        t_p = t_in + math.pi / 2  # eq 3.8 is written in the p-first frame
        M = rot(-t_p) @ (wall.gamma_s * spec * fresnel_thesis(rs, rp)) @ rot(t_p) + wall.gamma_d * Rd
    else:
        raise ValueError(frames)
    return w * M


def reference_blocks(scene, frames: str = "exact") -> np.ndarray:
    """All blocks, shape (n_patches, n_pixels, 4, 4), by python loops."""
    V, L = scene.camera.n_patches, scene.monitor.n_pixels
    out = np.zeros((V, L, 4, 4))
    for v in range(V):
        for l in range(L):
            out[v, l] = pair_block(scene, v, l, frames)
    return out


def n_in_out(scene, model: str):
    if model == "full":
        return 4, 4
    if model == "linear":
        return 3, 3
    if model == "intensity":
        return 1, 1
    if model == "known-angle":
        return 1, {"linear": 3, "full": 4, "none": 1}[scene.camera.polariser]
    raise ValueError(model)


def reference_ltm(scene, model: str = "full", frames: str = "exact", blocks=None) -> np.ndarray:
    """Dense LTM with A[v*n_out + i, l*n_in + j] = block(v, l)[i, j] for ``model``."""
    if blocks is None:
        blocks = reference_blocks(scene, frames)
    V, L = blocks.shape[:2]
    n_in, n_out = n_in_out(scene, model)
    a = scene.monitor.polarisation_angle_deg * math.pi / 180.0
    p = scene.monitor.polarisation_degree
    k = np.array([1.0, p * math.cos(2 * a), p * math.sin(2 * a), 0.0])
    A = np.zeros((V * n_out, L * n_in))
    for v in range(V):
        for l in range(L):
            M = blocks[v, l]
            if model == "known-angle":
                sub = (M @ k)[:n_out].reshape(n_out, 1)
            else:
                sub = M[:n_out, :n_in]
            A[v * n_out:(v + 1) * n_out, l * n_in:(l + 1) * n_in] = sub
    return A
