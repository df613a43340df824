"""A real capture: the computational-periscopy photograph of Saunders, Murray-Bruce and Goyal.

*Computational periscopy with an ordinary digital camera*, Nature 565 (2019) 472-475; the
public reproduction package, GitHub repository ``Computational-Periscopy/Ordinary-Camera``,
file ``Data/TestPosChair/chair_test.mat`` (MATLAB v5; it states no licence: read it from where
the user keeps it, never copy it into this repository). An LCD 1.03 m from a matt wall shows a
29 x 36-block image; a small chair stands between them; an ordinary colour camera without a
polariser photographs a 40 x 40 cm patch of the wall (126 x 126 samples, 3 channels).

:func:`read_capture` turns the file into a :class:`PeriscopyCapture`: a scene of ours (written
as TOML by :func:`forward.scene_toml.write_scene_toml`, editable), the measurement per colour
channel in our patch order, the truth in our pixel order, the occluder's tape-measured
position, and provenance. A malformed, truncated or foreign file is one
:class:`CaptureFileError` naming the missing or wrong field.

Frames. Theirs: x along the wall, y from the monitor plane (y = 0, facing +y) to the wall
(y = D, facing -y), z up. Ours (:mod:`forward.scene`): the wall is z = 0 with normal +z, so
``ours = (x, z, D - y)`` of theirs (a proper rotation). Their wall samples ``x = FOV_x0 +
t FOV_w``, ``t = linspace(0, 1, 126)`` (both edges included; their ``wall_vec``), rows from the
top: exactly our patch centres of a ``roi_size = FOV (126 / 125)`` grid (cells one sample
spacing wide around each sample), row 0 at the top, column 0 at the smallest x. Their image
column 1 is the monitor block of largest x (``simulate_A`` loops ``mc = 36:-1:1``): the left
as seen by a viewer facing the screen, our column 0 (``right = up x normal = -x``).

Their forward model (``Functions/simulate_A.m``, ``simulate_block.m``) is Lambertian monitor
and wall, ``D^2 / r^4`` per point source, ``N x N`` points per block, shadows by central
projection and an LCD view-angle factor ``cos(atan(dz / D))^18 cos(atan(dx / D))^1``
(vertical, horizontal). Ours: ``falloff = 0`` (``D^2 / r^4 = cos cos / r^2``),
``view_exponents = [1, 18]``, ``samples = N`` and exact ray-rectangle shadows; its block layout
differs in one respect measured on the photograph (``MONITOR_LAYOUTS``; results/periscopy.md).
"""

from __future__ import annotations

import hashlib
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .scene import (Ambient, Camera, Monitor, Noise, Occluder, Rectangle, Scene, Wall,
                    validate_scene)

#: where users download the file (it is not shipped)
SOURCE = ("GitHub repository Computational-Periscopy/Ordinary-Camera, "
          "Data/TestPosChair/chair_test.mat")
CHANNELS = ("r", "g", "b")
#: where the issue asks the file to be read from when no path is given: beside the checkout
SHARED_CAPTURE = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "periscopy" \
    / "chair_test.mat"


def default_capture_path() -> Path:
    """The capture file when none is named: $POLNLOS_PERISCOPY, else :data:`SHARED_CAPTURE`
    (``../shared/data/periscopy/chair_test.mat`` beside the checkout); it may be absent."""
    import os

    return Path(os.environ.get("POLNLOS_PERISCOPY") or SHARED_CAPTURE).resolve()
#: the occluder models a capture can be inverted with (:func:`chair_occluder`)
OCCLUDER_MODELS = ("none", "square", "square+legs", "chair")
#: monitor block layouts: "screen" (blocks of 35 x 35 screen pixels side by side, the image
#: ending at the authors' top-right block edges) or "authors" (``simulate_A``'s blocks, spaced
#: by linspace over one block more than the image: pitch 36/35 and 29/28 of the block size)
MONITOR_LAYOUTS = ("screen", "authors")
#: the authors' LCD view-angle exponents (horizontal, vertical): simulate_A.m's ViewingAngleFactor
AUTHORS_VIEW_EXPONENTS = (1.0, 18.0)
CHAIR_SEAT = 0.075  #: seat side (and back height), m: Occ_size
CHAIR_LEG = 0.015  #: leg width, m (fig_S9.m)
CHAIR_LEG_DEPTH = 0.005  #: leg depth (front and back faces 5 mm apart), m (fig_S9.m)
CHAIR_SEAT_THICKNESS = 0.004  #: m (fig_S9.m)
CHAIR_BAR = (0.06, 0.075)  #: the front bar between the legs, from / to this far below the seat, m


