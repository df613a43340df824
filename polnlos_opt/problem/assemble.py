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

import time

import numpy as np

import forward
from forward.images import make_image
from forward.measure import simulate_measurement
from forward.memory import require_memory
from forward.select import ModelChoice, select_model

from .core import Problem, ProblemError, tikhonov_weights
from .operator import spectral_norm
from .memory import check_problem_memory, problem_memory

DATA_PATHS = ("physics", "model", "mitsuba")
#: how the inversion LTM is held: dense, compressed (forward.compress), or auto (by size)
OPERATORS = ("dense", "compressed", "auto")
#: ``operator="auto"`` compresses when the dense LTM would have more entries than this
#: (about a 45 x 45 monitor of glossy-close's linear model: 1.2 GB as float64)
AUTO_COMPRESS_ENTRIES = 150_000_000
_CLEAN_CACHE: dict = {}  #: noiseless physics data of recent (scene, image, grid) choices
_CLEAN_CACHE_SIZE = 16


def clean_physics_data(scene: forward.Scene, image: str, n_out: int, subdivide: int,
                       frames: str) -> forward.SimulatedData:
    """Noiseless :func:`forward.simulate_data` of ``scene`` showing test image ``image``,
    cached: seeds and weights of one scene share one fine-grid simulation."""
    key = (scene.content_hash(), image, n_out,
           tuple(subdivide) if isinstance(subdivide, list) else subdivide, frames)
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


def measured(y_clean: np.ndarray, offset: np.ndarray, scene: forward.Scene, rng, n_out: int,
             camera_noise: bool, noise: float) -> tuple[np.ndarray, np.ndarray]:
    """(y, per-entry noise std) of clean data ``y_clean`` (radiance, ambient ``offset``
    removed): the scene's camera when ``camera_noise`` (:func:`forward.measure.
    simulate_measurement` of y_clean + offset, the offset removed again), then seeded Gaussian
    noise of std ``noise`` x max(s0 of y_clean); ProblemError when that overflows float64."""
    if camera_noise:
        y, _, std = simulate_measurement(y_clean + offset, scene, rng, n_components=n_out)
        y = y - offset
    else:
        y, std = y_clean.copy(), np.zeros_like(y_clean)
    with np.errstate(over="ignore", invalid="ignore"):
        if noise > 0:
            sigma = np.float64(noise) * np.max(y_clean[0::n_out])
            y = y + rng.normal(0.0, sigma, y.shape) if np.isfinite(sigma) else y + np.inf
            std = np.sqrt(std ** 2 + sigma ** 2)
        finite = bool(np.all(np.isfinite(y)) and np.isfinite(y @ y) and np.all(np.isfinite(std)))
    if not finite:
        raise ProblemError(f"noise: {noise:g} x max(s0) makes the measurements too large for "
                           f"float64 (y^T y overflows); use a noise fraction such as 0.01")
    return y, std


