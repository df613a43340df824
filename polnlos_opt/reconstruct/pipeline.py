"""From photographs to a reconstruction: scene + calibration + four polariser images -> x.

Steps (:func:`reconstruct`):

1. Load the scene (:func:`forward.load_scene`), the calibration (:class:`forward.camera.calibration.
   Calibration`) and the polariser images (:mod:`forward.camera.capture`: linearised, saturated pixels
   masked, Stokes images per eq 4.1, sampled on the scene's wall patches with noise estimates).
2. Convert to the LTM's radiance units with the radiometric scale ``k`` (linear image units per
   radiance unit): from ``scale=``, else fitted to a reference capture with the monitor
   showing full white (``white_images=``: ``k`` = least-squares ratio of the measured to the
   predicted patch Stokes), else the calibration's ``radiometric_scale``; without any of them
   the path stops with an error (the answer would be wrong by an unknown factor). The scene's
   ambient term is subtracted: ``y = values / k - C``.
3. Rows of masked patches (outside the image, saturated) are removed from A and y and
   reported; more than ``max_masked_fraction`` masked patches stop the path.
4. The problem follows :func:`polnlos_opt.problem.assemble.make_problem`'s conventions: rows patch
   by patch (s0, s1, s2), unknowns pixel by pixel, ``lam`` relative (stored lambda = lam *
   ||A||_2^2 of the kept rows), Tikhonov on s0 only (eq 3.13), constraints "exact" by default.
5. :func:`polnlos_opt.solvers.run` (default backend ``clarabel``), then the report: calibration
   reprojection errors, pose agreement between calibration and scene, masked fraction and
   reasons, radiometric scale and its source, solver status, residual ``||A x - y|| / ||y||``
   and the residual in units of the estimated noise.

With ``out=`` it writes ``x.npy``, ``reconstruction.png`` (s0 / I_max on 0..255, nearest-
neighbour enlarged to at least 240 px), ``patches.npz``, ``report.json`` and ``report.md``.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

import forward
from forward.camera.calibration import Calibration
from forward.camera.capture import (CaptureError, PatchStokes, PolarisationCapture, fit_radiometric_scale,
                             load_polariser_images, read_image, sample_wall_patches)
from forward.select import select_model

from .. import backends as solvers
from ..problem import Problem, ProblemError
from ..problem.assemble import assemble_problem
from ..problem.jsonsafe import json_safe
from ..problem.regularisation import build_weight, problem_arguments, settle_weight
from ..solvers.base import Result, SolverOptions
from ..solvers.weight_search import WeightSearch

__all__ = ["Reconstruction", "reconstruct", "default_max_code", "format_report", "write_outputs",
           "POSE_TOLERANCES"]

#: calibration vs scene camera disagreement that triggers a warning (m, deg, deg)
POSE_TOLERANCES = {"position_error_m": 0.02, "rotation_error_deg": 2.0, "x_axis_roll_deg": 1.0}
PNG_MIN_SIZE = 240


@dataclass
class Reconstruction:
    """Everything one run produced; ``report`` is JSON-serialisable."""

    scene: forward.Scene
    calibration: Calibration
    capture: PolarisationCapture
    patches: PatchStokes
    problem: Problem
    result: Result
    kept_patches: np.ndarray  #: indices of the patches whose rows are in the problem
    report: dict
    files: dict = field(default_factory=dict)

    @property
    def x(self) -> np.ndarray:
        return self.result.x

    def image(self) -> np.ndarray:
        """Reconstructed s0 image (rows, cols), radiance units."""
        return self.problem.image(self.x) if np.all(np.isfinite(self.x)) else np.full(
            self.problem.image_shape, np.nan)


def default_max_code(raw: np.ndarray, scene: forward.Scene) -> int:
    """Full-scale code: ``2**bit_depth - 1`` of the scene's sensor if the file holds that many
    bits (raw 12/14-bit data in 16-bit files), else the container's full scale."""
    container_bits = 8 if raw.dtype == np.uint8 else 16
    return 2 ** min(int(scene.noise.bit_depth), container_bits) - 1