class CaptureFileError(ValueError):
    """A periscopy capture file that cannot be read; the message names the file and field."""


@dataclass(frozen=True)
class CaptureModel:
    """The modelling choices of a capture's scene (what the model selection compares):
    the occluder (:data:`OCCLUDER_MODELS`), the monitor block layout
    (:data:`MONITOR_LAYOUTS`), the LCD view-angle exponents (horizontal, vertical; (0, 0):
    Lambertian), the LTM's sample points per block side and the background fitted per
    channel (``ambient.fit``: none, constant, plane)."""

    occluder: str = "chair"
    layout: str = "screen"
    view_exponents: tuple = AUTHORS_VIEW_EXPONENTS
    samples: int = 2
    background: str = "constant"

    def label(self) -> str:
        e = self.view_exponents
        view = "lambertian" if not any(e) else f"view {e[0]:g}/{e[1]:g}"
        return (f"{self.occluder}, {self.layout} layout, {view}, N={self.samples}, "
                f"background {self.background}")


@dataclass
class PeriscopyCapture:
    """One real capture in our conventions (module docstring).

    ``measurements`` (3, n_patches): the photo per colour channel (r, g, b), camera units
    (their raw counts per second), patch by patch; ``truth`` (rows, cols, 3) in [0, 1], our
    pixel order; ``occluder_ll`` the tape-measured lower-left corner of the chair's seat in
    *their* frame (x, y, z), m; ``geometry`` the numbers the scene is built from (their frame).
    """

    scene: Scene
    measurements: np.ndarray
    truth: np.ndarray
    occluder_ll: np.ndarray
    geometry: dict
    provenance: dict = field(default_factory=dict)
    model: CaptureModel = field(default_factory=CaptureModel)  #: the scene's choices

    @property
    def n_channels(self) -> int:
        return self.measurements.shape[0]

    def truth_unknowns(self, channel: int) -> np.ndarray:
        """The true image of ``channel`` as the unknown vector (n_pixels,), in [0, 1]."""
        return np.ascontiguousarray(self.truth[:, :, channel]).ravel()

    def scene_for(self, model: CaptureModel | None = None, ll=None) -> Scene:
        """The capture's scene under ``model`` (default: the one read) with the occluder's
        seat corner at ``ll`` (their frame; default the tape-measured one)."""
        ll = self.occluder_ll if ll is None else np.asarray(ll, float)
        return capture_scene(self.geometry, model or self.model, occluder_ll=ll,
                             name=self.scene.name)


def to_ours(p, D: float) -> np.ndarray:
    """Their (x, y, z) (..., 3) in our frame: (x, z, D - y)."""
    p = np.asarray(p, float)
    return np.stack([p[..., 0], p[..., 2], D - p[..., 1]], axis=-1)


def _rectangle(origin, a, b, D: float) -> Rectangle:
    """The rectangle with corner ``origin`` and edges ``a``, ``b`` (their frame) in ours."""
    o, a, b = (np.asarray(v, float) for v in (origin, a, b))
    c = to_ours(o + (a + b) / 2, D)
    ea, eb = to_ours(o + a, D) - to_ours(o, D), to_ours(o + b, D) - to_ours(o, D)
    normal = np.cross(ea, eb)
    return Rectangle(center=tuple(c.tolist()), normal=tuple((normal / np.linalg.norm(normal)).tolist()),
                     up=tuple((eb / np.linalg.norm(eb)).tolist()),
                     width=float(np.linalg.norm(ea)), height=float(np.linalg.norm(eb)))