def assemble_problem(scene: forward.Scene, choice: ModelChoice, ltm: forward.LTM, y: np.ndarray, *,
                     lam: float, tikhonov: str = "s0", constraints: str = "exact",
                     rows: np.ndarray | None = None, x_true: np.ndarray | None = None,
                     noise_std: np.ndarray | None = None, meta: dict | None = None,
                     tv_weight: float = 0.0, tv_components=("s0",),
                     background: bool = True) -> Problem:
    """A Problem from an inversion LTM and a measurement y (ambient offset already removed).
    A background the scene fits (``ambient.fit`` constant or plane: unknown, one or three
    coefficients per measured channel) is eliminated exactly here: A and y projected onto the
    complement of its basis (:mod:`forward.fit`), the minimiser over x of a free background
    (``background=False``: the caller did it, as :mod:`.capture` does).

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
    fit = "none" if scene.ambient is None or not background else scene.ambient.fit
    if fit != "none":
        from forward.fit import background_basis, orthonormal, project_out

        B = background_basis(scene, fit, ltm.n_out)
        Q = orthonormal(B if rows is None else B[np.asarray(rows)])
        A = project_out(Q, A if rows is None else A[np.asarray(rows)])
        y = project_out(Q, np.asarray(y, float))
        rows, a_norm = None, spectral_norm(A)
        meta = {**(meta or {}), "background": fit, "background_parameters": Q.shape[1]}
    elif rows is not None:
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


def make_problem(scene: forward.Scene, model: str | None = None, *, image: str = "smiley",
                 noise: float = 0.0, camera_noise: bool | None = None, seed: int = 0, lam: float = 1e-4,
                 constraints: str = "exact", tikhonov: str = "s0", frames: str = "exact",
                 data: str = "physics", subdivide: int = 2,
                 ltm: forward.LTM | None = None, tv_weight: float = 0.0,
                 tv_components=("s0",), ltm_subdivide: int = 1, mitsuba_spp: int = 512,
                 data_scene: forward.Scene | None = None, operator: str = "dense",
                 compression: dict | None = None) -> Problem:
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
    ``ltm_subdivide`` > 1 inverts with the LTM integrated over that many sub-pixels and
    sub-patches per side (:func:`forward.fine_ltm.build_subdivided_ltm`; keep it below
    ``subdivide``, or the data's grid is the model's own).
    ``mitsuba_spp``: samples per point of ``data="mitsuba"`` (which samples ``subdivide`` x
    ``subdivide`` points per wall patch). ``data_scene``: the scene the
    data are simulated or rendered from when it is not the inverting one (another wall model
    or radiometry on the same grids), so that one wall model inverts another's data; the
    mismatch is reported as ever.
    ``operator``: "dense" (the LTM as a dense matrix), "compressed" (:func:`compressed_problem`:
    A = S_k V_k^T of :func:`forward.compress.compress_ltm`, never holding the LTM; options in
    ``compression``) or "auto" (compressed above :data:`AUTO_COMPRESS_ENTRIES` entries).
    """
    if noise < 0 or not np.isfinite(noise):
        raise ProblemError(f"noise: must be >= 0, got {noise}")
    if data not in DATA_PATHS:
        raise ProblemError(f"data: must be one of {DATA_PATHS}, got {data!r}")
    if operator not in OPERATORS:
        raise ProblemError(f"operator: must be one of {OPERATORS}, got {operator!r}")
    src = scene if data_scene is None else data_scene
    if (src.monitor.rows, src.monitor.cols, src.camera.patches) != \
            (scene.monitor.rows, scene.monitor.cols, scene.camera.patches):
        raise ProblemError("data_scene: its monitor and patch grids must be the inverting scene's")
    choice = select_model(scene, model, data=data, data_scene=data_scene)
    if operator == "auto":
        est = problem_memory(scene, choice.model)
        operator = "compressed" if est["m"] * est["n"] > AUTO_COMPRESS_ENTRIES else "dense"
    if operator == "compressed":
        if ltm is not None:
            raise ProblemError("ltm: a built dense LTM cannot be reused by operator='compressed'")
        if data == "mitsuba" or data_scene is not None or ltm_subdivide != 1:
            raise ProblemError("operator: 'compressed' takes physics or model data of the "
                               "inverting scene itself at ltm_subdivide 1; use operator='dense'")
        if scene.ambient is not None and scene.ambient.fit != "none":
            raise ProblemError(f"operator: 'compressed' keeps no fitted background (ambient.fit "
                               f"= {scene.ambient.fit!r}); use operator='dense'")
        return compressed_problem(scene, choice, image=image, noise=noise,
                                  camera_noise=camera_noise, seed=seed, lam=lam,
                                  constraints=constraints, tikhonov=tikhonov, frames=frames,
                                  data=data, subdivide=subdivide, tv_weight=tv_weight,
                                  tv_components=tv_components, **(compression or {}))
    check_problem_memory(scene, choice.model, subdivide=subdivide, data=data)
    if ltm is None and ltm_subdivide != 1:
        from forward.fine_ltm import build_subdivided_ltm

        ltm = build_subdivided_ltm(scene, choice.model, ltm_subdivide, frames=frames)
    elif ltm is None:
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
            "data": data, "ltm_subdivide": int(ltm.info.get("subdivide", 1))}
    # a fitted (unknown) background stays in the data: the inversion eliminates it
    known = scene.ambient is None or scene.ambient.fit == "none"
    if data == "model":
        y_clean = y_model
    else:
        sim = (clean_mitsuba_data(src, image, ltm.n_out, mitsuba_spp, subdivide)
               if data == "mitsuba" else clean_physics_data(
                   src, image, ltm.n_out, subdivide, frames if src.wall.model == "thesis" else "exact"))
        y_clean = sim.y_clean - sim.ambient * known
        meta["simulation"] = dict(sim.info)
    y, std = measured(y_clean, ltm.offset, scene, rng, ltm.n_out, camera_noise, noise)
    meta["wall_model"], meta["convention"] = scene.wall.model, scene.convention
    meta["data_wall_model"], meta["data_convention"] = src.wall.model, src.convention
    diff, ref = y_model - y_clean, y_clean
    if not known:  # the mismatch the inversion sees: both off the background's basis
        from forward.fit import background_basis, orthonormal, project_out

        Q = orthonormal(background_basis(scene, n_out=ltm.n_out))
        diff, ref = project_out(Q, diff), project_out(Q, ref)
    meta["model_mismatch"] = float(np.linalg.norm(diff)
                                   / max(np.linalg.norm(ref), np.finfo(float).tiny))
    return assemble_problem(scene, choice, ltm, y, lam=lam, tikhonov=tikhonov,
                            constraints=constraints, x_true=x_true,
                            noise_std=std if (camera_noise or noise > 0) else None, meta=meta,
                            tv_weight=tv_weight, tv_components=tv_components)


