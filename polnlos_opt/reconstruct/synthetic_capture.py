"""A complete synthetic capture folder, so the camera pipeline can be tried without a lab.

:func:`write_synthetic_capture` renders, with :mod:`forward.camera.synthetic`, what a lab
session would record for a scene and a test image, and writes it as files:

* ``scene.toml``: the scene, with the camera's intrinsics (pixels) that the photographs use;
* ``calibration/view_NN.png``: 8-bit ChArUco board shots from varied poses (intrinsics);
* ``calibration/wall.png``: the board flat on the wall, shot from the capture position;
* ``capture/pol_0.png`` ... ``pol_135.png``: 16-bit raw images of the wall through the
  polariser (the scene's angles) with the scene's camera noise (shot, read, quantisation)
  and a pedestal; ``capture/pol_dark.png``: the dark frame;
* ``white/white_0.png`` ...: the same exposure with the monitor showing full white (fits the
  radiometric scale);
* ``truth.npy`` (rows, cols) the monitor image shown (fractions of I_max, black level
  included) and ``truth.png``;
* ``manifest.json`` (every file, the board, the true radiometric scale, the commands) and
  ``README.md`` (the same for a reader, with the exact next commands).

The camera is the scene's, given a 640 x 480 sensor (by default) whose focal length makes the
wall's region of interest fill about 80% of the image; the board's squares are a tenth of
the ROI's smaller side. Nothing here is measured from the files afterwards: calibrate and
reconstruct do that.
"""

from __future__ import annotations

import json
import shlex
from pathlib import Path

import cv2
import numpy as np

import forward
from forward.camera.calibration import (BoardSpec, board_pose_in_camera, calibration_from_camera,
                                        pose_looking_at)
from forward.camera.capture import CaptureError
from forward.camera.synthetic import (render_charuco_views, render_polariser_photos,
                                      write_scene_toml)
from forward.images import make_image

__all__ = ["SyntheticCaptureError", "write_synthetic_capture", "capture_camera"]

PEDESTAL = 200  #: codes added to every pixel (a sensor's black offset)
ROI_FILL = 0.8  #: fraction of the image the ROI spans along its tighter axis
#: intrinsics shots: camera position in the board frame for a 5 cm-square board seen at f =
#: 600 px (z < 0 faces the print), and the camera's up; scaled with the board and f
VIEW_POSES = [((0.175, 0.125, -0.70), (0, -1, 0)), ((0.50, 0.10, -0.60), (0, -1, 0)),
              ((-0.15, 0.20, -0.60), (0, -1, 0)), ((0.20, 0.45, -0.60), (0, -1, 0)),
              ((0.20, -0.20, -0.65), (0, -1, 0)), ((0.40, 0.35, -0.55), (0.3, -1, 0)),
              ((0.00, -0.10, -0.60), (-0.3, -1, 0)), ((0.175, 0.125, -0.45), (1, -1, 0))]


class SyntheticCaptureError(ValueError):
    """Bad options for a synthetic capture; the message names the option."""


def capture_camera(scene: forward.Scene, width: int = 640, height: int = 480) -> tuple:
    """Intrinsics (fx, fy, cx, cy, width, height) px for ``scene``'s camera: square pixels,
    centred principal point, focal length such that the ROI spans ROI_FILL of the image."""
    cam = scene.camera
    R, t = pose_looking_at(cam.position, cam.look_at, cam.up)
    (cx0, cy0), (sx, sy) = cam.roi_center, cam.roi_size
    corners = np.array([[cx0 + a * sx / 2, cy0 + b * sy / 2, 0.0] for a in (-1, 1)
                        for b in (-1, 1)])
    pc = corners @ R.T + t
    if np.any(pc[:, 2] <= 0):
        raise SyntheticCaptureError(f"scene {scene.name!r}: the wall ROI is behind its camera")
    xn, yn = pc[:, 0] / pc[:, 2], pc[:, 1] / pc[:, 2]
    f = ROI_FILL * min(width / (2 * np.abs(xn).max()), height / (2 * np.abs(yn).max()))
    return (float(f), float(f), width / 2 - 0.5, height / 2 - 0.5, float(width), float(height))


def _board_for(scene: forward.Scene) -> tuple[BoardSpec, tuple]:
    """7 x 5 board with squares a tenth of the ROI's smaller side, centred on the ROI; and
    its top-left outer corner on the wall (m)."""
    square = round(min(scene.camera.roi_size) / 10, 4)
    board = BoardSpec(square_length=square, marker_length=round(0.75 * square, 5))
    cx, cy = scene.camera.roi_center
    return board, (cx - board.size[0] / 2, cy + board.size[1] / 2)


