"""Choose the smallest model that captures what the scene and camera can show.

"Model no more than a scene needs": s3 is dropped when the camera has a linear polariser
(it never measures s3 and s3 never mixes into s0..s2), polarisation is dropped when the
camera has none, the per-pixel Stokes unknowns collapse to one intensity when the monitor's
polarisation angle and degree are known, the ambient term is included only when the scene
has ambient light and occlusion only when it has an occluder. Every choice comes with its
reason; larger models stay available on request and are reported as over-modelled.

The wall model (``wall.model``) and radiometry (``convention``) are the scene's: the inverting
LTM uses them, and so do the project's own data (``data="physics"``); :func:`wall_reason`
says which wall rendered which data (Mitsuba's data, ``data="mitsuba"``, come from Mitsuba's
own BSDFs: the pplastic wall exactly, the thesis wall without its delta_d pass-through and
with Smith G), and the data's mismatch is reported as ``model_mismatch`` as for any data.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .ltm import MODELS, model_shape
from .scene import Scene


@dataclass(frozen=True)
class ModelChoice:
    model: str
    n_in: int  #: unknowns per monitor pixel
    n_out: int  #: measured components per wall patch
    n_unknowns: int
    ambient: bool
    occluder: bool
    reasons: tuple
    warnings: tuple = field(default=())
    wall_model: str = "thesis"  #: the inverting LTM's wall model (scene.wall.model)
    convention: str = "thesis"  #: the inverting LTM's radiometry (scene.convention)
    #: an unknown constant background per measured channel is eliminated (ambient.level)
    background: bool = False

    def as_dict(self) -> dict:
        return {"model": self.model, "n_in": self.n_in, "n_out": self.n_out,
                "n_unknowns": self.n_unknowns, "ambient": self.ambient, "occluder": self.occluder,
                "reasons": list(self.reasons), "warnings": list(self.warnings),
                "wall_model": self.wall_model, "convention": self.convention,
                "background": self.background}


def adequate_model(scene: Scene) -> tuple[str, list[str]]:
    """The smallest adequate model name and the reasons for it."""
    cam, mo = scene.camera.polariser, scene.monitor
    reasons = []
    if mo.polarisation_known:
        seen = ("s0 = M00 k0 + M01 k1 + M02 k2 per pair" if cam == "none"
                else "every measured Stokes component")
        reasons.append(f"monitor polarisation known (angle {mo.polarisation_angle_deg:g} deg, degree "
                       f"{mo.polarisation_degree:g}): one unknown (intensity) per pixel, the "
                       f"polarised light's share of {seen} included")
        return "known-angle", reasons
    if cam == "none":
        reasons.append("camera has no polariser: only s0 is measured, so the intensity model")
        return "intensity", reasons
    if cam == "linear":
        reasons.append("linear-polariser camera never measures s3, and s3 is decoupled from s0..s2: "
                       "s3 dropped (3 unknowns per pixel)")
        return "linear", reasons
    reasons.append("full polarimeter camera measures s3: 4 unknowns per pixel")
    return "full", reasons


_SIZE = {"known-angle": 1, "intensity": 1, "linear": 3, "full": 4}


WALL_DESCRIPTIONS = {
    "thesis": "the thesis's polarised Cook-Torrance wall (Cook-Torrance G, diffuse partial "
              "depolariser passing delta_d of the incident polarisation)",
    "pplastic": "the pplastic dielectric (Smith G, Lambertian lobe between two Fresnel "
                "transmissions, depolarised)"}


def wall_reason(scene: Scene, data: str | None = None, data_scene: Scene | None = None) -> str:
    """Which wall model inverts, and which rendered the data ``data`` (physics, model,
    mitsuba; None: the inversion only) of ``data_scene`` (default: ``scene``)."""
    w = scene.wall.model
    src = data_scene if data_scene is not None else scene
    d = src.wall.model
    text = f"wall model {w} ({WALL_DESCRIPTIONS[w]}), {scene.convention} radiometry, inverts"
    if data == "model":
        text += "; the data are the inverting LTM's own (the inverse crime)"
    elif data == "physics":
        text += (f"; the data (physics) use the same wall" if (d, src.wall) == (w, scene.wall)
                 and src.convention == scene.convention else
                 f"; the data (physics) use wall model {d} ({src.convention} radiometry, wall "
                 f"{src.wall}): wall-model mismatch is part of model_mismatch")
    elif data == "mitsuba":
        text += ("; the data are Mitsuba's rendering with its own pplastic BSDF" if d == "pplastic"
                 else "; the data are Mitsuba's rendering of the thesis wall's physically based "
                      "counterpart (pplastic specular lobe + Lambertian diffuse: no delta_d "
                      "pass-through, Smith G)")
        if d != w or src.wall != scene.wall:
            text += f" of wall {src.wall}: wall-model mismatch is part of model_mismatch"
    return text


def select_model(scene: Scene, requested: str | None = None, data: str | None = None,
                 data_scene: Scene | None = None) -> ModelChoice:
    """The model to use: the adequate one, or ``requested`` with warnings if it over-models.
    ``data`` (optional: physics, model, mitsuba) and ``data_scene`` (the scene the data are
    rendered from, default ``scene``) add which wall rendered the data.

    Raises ValueError for an unknown model name.
    """
    if requested is not None and requested not in MODELS:
        raise ValueError(f"model: must be one of {MODELS}, got {requested!r}")
    best, reasons = adequate_model(scene)
    warnings = []
    model = requested or best
    if requested and requested != best:
        if _SIZE[requested] > _SIZE[best]:
            warnings.append(f"over-modelled: {requested} has {_SIZE[requested]} unknowns per pixel, "
                            f"{best} ({_SIZE[best]}) is adequate for this scene")
        if requested == "full" and scene.camera.polariser != "full":
            warnings.append("s3 is unobservable with this camera: its unknowns are fixed only by "
                            "the regulariser and constraints")
        if requested == "known-angle" and not scene.monitor.polarisation_known:
            warnings.append("known-angle assumes the monitor's polarisation angle and degree, but the "
                            "scene marks them unknown (monitor.polarisation_known = false)")
        if requested == "intensity" and scene.camera.polariser != "none":
            warnings.append("intensity model discards the measured s1, s2 (the thesis's comparison)")
        reasons.append(f"model {requested} requested explicitly")
    if model == "intensity" and scene.monitor.polarisation_degree > 0 and couples_polarisation(scene):
        warnings.append(f"under-modelled: the monitor emits light of degree of polarisation "
                        f"{scene.monitor.polarisation_degree:g}, and a camera without polariser "
                        f"still sees M01 s1 + M02 s2 in s0, which the intensity model (M00 only) "
                        f"ignores; the data's model mismatch is reported"
                        + ("; the known-angle model includes it" if scene.monitor.polarisation_known
                           else ""))
    if model == "intensity" and scene.monitor.polarisation_degree > 0 \
            and not couples_polarisation(scene):
        reasons.append("intensity model exact: the wall is purely diffuse (gamma_s = 0, the "
                       "thesis wall's depolariser) and sends none of the monitor's s1, s2 into s0")
    background = scene.ambient is not None and scene.ambient.level == "unknown"
    ambient = background or (scene.ambient is not None and scene.ambient.intensity > 0)
    reasons.append("unknown constant background per measured channel (ambient.level = "
                   "'unknown'): one unknown each, eliminated exactly and reported"
                   if background else "ambient term C included (scene has ambient light)"
                   if ambient else "no ambient term (scene has no ambient light)")
    occl = scene.occluder is not None
    n_rect = 0 if not occl else len(scene.occluder.rectangles())
    reasons.append(f"occluder visibility included ({n_rect} rectangle{'s' * (n_rect > 1)})"
                   if occl else "no occluder in the scene")
    reasons.append(wall_reason(scene, data, data_scene))
    n_in, n_out = model_shape(scene, model)
    return ModelChoice(model=model, n_in=n_in, n_out=n_out,
                       n_unknowns=n_in * scene.monitor.n_pixels, ambient=ambient, occluder=occl,
                       reasons=tuple(reasons), warnings=tuple(warnings),
                       wall_model=scene.wall.model, convention=scene.convention,
                       background=background)


def couples_polarisation(scene: Scene) -> bool:
    """True when the wall can send a pixel's s1, s2 into the s0 it reflects: any specular
    lobe (gamma_s > 0), or the pplastic wall's Fresnel-filtered diffuse lobe; the thesis wall
    with gamma_s = 0 is an ideal diffuse depolariser for s0 (M01 = M02 = 0 exactly)."""
    return scene.wall.gamma_s > 0 or scene.wall.model != "thesis"
