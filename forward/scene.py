"""Scene description: wall, hidden monitor, camera, optional ambient light and occluder.

World frame (metres): the wall is the plane z = 0 with normal N = +z; everything that lights
or sees the wall lies at z > 0. Wall coordinates (x, y) are world x and y.

Ordering conventions shared by every LTM and image in the project:

* monitor pixel l = r * cols + c, row r = 0 at the top (along ``+up``), column c = 0 at the
  left as seen by a viewer facing the screen (``right = up x normal``);
* wall patch v = r * nx + c over the camera's region of interest, row 0 at the top (+y),
  column 0 at the left (-x); patch centres are the sample points.

Scenes load from TOML (:func:`forward.scene_toml.load_scene`, also ``forward.load_scene``);
every field is validated and an invalid one raises :class:`SceneError` naming it by its
dotted name (``occluder.width``), the file too.
Built-in scenes live in ``forward/scenes/*.toml``.

A scene file states every field: ``rho_max`` and the sections ``[wall]``, ``[monitor]``,
``[camera]`` and ``[noise]`` with all their fields. The only defaults are ``name`` (the
file's stem), ``description`` (""), absent ``[ambient]`` / ``[occluder]`` sections (none) and
the fields of :data:`OPTIONAL_FIELDS`, each with what leaving it out means. An empty file, a
missing field, an unknown key, a wrong type (numeric strings, booleans where numbers go,
floats where integers go), a non-finite number or an out-of-range value is an error.
Grids are limited to :data:`MAX_GRID` monitor pixels and wall patches.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import SceneError
from .placement import MAX_GRID, _check, _finite, check_placement
from .radiometry import CONVENTIONS

SCENE_DIR = Path(__file__).parent / "scenes"


def _unit(v, name: str) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    n = np.linalg.norm(v)
    if not np.isfinite(n) or n == 0:
        raise SceneError(f"{name}: must be a non-zero finite 3-vector, got {v.tolist()}")
    return v / n


@dataclass(frozen=True)
class Wall:
    """Rough diffuse wall in the plane z = 0 (polarised Cook-Torrance material)."""

    material: str = "laminate"
    m: float = 0.3  #: Beckmann rms slope (roughness), > 0
    n: float = 1.5  #: refractive index, > 1
    gamma_s: float = 0.3  #: specular weight in [0, 1]; gamma_d = 1 - gamma_s
    eps_d: float = 0.8  #: diffuse attenuation in [0, 1]
    delta_d: float = 0.1  #: diffuse depolarisation coefficient in [0, 1] (thesis wall only)
    #: "thesis": the thesis's polarised Cook-Torrance wall (Cook-Torrance G, a diffuse partial
    #: depolariser that passes delta_d of the incident polarisation); "pplastic": a physically
    #: based dielectric (Smith G, a Lambertian lobe between two Fresnel transmissions,
    #: depolarised in between: Baek et al. 2018, Mitsuba 3's ``pplastic``), delta_d = 0
    model: str = "thesis"

    @property
    def gamma_d(self) -> float:
        return 1.0 - self.gamma_s


@dataclass(frozen=True)
class Monitor:
    """Hidden emissive monitor: a planar grid of pixels facing the wall."""

    center: tuple = (0.0, 0.0, 0.5)  #: screen centre, m
    normal: tuple = (0.0, 0.0, -1.0)  #: outward screen normal (emission side)
    up: tuple = (0.0, 1.0, 0.0)  #: screen "up" direction (made perpendicular to normal)
    rows: int = 30
    cols: int = 30
    pixel_pitch: float = 0.01  #: m
    falloff: float = 1.0  #: emission fall-off exponent: radiance ~ cos(theta_e)**falloff
    I_max: float = 1.0  #: maximum pixel intensity (radiance units of the unknowns)
    black_level: float = 0.0  #: black pixels' intensity as a fraction of I_max, [0, 1)
    polarisation_angle_deg: float = 0.0  #: angle of linear polarisation from the rows, degrees
    polarisation_degree: float = 0.6  #: degree of linear polarisation of the emitted light
    polarisation_known: bool = False  #: angle and degree known: one unknown per pixel suffices
    #: reference frame of the emitted polarisation per ray: "projected" (the rows projected
    #: perpendicular to the ray) or "sheet" (the transmission axis a tilted sheet polariser
    #: gives a ray, k x absorbing axis, Korger et al. 2013)
    polarisation_frame: str = "projected"
    pixel_aspect: float = 1.0  #: vertical / horizontal pitch (``pixel_pitch`` is horizontal)
    #: LCD view-angle exponents (e_h, e_v): radiance x cos(theta_h)**e_h cos(theta_v)**e_v,
    #: theta_h = atan(k.right / k.normal), theta_v = atan(k.up / k.normal) of the emission
    #: direction k; (0, 0): none (the radial ``falloff`` alone)
    view_exponents: tuple = (0.0, 0.0)
    samples: int = 1  #: the LTM integrates a pixel over samples x samples points (midpoint)

    @property
    def axes(self):
        """(right, up, normal) unit vectors of the screen."""
        nrm = _unit(self.normal, "monitor.normal")
        up = np.asarray(self.up, float)
        up = _unit(up - (up @ nrm) * nrm, "monitor.up")
        return np.cross(up, nrm), up, nrm

    @property
    def n_pixels(self) -> int:
        return self.rows * self.cols

    def pixel_centers(self) -> np.ndarray:
        """Pixel centres, shape (rows * cols, 3), m."""
        right, up, _ = self.axes
        c = (np.arange(self.cols) - (self.cols - 1) / 2) * self.pixel_pitch
        r = ((self.rows - 1) / 2 - np.arange(self.rows)) * self.pixel_pitch * self.pixel_aspect
        pts = (np.asarray(self.center, float)[None, None, :]
               + r[:, None, None] * up + c[None, :, None] * right)
        return pts.reshape(-1, 3)

    @property
    def pixel_area(self) -> float:
        """Area of one pixel, m^2."""
        return self.pixel_pitch ** 2 * self.pixel_aspect

    def sample_points(self) -> np.ndarray:
        """The ``samples`` x ``samples`` midpoint-rule points of every pixel, pixel by pixel
        (row-major within a pixel), shape (rows * cols * samples^2, 3), m."""
        n = self.samples
        if n == 1:
            return self.pixel_centers()
        right, up, _ = self.axes
        off = (np.arange(n) + 0.5) / n - 0.5
        sub = ((-off[:, None, None] * self.pixel_pitch * self.pixel_aspect) * up
               + (off[None, :, None] * self.pixel_pitch) * right).reshape(-1, 3)
        return (self.pixel_centers()[:, None, :] + sub[None, :, :]).reshape(-1, 3)

    @property
    def stokes_direction(self) -> np.ndarray:
        """Emitted Stokes vector per unit intensity in the monitor frame, shape (4,)."""
        a = np.deg2rad(self.polarisation_angle_deg)
        p = self.polarisation_degree
        return np.array([1.0, p * np.cos(2 * a), p * np.sin(2 * a), 0.0])


@dataclass(frozen=True)
class Camera:
    """Camera looking at a rectangular region of interest (ROI) of the wall.

    ``polariser`` is ``"linear"`` (rotating linear polariser: s0, s1, s2), ``"full"``
    (polarimeter that also measures s3) or ``"none"`` (intensity only).
    """

    position: tuple = (0.4, 0.0, 1.0)  #: m
    look_at: tuple = (0.0, 0.0, 0.0)
    up: tuple = (0.0, 1.0, 0.0)
    roi_center: tuple = (0.0, 0.0)  #: wall (x, y) of the ROI centre, m
    roi_size: tuple = (0.4, 0.4)  #: ROI (width, height), m
    patches: tuple = (40, 40)  #: patch grid (nx, ny) over the ROI
    polariser: str = "linear"
    polariser_angles_deg: tuple = (0.0, 45.0, 90.0, 135.0)
    intrinsics: tuple | None = None  #: optional (fx, fy, cx, cy, width, height), pixels

    @property
    def axes(self):
        """(x_right, y_down, z_forward) unit vectors (OpenCV camera convention)."""
        f = _unit(np.subtract(self.look_at, self.position), "camera.look_at")
        right = np.cross(f, np.asarray(self.up, float))
        right = _unit(right, "camera.up")
        return right, np.cross(f, right), f

    @property
    def n_patches(self) -> int:
        return int(self.patches[0] * self.patches[1])

    def patch_centers(self) -> np.ndarray:
        """Wall patch centres, shape (nx * ny, 3), m (z = 0)."""
        nx, ny = self.patches
        w, h = self.roi_size
        x = self.roi_center[0] - w / 2 + (np.arange(nx) + 0.5) * w / nx
        y = self.roi_center[1] + h / 2 - (np.arange(ny) + 0.5) * h / ny
        X, Y = np.meshgrid(x, y)
        return np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1)

    def project(self, points: np.ndarray) -> np.ndarray:
        """Pinhole projection of world points (k, 3) to pixel coordinates (k, 2).

        Requires ``intrinsics``; points behind the camera give NaN.
        """
        if self.intrinsics is None:
            raise SceneError("camera.intrinsics: needed to project points to pixels")
        fx, fy, cx, cy, _, _ = self.intrinsics
        R = np.stack(self.axes)  # rows: camera axes in world coordinates
        pc = (np.asarray(points, float) - np.asarray(self.position, float)) @ R.T
        z = np.where(pc[:, 2] > 0, pc[:, 2], np.nan)
        return np.stack([fx * pc[:, 0] / z + cx, fy * pc[:, 1] / z + cy], axis=1)


@dataclass(frozen=True)
class Ambient:
    """Uniform ambient light; reflected by the ideal depolariser R_a (eq 3.3)."""

    intensity: float = 0.0  #: s0 added to every wall patch, same units as the LTM output
    #: what the inversion fits of the ambient light: "none" (``intensity`` is the known term C
    #: of eq 3.11, subtracted from the data), "constant" (an unknown constant background per
    #: measured channel: room light; one unknown each) or "plane" (an unknown affine
    #: background a + b x + c y per channel: three unknowns each). With a fit, ``intensity`` is
    #: only what the simulator adds.
    fit: str = "none"


@dataclass(frozen=True)
class Rectangle:
    """An opaque planar rectangle: centre, normal, up (made perpendicular to the normal),
    width along ``up x normal`` and height along ``up``, m."""

    center: tuple = (0.0, 0.0, 0.25)
    normal: tuple = (1.0, 0.0, 0.0)
    up: tuple = (0.0, 1.0, 0.0)
    width: float = 0.1  #: m
    height: float = 0.1  #: m


@dataclass(frozen=True)
class Occluder(Rectangle):
    """Opaque rectangle (the :class:`Rectangle` fields) that blocks rays between monitor pixels
    and wall patches, with optional further rectangles ``parts`` (a chair's seat, back and
    legs): a ray is blocked when it crosses any of them (each shadow exact, by ray-rectangle
    intersection per pair)."""

    parts: tuple = ()  #: further :class:`Rectangle` s, TOML ``[[occluder.parts]]`` tables

    def rectangles(self) -> tuple:
        """Every rectangle of the occluder, the main one first."""
        main = Rectangle(self.center, self.normal, self.up, self.width, self.height)
        return (main, *self.parts)


@dataclass(frozen=True)
class Noise:
    """Camera noise model parameters (see :mod:`forward.measure`)."""

    full_well: float = 20000.0  #: electrons at the brightest expected polariser image value
    read_noise: float = 5.0  #: electrons rms
    bit_depth: int = 14
    exposure: float = 0.8  #: brightest noiseless value as a fraction of full scale


@dataclass(frozen=True)
class Scene:
    name: str
    wall: Wall = field(default_factory=Wall)
    monitor: Monitor = field(default_factory=Monitor)
    camera: Camera = field(default_factory=Camera)
    ambient: Ambient | None = None
    occluder: Occluder | None = None
    noise: Noise = field(default_factory=Noise)
    rho_max: float = 0.6  #: maximum degree of polarisation of a monitor pixel, (0, 1]
    description: str = ""
    #: radiometry: "physical" (normalised microfacet BRDF D G F / (4 N.L N.V), Lambertian
    #: diffuse with 1/pi, albedo checked <= 1) or "thesis" (the thesis's printed terms: 4x the
    #: specular, pi x the diffuse, kept so the thesis's numbers stay reproducible)
    convention: str = "physical"

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def _hashed_dict(self) -> dict:
        """``to_dict`` without the fields added after hashes were first recorded when they hold
        the values those scenes meant (thesis radiometry and wall, projected frame), so the
        built-in scenes' hashes (and every cache and result keyed by them) are unchanged."""
        d = self.to_dict()
        for sec, key, legacy in _LEGACY_FIELDS:
            holder = d if sec is None else d[sec]
            if holder is not None and holder.get(key) == legacy:
                holder.pop(key)
        return d

    def content_hash(self) -> str:
        """SHA-256 (first 16 hex digits) of the scene's content, for caches and results."""
        blob = json.dumps(self._hashed_dict(), sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    def ltm_hash(self) -> str:
        """Hash of only what the LTM depends on (not the name, noise, black level or I_max)."""
        d = self._hashed_dict()
        for k in ("name", "description", "noise"):
            d.pop(k)
        for k in ("black_level", "I_max"):
            d["monitor"].pop(k)
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]

    def with_changes(self, **sections) -> "Scene":
        """Copy with some section fields replaced: ``with_changes(monitor={"black_level": .07})``."""
        kw = {}
        for sec, changes in sections.items():
            cur = getattr(self, sec)
            if isinstance(changes, dict):
                base = cur if cur is not None else _SECTIONS[sec]()
                kw[sec] = dataclasses.replace(base, **changes)
            else:
                kw[sec] = changes
        new = dataclasses.replace(self, **kw)
        validate_scene(new)
        return new


