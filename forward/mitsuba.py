"""Data from a second renderer nobody here wrote: the scene's polariser images by Mitsuba 3.

:func:`mitsuba_data` builds a Mitsuba scene from a :class:`forward.scene.Scene` alone (the
wall, one rectangular area emitter per lit monitor pixel (null BSDF), the occluder, a pinhole camera),
renders the Stokes vectors the camera sees with Mitsuba's ``stokes`` integrator around its
``path`` tracer, maps camera rays to wall patches (one radiance meter per sub-patch centre, the
points :func:`forward.simulate.simulate_data` samples) and returns the same :class:`forward.simulate.SimulatedData`
that :func:`forward.simulate.simulate_data` does, so it feeds the same problem assembly
(``polnlos_opt.problem.assemble.make_problem(data="mitsuba")``).

What Mitsuba renders for the scene's wall (its own BSDFs, none of this project's code):

* ``wall.model = "pplastic"``: Mitsuba's ``pplastic`` (Beckmann ``alpha = m``, ``int_ior = n``,
  ``specular_reflectance = gamma_s``, ``diffuse_reflectance = gamma_d eps_d``);
* ``wall.model = "thesis"``: its physically based counterpart, the ``pplastic`` specular lobe
  plus a Lambertian ``diffuse`` lobe (``blendbsdf`` of the two at weight 1/2, reflectances
  doubled). Mitsuba has neither Cook-Torrance's G nor the diffuse pass-through delta_d: that
  part of the thesis wall is absent from these data (``info["not_rendered"]`` says so);
* under ``convention = "thesis"`` the reflectances carry the convention's factors (4 gamma_s,
  pi gamma_d eps_d), so the data are on the project's scale for either convention.

The monitor's polarisation: data are linear in the emitted Stokes vector, and
``(1, p cos 2a, p sin 2a, 0) = (1 - p) (1, 0, 0, 0) + p (1, cos 2a, sin 2a, 0)``. The first
part is rendered from unpolarised emitters (next-event estimation); the second as twice the
rendering through an ideal ``polarizer`` sheet at angle a laid 5 mm in front of the screen
(Mitsuba's tilted-sheet frame: compare with ``monitor.polarisation_frame = "sheet"``) by
``volpath``, whose shadow rays cross null surfaces and apply their Mueller matrices. Traps
measured here: (1) the bias issue 24 found (a sheet "in front of an area emitter" 1.04-1.90x)
is Mitsuba stopping shadow rays about 1e-3 of their length short of the emitter: a sheet
closer than that lets next-event estimation through unfiltered (at 5 mm an opaque sheet
renders black); (2) past a null surface ``volpath``'s shadow ray runs on to the sampled
emitter point and, if the emitter's shape has a non-null BSDF, is blocked by that very shape
often enough to lose 7.5% of the light on glossy-close; the pixels' shapes therefore carry a
``null`` BSDF (twice the Lambertian s0 through the sheet: 0.9999 of the unpolarised s0; the
``path`` tracer, whose shadow rays the sheet blocks, is unbiased too but converges by BSDF
sampling alone, about 4x slower). ``tests/test_mitsuba.py`` checks twice the s0 through the
sheet on a Lambertian wall against the unpolarised s0. The camera's analyser is applied afterwards (``forward.measure``) on the
rendered Stokes image, rotated per pixel from Mitsuba's Stokes frame (x = ray x camera up) to
the project's (camera x projected perpendicular to the ray).

Limits: Mitsuba's area emitters are Lambertian, so ``monitor.falloff`` must be 0 (refused
otherwise, naming the field); ambient light is added afterwards as in ``simulate_data``. The
variant is ``scalar_spectral_polarized`` (no LLVM needed; the ``llvm_*`` variants need a libLLVM
newer than 15). Spectra are flat, so the three sRGB channels agree in expectation and are
averaged. A seed does not make a rendering bit-reproducible: Mitsuba's scalar renderer gives a
different Monte Carlo draw on each call even on one thread (measured on the tiny scene at 64
samples: model mismatch 0.027-0.072 over four calls, 0.0066-0.0073 at 256), so compare runs by
``info["mc_relative_error"]``, not by identity.
"""

from __future__ import annotations

import math
import time

import numpy as np

from .radiometry import radiometric_factors
from .mueller import rotator
from .scene import Scene
from .simulate import SimulatedData, _check_image, _check_n_out, _check_subdivide, fine_scene