def _write_png(path: Path, img) -> str:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), img):
        raise CaptureError(f"{path}: could not write image")
    return str(path)


def write_synthetic_capture(out, scene="tiny", image: str = "bar", *, seed: int = 0,
                            width: int = 640, height: int = 480, lam: float) -> dict:
    """Write the capture folder ``out`` (module docstring) and return its manifest.

    ``scene``: built-in name, TOML file or Scene (its camera needs a linear polariser);
    ``image``: a test image of :func:`forward.images.make_image`; ``seed`` seeds the board
    poses' jitter and all camera noise; ``lam`` goes into the suggested reconstruct command.
    """
    out = Path(out)
    if width < 64 or height < 48:
        raise SyntheticCaptureError(f"--width/--height: at least 64 x 48 px, got {width} x {height}")
    if not isinstance(scene, forward.Scene):
        scene = forward.load_scene(scene)
    if scene.camera.polariser != "linear":
        raise SyntheticCaptureError(f"scene {scene.name!r}: camera.polariser="
                                    f"{scene.camera.polariser!r}; polariser photographs need "
                                    f"a 'linear' polariser camera")
    notes = []
    if scene.camera.intrinsics is None:
        scene = scene.with_changes(camera={"intrinsics": capture_camera(scene, width, height)})
    if scene.noise.bit_depth > 16:
        notes.append(f"the scene's {scene.noise.bit_depth}-bit ADC is recorded as 16 bits "
                     f"(what a PNG holds); scene.toml says so")
        scene = scene.with_changes(noise={"bit_depth": 16})
    mo = scene.monitor
    try:
        truth = make_image(image, mo.rows, mo.cols, black_level=mo.black_level)
    except (KeyError, ValueError) as e:
        raise SyntheticCaptureError(f"--image {image!r}: {e}") from None
    rng = np.random.default_rng(seed)
    true_cal = calibration_from_camera(scene.camera)
    K, size = true_cal.camera_matrix, true_cal.image_size
    board, origin = _board_for(scene)
    files: dict[str, str] = {}

    # calibration shots: handheld views, then the board flat on the wall
    grow = board.square_length / 0.05 * K[0, 0] / 600.0
    centre = np.array([board.size[0] / 2, board.size[1] / 2, 0.0])
    poses = [pose_looking_at(np.asarray(pos) * grow,
                             centre + rng.normal(0, 0.03 * grow, 3) * [1, 1, 0], up)
             for pos, up in VIEW_POSES]
    views = render_charuco_views(board, K, size, poses, blur_sigma=0.5, noise_std=1.0, rng=rng)
    for i, v in enumerate(views):
        files[f"calibration/view_{i + 1:02d}.png"] = _write_png(
            out / "calibration" / f"view_{i + 1:02d}.png", v)
    R_bc, t_bc = board_pose_in_camera(true_cal.rotation, true_cal.tvec, origin)
    wall = render_charuco_views(board, K, size, [(R_bc, t_bc)], blur_sigma=0.5, noise_std=1.0,
                                rng=rng)[0]
    files["calibration/wall.png"] = _write_png(out / "calibration" / "wall.png", wall)

    # polariser photographs of the wall: the hidden image, then the monitor full white
    ltm = forward.build_ltm(scene, "linear")
    x_true = forward.true_unknowns(scene, truth, "linear")
    photos = render_polariser_photos(scene, true_cal, x_true, None, rng, pedestal=PEDESTAL,
                                     ltm=ltm)
    for key, p in photos.write(out / "capture", prefix="pol").items():
        files[f"capture/{p.name}"] = str(p)
    white = render_polariser_photos(scene, true_cal,
                                    forward.true_unknowns(scene, np.ones_like(truth), "linear"),
                                    None, rng, pedestal=PEDESTAL, gain=photos.gain, ltm=ltm)
    for a, img in zip(white.angles_deg, white.images):
        files[f"white/white_{a:g}.png"] = _write_png(out / "white" / f"white_{a:g}.png", img)

    np.save(out / "truth.npy", truth)
    files["truth.npy"] = str(out / "truth.npy")
    big = np.kron(np.clip(np.rint(255 * truth), 0, 255).astype(np.uint8),
                  np.ones((max(1, 240 // max(truth.shape)),) * 2, np.uint8))
    files["truth.png"] = _write_png(out / "truth.png", big)
    files["scene.toml"] = str(write_scene_toml(scene, out / "scene.toml"))

    angles = [f"{a:g}" for a in photos.angles_deg]
    commands = _commands(out, board, origin, angles, lam)
    manifest = {
        "format": "polnlos synthetic capture", "version": 1,
        "scene": scene.name, "scene_hash": scene.content_hash(), "image": image, "seed": seed,
        "intrinsics": list(scene.camera.intrinsics),
        "board": {"squares": [board.squares_x, board.squares_y],
                  "square_length_m": board.square_length,
                  "marker_length_m": board.marker_length, "dictionary": board.dictionary,
                  "origin_on_wall_m": list(origin)},
        "polariser_angles_deg": list(photos.angles_deg),
        "radiometric_scale_true": photos.radiometric_scale, "gain_e_per_radiance": photos.gain,
        "max_code": photos.max_code, "pedestal": photos.pedestal,
        "noise": {"full_well": scene.noise.full_well, "read_noise": scene.noise.read_noise,
                  "bit_depth": scene.noise.bit_depth, "exposure": scene.noise.exposure},
        "notes": notes,
        "files": {k: _describe(k) for k in sorted(files)},
        "commands": commands,
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2))
    (out / "README.md").write_text(_readme(manifest))
    return manifest


def _describe(name: str) -> str:
    if name.startswith("calibration/view_"):
        return "ChArUco board shot from a handheld pose (8-bit grey): camera intrinsics"
    if name == "calibration/wall.png":
        return "ChArUco board flat on the wall, from the capture position: the wall pose"
    if name == "capture/pol_dark.png":
        return "dark frame: lens capped, same exposure (pedestal and read noise)"
    if name.startswith("capture/pol_"):
        return (f"wall through the polariser at {name[len('capture/pol_'):-4]} deg, raw "
                f"16-bit codes with camera noise")
    if name.startswith("white/"):
        return (f"wall through the polariser at {name[len('white/white_'):-4]} deg with the "
                f"monitor showing full white (same exposure): radiometric scale")
    return {"truth.npy": "the image the monitor showed, (rows, cols) fractions of I_max: "
                         "only for scoring the reconstruction",
            "truth.png": "the same, as a picture",
            "scene.toml": "the scene (geometry, wall, monitor, camera with intrinsics, noise)"
            }[name]


def _commands(out: Path, board: BoardSpec, origin, angles, lam: float) -> list[str]:
    d = shlex.quote(str(out))
    q = lambda rel: f"{d}/{rel}"  # noqa: E731
    calibrate = (f"polnlos calibrate --views {d}/calibration/view_*.png --wall-image "
                 f"{q('calibration/wall.png')} --board-origin {origin[0]:g} {origin[1]:g} "
                 f"--squares {board.squares_x} {board.squares_y} --square-length "
                 f"{board.square_length:g} --marker-length {board.marker_length:g} "
                 f"--output {q('calibration.json')}")
    reconstruct = (f"polnlos reconstruct --scene {q('scene.toml')} --calibration "
                   f"{q('calibration.json')} --images "
                   + " ".join(q(f"capture/pol_{a}.png") for a in angles)
                   + f" --dark {q('capture/pol_dark.png')} --white-images "
                   + " ".join(q(f"white/white_{a}.png") for a in angles)
                   + f" --truth {q('truth.npy')} --lam {lam:g} --out {q('reconstruction')}")
    return [calibrate, reconstruct]


def _readme(m: dict) -> str:
    lines = [f"# Synthetic capture: scene `{m['scene']}`, image `{m['image']}`, seed {m['seed']}",
             "", "Rendered by `polnlos synth-capture` from the forward model (no lab): what a "
             "camera would record, with the scene's camera noise (full well "
             f"{m['noise']['full_well']:g} e-, read noise {m['noise']['read_noise']:g} e-, "
             f"{m['noise']['bit_depth']}-bit ADC, pedestal {m['pedestal']} codes)."
             + "".join(f" Note: {n}." for n in m["notes"]), "", "## Files", ""]
    lines += [f"- `{k}`: {v}" for k, v in m["files"].items()]
    b = m["board"]
    lines += ["", f"Board: {b['squares'][0]} x {b['squares'][1]} squares of "
                  f"{b['square_length_m']:g} m, {b['marker_length_m']:g} m {b['dictionary']} "
                  f"markers; on the wall its top-left outer corner is at "
                  f"({b['origin_on_wall_m'][0]:g}, {b['origin_on_wall_m'][1]:g}) m. True "
                  f"radiometric scale {m['radiometric_scale_true']:.6g} linear units per "
                  f"radiance unit (the white images fit it; `--scale` would give it).", "",
              "## Next commands", "", "```sh"] + m["commands"] + ["```", "",
              "`calibrate` writes `calibration.json` (intrinsics, distortion, wall pose); "
              "`reconstruct` prints the reconstruction report, including the relative error "
              "and PSNR against `truth.npy`, and writes `reconstruction/` (x.npy, "
              "reconstruction.png, report.md, report.json).", ""]
    return "\n".join(lines)