#: (section or None for top level, field, value) of fields left out of hashes at that value
_LEGACY_FIELDS = ((None, "convention", "thesis"), ("wall", "model", "thesis"),
                  ("monitor", "polarisation_frame", "projected"), ("monitor", "pixel_aspect", 1.0),
                  ("monitor", "view_exponents", (0.0, 0.0)), ("monitor", "samples", 1),
                  ("ambient", "fit", "none"),
                  ("occluder", "parts", ()))
AMBIENT_FITS = ("none", "constant", "plane")
WALL_MODELS = ("thesis", "pplastic")
POLARISATION_FRAMES = ("projected", "sheet")

_SECTIONS = {"wall": Wall, "monitor": Monitor, "camera": Camera, "ambient": Ambient,
             "occluder": Occluder, "noise": Noise}
_TOP_KEYS = {"name", "description", "rho_max", "convention"} | set(_SECTIONS)
#: sections a scene file must have; ``ambient`` and ``occluder`` absent mean none
REQUIRED_SECTIONS = ("wall", "monitor", "camera", "noise")
#: the only fields of a present section that may be left out, and what leaving them out means
OPTIONAL_FIELDS = {"camera.intrinsics": "no pixel projection (wall patches only)",
                   "convention": "physical (normalised microfacet BRDF, Lambertian 1/pi, "
                                 "albedo <= 1); the built-in scenes say \"thesis\"",
                   "wall.model": "thesis (the thesis's polarised Cook-Torrance wall)",
                   "monitor.polarisation_frame": "projected (rows projected perpendicular "
                                                 "to each ray)",
                   "monitor.pixel_aspect": "1 (square pixels)",
                   "monitor.view_exponents": "[0, 0] (no view-angle profile beyond falloff)",
                   "monitor.samples": "1 (the LTM samples each pixel at its centre)",
                   "ambient.fit": "none (intensity is the known ambient term)",
                   "occluder.parts": "none (the one rectangle)"}
