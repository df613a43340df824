"""The same scene discretised finer or coarser: the one regridding of a scene.

:func:`regridded_scene` splits the monitor into rows x cols pixels over the same screen (the
pixel pitch scales) and, unless given, the camera's wall patches by the same factor (rounded
up), so that the physical setup is unchanged. ``polnlos ... --grid ROWS``, a benchmark
scene's ``grid``, the rank-against-grid table and the scaling studies all use it.
"""

from __future__ import annotations

import math

from .scene import Scene, SceneError


def regridded_scene(scene: Scene, rows: int | None, cols: int | None = None, *,
                    patches: tuple | int | None = None) -> Scene:
    """``scene`` with ``rows`` x ``cols`` monitor pixels over the same screen (``cols``
    None: in proportion, which must be a whole number; ``rows`` None: the monitor
    unchanged) and ``patches`` wall patches (an int: square; None: the scene's scaled by
    rows / monitor rows, rounded up). SceneError naming ``grid`` for an impossible grid."""
    mo, ca = scene.monitor, scene.camera
    changes = {}
    scale = 1.0
    if rows is not None:
        if cols is None:
            cols = rows * mo.cols / mo.rows
            if abs(cols - round(cols)) > 1e-9:
                raise SceneError(f"grid: {rows} rows would give the {mo.rows} x {mo.cols} "
                                 f"monitor {cols:g} columns; give a multiple of "
                                 f"{mo.rows // math.gcd(mo.rows, mo.cols)}")
            cols = int(round(cols))
        if rows < 1 or cols < 1:
            raise SceneError(f"grid: rows and cols must be >= 1, got {rows} x {cols}")
        pitch = mo.pixel_pitch * mo.rows / rows
        if abs(pitch * cols - mo.pixel_pitch * mo.cols) > 1e-9 * pitch * cols:
            raise SceneError(f"grid: {rows} x {cols} changes the screen's aspect ratio "
                             f"({mo.rows} x {mo.cols}); keep rows / cols")
        changes["monitor"] = {"rows": rows, "cols": cols, "pixel_pitch": pitch}
        scale = rows / mo.rows
    if patches is None and rows is not None:
        patches = tuple(int(math.ceil(p * scale - 1e-9)) for p in ca.patches)
    elif isinstance(patches, int):
        patches = (patches, patches)
    if patches is not None:
        changes["camera"] = {"patches": tuple(patches)}
    return scene.with_changes(**changes) if changes else scene
