"""Output files written atomically (a temporary file, then a rename: never a half-written
file): text, numpy arrays, and PNG figures through matplotlib on the Agg backend (imported on
first use: light commands start without it)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def atomic_write(path: Path, text: str) -> None:
    """``text`` (UTF-8) at ``path``, its folder created."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def save_arrays(path, arrays) -> Path:
    """``arrays`` at ``path`` (a dict: .npz, one array: .npy), its folder created; returns the
    path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        if isinstance(arrays, dict):
            np.savez(f, **arrays)
        else:
            np.save(f, arrays)
    os.replace(tmp, path)
    return path


def pyplot():
    """``matplotlib.pyplot`` with the Agg backend selected."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_png(fig, path, dpi: int, **savefig) -> None:
    """``fig`` as the PNG ``path`` (through ``<path>.tmp.png``; ``savefig`` options passed
    on), then closed."""
    tmp = f"{path}.tmp.png"
    fig.savefig(tmp, dpi=dpi, **savefig)
    pyplot().close(fig)
    os.replace(tmp, path)