MAX_SAMPLES = 16  #: at most 16 x 16 sample points per monitor pixel

# field -> (kind, length) where kind in {"float", "int", "bool", "str"}; length for tuples.
_VEC_LEN = {"center": 3, "normal": 3, "up": 3, "position": 3, "look_at": 3,
            "roi_center": 2, "roi_size": 2, "patches": 2, "intrinsics": 6, "view_exponents": 2}
_INT_VECTORS = {"patches"}


def _number_ok(x, integer: bool) -> bool:
    if isinstance(x, (bool, np.bool_)):
        return False
    if integer:
        return isinstance(x, (int, np.integer))
    return isinstance(x, (int, float, np.integer, np.floating)) and bool(np.isfinite(x))


def _check_types(section: str, obj) -> None:
    """Every field of a section dataclass has its declared type and finite numbers (catches
    bad values passed through :meth:`Scene.with_changes` as well as from files)."""
    for f in dataclasses.fields(obj):
        v, d, where = getattr(obj, f.name), f.default, f"{section}.{f.name}"
        if f.name == "intrinsics" and v is None:
            continue
        if f.name == "parts":
            _check(isinstance(v, (tuple, list)) and all(
                isinstance(r, Rectangle) and not isinstance(r, Occluder) for r in v),
                   where, "expected a list of rectangles", v)
            for i, r in enumerate(v):
                _check_types(f"{where}[{i}]", r)
            continue
        if isinstance(d, tuple) or f.name == "intrinsics":
            integer, n = f.name in _INT_VECTORS, _VEC_LEN.get(f.name)
            ok = (isinstance(v, (tuple, list)) and len(v) > 0 and (n is None or len(v) == n)
                  and all(_number_ok(x, integer) for x in v))
            _check(ok, where, f"expected a list of {n or 'some'} "
                              f"{'integers' if integer else 'finite numbers'}", v)
        elif isinstance(d, bool):
            _check(isinstance(v, (bool, np.bool_)), where, "expected true or false", v)
        elif isinstance(d, int):
            _check(_number_ok(v, True), where, "expected an integer", v)
        elif isinstance(d, float):
            _check(_number_ok(v, False), where, "expected a finite number", v)
        elif isinstance(d, str):
            _check(isinstance(v, str), where, "expected a string", v)


