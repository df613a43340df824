"""Procedurally generated test images for the hidden monitor (thesis test-image kinds).

Every image is drawn from shapes defined in normalised coordinates, so it scales to any
size without downloads or data files:

* ``u`` runs from -1 at the left edge to +1 at the right edge (along the columns),
* ``v`` runs from +1 at the top edge to -1 at the bottom edge (row 0 is the top row),

matching the monitor-pixel ordering of :mod:`forward.scene` (row 0 at the top, column 0
at the left as seen by a viewer). A pixel belongs to a shape when its *centre* lies inside
it: edges are hard, with no anti-aliasing, so an exact-black background stays exactly at
the black level. Non-square images stretch the shapes with the aspect ratio.

Content ``c`` in [0, 1] is mapped to monitor intensity ``black_level + (1 - black_level) c``
(fraction of ``I_max``), so black pixels sit exactly at the monitor's black level. Grey
images are the Rec. 709 luminance ``0.2126 R + 0.7152 G + 0.0722 B`` of the colour ones.

Images (:data:`IMAGE_NAMES`):

``smiley``
    The thesis's "modified smiley": a uniform dark-grey face disk with white eyes and a
    white grin reaching the rim, which splits the face into two large uniform dark-grey
    regions; exact-black background. Neutral grey (R = G = B).
``coin``
    8-bit-art-like gold coin: dark outer ring, gold body, a shaded centre and a small
    highlight, lit from above by a banded top-to-bottom gradient, on black.
``candy``
    Wrapped candy: yellow round centre with twisted, striped pink wrapper ends left and
    right, on black.
``pumpkin``
    Angry jack-o'-lantern: ribbed orange body, black slanted triangular eyes and a jagged
    mouth, green stem, on a purple top-to-bottom gradient background.
``checker``
    Checkerboard of square blocks of ``max(2, min(rows, cols) // 8)`` pixels, top-left
    block white. Neutral grey.
``bar``
    One white vertical bar on black, ``max(1, round(cols / 8))`` columns wide (one more
    when needed to centre it exactly). Neutral grey.
"""

from __future__ import annotations

import numbers

import numpy as np

IMAGE_NAMES = ("smiley", "coin", "candy", "pumpkin", "checker", "bar")

LUMA = np.array([0.2126, 0.7152, 0.0722])  #: Rec. 709 luminance weights of (R, G, B)

BLACK = (0.0, 0.0, 0.0)
WHITE = (1.0, 1.0, 1.0)


def _grid(rows: int, cols: int) -> tuple[np.ndarray, np.ndarray]:
    """Normalised pixel-centre coordinates ``(u, v)``, each shape (rows, cols)."""
    u = -1.0 + (2.0 * np.arange(cols) + 1.0) / cols
    v = 1.0 - (2.0 * np.arange(rows) + 1.0) / rows
    return np.meshgrid(u, v)


def _canvas(rows: int, cols: int, colour=BLACK) -> np.ndarray:
    """Image of one colour, shape (rows, cols, 3)."""
    return np.broadcast_to(np.asarray(colour, float), (rows, cols, 3)).copy()


def _paint(img: np.ndarray, mask: np.ndarray, colour) -> None:
    """Set the pixels of ``img`` selected by ``mask`` (rows, cols) to ``colour`` (3,)."""
    img[mask] = np.asarray(colour, float)


def _ellipse(u, v, cu, cv, au, av=None) -> np.ndarray:
    """Pixels inside the ellipse centred (cu, cv) with semi-axes (au, av); av defaults to au."""
    av = au if av is None else av
    return ((u - cu) / au) ** 2 + ((v - cv) / av) ** 2 < 1.0


def _triangle(u, v, a, b, c) -> np.ndarray:
    """Pixels inside the triangle with vertices a, b, c (each (u, v)), either orientation."""

    def side(p, q):
        return (q[0] - p[0]) * (v - p[1]) - (q[1] - p[1]) * (u - p[0])

    s1, s2, s3 = side(a, b), side(b, c), side(c, a)
    return ((s1 >= 0) & (s2 >= 0) & (s3 >= 0)) | ((s1 <= 0) & (s2 <= 0) & (s3 <= 0))


def _zigzag(x, period: float, amplitude: float) -> np.ndarray:
    """Triangle wave in [0, amplitude] with the given period, peaks at x = period / 2."""
    phase = np.mod(x / period, 1.0)
    return amplitude * (1.0 - np.abs(2.0 * phase - 1.0))


def _smiley(rows: int, cols: int) -> np.ndarray:
    u, v = _grid(rows, cols)
    img = _canvas(rows, cols)
    face = _ellipse(u, v, 0.0, 0.0, 0.85)
    _paint(img, face, (0.3, 0.3, 0.3))
    for cu in (-0.32, 0.32):
        _paint(img, _ellipse(u, v, cu, 0.38, 0.15), WHITE)
    radius = np.hypot(u, v - 0.6)
    grin = face & (v < 0.6) & (radius > 0.9) & (radius < 1.1)
    _paint(img, grin, WHITE)
    return img