#: options of :func:`forward.compress.compress_ltm` a compressed problem accepts
COMPRESSION_OPTIONS = ("rank", "rank_tol", "objective_tol", "sketch_size", "method",
                       "power_iterations", "corange_factor", "n_test", "chunk_bytes",
                       "blas_threads", "keep", "max_bytes", "rank_atol", "noise_floor")
#: the default rank rule's target: the compressed answer's full objective within this of the
#: full optimum (relative), the mid tier
OBJECTIVE_TOL = 1e-6
#: measured law of that distance against the truncation (glossy-close, linear, lam 1e-5,
#: results/compressed-64.md): (f(x_k) - f(x_d)) / f(x_d) ~ c (sigma_(k+1) / sigma_1)^2 with
#: c <= TRUNCATION_LAW (second order: the dropped directions meet a residual that is noise);
#: the rule keeps a tenfold margin on it
TRUNCATION_LAW = 60.0


def default_rank_tol(objective_tol: float = OBJECTIVE_TOL) -> float:
    """rank_tol of the default rule: sigma_k / sigma_1 at which the measured law puts the
    objective distance at a tenth of ``objective_tol`` (1e-6: 4.1e-5)."""
    from forward.compress import MIN_RANK_TOL

    if isinstance(objective_tol, bool) or not isinstance(objective_tol, (int, float)) \
            or not 0 < objective_tol < 1:
        raise ProblemError(f"compression: objective_tol must be in (0, 1), got {objective_tol!r}")
    return float(np.clip(np.sqrt(0.1 * objective_tol / TRUNCATION_LAW), MIN_RANK_TOL, 1e-2))


def x_norm_max(n_components: int, n_pixels: int, I_max: float, rho_max: float,
               constraints: str) -> float:
    """max ||x|| over the constraint set: per pixel s0 <= I_max and ||(s1, ...)|| <= rho s0
    (exact) or <= s0 (thesis)."""
    rho = 0.0 if n_components == 1 else (rho_max if constraints == "exact" else 1.0)
    return float(I_max * np.sqrt(n_pixels * (1.0 + rho * rho)))


def _noise_floor_atol(noise_floor: float, std: np.ndarray) -> float:
    """The singular-value floor of ``noise_floor``: directions of likelihood precision
    S_i^2 / sigma^2 below it are dropped, sigma = sqrt(mean(std^2)) the data's noise std
    (the scalar the posterior's likelihood uses); 0 (no floor) for noise-free data."""
    sigma = float(np.sqrt(np.mean(np.asarray(std, float) ** 2)))
    return float(np.sqrt(noise_floor) * sigma)