def validate_scene(s: Scene) -> Scene:
    """Check every field; raise :class:`SceneError` naming the first invalid one."""
    w, mo, ca = s.wall, s.monitor, s.camera
    _check(isinstance(s.name, str) and bool(s.name), "name", "expected a non-empty string", s.name)
    _check(isinstance(s.description, str), "description", "expected a string", s.description)
    _check(_number_ok(s.rho_max, False), "rho_max", "expected a finite number", s.rho_max)
    for sec in _SECTIONS:
        obj = getattr(s, sec)
        if obj is None and sec in REQUIRED_SECTIONS:
            raise SceneError(f"{sec}: missing")
        if obj is not None:
            _check(isinstance(obj, _SECTIONS[sec]), sec, f"expected a {_SECTIONS[sec].__name__}",
                   obj)
            _check_types(sec, obj)
    _check(0 < s.rho_max <= 1, "rho_max", "must be in (0, 1]", s.rho_max)
    _check(s.convention in CONVENTIONS, "convention", f"must be one of {list(CONVENTIONS)}",
           s.convention)
    _check(w.model in WALL_MODELS, "wall.model", f"must be one of {list(WALL_MODELS)}", w.model)
    _check(mo.polarisation_frame in POLARISATION_FRAMES, "monitor.polarisation_frame",
           f"must be one of {list(POLARISATION_FRAMES)}", mo.polarisation_frame)
    _check(w.m > 0 and np.isfinite(w.m), "wall.m", "roughness must be > 0", w.m)
    _check(w.n > 1 and np.isfinite(w.n), "wall.n", "refractive index must be > 1", w.n)
    _check(0 <= w.gamma_s <= 1, "wall.gamma_s", "must be in [0, 1]", w.gamma_s)
    _check(0 <= w.eps_d <= 1, "wall.eps_d", "must be in [0, 1]", w.eps_d)
    _check(0 <= w.delta_d <= 1, "wall.delta_d", "must be in [0, 1]", w.delta_d)
    _check(w.model != "pplastic" or w.delta_d == 0, "wall.delta_d",
           "the pplastic wall passes no incident polarisation through its diffuse lobe (it is "
           "depolarised between the two Fresnel transmissions): set delta_d = 0", w.delta_d)
    from .radiometry import check_energy

    check_energy(w, s.convention)
    for f in ("center", "normal", "up"):
        _finite(getattr(mo, f), f"monitor.{f}")
    _check(mo.rows >= 1, "monitor.rows", "must be >= 1", mo.rows)
    _check(mo.cols >= 1, "monitor.cols", "must be >= 1", mo.cols)
    _check(mo.rows * mo.cols <= MAX_GRID, "monitor.rows", f"rows x cols must be at most "
           f"{MAX_GRID} pixels", (mo.rows, mo.cols))
    _check(mo.pixel_pitch > 0 and np.isfinite(mo.pixel_pitch), "monitor.pixel_pitch",
           "must be > 0", mo.pixel_pitch)
    _check(mo.pixel_aspect > 0, "monitor.pixel_aspect", "must be > 0", mo.pixel_aspect)
    _check(min(mo.view_exponents) >= 0, "monitor.view_exponents",
           "must be two numbers >= 0 (horizontal, vertical)", mo.view_exponents)
    _check(1 <= mo.samples <= MAX_SAMPLES, "monitor.samples", f"must be in [1, {MAX_SAMPLES}]",
           mo.samples)
    _check(mo.rows * mo.cols * mo.samples ** 2 <= MAX_GRID, "monitor.samples",
           f"rows x cols x samples^2 must be at most {MAX_GRID} points", mo.samples)
    _check(mo.falloff >= 0 and np.isfinite(mo.falloff), "monitor.falloff", "must be >= 0", mo.falloff)
    _check(mo.I_max > 0 and np.isfinite(mo.I_max), "monitor.I_max", "must be > 0", mo.I_max)
    _check(0 <= mo.black_level < 1, "monitor.black_level", "must be in [0, 1)", mo.black_level)
    _check(0 <= mo.polarisation_degree <= 1, "monitor.polarisation_degree", "must be in [0, 1]",
           mo.polarisation_degree)
    _finite(mo.polarisation_angle_deg, "monitor.polarisation_angle_deg")
    check_placement(mo, ca)
    if s.ambient is not None:
        _check(s.ambient.intensity >= 0 and np.isfinite(s.ambient.intensity), "ambient.intensity",
               "must be >= 0", s.ambient.intensity)
        _check(s.ambient.fit in AMBIENT_FITS, "ambient.fit",
               f"must be one of {list(AMBIENT_FITS)}", s.ambient.fit)
    if s.occluder is not None:
        for i, o in enumerate(s.occluder.rectangles()):
            where = "occluder" if i == 0 else f"occluder.parts[{i - 1}]"
            _finite(o.center, f"{where}.center")
            _check(o.width > 0, f"{where}.width", "must be > 0", o.width)
            _check(o.height > 0, f"{where}.height", "must be > 0", o.height)
            onrm = _unit(o.normal, f"{where}.normal")
            oup = _unit(o.up, f"{where}.up")
            _unit(oup - (oup @ onrm) * onrm, f"{where}.up")
    nz = s.noise
    _check(nz.full_well > 0, "noise.full_well", "must be > 0", nz.full_well)
    _check(nz.read_noise >= 0, "noise.read_noise", "must be >= 0", nz.read_noise)
    _check(1 <= nz.bit_depth <= 32, "noise.bit_depth", "must be in [1, 32]", nz.bit_depth)
    _check(0 < nz.exposure <= 1, "noise.exposure", "must be in (0, 1]", nz.exposure)
    return s