def _load_images(paths, role: str):
    arrays, names = [], []
    for p in paths:
        if isinstance(p, (str, Path)):
            arrays.append(read_image(p, role))
            names.append(str(p))
        else:
            arrays.append(np.asarray(p))
            names.append(f"{role} (array)")
    return arrays, names


def _capture(paths, dark, scene, max_code, saturation_level, gamma, role):
    arrays, names = _load_images(paths, role)
    if not arrays:
        raise CaptureError(f"{role}: no images given")
    dark_arr = None
    if dark is not None:
        dark_arr = read_image(dark, "dark frame") if isinstance(dark, (str, Path)) else dark
    mc = max_code if max_code is not None else default_max_code(np.asarray(arrays[0]), scene)
    return load_polariser_images(arrays, dark_arr, angles_deg=scene.camera.polariser_angles_deg,
                                 max_code=mc, saturation_level=saturation_level, gamma=gamma,
                                 names=names,
                                 dark_name=str(dark) if isinstance(dark, (str, Path)) else None)


def _rows(kept: np.ndarray, n_out: int) -> np.ndarray:
    return (kept[:, None] * n_out + np.arange(n_out)[None, :]).ravel()


def reconstruct(scene, calibration, images, *, dark=None, backend: str = "clarabel",
                lam: float = 1e-4, out=None, scale: float | None = None, white_images=None,
                model: str | None = None, constraints: str = "exact", frames: str = "exact",
                max_code: int | None = None, saturation_level: int | None = None,
                gamma: float = 1.0, samples_per_patch: int | None = None,
                edge_margin_px: float = 1.5, min_valid_fraction: float = 0.5,
                max_masked_fraction: float = 0.5, camera_from_calibration: bool = False,
                options: SolverOptions | None = None, x_true=None,
                regulariser: str = "tikhonov", weight=None, tv_lam: float | None = None,
                weight_grid=None, tier: str = "low") -> Reconstruction:
    """Run the whole path (module docstring). ``scene``/``calibration``: objects or files.

    ``images``: the polariser images (paths or raw arrays) in the order of
    ``scene.camera.polariser_angles_deg``; ``camera_from_calibration`` builds the LTM with the
    calibrated camera pose and intrinsics instead of the scene's; ``x_true`` (optional,
    synthetic captures) adds image metrics (relative error, PSNR) to the report: the model's
    unknown vector, or the monitor image (rows, cols) in fractions of I_max. Bad input raises a ValueError subclass
    naming the problem; a solver failure is a recorded status. ``regulariser`` and ``weight``
    (a relative number or a rule, :mod:`polnlos_opt.problem.regularisation`; default: ``lam``)
    choose the regulariser; a rule is evaluated on the photographs' problem (``oracle`` only
    with ``x_true``), ``tv_lam`` is the Tikhonov term beside TV. The answer is checked
    independently at ``tier`` (:func:`polnlos_opt.problem.check.answer_verdict`: its own
    certified gap and violation; ``report["solver"]["verified"]``), never by the backend's
    claim.
    """
    t_start = time.perf_counter()
    if not (np.isfinite(lam) and lam >= 0):
        raise ProblemError(f"lam: must be >= 0, got {lam!r}")
    if not 0 <= max_masked_fraction < 1:
        raise ValueError(f"max_masked_fraction: must be in [0, 1), got {max_masked_fraction!r}")
    scene_src = str(scene) if isinstance(scene, (str, Path)) else None
    if not isinstance(scene, forward.Scene):
        scene = forward.load_scene(scene)
    cal_src = str(calibration) if isinstance(calibration, (str, Path)) else None
    if not isinstance(calibration, Calibration):
        calibration = Calibration.load(calibration)
    if scene.camera.polariser != "linear":
        raise ValueError(f"scene camera.polariser={scene.camera.polariser!r}: the polariser-image "
                         f"path needs a 'linear' polariser camera")
    warnings: list[str] = []
    pose = calibration.compare_camera(scene.camera)
    if camera_from_calibration:
        scene = scene.with_changes(camera=calibration.scene_camera_changes())
    else:
        for key, tol in POSE_TOLERANCES.items():
            if abs(pose[key]) > tol:
                warnings.append(f"calibrated camera differs from the scene's: {key} = "
                                f"{pose[key]:.3g} (> {tol}); the LTM uses the scene's camera "
                                f"(use camera_from_calibration to build it from the calibration)")
    choice = select_model(scene, model)
    if choice.n_out not in (1, 3):
        raise ValueError(f"model {choice.model!r}: needs s3, which a linear-polariser camera "
                         f"never measures")
    warnings += list(choice.warnings)

    def sampled(paths, role):
        """The capture of ``paths`` and its wall patches."""
        c = _capture(paths, dark, scene, max_code, saturation_level, gamma, role)
        return c, sample_wall_patches(c, calibration, scene.camera,
                                      samples_per_patch=samples_per_patch,
                                      edge_margin_px=edge_margin_px,
                                      min_valid_fraction=min_valid_fraction)

    cap, patches = sampled(images, "polariser image")
    warnings += cap.warnings
    summ = patches.summary()
    if patches.masked_fraction > max_masked_fraction:
        raise CaptureError(
            f"{summ['n_patches'] - summ['n_valid']} of {summ['n_patches']} wall patches masked "
            f"({100 * patches.masked_fraction:.0f}% > {100 * max_masked_fraction:.0f}%; reasons "
            f"{summ['reasons']}); saturated pixel fraction "
            f"{100 * cap.info['saturated_pixel_fraction']:.1f}%: reduce the exposure, or check "
            f"that the ROI lies inside the image")
    if patches.masked_fraction > 0:
        warnings.append(f"{summ['n_patches'] - summ['n_valid']} of {summ['n_patches']} wall "
                        f"patches masked and their rows dropped: {summ['reasons']}")

    ltm = forward.build_ltm(scene, choice.model, frames=frames)
    A_full = ltm.dense()
    scale_info: dict
    mo = scene.monitor
    if scale is not None:
        if not (np.isfinite(scale) and scale > 0):
            raise ValueError(f"scale: must be > 0, got {scale!r}")
        scale_info = {"scale": float(scale), "source": "given"}
    elif white_images is not None:
        _, wpatch = sampled(white_images, "white image")
        x_white = forward.true_unknowns(scene, np.ones((mo.rows, mo.cols)), choice.model)
        k, fit = fit_radiometric_scale(wpatch, A_full @ x_white + ltm.offset, ltm.n_out)
        scale_info = {"source": "white reference capture", **fit,
                      "white_masked_fraction": wpatch.masked_fraction}
        if fit["relative_residual"] > 0.05:
            warnings.append(f"white reference fits the model's prediction only to "
                            f"{100 * fit['relative_residual']:.1f}% (scene geometry or wall "
                            f"parameters may be off)")
    elif calibration.radiometric_scale is not None:
        scale_info = {"scale": float(calibration.radiometric_scale), "source": "calibration file"}
    else:
        raise ValueError("radiometric scale unknown: pass scale= (linear image units per radiance "
                         "unit), white_images= (a capture of the monitor showing full white), or "
                         "store radiometric_scale in the calibration file")
    k = scale_info["scale"]

    kept = np.flatnonzero(patches.valid)
    n_out = ltm.n_out
    meas = patches.values[:, :n_out] / k
    std = patches.std[:, :n_out] / k
    y_all = meas.reshape(-1) - ltm.offset
    rows = _rows(kept, n_out)
    y = y_all[rows]
    if x_true is not None:
        x_true = np.asarray(x_true, float)
        if x_true.shape == (mo.rows, mo.cols):
            x_true = forward.true_unknowns(scene, x_true, choice.model)
        elif x_true.shape != (A_full.shape[1],):
            raise ValueError(f"truth: expected the monitor image ({mo.rows}, {mo.cols}) or "
                             f"the {choice.model} model's unknowns ({A_full.shape[1]},), got "
                             f"shape {x_true.shape}")
    weight = lam if weight is None else weight
    base = assemble_problem(scene, choice, ltm, y, constraints=constraints, rows=rows,
                            x_true=x_true, noise_std=std.reshape(-1)[rows],
                            meta={"source": "photographs", "kept_patches": kept.tolist()},
                            **problem_arguments(regulariser, build_weight(
                                regulariser, weight, weight_grid), lam=tv_lam))
    guard = min(30.0, options.time_limit if options is not None else 30.0)
    problem = settle_weight(base, regulariser, weight, weight_grid,
                            lambda kind: WeightSearch(kind, time_limit=guard))
    lam = problem.meta["lam_relative"]
    A, a_norm = problem.A, problem.a_norm
    result = solvers.run(problem, backend, options)

    x = result.x
    finite = bool(np.all(np.isfinite(x)))
    solved = {"backend": backend, "status": result.status, "message": result.message,
              "verified": False, "verdict": "failed", "tier": tier,
              "verdict_reason": "no finite answer to check",
              "iterations": result.iterations, "solve_seconds": result.solve_seconds,
              "build_seconds": result.build_seconds}
    if finite:
        from ..problem.check import answer_verdict

        r = A @ x - y
        ystd = std.reshape(-1)[rows]
        solved.update(problem.evaluate(x))
        check = answer_verdict(problem, x, result.status, tier,
                               tv_dual=result.info.get("tv_dual"),
                               dual_point=result.info.get("dual_point"))
        solved.update(verified=check["verified"], verdict=check["result"],
                      verdict_reason=check["reason"], tier=tier,
                      certified_gap=check["certified_gap"], relative_gap=check["relative_gap"])
        solved["residual_relative"] = float(np.linalg.norm(r) / max(np.linalg.norm(y), 1e-300))
        solved["residual_over_noise_rms"] = float(np.sqrt(np.mean((r / ystd) ** 2)))
        if solved["residual_over_noise_rms"] > 3:
            warnings.append(f"the fit leaves residuals of {solved['residual_over_noise_rms']:.3g} "
                            f"times the estimated noise: regularisation too strong (lam) or a "
                            f"model mismatch (geometry, wall parameters, radiometric scale)")
    else:
        warnings.append(f"solver {backend} returned no solution (status {result.status}: "
                        f"{result.message})")
    report = {
        "scene": {"name": scene.name, "source": scene_src, "hash": scene.content_hash(),
                  "model": choice.model, "model_reasons": list(choice.reasons),
                  "camera_from_calibration": camera_from_calibration},
        "calibration": {"source": cal_src,
                        "intrinsics_rms_px": calibration.rms_intrinsics,
                        "wall_pose_rms_px": calibration.rms_wall_pose,
                        "n_views": calibration.n_views,
                        "camera_position_m": calibration.camera_position.tolist(),
                        "pose_vs_scene": pose},
        "capture": dict(cap.info, images=cap.names, angles_deg=list(cap.angles_deg)),
        "patches": summ,
        "radiometric_scale": scale_info,
        "problem": {"rows": problem.m, "rows_total": int(A_full.shape[0]), "unknowns": problem.n,
                    "rows_dropped": int(A_full.shape[0] - problem.m), "lam_relative": lam,
                    "lam": problem.lam, "a_norm": a_norm, "constraints": constraints,
                    "I_max": mo.I_max, "rho_max": scene.rho_max,
                    "regulariser": regulariser, "tv_weight": problem.tv_weight,
                    "weight_rule": problem.meta.get("weight_rule"),
                    "weight_relative": problem.meta.get("weight_relative"),
                    "weight_rule_seconds": problem.meta.get("weight_rule_seconds"),
                    "rule": problem.meta.get("weight_rule_curve")},
        "solver": solved,
        "warnings": warnings,
        "seconds": time.perf_counter() - t_start,
    }
    rec = Reconstruction(scene=scene, calibration=calibration, capture=cap, patches=patches,
                         problem=problem, result=result, kept_patches=kept, report=report)
    if out is not None:
        rec.files = write_outputs(rec, out)
    return rec