def compressed_problem(scene: forward.Scene, choice: ModelChoice, *, image: str, noise: float,
                       camera_noise: bool | None, seed: int, lam: float, constraints: str,
                       tikhonov: str, frames: str, data: str, subdivide: int,
                       tv_weight: float, tv_components, **options) -> Problem:
    """The problem of :func:`make_problem` on the compressed LTM U_k S_k V_k^T.

    Same data (the physics path, or ``data="model"``: y = A x_true with A x_true computed
    exactly from A's blocks during the compression pass), same noise, same relative weights;
    the Problem holds A = S_k V_k^T (k x n), y = U_k^T y_full and ls_offset =
    ||y_full||^2 - ||U_k^T y_full||^2 (:mod:`.core`). The rank: ``options["rank"]``, else
    singular values above ``rank_tol`` x sigma_1, by default :func:`default_rank_tol` of
    ``objective_tol`` (default OBJECTIVE_TOL: the rank at which the compressed answer's full
    objective is measured within a tenth of it of the full optimum), with the sketch size
    "auto" (:func:`forward.compress.compress_ltm`: a second pass when the first sketch holds
    less than 1.5 x that rank). The former default, rank_tol = the data's relative noise,
    left 3e-4 at 64 x 64 (results/compressed-64.md).
    ``meta["compression"]`` records the rank, the a-posteriori bound ``error_bound`` on
    ||A - U_k S_k V_k^T||_2 (probability >= 1 - 10^-n_test), ``x_norm_max`` and the times;
    :func:`polnlos_opt.problem.certificate.full_problem_bound` turns it into a bound on the
    full objective.
    """
    from forward.compress import compress_ltm, compression_memory

    unknown = sorted(set(options) - set(COMPRESSION_OPTIONS))
    if unknown:
        raise ProblemError(f"compression: unknown option(s) {unknown}; known: "
                           f"{list(COMPRESSION_OPTIONS)}")
    n_in, n_out = forward.model_shape(scene, choice.model)
    from forward.compress_auto import AUTO_FIRST_SKETCH

    first = options.get("sketch_size", "auto")
    est = compression_memory(scene, choice.model, AUTO_FIRST_SKETCH if first == "auto" else first,
                             method=options.get("method", "two-pass" if first == "auto"
                                                else "single-pass"))
    mo = scene.monitor
    img = make_image(image, mo.rows, mo.cols, black_level=mo.black_level)
    x_true = forward.true_unknowns(scene, img, choice.model)
    if camera_noise is None:
        camera_noise = n_out != 4
    elif camera_noise and n_out == 4:
        raise ProblemError("camera_noise: a linear-polariser camera cannot measure s3 "
                           "(use the linear model, or camera_noise=False)")
    require_memory(est["total_bytes"],
                   f"its compressed {choice.model} problem (A {est['m']} x {est['n']} never "
                   f"stored; sketches and factors of size {est['sketch_size']})",
                   f"scene {scene.name!r} (monitor.rows x monitor.cols, camera.patches)",
                   hint="use a smaller grid or compression sketch_size")
    meta = {"image": image, "noise": noise, "camera_noise": camera_noise, "seed": seed,
            "data": data, "operator": "compressed"}
    t0 = time.perf_counter()
    sim = None
    if data == "physics":
        sim = clean_physics_data(scene, image, n_out, subdivide, frames)
        meta["simulation"] = dict(sim.info)
    data_seconds = time.perf_counter() - t0
    offset_rows = np.zeros(est["m"])
    if scene.ambient is not None and scene.ambient.intensity > 0:
        offset_rows[0::n_out] = scene.ambient.intensity
    rng = np.random.default_rng(seed)

    keep = bool(options.pop("keep", False))
    noise_floor = options.pop("noise_floor", None)
    if noise_floor is not None and not (isinstance(noise_floor, (int, float))
                                        and 0 < noise_floor < np.inf):
        raise ProblemError(f"compression noise_floor: must be a number > 0, got {noise_floor!r}")
    rank_tol = options.pop("rank_tol", None)
    objective_tol = options.pop("objective_tol", OBJECTIVE_TOL)
    if rank_tol is None and options.get("rank") is None:
        rank_tol = default_rank_tol(objective_tol)
    options.setdefault("sketch_size", "auto")
    if sim is not None:
        y_clean = sim.y_clean - sim.ambient
        y, std = measured(y_clean, offset_rows, scene, rng, n_out, camera_noise, noise)
        if noise_floor is not None:  # the data's noise is known before the pass
            options["rank_atol"] = _noise_floor_atol(noise_floor, std)
    try:
        c = compress_ltm(scene, choice.model, frames=frames, extra_vectors=x_true, seed=seed,
                         rank_tol=rank_tol, **options)
    except ValueError as e:
        raise ProblemError(f"compression: {e}") from None
    y_model = c.products[:, 0]
    if sim is None:
        y_clean = y_model
        y, std = measured(y_clean, offset_rows, scene, rng, n_out, camera_noise, noise)
        if noise_floor is not None:  # model data: the noise is known after the pass
            atol = _noise_floor_atol(noise_floor, std)
            c = c.truncate(max(1, int(np.count_nonzero(c.S > atol))))
            c.info["rank_atol"] = atol
    meta["model_mismatch"] = float(np.linalg.norm(y_model - y_clean)
                                   / max(np.linalg.norm(y_clean), np.finfo(float).tiny))
    z, ls_offset = c.project_data(y)
    a_norm = c.a_norm
    x_max = x_norm_max(n_in, mo.n_pixels, mo.I_max, scene.rho_max, constraints)
    has_noise = bool(camera_noise or noise > 0)
    meta["compression"] = {
        "method": c.info["method"], "rank": c.rank, "m": est["m"], "n": est["n"],
        "sketch_size": c.info["sketch_size"], "rank_tol": c.info["rank_tol"],
        "rank_atol": c.info.get("rank_atol"), "noise_floor": noise_floor,
        "sketches": c.info.get("sketches"),
        "objective_tol": None if c.info["rank_tol"] is None else objective_tol,
        "rank_resolved": c.info["rank_resolved"], "error_bound": c.error_bound,
        "warning": c.info.get("warning"),
        "error_bound_relative": c.error_bound / a_norm,
        "error_estimate": c.error_estimate, "n_test": c.n_test,
        "probability": 1.0 - 10.0 ** (-c.n_test), "x_norm_max": x_max,
        "singular_values": c.sketch_singular_values.tolist(),
        "seconds": {"data": data_seconds, "compression": c.info["total_seconds"],
                    **c.info["seconds"]},
        "kernel_seconds": c.info["kernel_seconds"],
        "guarantee": ("with probability >= 1 - 10^-n_test: ||A - U_k S_k V_k^T||_2 <= "
                      "error_bound, so |f_full(x) - f(x)| <= e (2 sqrt(ls(x)) + e), "
                      "e = error_bound ||x|| <= error_bound x_norm_max, for every x"),
    }
    info = {"scene": scene.name, "scene_hash": scene.content_hash(), "model": choice.model,
            "black_level": mo.black_level, "lam_relative": lam, "tikhonov": tikhonov,
            "frames": frames, "model_reasons": list(choice.reasons), "tv_relative": tv_weight,
            "model_warnings": list(choice.warnings)
            + ([f"compression: {c.info['warning']}"] if c.info.get("warning") else []), **meta}
    if has_noise:
        info["noise_sigma"] = float(np.sqrt(np.mean(std ** 2)))
        info["noise_energy"] = float(np.sum(std ** 2))
        # the spread of the per-entry std (A = S_k V_k^T mixes rows: it cannot be whitened)
        info["noise_std_min"], info["noise_std_max"] = float(np.min(std)), float(np.max(std))
    problem = Problem(A=c.factor, y=z, n_components=n_in, I_max=mo.I_max,
                      rho_max=scene.rho_max, lam=lam * a_norm ** 2,
                      tikhonov_diag=tikhonov_weights(mo.n_pixels, n_in, tikhonov),
                      constraints=constraints, image_shape=(mo.rows, mo.cols), x_true=x_true,
                      meta=info, a_norm_given=a_norm, ls_offset=ls_offset,
                      tv_weight=tv_weight * a_norm ** 2 * mo.I_max, tv_components=tv_components)
    problem.full_data = y  #: the full (m,) data, for full_objective; not saved in files
    if keep:  # the factors, for truncate_problem (costs their memory while the problem lives)
        problem.compression = c
    return problem


