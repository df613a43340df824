"""Matplotlib on the Agg backend, imported on first use (light commands start without it), and
PNGs written atomically."""

from __future__ import annotations

import os


def pyplot():
    """``matplotlib.pyplot`` with the Agg backend selected."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_png(fig, path, dpi: int) -> None:
    """``fig`` as the PNG ``path`` through ``<path>.tmp.png`` and a rename (never a half-written
    file), then closed."""
    tmp = f"{path}.tmp.png"
    fig.savefig(tmp, dpi=dpi)
    pyplot().close(fig)
    os.replace(tmp, path)