def chair_rectangles(kind: str, ll, D: float) -> list[Rectangle]:
    """The occluder ``kind`` (:data:`OCCLUDER_MODELS`) with its seat's lower-left corner at
    ``ll`` (their frame), as rectangles in our frame:

    * ``none``: no occluder (:func:`capture_scene` only);
    * ``square``: the 7.5 cm vertical square of the file's ``Occluder`` (their localisation);
    * ``square+legs``: the square and two 1.5 cm legs from its lower corners to the floor;
    * ``chair``: the authors' chair of ``fig_S9.m``: a 4 mm seat (two horizontal planes)
      reaching 7.5 cm towards the wall, the back (a vertical square at the seat's wall-side
      edge), four 5 mm deep legs (front and back faces) and the front bar below the seat.
    """
    if kind not in OCCLUDER_MODELS[1:]:
        raise ValueError(f"occluder: must be one of {OCCLUDER_MODELS}, got {kind!r}")
    ll = np.asarray(ll, float)
    if ll.shape != (3,) or not np.all(np.isfinite(ll)) or not 0 < ll[2]:
        raise ValueError(f"occluder position: expected a finite (x, y, z) with z > 0, got {ll}")
    s, h = CHAIR_SEAT, ll[2]
    X, Y, Z = np.eye(3)
    if kind != "chair":
        out = [_rectangle(ll, s * X, s * Z, D)]
        if kind == "square+legs":
            out += [_rectangle(ll + dx * X, CHAIR_LEG * X, -h * Z, D) for dx in (0, s - CHAIR_LEG)]
        return out
    out = [_rectangle(ll + dz * Z, s * X, s * Y, D) for dz in (0.0, -CHAIR_SEAT_THICKNESS)]
    out.append(_rectangle(ll + s * Y, s * X, s * Z, D))
    for dx in (0.0, s - CHAIR_LEG):
        for dy in (0.0, CHAIR_LEG_DEPTH, s - CHAIR_LEG_DEPTH, s):
            out.append(_rectangle(ll + dx * X + dy * Y, CHAIR_LEG * X, -h * Z, D))
    lo, hi = CHAIR_BAR
    out.append(_rectangle(ll - hi * Z, s * X, (hi - lo) * Z, D))
    return out


def chair_occluder(kind: str, ll, D: float) -> Occluder:
    """:func:`chair_rectangles` as an :class:`Occluder` (the first rectangle the main one)."""
    first, *rest = chair_rectangles(kind, ll, D)
    return Occluder(**vars(first), parts=tuple(rest))


# --- reading the file --------------------------------------------------------------------
def _field(data: dict, name: str, path: Path, shape=None, *, kind: str = "float",
           size: int | None = None) -> np.ndarray:
    """Field ``name`` as a finite array of ``shape`` (or ``size`` entries), CaptureFileError
    naming the file and the field otherwise."""
    if name not in data:
        raise CaptureFileError(f"{path}: field {name!r} missing (not a periscopy capture of "
                               f"{SOURCE}?)")
    raw = data[name]
    if not isinstance(raw, np.ndarray) or raw.dtype.kind not in "uif":
        raise CaptureFileError(f"{path}: field {name!r}: expected a numeric array, got "
                               f"{type(raw).__name__} {getattr(raw, 'dtype', '')}")
    v = raw.astype(float)
    if size is not None:
        v = v.ravel()
        if v.size != size:
            raise CaptureFileError(f"{path}: field {name!r}: expected {size} numbers, got "
                                   f"shape {raw.shape}")
    elif shape is not None and v.shape != tuple(shape):
        raise CaptureFileError(f"{path}: field {name!r}: expected shape {tuple(shape)}, got "
                               f"{raw.shape}")
    if not np.all(np.isfinite(v)):
        raise CaptureFileError(f"{path}: field {name!r}: contains NaN or Inf")
    if kind == "positive" and np.any(v <= 0):
        raise CaptureFileError(f"{path}: field {name!r}: must be > 0, got {v.ravel()[:4]}")
    return v


def _load_mat(path: Path) -> dict:
    import scipy.io

    if not path.is_file():
        raise CaptureFileError(f"{path}: no such file (download it from {SOURCE})")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the gpuArray variable 'None' scipy cannot decode
            return scipy.io.loadmat(path)
    except (ValueError, TypeError, OSError, EOFError, NotImplementedError, IndexError) as e:
        raise CaptureFileError(f"{path}: not a readable MATLAB v5 file (truncated or of "
                               f"another format?): {type(e).__name__}: {e}") from None
    except Exception as e:  # scipy's decoder raises assorted errors on a corrupt stream
        raise CaptureFileError(f"{path}: not a readable MATLAB v5 file: "
                               f"{type(e).__name__}: {e}") from None


