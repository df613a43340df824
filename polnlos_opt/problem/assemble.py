"""The one path from a scene to a :class:`~polnlos_opt.problem.core.Problem`.

:func:`assemble_problem` turns an inversion LTM and a measurement into a Problem (row
selection, ||A||_2 by Lanczos, the relative Tikhonov weight, the metadata); both the
simulation (:func:`make_problem`) and the photographs (:mod:`polnlos_opt.reconstruct`) go
through it. :func:`make_problem` simulates the measurement.

Data without the inverse crime (``data="physics"``, the default): y comes from the most
complete physics the scene describes (:func:`forward.simulate.simulate_data`: the full 4 x 4
Mueller LTM with the monitor's true polarisation, monitor pixels and wall patches subdivided
``subdivide`` x ``subdivide`` and averaged, the scene's camera and its noise), never from the
matrix that inverts it. ``data="model"`` is the old path, ``y = A x_true`` with the
inversion's own LTM, kept only so its effect can be measured. The relative model mismatch
``||A x_true - y_clean|| / ||y_clean||`` is recorded in ``meta["model_mismatch"]``.
``data="mitsuba"`` renders y with a second renderer nobody here wrote
(:func:`forward.mitsuba.mitsuba_data`, the optional extra ``mitsuba``; ``mitsuba_spp`` samples
per pixel), then the same camera and noise.
"""

from __future__ import annotations

import numpy as np

import forward
from forward.images import make_image
from forward.measure import simulate_measurement
from forward.memory import format_bytes, require_memory
from forward.select import ModelChoice, select_model

from .core import Problem, ProblemError, spectral_norm, tikhonov_weights

DATA_PATHS = ("physics", "model", "mitsuba")
_CLEAN_CACHE: dict = {}  #: noiseless physics data of recent (scene, image, grid) choices
_CLEAN_CACHE_SIZE = 16


def clean_physics_data(scene: forward.Scene, image: str, n_out: int, subdivide: int,
                       frames: str) -> forward.SimulatedData:
    """Noiseless :func:`forward.simulate_data` of ``scene`` showing test image ``image``,
    cached: seeds and weights of one scene share one fine-grid simulation."""
    key = (scene.content_hash(), image, n_out, subdivide, frames)
    if key not in _CLEAN_CACHE:
        mo = scene.monitor
        img = make_image(image, mo.rows, mo.cols, black_level=mo.black_level)
        if len(_CLEAN_CACHE) >= _CLEAN_CACHE_SIZE:
            _CLEAN_CACHE.pop(next(iter(_CLEAN_CACHE)))
        _CLEAN_CACHE[key] = forward.simulate_data(scene, img, n_out=n_out, subdivide=subdivide,
                                                  camera_noise=False, frames=frames)
    return _CLEAN_CACHE[key]


def clean_mitsuba_data(scene: forward.Scene, image: str, n_out: int, spp: int,
                       subdivide: int = 2) -> forward.SimulatedData:
    """Noiseless Mitsuba rendering of ``scene`` showing test image ``image``, cached like
    :func:`clean_physics_data`. ProblemError (with the reason) when Mitsuba is missing or
    cannot render the scene."""
    from forward.mitsuba import MitsubaSceneError, MitsubaUnavailable, mitsuba_data

    key = ("mitsuba", scene.content_hash(), image, n_out, spp, subdivide)
    if key not in _CLEAN_CACHE:
        mo = scene.monitor
        img = make_image(image, mo.rows, mo.cols, black_level=mo.black_level)
        try:
            sim = mitsuba_data(scene, img, n_out=n_out, spp=spp, subdivide=subdivide)
        except (MitsubaUnavailable, MitsubaSceneError) as e:
            raise ProblemError(f"data='mitsuba': {e}") from None
        if len(_CLEAN_CACHE) >= _CLEAN_CACHE_SIZE:
            _CLEAN_CACHE.pop(next(iter(_CLEAN_CACHE)))
        _CLEAN_CACHE[key] = sim
    return _CLEAN_CACHE[key]