__all__ = ["MitsubaUnavailable", "MitsubaSceneError", "mitsuba_data", "render_stokes",
           "mitsuba_bsdf", "VARIANT", "EXTRA"]

VARIANT = "scalar_spectral_polarized"
SAMPLER = "ldsampler"  #: low-discrepancy samples: far faster convergence of the direct light
EXTRA = "mitsuba"  #: the pyproject extra that installs Mitsuba
#: m, the polariser sheet's distance in front of the screen: beyond the shadow rays' end gap
#: (Mitsuba stops a shadow ray ~1e-3 x its length short of the emitter, so a sheet closer than
#: that lets next-event estimation through unfiltered: the bias measured in issue 24)
_SHEET_OFFSET = 5e-3
_SHEET_MARGIN = 0.1  #: m added on every side, so oblique rays from edge pixels cross the sheet


class MitsubaUnavailable(RuntimeError):
    """Mitsuba 3 is not installed (the optional extra ``mitsuba``)."""


class MitsubaSceneError(ValueError):
    """The scene asks for something Mitsuba cannot render; the message names the field."""


def _mitsuba():
    try:
        import mitsuba as mi
    except ImportError as e:
        raise MitsubaUnavailable(
            f"the Mitsuba data source needs Mitsuba 3, the optional extra {EXTRA!r}: "
            f"pip install 'polnlos-opt[{EXTRA}]' (or pip install mitsuba); import failed: {e}"
        ) from None
    if mi.variant() != VARIANT:
        mi.set_variant(VARIANT)
    return mi


def mitsuba_bsdf(scene: Scene) -> dict:
    """The Mitsuba BSDF dictionary that renders the scene's wall (module docstring)."""
    w = scene.wall
    c_s, c_d = radiometric_factors(scene.convention)
    spec = 4.0 * c_s * w.gamma_s  # Mitsuba's lobe is D G F / (4 N.L N.V)
    diff = math.pi * c_d * w.gamma_d * w.eps_d  # Mitsuba's reflectance rho is rho / pi
    plastic = {"type": "pplastic", "alpha": w.m, "int_ior": w.n, "ext_ior": 1.0,
               "distribution": "beckmann", "specular_reflectance": spec,
               "diffuse_reflectance": diff}
    if w.model == "pplastic":
        return plastic
    if w.gamma_s == 0:
        return {"type": "diffuse", "reflectance": diff}
    if diff == 0:
        return {**plastic, "diffuse_reflectance": 0.0}
    return {"type": "blendbsdf", "weight": 0.5,
            "a": {**plastic, "specular_reflectance": 2 * spec, "diffuse_reflectance": 0.0},
            "b": {"type": "diffuse", "reflectance": 2 * diff}}


def _frame_matrix(mi, origin, x, y, z):
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, z, origin
    return mi.ScalarTransform4f(m.tolist())


def _sample_points(scene: Scene, subdivide: int) -> np.ndarray:
    """Wall points the camera samples, (V * s * s, 3): the centres of the s x s sub-patches of
    every patch, fine patch by fine patch (``forward.simulate.fine_scene``'s order)."""
    return fine_scene(scene, subdivide).camera.patch_centers()


def _stokes_rotations(scene: Scene, points: np.ndarray) -> np.ndarray:
    """Per sample point, the Mueller rotation (k, 4, 4) from Mitsuba's Stokes frame of the ray
    (x = ray x (0, 1, 0), the batch sensor's vertical) to the project's camera frame (camera x
    projected perpendicular to the ray)."""
    cam = np.asarray(scene.camera.position, float)
    d = points - cam
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    k = -d
    x_mi = np.cross(d, [0.0, 1.0, 0.0])
    x_mi /= np.linalg.norm(x_mi, axis=1, keepdims=True)
    x_cam = scene.camera.axes[0]
    x_o = x_cam[None, :] - (k @ x_cam)[:, None] * k
    x_o /= np.linalg.norm(x_o, axis=1, keepdims=True)
    theta = np.arctan2(np.einsum("ij,ij->i", np.cross(x_mi, x_o), k), np.einsum("ij,ij->i", x_mi, x_o))
    return rotator(theta)