def read_capture(path, model: CaptureModel | None = None) -> PeriscopyCapture:
    """The capture in ``path`` (module docstring) as a :class:`PeriscopyCapture` whose scene
    follows ``model`` (:class:`CaptureModel`, default its defaults):

    monitor blocks as ``model.layout`` with ``model.samples`` x ``model.samples`` points per
    block in the LTM and the LCD view-angle profile ``model.view_exponents``; a Lambertian
    wall (physical radiometry, gamma_s = 0, albedo 1: the unknown albedo is part of the
    unknown scale); a camera without polariser sampling the 126 x 126 grid (its position is
    not in the file and does not matter on a Lambertian wall); the background
    ``model.background`` fitted (``ambient.fit``); the occluder ``model.occluder`` at the
    tape-measured seat corner ``Occ_LLcorner``.
    """
    path = Path(path)
    model = model or CaptureModel()
    data = _load_mat(path)
    blocks = _field(data, "NumBlocks_sim", path, size=2, kind="positive").astype(int)
    rows, cols = int(blocks[0]), int(blocks[1])
    if "test_image1" in data:
        photo = _field(data, "test_image1", path)
    else:
        photo = np.stack([_field(data, f"meas_{c}", path) for c in CHANNELS], axis=-1)
    if photo.ndim != 3 or photo.shape[2] != 3 or photo.shape[0] != photo.shape[1] or photo.shape[0] < 2:
        raise CaptureFileError(f"{path}: field 'test_image1': expected an (n, n, 3) photo, got "
                               f"shape {photo.shape}")
    n = photo.shape[0]
    truth = _field(data, "ground_truth1", path, (rows, cols, 3))
    if truth.max() > 255 or truth.min() < 0:
        raise CaptureFileError(f"{path}: field 'ground_truth1': expected 8-bit values 0..255")
    D = float(_field(data, "D", path, size=1, kind="positive")[0])
    fov0 = _field(data, "FOV_LLCorner", path, size=2)
    fov = _field(data, "FOV_size", path, size=2, kind="positive")
    bs = _field(data, "IlluminationBlock_Size", path, size=2, kind="positive")
    mon_x = _field(data, "Mon_xdiscr", path, size=cols)
    mon_z = _field(data, "Mon_zdiscr", path, size=rows)
    ll = _field(data, "Occ_LLcorner", path, size=3)
    if cols > 1 and not np.all(np.diff(mon_x) > 0):
        raise CaptureFileError(f"{path}: field 'Mon_xdiscr': block edges must increase")
    if rows > 1 and not np.all(np.diff(mon_z) < 0):
        raise CaptureFileError(f"{path}: field 'Mon_zdiscr': block edges must decrease (top row "
                               f"first)")
    if not 0 < ll[1] < D or ll[2] <= 0:
        raise CaptureFileError(f"{path}: field 'Occ_LLcorner': the occluder must stand between "
                               f"monitor (y = 0) and wall (y = D = {D:g}) above the floor, got "
                               f"{ll.tolist()}")
    geometry = {"D": D, "FOV_LLCorner": fov0.tolist(), "FOV_size": fov.tolist(),
                "samples_per_side": n, "block_size": bs.tolist(), "blocks": [rows, cols],
                "Mon_xdiscr_first_last": [mon_x[0], mon_x[-1]],
                "Mon_zdiscr_first_last": [mon_z[0], mon_z[-1]],
                "occluder_ll_measured": ll.tolist(), "frame": "theirs: x along the wall, y "
                "monitor -> wall, z up; ours = (x, z, D - y)"}
    scene = capture_scene(geometry, model, name=path.stem)
    meas = np.stack([photo[:, :, c].ravel() for c in range(3)])
    prov = {"file": str(path), "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
            "source": SOURCE, "paper": "Saunders, Murray-Bruce and Goyal, Nature 565 (2019) "
            "472-475", "header": data.get("__header__", b"").decode("latin-1", "replace"),
            "authors_estimates": {k: np.asarray(data[k], float).ravel().tolist()
                                  for k in ("best_pos", "best_pos_2", "best_pos_3", "best_pos_4")
                                  if k in data and np.asarray(data[k]).dtype.kind in "uif"}}
    for k in ("TestLetter", "filename"):
        if k in data and np.asarray(data[k]).dtype.kind == "U":
            prov[k] = str(np.asarray(data[k]).ravel()[0])
    return PeriscopyCapture(scene, meas, truth / 255.0, ll, geometry, prov, model)