def truncate_problem(problem: Problem, k: int) -> Problem:
    """The problem of a compressed ``problem`` (made with ``compression={"keep": True}``) at
    the lower rank k: the same sketch's leading k factors, its own a-posteriori bound, the
    same full data and weights (the stored Tikhonov weight unchanged: sigma_1 is the same)."""
    import dataclasses

    c = getattr(problem, "compression", None)
    if c is None:
        raise ProblemError("truncate_problem: the problem keeps no factors (make it with "
                           "compression={'keep': True})")
    ck = c.truncate(k)
    z, ls_offset = ck.project_data(problem.full_data)
    meta = dict(problem.meta)
    meta["compression"] = {**meta["compression"], "rank": ck.rank,
                           "error_bound": ck.error_bound,
                           "error_bound_relative": ck.error_bound / ck.a_norm,
                           "error_estimate": ck.error_estimate, "truncated_from": c.rank}
    out = dataclasses.replace(problem, A=ck.factor, y=z, ls_offset=ls_offset, meta=meta)
    out.full_data = problem.full_data
    return out


def full_objective(scene: forward.Scene, problem: Problem, x, y_full: np.ndarray | None = None,
                   frames: str = "exact") -> float:
    """The full problem's objective ||A x - y_full||^2 + lam ||d x||^2 (+ TV) at x, with A x
    computed exactly from A's blocks in one streaming pass (:func:`forward.compress.
    stream_products`; A never stored). ``y_full`` defaults to the ``full_data`` a compressed
    problem keeps from :func:`compressed_problem`."""
    from forward.compress import stream_products

    y_full = getattr(problem, "full_data", None) if y_full is None else y_full
    if y_full is None:
        raise ProblemError("y_full: the full data are needed (a loaded problem file does not "
                           "keep them)")
    x = problem._check_x(x)
    model = problem.meta.get("model")
    Ax = stream_products(scene, model, x, frames=frames)["AX"][:, 0]
    r = Ax - np.asarray(y_full, float)
    reg = problem.objective(x) - (float(np.sum((problem.A @ x - problem.y) ** 2)) + problem.ls_offset)
    return float(r @ r) + reg