def _scene_dict(mi, scene: Scene, image: np.ndarray, spp: int, seed: int, sheet: bool,
                points: np.ndarray) -> dict:
    mo, ca = scene.monitor, scene.camera
    right, up, nrm = mo.axes
    black = {"type": "diffuse", "reflectance": 0.0}
    cam = np.asarray(ca.position, float)
    film = {"type": "hdrfilm", "width": 1, "height": 1, "pixel_format": "rgb",
            "rfilter": {"type": "box"}}
    meters = {}
    for i, p in enumerate(points):
        direction = (p - cam) / np.linalg.norm(p - cam)
        meters[f"point_{i:07d}"] = {"type": "radiancemeter", "origin": cam.tolist(),
                                    "direction": direction.tolist(), "film": film}
    d = {"type": "scene",
         "integrator": {"type": "stokes",
                        "integrator": {"type": "volpath" if sheet else "path",
                                       "max_depth": 3 if sheet else 2, "hide_emitters": True}},
         "sensor": {"type": "batch",
                    "film": {**film, "width": len(points)},
                    "sampler": {"type": SAMPLER, "sample_count": int(spp), "seed": int(seed)},
                    **meters}}
    cx, cy = ca.roi_center
    half = 2.0 * max(ca.roi_size) + 1.0
    d["wall"] = {"type": "rectangle", "bsdf": mitsuba_bsdf(scene),
                 "to_world": _frame_matrix(mi, [cx, cy, 0.0], [half, 0, 0], [0, half, 0],
                                           [0, 0, 1.0])}
    h = mo.pixel_pitch / 2
    radiance = mo.I_max * image.ravel()
    for l, (q, L) in enumerate(zip(mo.pixel_centers(), radiance)):
        if L <= 0:
            continue
        d[f"pixel_{l}"] = {"type": "rectangle", "bsdf": {"type": "null"},
                           "to_world": _frame_matrix(mi, q, right * h, up * h * mo.pixel_aspect,
                                                     nrm),
                           "emitter": {"type": "area", "radiance": float(L)}}
    if sheet:
        hx, hy = mo.cols * h, mo.rows * h * mo.pixel_aspect
        d["sheet"] = {"type": "rectangle",
                      "bsdf": {"type": "polarizer", "theta": -float(mo.polarisation_angle_deg)},
                      "to_world": _frame_matrix(mi, np.asarray(mo.center, float) + _SHEET_OFFSET * nrm,
                                                right * (hx + _SHEET_MARGIN),
                                                up * (hy + _SHEET_MARGIN), nrm)}
    for k, o in enumerate(() if scene.occluder is None else scene.occluder.rectangles()):
        on = np.asarray(o.normal, float) / np.linalg.norm(o.normal)
        ou = np.asarray(o.up, float) - (np.asarray(o.up, float) @ on) * on
        ou /= np.linalg.norm(ou)
        d["occluder" if k == 0 else f"occluder_{k}"] = {
            "type": "rectangle", "bsdf": black,
            "to_world": _frame_matrix(mi, o.center, np.cross(ou, on) * o.width / 2,
                                      ou * o.height / 2, on)}
    return d


def _render_once(mi, scene: Scene, image, spp, seed, sheet, subdivide):
    """Patch Stokes (V, 4) of one rendering, in the project's camera frame."""
    points = _sample_points(scene, subdivide)
    mscene = mi.load_dict(_scene_dict(mi, scene, image, spp, seed, sheet, points))
    mi.render(mscene, seed=int(seed))
    channels = dict(mscene.sensors()[0].film().bitmap(raw=False).split())
    stokes = np.stack([np.asarray(channels[f"S{i}"], float).reshape(len(points), -1).mean(axis=1)
                       for i in range(4)], -1)
    stokes = np.einsum("kij,kj->ki", _stokes_rotations(scene, points), stokes)
    nx, ny = scene.camera.patches
    s = subdivide
    return stokes.reshape(ny, s, nx, s, 4).mean(axis=(1, 3)).reshape(-1, 4)