def assemble_problem(scene: forward.Scene, choice: ModelChoice, ltm: forward.LTM, y: np.ndarray, *,
                     lam: float, tikhonov: str = "s0", constraints: str = "exact",
                     rows: np.ndarray | None = None, x_true: np.ndarray | None = None,
                     noise_std: np.ndarray | None = None, meta: dict | None = None,
                     tv_weight: float = 0.0, tv_components=("s0",)) -> Problem:
    """A Problem from an inversion LTM and a measurement y (ambient offset already removed).

    ``rows`` (indices into the LTM's rows) keeps only measured rows (masked patches dropped);
    ``y`` and ``noise_std`` are given for the kept rows. ``lam`` is relative: the stored
    weight is ``lam * ||A||_2^2``. ``noise_std`` (per entry of y, radiance units) is stored
    as ``Problem.noise_std`` and its rms as ``meta["noise_sigma"]``. ``tv_weight`` is relative:
    the stored ``Problem.tv_weight`` is ``tv_weight * ||A||_2^2 * I_max`` (the scaled
    problem's weight, like ``lam``), on the ``tv_components`` (names or indices).
    """
    if lam < 0 or not np.isfinite(lam):
        raise ProblemError(f"lam: must be >= 0, got {lam}")
    if not (np.isfinite(tv_weight) and tv_weight >= 0):
        raise ProblemError(f"tv_weight: must be >= 0 and finite, got {tv_weight}")
    A = ltm.dense()
    if rows is not None:
        A = A[np.asarray(rows)]
        a_norm = spectral_norm(A)
    else:  # a property of the LTM: computed once per LTM, shared by its problems
        if "a_norm" not in ltm.info:
            ltm.info["a_norm"] = spectral_norm(A)
        a_norm = ltm.info["a_norm"]
    mo = scene.monitor
    info = {"scene": scene.name, "scene_hash": scene.content_hash(), "model": choice.model,
            "black_level": mo.black_level, "lam_relative": lam, "tikhonov": tikhonov,
            "frames": ltm.frames, "model_reasons": list(choice.reasons), "tv_relative": tv_weight,
            "model_warnings": list(choice.warnings)}
    if noise_std is not None:
        noise_std = np.asarray(noise_std, float)
        info["noise_sigma"] = float(np.sqrt(np.mean(noise_std ** 2)))
    info.update(meta or {})
    return Problem(A=A, y=y, n_components=ltm.n_in, I_max=mo.I_max, rho_max=scene.rho_max,
                   lam=lam * a_norm ** 2,
                   tikhonov_diag=tikhonov_weights(ltm.n_pixels, ltm.n_in, tikhonov),
                   constraints=constraints, image_shape=(mo.rows, mo.cols), x_true=x_true,
                   meta=info, a_norm_given=a_norm, noise_std=noise_std,
                   tv_weight=tv_weight * a_norm ** 2 * mo.I_max, tv_components=tv_components)


def problem_memory(scene: forward.Scene, model: str) -> dict:
    """Bytes a problem of ``scene`` and ``model`` needs at its peak: the dense LTM, its copy
    as the problem's A (row selection, the scaled twin) and the dense n x n quadratic form
    every backend forms (``ScaledProblem.gram``)."""
    n_in, n_out = forward.model_shape(scene, model)
    m, n = scene.camera.n_patches * n_out, scene.monitor.n_pixels * n_in
    return {"m": m, "n": n, "ltm_bytes": 8 * m * n, "gram_bytes": 8 * n * n,
            "total_bytes": 2 * 8 * m * n + 8 * n * n}


def check_problem_memory(scene: forward.Scene, model: str) -> None:
    """Refuse (:class:`forward.memory.InsufficientMemoryError`, with the estimate and the
    available memory) a problem that would not fit in memory, before building anything."""
    est = problem_memory(scene, model)
    require_memory(est["total_bytes"],
                   f"its {model} problem (A {est['m']} x {est['n']}: {format_bytes(est['ltm_bytes'])}"
                   f", twice, plus the {est['n']} x {est['n']} quadratic form: "
                   f"{format_bytes(est['gram_bytes'])})",
                   f"scene {scene.name!r} (monitor.rows x monitor.cols, camera.patches)")