def monitor_of(geometry: dict, layout: str = "screen", view_exponents=AUTHORS_VIEW_EXPONENTS,
               samples: int = 2) -> Monitor:
    """The hidden LCD of ``geometry`` (:func:`read_capture`) in our frame, blocks as
    ``layout`` (:data:`MONITOR_LAYOUTS`)."""
    D, (rows, cols) = geometry["D"], geometry["blocks"]
    bx, bz = geometry["block_size"]
    x_right = geometry["Mon_xdiscr_first_last"][1]  # right edge (theirs) of the last column
    z_top = geometry["Mon_zdiscr_first_last"][0]  # top edge of the top row
    if layout == "screen":
        px, pz = bx, bz
    else:  # linspace over [first, last] edges: pitch (last - first) / (n - 1)
        (x0, x1), (z0, z1) = geometry["Mon_xdiscr_first_last"], geometry["Mon_zdiscr_first_last"]
        px = (x1 - x0) / (cols - 1) if cols > 1 else bx
        pz = (z0 - z1) / (rows - 1) if rows > 1 else bz
    # block centres (theirs): x from x_right - px / 2 down, z from z_top - pz / 2 down
    cx = x_right - (bx if layout == "authors" else px) / 2 - (cols - 1) / 2 * px
    cz = z_top - (bz if layout == "authors" else pz) / 2 - (rows - 1) / 2 * pz
    return Monitor(center=(cx, cz, D), normal=(0.0, 0.0, -1.0), up=(0.0, 1.0, 0.0), rows=rows,
                   cols=cols, pixel_pitch=px, falloff=0.0, I_max=1.0, black_level=0.0,
                   polarisation_angle_deg=45.0, polarisation_degree=1.0,
                   polarisation_known=False, polarisation_frame="projected",
                   pixel_aspect=pz / px, view_exponents=tuple(float(e) for e in view_exponents),
                   samples=int(samples))


def capture_scene(geometry: dict, model: CaptureModel | None = None, *, occluder_ll=None,
                  name: str = "periscopy") -> Scene:
    """Our scene of a capture's ``geometry`` (:func:`read_capture`) under ``model``, the
    occluder's seat corner at ``occluder_ll`` (their frame; default the measured one)."""
    model = model or CaptureModel()
    for f, allowed in (("occluder", OCCLUDER_MODELS), ("layout", MONITOR_LAYOUTS)):
        if getattr(model, f) not in allowed:
            raise ValueError(f"{f}: must be one of {allowed}, got {getattr(model, f)!r}")
    layout, view_exponents, samples = model.layout, model.view_exponents, model.samples
    background, occluder = model.background, model.occluder
    D, n = geometry["D"], geometry["samples_per_side"]
    (x0, z0), (w, h) = geometry["FOV_LLCorner"], geometry["FOV_size"]
    centre = (x0 + w / 2, z0 + h / 2)
    camera = Camera(position=(centre[0], centre[1], 1.0), look_at=(centre[0], centre[1], 0.0),
                    up=(0.0, 1.0, 0.0), roi_center=centre,
                    roi_size=(w * n / (n - 1), h * n / (n - 1)), patches=(n, n),
                    polariser="none", polariser_angles_deg=(0.0, 45.0, 90.0, 135.0))
    ll = geometry["occluder_ll_measured"] if occluder_ll is None else occluder_ll
    occ = None if occluder == "none" else chair_occluder(occluder, ll, D)
    description = (f"Real capture of {SOURCE} (Saunders, Murray-Bruce and Goyal, Nature 2019): "
                   f"an LCD {D:g} m from a matt wall, a small chair between them, a colour "
                   f"camera without polariser sampling a {w:g} x {h:g} m patch of the wall at "
                   f"{n} x {n} points (both edges included: patch cells one spacing wide). "
                   f"Monitor layout '{layout}', LCD view-angle exponents "
                   f"{list(view_exponents)} (horizontal, vertical), {samples} x {samples} "
                   f"points per block; occluder '{occluder}'; background '{background}' fitted per "
                   f"channel. The camera position is not in "
                   f"the file and does not matter on a Lambertian wall; the LCD's polarisation "
                   f"does not reach s0 off a purely diffuse wall.")
    scene = Scene(name=name, description=description,
                  wall=Wall(material="matt painted wall (Lambertian)", m=0.3, n=1.5, gamma_s=0.0,
                            eps_d=1.0, delta_d=0.0, model="thesis"),
                  monitor=monitor_of(geometry, layout, view_exponents, samples), camera=camera,
                  ambient=None if background == "none" else Ambient(intensity=0.0, fit=background),
                  occluder=occ,
                  noise=Noise(full_well=2.0e6, read_noise=50.0, bit_depth=20, exposure=0.8),
                  rho_max=1.0, convention="physical")
    return validate_scene(scene)


