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

from dataclasses import asdict, dataclass, field

import numpy as np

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
    #: the background fitted per measured channel (ambient.fit): "none", "constant", "plane"
    background: str = "none"

    def as_dict(self) -> dict:
        return {**asdict(self), "reasons": list(self.reasons), "warnings": list(self.warnings)}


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
        size = {m: model_shape(scene, m)[0] for m in (requested, best)}  # unknowns per pixel
        if size[requested] > size[best]:
            warnings.append(f"over-modelled: {requested} has {size[requested]} unknowns per pixel, "
                            f"{best} ({size[best]}) is adequate for this scene")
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
    background = "none" if scene.ambient is None else scene.ambient.fit
    ambient = background != "none" or (scene.ambient is not None and scene.ambient.intensity > 0)
    n_bg = {"constant": 1, "plane": 3}.get(background, 0)
    reasons.append(f"unknown {background} background per measured channel (ambient.fit): "
                   f"{n_bg} unknown{'s' * (n_bg > 1)} each, eliminated exactly and reported"
                   if n_bg else "ambient term C included (scene has ambient light)"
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


# --- model selection on a real capture (forward.periscopy) ---------------------------------
#: the factors of a capture's model and their candidates, simplest first (a tie goes to the
#: first: fewer parameters, or the cheaper discretisation)
CAPTURE_FACTORS = {"background": ("none", "constant", "plane"),
                   "view_exponents": ((0.0, 0.0), (1.0, 18.0)),
                   "occluder": ("none", "square", "square+legs", "chair"),
                   "layout": ("screen", "authors"),
                   "samples": (1, 2, 3)}
CRITERIA = ("bic", "aic")
#: an information-criterion difference within this of the best counts as a tie
IC_TIE = 2.0


@dataclass
class CandidateFit:
    """One candidate model's fit to a capture's channels (:func:`forward.fit.tikhonov_fit`)."""

    model: object  #: forward.periscopy.CaptureModel
    channels: list  #: per channel: lam_rel, rss, relative_residual, df, gcv, aic, bic
    aic: float  #: summed over channels
    bic: float
    parameters: float  #: effective parameters, summed over channels
    seconds: float

    def as_dict(self) -> dict:
        keep = ("lam_rel", "relative_residual", "df", "aic", "bic", "background_mean")
        return {"model": self.model.label(), "aic": self.aic, "bic": self.bic,
                "parameters": self.parameters, "seconds": self.seconds,
                "channels": [{k: c[k] for k in keep} for c in self.channels]}


class _LTMCache:
    """LTM, Gram and background-projected spectra of the scenes seen so far (one build per
    scene, one Gram per LTM, one eigendecomposition per background)."""

    def __init__(self):
        self.store = {}

    def spectrum(self, scene, background: str):
        from .fit import Spectrum, background_basis, gram, orthonormal
        from .ltm import build_ltm

        key = scene.with_changes(ambient=None).ltm_hash()
        if key not in self.store:
            A = build_ltm(scene, "intensity").dense()
            self.store[key] = {"A": A, "G": gram(A)}
        entry = self.store[key]
        if background not in entry:
            Q = orthonormal(background_basis(scene, background))
            entry[background] = (Q, Spectrum.of(entry["A"], Q, entry["G"]))
        return entry["A"], *entry[background]


def fit_capture_model(capture, model, *, ll=None, cache: _LTMCache | None = None,
                      channels=None) -> CandidateFit:
    """The GCV-Tikhonov fit of every channel of ``capture`` (:class:`forward.periscopy.
    PeriscopyCapture`) under ``model`` with the occluder's seat corner at ``ll`` (their frame;
    default the measured one), with AIC and BIC summed over the channels."""
    import time

    from .fit import tikhonov_fit

    t0 = time.perf_counter()
    cache = cache or _LTMCache()
    scene = capture.scene_for(model, ll)
    A, Q, spec = cache.spectrum(scene, model.background)
    chans = range(capture.n_channels) if channels is None else channels
    fits = [tikhonov_fit(spec, A, Q, capture.measurements[c]) for c in chans]
    for f in fits:
        f.pop("x")
    return CandidateFit(model, fits, float(sum(f["aic"] for f in fits)),
                        float(sum(f["bic"] for f in fits)),
                        float(sum(f["parameters"] for f in fits)), time.perf_counter() - t0)


@dataclass
class CaptureSelection:
    """The model the data chose, every candidate tried (in order) and why."""

    model: object  #: forward.periscopy.CaptureModel
    criterion: str
    tried: list  #: CandidateFit of every distinct candidate, in the order tried
    steps: list  #: per factor and pass: the candidates compared, the winner, the reason

    def as_dict(self) -> dict:
        return {"model": self.model.label(), "criterion": self.criterion,
                "parameter_count": "sum over channels of (df + background parameters), df "
                                   "= trace of the Tikhonov hat matrix at the GCV weight",
                "tried": [c.as_dict() for c in self.tried], "steps": self.steps}


def select_capture_model(capture, base=None, *, ll=None, criterion: str = "bic",
                         factors=None, passes: int = 2, log=None) -> CaptureSelection:
    """The capture model the photograph needs: factor by factor (:data:`CAPTURE_FACTORS`,
    or ``factors``), each candidate fitted with every channel (:func:`fit_capture_model`)
    and the one of least ``criterion`` (bic or aic; a difference within :data:`IC_TIE`
    is a tie, won by the simpler candidate listed first) kept, over at most ``passes``
    sweeps until nothing changes. Uses no ground truth. ``log(text)`` reports progress."""
    import dataclasses

    from .periscopy import CaptureModel

    if criterion not in CRITERIA:
        raise ValueError(f"criterion: must be one of {CRITERIA}, got {criterion!r}")
    current = base or CaptureModel()
    factors = factors or CAPTURE_FACTORS
    cache, seen, tried, steps = _LTMCache(), {}, [], []
    for sweep in range(passes):
        changed = False
        for name, options in factors.items():
            fits = []
            for value in options:
                cand = dataclasses.replace(current, **{name: value})
                if cand not in seen:
                    seen[cand] = fit_capture_model(capture, cand, ll=ll, cache=cache)
                    tried.append(seen[cand])
                    if log:
                        log(f"  {cand.label()}: {criterion} {getattr(seen[cand], criterion):.1f}")
                fits.append(seen[cand])
            scores = [getattr(f, criterion) for f in fits]
            best = int(np.argmin(scores))
            win = next(i for i, s in enumerate(scores) if s <= scores[best] + IC_TIE)
            steps.append({"pass": sweep + 1, "factor": name,
                          "candidates": [str(v) for v in options],
                          criterion: scores, "chosen": str(options[win]),
                          "reason": f"least {criterion}" if win == best else
                                    f"within {IC_TIE:g} of the least {criterion}: the simpler"})
            if fits[win].model != current:
                current, changed = fits[win].model, True
        if not changed:
            break
    return CaptureSelection(current, criterion, tried, steps)