def write_outputs(rec: Reconstruction, out) -> dict:
    """Write x.npy, reconstruction.png, patches.npz, report.json (listing them) and report.md."""
    d = Path(out)
    d.mkdir(parents=True, exist_ok=True)
    files = {"x.npy": d / "x.npy", "patches.npz": d / "patches.npz",
             "report.json": d / "report.json", "report.md": d / "report.md"}
    np.save(files["x.npy"], rec.x)
    p = rec.patches
    np.savez(files["patches.npz"], values=p.values, std=p.std, count=p.count, n_eff=p.n_eff,
             valid=p.valid, reason=p.reason.astype(str), kept=rec.kept_patches)
    img = rec.image()
    if np.all(np.isfinite(img)):
        u8 = np.clip(np.rint(255 * img / rec.problem.I_max), 0, 255).astype(np.uint8)
        f = max(1, -(-PNG_MIN_SIZE // max(u8.shape)))
        u8 = np.kron(u8, np.ones((f, f), np.uint8))
        files["reconstruction.png"] = d / "reconstruction.png"
        if not cv2.imwrite(str(files["reconstruction.png"]), u8):
            raise OSError(f"{files['reconstruction.png']}: could not write image")
    rec.report["files"] = {k: str(v) for k, v in files.items()}
    files["report.json"].write_text(json.dumps(json_safe(rec.report), indent=2))
    files["report.md"].write_text(format_report(rec.report))
    return files


def format_report(rep: dict) -> str:
    """Markdown summary of a reconstruction report."""
    s, c, pa, sol = rep["scene"], rep["calibration"], rep["patches"], rep["solver"]
    cap, pr, sc = rep["capture"], rep["problem"], rep["radiometric_scale"]

    def f(v, fmt=".3g"):
        missing = v is None or (isinstance(v, float) and not np.isfinite(v))
        return "n/a" if missing else format(v, fmt)
    lines = [
        f"# Reconstruction of scene `{s['name']}` ({s['hash']})", "",
        f"- model: {s['model']}; LTM camera from "
        f"{'the calibration' if s['camera_from_calibration'] else 'the scene'}",
        f"- calibration: reprojection RMS {f(c['intrinsics_rms_px'])} px (intrinsics, "
        f"{c['n_views']} views), {f(c['wall_pose_rms_px'])} px (wall pose); camera vs scene: "
        f"{f(c['pose_vs_scene']['position_error_m'])} m, "
        f"{f(c['pose_vs_scene']['rotation_error_deg'])} deg",
        f"- images: {cap['image_size'][0]} x {cap['image_size'][1]} {cap['dtype']}, max code "
        f"{cap['max_code']}, gamma {cap['gamma']}, dark frame {cap['dark_frame'] or 'none'}; "
        f"saturated pixels {100 * cap['saturated_pixel_fraction']:.2f}%",
        f"- wall patches: {pa['n_valid']} of {pa['n_patches']} used (masked "
        f"{100 * pa['masked_fraction']:.1f}%: {pa['reasons']}), {pa['samples_per_patch']}^2 "
        f"samples per patch, median footprint {f(pa['median_footprint_px'])} px",
        f"- radiometric scale {f(sc['scale'])} ({sc['source']})",
        f"- problem: {pr['rows']} rows ({pr['rows_dropped']} dropped) x {pr['unknowns']} unknowns, "
        f"lam {f(pr['lam_relative'])} x ||A||^2, constraints {pr['constraints']}",
        f"- solver {sol['backend']}: status {sol['status']}, objective {f(sol.get('objective'))}, "
        f"max violation {f(sol.get('max_violation'))}, residual ||Ax-y||/||y|| "
        f"{f(sol.get('residual_relative'))}, residual / noise (rms) "
        f"{f(sol.get('residual_over_noise_rms'))}",
    ]
    lines.append(f"- verdict: {sol.get('verdict_reason', 'not checked')}")
    if sol.get("relative_error") is not None and np.isfinite(sol.get("relative_error", np.nan)):
        lines.append(f"- against the truth: relative error {f(sol['relative_error'])}, PSNR "
                     f"{f(sol['psnr'], '.2f')} dB")
    if rep["warnings"]:
        lines += ["", "## Warnings", ""] + [f"- {w}" for w in rep["warnings"]]
    return "\n".join(lines) + "\n"

