"""The real-data problem path: a periscopy capture (:mod:`forward.periscopy`) to one
:class:`~polnlos_opt.problem.core.Problem` per colour channel, through
:func:`~polnlos_opt.problem.assemble.assemble_problem` like every other problem.

What a photograph adds to a simulated scene, and how each enters the one objective
``||A x - y||^2 + ls_offset + regulariser`` of :mod:`polnlos_opt.problem.core`:

* **the unknown background** (room light; ``ambient.fit`` "constant" or "plane" per channel)
  is eliminated exactly: A and y are projected onto the complement of the background basis
  B (:mod:`forward.fit`), the same minimiser over x as fitting the background's coefficients
  as free unknowns; the fitted background, ``Q Q^T (y - A x)``, is reported beside every
  answer (:func:`background_fit`) and its coefficients count as parameters in the model
  selection (:mod:`forward.select`);
* **exact row reduction**: one QR factorisation of [P A | P y_r P y_g P y_b] (m x (n + 3))
  gives R (n x n) and Q^T P y per channel; the problem stores ``A = R``, ``y = Q^T P y`` and
  ``ls_offset = ||P y||^2 - ||Q^T P y||^2``, so its objective equals the full projected
  least squares on all m = 15,876 samples for every x (no truncation: every backend, the
  weight rules and the certificate see the full objective) at the cost of an n x n problem;
* **the unknown absolute scale** (camera units): not fitted. x is in the units that make
  ``A x`` the photo, and an image is scored scale-free (:func:`image_scores`: the error after
  the best scale and the correlation with the truth). The problem's ``x_true`` is the truth
  times the scale of :func:`forward.fit.truth_fit` (the model's explanation of the photo by
  the true image), for the benchmark's columns; it is used for scoring only;
* **the box's upper bound** I_max (the scene's ``monitor.I_max``, in x's units):
  :data:`I_MAX_FACTOR` x the intensity of the uniform grey monitor that explains the photo
  best (:func:`i_max_bound`), a bound far above any block of an image whose mean it is;
  :func:`image_scores` counts the pixels within 1% of it (``at_upper``), and the pipeline
  raises I_max and solves again while any pixel is there: nothing is clipped silently;
* **noise**: ``meta["noise_sigma"]`` is the residual's std of the GCV-Tikhonov fit
  (:func:`forward.fit.tikhonov_fit`: model error counted as noise; what the samplers'
  likelihood uses), ``meta["camera_noise_sigma"]`` the photo's own noise, estimated from the
  data alone (Immerkaer 1996, the Laplacian's mean absolute value), and ``noise_energy`` m
  times its square for the discrepancy principle.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

import forward
from forward.fit import background_basis, orthonormal, project_out, truth_fit
from forward.select import select_model

from .assemble import assemble_problem
from .core import Problem, ProblemError

#: I_max = this factor x the uniform intensity that best explains the data (module docstring)
I_MAX_FACTOR = 20.0
REDUCTION_THREADS = 1  #: BLAS threads of the QR reduction (:func:`capture_system`)


@dataclass
class CaptureSystem:
    """The LTM of a capture under one model and occluder position, reduced once for every
    channel (module docstring)."""

    capture: object  #: forward.periscopy.PeriscopyCapture
    model: object  #: forward.periscopy.CaptureModel (None: a scene given as it is)
    ll: np.ndarray | None  #: the occluder's seat corner used (their frame), m; None: the scene's
    scene: forward.Scene  #: I_max still 1 (each channel's problem sets its own)
    A: np.ndarray  #: (m, n) LTM, unprojected
    B: np.ndarray  #: (m, k) background basis
    Q: np.ndarray  #: (m, k) orthonormal basis of range(B)
    R: np.ndarray  #: (n, n) of the QR of P A
    Z: np.ndarray  #: (n, channels) Q_A^T P y
    ls_offset: np.ndarray  #: (channels,) ||P y||^2 - ||Q_A^T P y||^2
    a_norm: float
    seconds: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)


def camera_noise_sigma(image: np.ndarray) -> float:
    """The noise std of a smooth 2-D ``image`` from the data alone (Immerkaer 1996):
    sqrt(pi / 2) / (6 (W - 2) (H - 2)) sum |image * N|, N the 3 x 3 Laplacian difference
    [[1, -2, 1], [-2, 4, -2], [1, -2, 1]]."""
    im = np.asarray(image, float)
    h, w = im.shape
    lap = (im[:-2, :-2] - 2 * im[:-2, 1:-1] + im[:-2, 2:] - 2 * im[1:-1, :-2] + 4 * im[1:-1, 1:-1]
           - 2 * im[1:-1, 2:] + im[2:, :-2] - 2 * im[2:, 1:-1] + im[2:, 2:])
    return float(np.sqrt(np.pi / 2) * np.abs(lap).sum() / (6.0 * (w - 2) * (h - 2)))


def capture_system(capture, model=None, ll=None, *, scene: forward.Scene | None = None,
                   ltm: np.ndarray | None = None) -> CaptureSystem:
    """Build (``ltm`` reuses a dense LTM of the same scene) and reduce the capture's system:
    the scene ``scene`` (a capture scene's TOML, e.g. the one ``polnlos periscopy --out``
    writes), else the capture's under ``model`` (default its own) with the occluder at ``ll``
    (their frame; default the tape-measured position)."""
    t0 = time.perf_counter()
    if scene is None:
        model = model or capture.model
        ll = capture.occluder_ll if ll is None else np.asarray(ll, float)
        scene = capture.scene_for(model, ll)
    else:
        check_scene_fits(scene, capture)
    A = forward.build_ltm(scene, "intensity").dense() if ltm is None else np.asarray(ltm, float)
    t1 = time.perf_counter()
    if A.shape != (scene.camera.n_patches, scene.monitor.n_pixels):
        raise ProblemError(f"ltm: expected shape {(scene.camera.n_patches, scene.monitor.n_pixels)}, "
                           f"got {A.shape}")
    import scipy.linalg as sla
    from threadpoolctl import threadpool_limits

    # one BLAS thread: on the shared 2-core machine (load 3.5) the reduction of the real
    # capture took 2.6 s with one thread and 6.1 s with two (28-84 s inside busy runs)
    with threadpool_limits(limits=REDUCTION_THREADS, user_api="blas"):
        B = background_basis(scene)
        Q = orthonormal(B)
        aug = project_out(Q, np.column_stack([A, capture.measurements.T]))
        Raug = sla.qr(np.asfortranarray(aug), mode="r", overwrite_a=True, check_finite=False)[0]
        n, c = A.shape[1], capture.n_channels
        R, Z, T = Raug[:n, :n], Raug[:n, n:n + c], Raug[n:n + c, n:n + c]
        offsets = np.array([float(T[:, j] @ T[:, j]) for j in range(c)])
        a_norm = float(np.linalg.norm(R, 2))
    t2 = time.perf_counter()
    return CaptureSystem(capture, model, None if ll is None else np.asarray(ll, float), scene, A,
                         B, Q, np.ascontiguousarray(R), np.ascontiguousarray(Z), offsets, a_norm,
                         {"ltm": t1 - t0, "reduction": t2 - t1},
                         {"m": A.shape[0], "n": n, "background_parameters": B.shape[1]})


def check_scene_fits(scene: forward.Scene, capture) -> None:
    """ProblemError naming the field when ``scene``'s grids are not the capture's (its wall
    samples and monitor blocks) or its camera measures more than intensity."""
    rows, cols = capture.truth.shape[:2]
    n = int(round(np.sqrt(capture.measurements.shape[1])))
    if (scene.monitor.rows, scene.monitor.cols) != (rows, cols):
        raise ProblemError(f"scene {scene.name}: monitor.rows x cols {scene.monitor.rows} x "
                           f"{scene.monitor.cols} are not the capture's {rows} x {cols} blocks")
    if tuple(scene.camera.patches) != (n, n):
        raise ProblemError(f"scene {scene.name}: camera.patches {list(scene.camera.patches)} are "
                           f"not the capture's {n} x {n} samples")
    if scene.camera.polariser != "none":
        raise ProblemError(f"scene {scene.name}: camera.polariser must be 'none' (the capture is "
                           f"one colour photo without polariser), got {scene.camera.polariser!r}")


_CACHE: dict = {}  #: (capture sha256, scene.ltm_hash()) -> CaptureSystem (the last two)


def spec_problem(path, scene: forward.Scene, channel: str, *, ltm=None, **kw) -> Problem:
    """The problem of a :class:`~polnlos_opt.problem.spec.ProblemSpec` with data "capture":
    channel ``channel`` (r, g, b) of the capture file ``path`` inverted with ``scene``
    (:func:`capture_problem`'s keywords ``kw``); the reduced system of one file and scene is
    kept for its other channels and weights (the last two)."""
    from forward.periscopy import CHANNELS, read_capture

    cap = read_capture(path)
    key = (cap.provenance["sha256"], scene.ltm_hash())
    if key not in _CACHE:
        if len(_CACHE) >= 2:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = capture_system(cap, scene=scene,
                                     ltm=None if ltm is None else ltm.dense())
    return capture_problem(_CACHE[key], CHANNELS.index(channel), **kw)


def i_max_bound(A: np.ndarray, y: np.ndarray, B: np.ndarray) -> float:
    """:data:`I_MAX_FACTOR` x s_u, s_u the uniform intensity that explains the data best (the
    least squares of y ~ s_u A 1 + B c): a monitor showing one grey everywhere."""
    M = np.column_stack([A.sum(axis=1), B])
    s_u = float(np.linalg.lstsq(M, y, rcond=None)[0][0])
    if not (np.isfinite(s_u) and s_u > 0):
        raise ProblemError(f"measurements: the uniform monitor that best explains them has "
                           f"intensity {s_u:.3g} (not positive); the capture cannot bound the "
                           f"monitor's intensity")
    return I_MAX_FACTOR * s_u


def capture_problem(system: CaptureSystem, channel: int, *, lam: float = 1e-6,
                    tikhonov: str = "s0", tv_weight: float = 0.0, tv_components=("s0",),
                    constraints: str = "exact", i_max: float | None = None) -> Problem:
    """The problem of ``channel`` (0, 1, 2 = r, g, b) of the reduced ``system`` (module
    docstring): relative weights as :func:`~polnlos_opt.problem.assemble.make_problem`'s;
    ``i_max`` overrides the box's upper bound (default :func:`i_max_bound`)."""
    cap = system.capture
    if not 0 <= channel < cap.n_channels:
        raise ProblemError(f"channel: must be 0 to {cap.n_channels - 1}, got {channel}")
    y_full = cap.measurements[channel]
    given = i_max is not None
    i_max = float(i_max) if given else i_max_bound(system.A, y_full, system.B)
    scene = system.scene.with_changes(monitor={"I_max": i_max})
    choice = select_model(scene)
    truth = cap.truth_unknowns(channel)
    tf = truth_fit(system.A, y_full, truth, system.B)
    fit_sigma = residual_sigma(system, channel)
    cam = camera_noise_sigma(y_full.reshape(scene.camera.patches[::-1]))
    m, n, k = system.A.shape[0], system.A.shape[1], system.B.shape[1]
    reduced = forward.LTM(matrix=system.R, model="intensity", n_in=1, n_out=1, n_patches=n,
                          n_pixels=n, frames="exact", offset=np.zeros(n), build_seconds=0.0,
                          scene_hash=scene.ltm_hash(), info={"a_norm": system.a_norm})
    from forward.periscopy import CHANNELS

    meta = {"data": "capture", "capture": cap.provenance.get("file"),
            "capture_sha256": cap.provenance.get("sha256"), "channel": CHANNELS[channel],
            "capture_model": (system.model.label() if system.model is not None
                              else f"scene {system.scene.name}"),
            "occluder_ll": None if system.ll is None else system.ll.tolist(),
            "measurements": m, "background": "none" if scene.ambient is None else scene.ambient.fit,
            "background_parameters": k,
            "reduction": f"exact: QR of the background-projected LTM and data ({m} x {n}): "
                         f"A = R ({n} x {n}), y = Q^T P y, ls_offset = ||P y||^2 - ||Q^T P y||^2",
            "I_max_rule": f"{I_MAX_FACTOR:g} x the best uniform monitor's intensity"
                          if not given else "given", "x_true_scale": tf["scale"],
            "x_true_note": "the truth times the fitted scale of y ~ s A x_true + background "
                           "(scoring only)",
            "model_mismatch": tf["relative_residual"],
            "model_mismatch_definition": "||y - s A x_true - B c|| / ||y - mean(y)||, s and c "
                                         "fitted (the true image's explanation of the photo)",
            "noise_sigma": fit_sigma, "noise_sigma_source": "residual of the GCV-Tikhonov fit "
                                                           "(model error counted as noise)",
            "camera_noise_sigma": cam, "noise_energy": m * cam ** 2,
            "image": "ground truth of the capture", "noise": 0.0, "seed": 0}
    p = assemble_problem(scene, choice, reduced, system.Z[:, channel], lam=lam,
                         tikhonov=tikhonov, constraints=constraints, x_true=tf["scale"] * truth,
                         meta=meta, tv_weight=tv_weight, tv_components=tv_components,
                         background=False)
    import dataclasses

    return dataclasses.replace(p, ls_offset=float(system.ls_offset[channel]))


def residual_sigma(system: CaptureSystem, channel: int) -> float:
    """sqrt(RSS / (m - k - df)) of the GCV-Tikhonov fit of ``channel`` (:mod:`forward.fit`)."""
    key = ("residual_sigma", channel)
    if key not in system.info:
        from forward.fit import Spectrum, tikhonov_fit

        if "spectrum" not in system.info:  # R^T R = (P A)^T (P A)
            s2, V = np.linalg.eigh(system.R.T @ system.R)
            m, k = system.A.shape[0], system.B.shape[1]
            system.info["spectrum"] = Spectrum(np.maximum(s2[::-1], 0.0), V[:, ::-1], m - k, k)
        spec = system.info["spectrum"]
        f = tikhonov_fit(spec, system.A, system.Q, system.capture.measurements[channel])
        system.info[key] = float(np.sqrt(f["rss"] / max(spec.m_eff - f["df"], 1.0)))
    return system.info[key]


def background_fit(system: CaptureSystem, channel: int, x) -> dict:
    """The background fitted with answer x: coefficients c of B (least squares of
    y - A x on the basis) and its mean, camera units."""
    r = system.capture.measurements[channel] - system.A @ np.asarray(x, float)
    if system.B.shape[1] == 0:
        return {"coefficients": [], "mean": 0.0}
    c, *_ = np.linalg.lstsq(system.B, r, rcond=None)
    return {"coefficients": c.tolist(), "mean": float((system.B @ c).mean())}


def image_scores(x, truth, i_max: float | None = None) -> dict:
    """Scale-free scores of an image x against the truth (both (n,)): the best scale
    s = (x . t) / (x . x), ``error_after_scale`` = ||s x - t|| / ||t||, ``correlation``
    (Pearson), and with ``i_max`` the count of pixels within 1% of it (``at_upper``)."""
    x, t = np.asarray(x, float).ravel(), np.asarray(truth, float).ravel()
    xx = float(x @ x)
    s = float(x @ t) / xx if xx > 0 else 0.0
    err = float(np.linalg.norm(s * x - t) / max(np.linalg.norm(t), np.finfo(float).tiny))
    xc, tc = x - x.mean(), t - t.mean()
    den = float(np.linalg.norm(xc) * np.linalg.norm(tc))
    out = {"scale": s, "error_after_scale": err,
           "correlation": float(xc @ tc) / den if den > 0 else float("nan")}
    if i_max is not None:
        out["at_upper"] = int(np.count_nonzero(x >= 0.99 * i_max))
    return out


__all__ = ["CaptureSystem", "I_MAX_FACTOR", "background_fit", "camera_noise_sigma",
           "capture_problem", "capture_system", "check_scene_fits", "i_max_bound",
           "image_scores", "residual_sigma", "spec_problem"]