def make_problem(scene: forward.Scene, model: str | None = None, *, image: str = "smiley",
                 noise: float = 0.0, camera_noise: bool | None = None, seed: int = 0, lam: float = 1e-4,
                 constraints: str = "exact", tikhonov: str = "s0", frames: str = "exact",
                 data: str = "physics", subdivide: int = 2,
                 ltm: forward.LTM | None = None, tv_weight: float = 0.0,
                 tv_components=("s0",), mitsuba_spp: int = 512,
                 data_scene: forward.Scene | None = None) -> Problem:
    """The reconstruction problem of ``scene`` showing ``image`` at the scene's black level.

    ``model`` is the inversion model (default: the smallest adequate one, with its reasons).
    ``data`` chooses how y is simulated (module docstring). ``camera_noise`` runs the scene's
    camera (four polariser images, or one unpolarised image for an intensity model; shot and
    read noise, quantisation: :mod:`forward.measure`); the default None means on whenever the
    camera can measure the model's rows (not for s3 rows: those are then noise-free, and
    ``meta["camera_noise"]`` says so). ``noise`` > 0 adds seeded Gaussian noise of std
    ``noise * max(s0 of y)`` on top. ``lam`` is relative (the stored weight is
    ``lam * ||A||_2^2``). An ambient term is subtracted from y (it is known from the scene).
    ``ltm`` reuses a built inversion LTM (checked against the scene, model and frames).
    ``tv_weight`` is the relative TV weight on ``tv_components`` (see :func:`assemble_problem`).
    ``mitsuba_spp``: samples per point of ``data="mitsuba"`` (which samples ``subdivide`` x
    ``subdivide`` points per wall patch). ``data_scene``: the scene the
    data are simulated or rendered from when it is not the inverting one (another wall model
    or radiometry on the same grids), so that one wall model inverts another's data; the
    mismatch is reported as ever.
    """
    if noise < 0 or not np.isfinite(noise):
        raise ProblemError(f"noise: must be >= 0, got {noise}")
    if data not in DATA_PATHS:
        raise ProblemError(f"data: must be one of {DATA_PATHS}, got {data!r}")
    src = scene if data_scene is None else data_scene
    if (src.monitor.rows, src.monitor.cols, src.camera.patches) != \
            (scene.monitor.rows, scene.monitor.cols, scene.camera.patches):
        raise ProblemError("data_scene: its monitor and patch grids must be the inverting scene's")
    choice = select_model(scene, model, data=data, data_scene=data_scene)
    check_problem_memory(scene, choice.model)
    if ltm is None:
        ltm = forward.build_ltm(scene, choice.model, frames=frames)
    elif ltm.model != choice.model or ltm.scene_hash != scene.ltm_hash():
        raise ProblemError("ltm: built for another scene or model")
    elif ltm.frames != frames:
        raise ProblemError(f"ltm: built with frames={ltm.frames!r}, but frames={frames!r} asked")
    if camera_noise is None:
        camera_noise = ltm.n_out != 4
    elif camera_noise and ltm.n_out == 4:
        raise ProblemError("camera_noise: a linear-polariser camera cannot measure s3 "
                           "(use the linear model, or camera_noise=False)")
    mo = scene.monitor
    img = make_image(image, mo.rows, mo.cols, black_level=mo.black_level)
    x_true = forward.true_unknowns(scene, img, choice.model)
    y_model = ltm.dense() @ x_true
    rng = np.random.default_rng(seed)
    meta = {"image": image, "noise": noise, "camera_noise": camera_noise, "seed": seed,
            "data": data}
    if data == "physics":
        sim = clean_physics_data(src, image, ltm.n_out, subdivide,
                                 frames if src.wall.model == "thesis" else "exact")
        y_clean = sim.y_clean - sim.ambient
        meta["simulation"] = dict(sim.info)
    elif data == "mitsuba":
        sim = clean_mitsuba_data(src, image, ltm.n_out, mitsuba_spp, subdivide)
        y_clean = sim.y_clean - sim.ambient
        meta["simulation"] = dict(sim.info)
    else:
        y_clean = y_model
    if camera_noise:
        y, _, std = simulate_measurement(y_clean + ltm.offset, scene, rng, n_components=ltm.n_out)
        y = y - ltm.offset
    else:
        y, std = y_clean.copy(), np.zeros_like(y_clean)
    with np.errstate(over="ignore", invalid="ignore"):
        if noise > 0:
            sigma = np.float64(noise) * np.max(y_clean[0::ltm.n_out])
            y = y + rng.normal(0.0, sigma, y.shape) if np.isfinite(sigma) else y + np.inf
            std = np.sqrt(std ** 2 + sigma ** 2)
        finite = bool(np.all(np.isfinite(y)) and np.isfinite(y @ y) and np.all(np.isfinite(std)))
    if not finite:
        raise ProblemError(f"noise: {noise:g} x max(s0) makes the measurements too large for "
                           f"float64 (y^T y overflows); use a noise fraction such as 0.01")
    meta["wall_model"], meta["convention"] = scene.wall.model, scene.convention
    meta["data_wall_model"], meta["data_convention"] = src.wall.model, src.convention
    meta["model_mismatch"] = float(np.linalg.norm(y_model - y_clean)
                                   / max(np.linalg.norm(y_clean), np.finfo(float).tiny))
    return assemble_problem(scene, choice, ltm, y, lam=lam, tikhonov=tikhonov,
                            constraints=constraints, x_true=x_true,
                            noise_std=std if (camera_noise or noise > 0) else None, meta=meta,
                            tv_weight=tv_weight, tv_components=tv_components)
