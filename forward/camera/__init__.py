"""The camera pipeline (OpenCV): from photographs to the wall patches' Stokes values.

* :mod:`.board`: the ChArUco board, its detection, intrinsics and wall-pose fitting.
* :mod:`.calibration`: their result, the :class:`Calibration`, and its JSON file.
* :mod:`.capture`: polariser photographs read, linearised and sampled on the wall patches
  (:class:`PatchStokes`), the radiometric scale fit.
* :mod:`.synthetic`: rendered calibration shots and polariser photographs with camera noise.

Imports cv2; ``import forward`` does not import this package.
"""

from .calibration import (BoardSpec, Calibration, CalibrationError, board_pose_in_camera,
                          board_to_wall, calibrate, calibrate_intrinsics, calibration_from_camera,
                          detect_board, estimate_wall_pose, pose_looking_at, read_board_image)
from .capture import (CaptureError, PatchStokes, PolarisationCapture, fit_radiometric_scale,
                      load_polariser_images, read_image, sample_wall_patches)
from .synthetic import (PolariserPhotos, render_charuco_views, render_polariser_photos,
                        write_scene_toml)

__all__ = ["BoardSpec", "Calibration", "CalibrationError", "CaptureError", "PatchStokes",
           "PolarisationCapture", "PolariserPhotos", "board_pose_in_camera", "board_to_wall",
           "calibrate", "calibrate_intrinsics", "calibration_from_camera", "detect_board",
           "estimate_wall_pose", "fit_radiometric_scale", "load_polariser_images",
           "pose_looking_at", "read_board_image", "read_image", "render_charuco_views",
           "render_polariser_photos", "sample_wall_patches", "write_scene_toml"]