def simulate_capture(capture: PeriscopyCapture, image: np.ndarray, *, model=None, ll=None,
                     scale=None, background=None, sigma=None, subdivide=2,
                     rng=None) -> PeriscopyCapture:
    """A capture of the same geometry whose photo is simulated: the honest simulator
    (:func:`forward.simulate_data`: every block split ``subdivide`` x ``subdivide`` with its
    sample points, every wall cell likewise, averaged; the occluder ``model.occluder`` at
    ``ll``) shows ``image`` ((rows, cols, 3) in [0, 1]), each channel times ``scale[c]`` plus
    ``background[c]`` (a constant, or plane coefficients (a, b, c) on forward.fit's basis),
    plus Gaussian noise of std ``sigma[c]`` (camera units; None: noise-free). The truth of
    the result is ``image``; its provenance says it is simulated."""
    from .fit import background_basis
    from .simulate import simulate_data

    model = model or capture.model
    ll = capture.occluder_ll if ll is None else np.asarray(ll, float)
    img = np.asarray(image, float)
    if img.shape != capture.truth.shape:
        raise ValueError(f"image: expected shape {capture.truth.shape}, got {img.shape}")
    scene = capture.scene_for(model, ll)
    scale = np.ones(3) if scale is None else np.asarray(scale, float)
    gen = np.random.default_rng(rng)
    meas = []
    for c in range(img.shape[2]):
        sim = simulate_data(scene, img[:, :, c], subdivide=subdivide, camera_noise=False)
        y = scale[c] * (sim.y_clean - sim.ambient)
        if background is not None:
            coef = np.atleast_1d(np.asarray(background[c], float))
            if coef.size not in (1, 3):
                raise ValueError(f"background[{c}]: a constant or 3 plane coefficients, got "
                                 f"{coef.tolist()}")
            y = y + background_basis(scene, "constant" if coef.size == 1 else "plane") @ coef
        if sigma is not None:
            y = y + gen.normal(0.0, float(sigma[c]), y.shape)
        meas.append(y)
    prov = {"simulated": f"forward.simulate_data of {scene.name} (subdivide {subdivide}, "
                         f"occluder {model.occluder} at {ll.tolist()}), scale "
                         f"{scale.tolist()}, background {background}, noise std {sigma}",
            "geometry_of": capture.provenance.get("file")}
    return PeriscopyCapture(scene, np.asarray(meas), img, capture.occluder_ll, capture.geometry,
                            prov, model)


__all__ = ["AUTHORS_VIEW_EXPONENTS", "CHANNELS", "CaptureFileError", "CaptureModel",
           "SHARED_CAPTURE", "default_capture_path",
           "MONITOR_LAYOUTS", "OCCLUDER_MODELS", "PeriscopyCapture", "SOURCE", "capture_scene",
           "chair_occluder", "chair_rectangles", "monitor_of", "read_capture",
           "simulate_capture", "to_ours"]