def _coin(rows: int, cols: int) -> np.ndarray:
    u, v = _grid(rows, cols)
    img = _canvas(rows, cols)
    _paint(img, _ellipse(u, v, 0.0, 0.0, 0.9), (0.72, 0.45, 0.05))
    _paint(img, _ellipse(u, v, 0.0, 0.0, 0.72), (1.0, 0.82, 0.2))
    _paint(img, _ellipse(u, v, 0.0, 0.0, 0.22, 0.45), (0.85, 0.6, 0.08))
    _paint(img, _ellipse(u, v, -0.35, 0.38, 0.09, 0.14), (1.0, 1.0, 0.85))
    light = 1.0 - 0.08 * np.floor(np.clip((1.0 - v) * 3.0, 0.0, 5.0))
    return img * light[..., None]


def _candy(rows: int, cols: int) -> np.ndarray:
    u, v = _grid(rows, cols)
    au = np.abs(u)
    img = _canvas(rows, cols)
    half_width = 0.08 + 0.85 * (au - 0.5)
    rim = 0.92 - _zigzag(v, 0.18, 0.08)
    wrapper = (au > 0.45) & (au < rim) & (np.abs(v) < half_width)
    stripes = np.mod(np.floor((v + np.sign(u) * 0.6 * u) / 0.12), 2) == 0
    _paint(img, wrapper, (0.95, 0.35, 0.6))
    _paint(img, wrapper & stripes, (0.7, 0.12, 0.4))
    _paint(img, (au < 0.56) & (np.abs(v) < 0.1), (0.6, 0.1, 0.35))
    _paint(img, _ellipse(u, v, 0.0, 0.0, 0.46), (1.0, 0.85, 0.1))
    _paint(img, _ellipse(u, v, -0.15, 0.17, 0.12, 0.08), (1.0, 1.0, 0.7))
    return img


def _pumpkin(rows: int, cols: int) -> np.ndarray:
    u, v = _grid(rows, cols)
    t = (1.0 - v[..., None]) / 2.0
    img = (1.0 - t) * np.array([0.4, 0.15, 0.5]) + t * np.array([0.08, 0.03, 0.15])
    _paint(img, _triangle(u, v, (-0.1, 0.45), (0.1, 0.45), (0.05, 0.85)), (0.2, 0.55, 0.1))
    _paint(img, _triangle(u, v, (-0.1, 0.45), (0.05, 0.85), (-0.12, 0.85)), (0.2, 0.55, 0.1))
    for cu in (-0.38, 0.38):
        _paint(img, _ellipse(u, v, cu, -0.1, 0.5, 0.62), (0.82, 0.36, 0.02))
    _paint(img, _ellipse(u, v, 0.0, -0.1, 0.48, 0.68), (1.0, 0.52, 0.05))
    for s in (-1.0, 1.0):
        eye = _triangle(u, v, (s * 0.62, 0.28), (s * 0.14, 0.1), (s * 0.42, -0.05))
        _paint(img, eye, BLACK)
    top = -0.3 - 0.12 * u**2 - _zigzag(u + 0.1, 0.2, 0.1)
    bottom = -0.62 + 0.3 * u**2 + _zigzag(u, 0.2, 0.08)
    _paint(img, (np.abs(u) < 0.62) & (v < top) & (v > bottom), BLACK)
    return img


def _checker(rows: int, cols: int) -> np.ndarray:
    block = max(2, min(rows, cols) // 8)
    r, c = np.indices((rows, cols))
    white = (r // block + c // block) % 2 == 0
    img = _canvas(rows, cols)
    _paint(img, white, WHITE)
    return img


def _bar(rows: int, cols: int) -> np.ndarray:
    width = max(1, round(cols / 8))
    width += (cols - width) % 2
    start = (cols - width) // 2
    img = _canvas(rows, cols)
    img[:, start:start + width] = WHITE
    return img


_PAINTERS = {
    "smiley": _smiley,
    "coin": _coin,
    "candy": _candy,
    "pumpkin": _pumpkin,
    "checker": _checker,
    "bar": _bar,
}


def _check_size(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise ValueError(f"{name}: must be an integer >= 1, got {value!r}")
    return int(value)


def make_image(name: str, rows: int, cols: int | None = None, *,
               black_level: float = 0.0, rgb: bool = False) -> np.ndarray:
    """Test image ``name`` as monitor intensities (fractions of ``I_max``).

    Returns float64 in [black_level, 1] of shape (rows, cols), or (rows, cols, 3) RGB when
    ``rgb`` is true; ``cols`` defaults to ``rows``. Content ``c`` in [0, 1] becomes
    ``black_level + (1 - black_level) * c``, so exact-black content is exactly
    ``black_level``. The grey image is the luminance of the RGB one.
    """
    if name not in _PAINTERS:
        raise ValueError(f"unknown image {name!r}; valid names: {', '.join(IMAGE_NAMES)}")
    rows = _check_size(rows, "rows")
    cols = rows if cols is None else _check_size(cols, "cols")
    if (isinstance(black_level, bool) or not isinstance(black_level, numbers.Real)
            or not 0.0 <= black_level < 1.0):
        raise ValueError(f"black_level: must be a number in [0, 1), got {black_level!r}")
    content = _PAINTERS[name](rows, cols)
    if not rgb:
        content = content @ LUMA
    content = np.clip(content, 0.0, 1.0)
    black_level = float(black_level)
    return np.clip(black_level + (1.0 - black_level) * content, black_level, 1.0)
