"""Build a :class:`~polnlos_opt.problem.Problem` from a scene: LTM, truth, measurement, noise."""

from __future__ import annotations

import numpy as np

import forward
from forward.images import make_image
from forward.measure import simulate_measurement
from forward.select import select_model

from .core import Problem, ProblemError, spectral_norm, tikhonov_weights


def make_problem(scene: forward.Scene, model: str | None = None, *, image: str = "smiley",
                 noise: float = 0.0, camera_noise: bool = False, seed: int = 0, lam: float = 1e-4,
                 constraints: str = "exact", tikhonov: str = "s0", frames: str = "exact",
                 ltm: forward.LTM | None = None) -> Problem:
    """The reconstruction problem of ``scene`` showing ``image`` at the scene's black level.

    ``lam`` is relative: the stored lambda is ``lam * ||A||_2^2`` (so ``lam`` is the weight in
    the scaled problem). ``noise`` > 0 adds seeded Gaussian noise of standard deviation
    ``noise * max(s0 of y)``; ``camera_noise`` instead simulates the scene's camera (four
    polariser images, shot/read noise, quantisation: ``forward.measure``). An ambient term
    is subtracted from y (it is known from the scene). ``ltm`` reuses a built LTM.
    """
    if noise < 0 or not np.isfinite(noise):
        raise ProblemError(f"noise: must be >= 0, got {noise}")
    if lam < 0 or not np.isfinite(lam):
        raise ProblemError(f"lam: must be >= 0, got {lam}")
    choice = select_model(scene, model)
    if ltm is None:
        ltm = forward.build_ltm(scene, choice.model, frames=frames)
    elif ltm.model != choice.model or ltm.scene_hash != scene.ltm_hash():
        raise ProblemError("ltm: built for another scene or model")
    mo = scene.monitor
    img = make_image(image, mo.rows, mo.cols, black_level=mo.black_level)
    x_true = forward.true_unknowns(scene, img, choice.model)
    A = ltm.dense()
    y_clean = A @ x_true
    rng = np.random.default_rng(seed)
    if camera_noise:
        if ltm.n_out == 4:
            raise ProblemError("camera_noise: a linear-polariser camera cannot measure s3")
        y, _, _ = simulate_measurement(y_clean + ltm.offset, scene, rng, n_components=ltm.n_out)
        y = y - ltm.offset
    elif noise > 0:
        y = y_clean + rng.normal(0.0, noise * float(np.max(y_clean[0::ltm.n_out])), y_clean.shape)
    else:
        y = y_clean
    a_norm = spectral_norm(A)
    meta = {"scene": scene.name, "scene_hash": scene.content_hash(), "model": choice.model,
            "black_level": mo.black_level, "image": image, "noise": noise,
            "camera_noise": camera_noise, "seed": seed, "lam_relative": lam, "tikhonov": tikhonov,
            "frames": frames, "model_reasons": list(choice.reasons),
            "model_warnings": list(choice.warnings)}
    p = Problem(A=A, y=y, n_components=ltm.n_in, I_max=mo.I_max, rho_max=scene.rho_max,
                lam=lam * a_norm ** 2, tikhonov_diag=tikhonov_weights(ltm.n_pixels, ltm.n_in, tikhonov),
                constraints=constraints, image_shape=(mo.rows, mo.cols), x_true=x_true, meta=meta)
    p.__dict__["a_norm"] = a_norm
    return p