def render_stokes(scene: Scene, image, *, spp: int = 512, seed: int = 0,
                  subdivide: int = 2) -> tuple[np.ndarray, dict]:
    """Noiseless-camera patch Stokes vectors (n_patches, 4) of the monitor showing ``image``,
    rendered by Mitsuba in the project's camera frame, radiance units.

    The camera samples radiance along the rays to the centres of ``subdivide`` x
    ``subdivide`` sub-patches of every patch (one ``radiancemeter`` each, in one ``batch``
    sensor: the points ``simulate_data(subdivide=...)`` samples), averaged to the patch;
    ``spp`` samples per point and part (unpolarised, through the sheet) in two halves of
    the largest power of 4 not above ``spp / 2`` (the low-discrepancy sampler's counts; the
    samples rendered are ``info["spp"]``).
    Returns the Stokes vectors and an info dict (seconds, Monte Carlo relative error per
    component, estimated from two independent halves)."""
    if isinstance(spp, bool) or not isinstance(spp, (int, np.integer)) or spp < 2:
        raise ValueError(f"spp: must be an integer >= 2, got {spp!r}")
    sm, subdivide = _check_subdivide(subdivide)
    if sm != subdivide:
        raise ValueError(f"subdivide: Mitsuba data sample the wall only; give one integer, "
                         f"got ({sm}, {subdivide})")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: must be an integer >= 0, got {seed!r}")
    img = _check_image(scene, image)
    if scene.monitor.falloff != 0:
        raise MitsubaSceneError(f"monitor.falloff: Mitsuba's area emitters are Lambertian "
                                f"(falloff 0); this scene has {scene.monitor.falloff:g}: render a "
                                f"copy with monitor.falloff = 0 (and invert with the same)")
    if any(scene.monitor.view_exponents):
        raise MitsubaSceneError(f"monitor.view_exponents: Mitsuba's area emitters are "
                                f"Lambertian; this scene has {list(scene.monitor.view_exponents)}")
    mi = _mitsuba()
    t0 = time.perf_counter()
    p = scene.monitor.polarisation_degree
    # the low-discrepancy sampler takes powers of 4: each half gets the largest not above
    # spp / 2 (at least 4), so spp = 2 * 4^k is rendered exactly, spp = 1024 as 512
    half = int(4 ** max(1, math.floor(math.log(max(spp / 2, 1), 4) + 1e-9)))
    parts = []
    # two independent halves of each part: their difference estimates the Monte Carlo error
    for k, sheet in ((0, False), (1, True)):
        if (sheet and p == 0) or (not sheet and p == 1):
            parts.append((np.zeros((scene.camera.n_patches, 4)),) * 2)
            continue
        a = _render_once(mi, scene, img, half, 2 * (2 * seed + k), sheet, subdivide)
        b = _render_once(mi, scene, img, half, 2 * (2 * seed + k) + 1, sheet, subdivide)
        parts.append((a, b))
    (ua, ub), (sa, sb) = parts
    first = (1 - p) * ua + 2 * p * sa
    second = (1 - p) * ub + 2 * p * sb
    stokes = 0.5 * (first + second)
    se = 0.5 * np.abs(first - second)  # standard error of the mean of the two halves
    norm = np.linalg.norm(stokes, axis=0)
    rel = [float(np.linalg.norm(se[:, i]) / norm[i]) if norm[i] > 0 else 0.0 for i in range(4)]
    info = {"renderer": f"Mitsuba {mi.__version__} ({VARIANT}), stokes(path / volpath), "
                        f"{SAMPLER}", "spp": 2 * half, "spp_asked": int(spp), "seed": int(seed),
            "subdivide": int(subdivide), "render_seconds": time.perf_counter() - t0,
            "mc_relative_error": rel, "bsdf": mitsuba_bsdf(scene),
            "emitted_polarisation": "sheet polariser (Mitsuba's tilted-sheet frame)"}
    if scene.wall.model == "thesis":
        info["not_rendered"] = ("the thesis wall's Cook-Torrance G (Mitsuba: Smith G) and its "
                                "diffuse pass-through delta_d (Mitsuba's diffuse lobes depolarise)")
    return stokes, info


def mitsuba_data(scene: Scene, image, *, n_out: int | None = None, spp: int = 512, seed: int = 0,
                 subdivide: int = 2) -> SimulatedData:
    """Noise-free :class:`~forward.simulate.SimulatedData` rendered by Mitsuba (module
    docstring); the camera noise is added by the caller as for ``simulate_data``'s."""
    n_out = _check_n_out(scene, n_out, False)
    stokes, info = render_stokes(scene, image, spp=spp, seed=seed, subdivide=subdivide)
    ambient = np.zeros((scene.camera.n_patches, n_out))
    if scene.ambient is not None:
        ambient[:, 0] = scene.ambient.intensity
    y_clean = (stokes[:, :n_out] + ambient).reshape(-1)
    info = {"simulated": "Mitsuba rendering", **info, "n_out": n_out,
            "ambient": float(ambient[0, 0]), "occluder": scene.occluder is not None,
            "noise_model": "none"}
    return SimulatedData(y=y_clean.copy(), y_clean=y_clean, std=np.zeros_like(y_clean),
                         ambient=ambient.reshape(-1), n_out=n_out, info=info)
