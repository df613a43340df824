"""Figures of a periscopy capture's reconstruction (the problem path itself is
:mod:`polnlos_opt.problem.capture`)."""

from __future__ import annotations

import numpy as np

from ..outputs import pyplot, save_png


def colour_image(image: np.ndarray, percentile: float = 99.5) -> np.ndarray:
    """An (rows, cols, 3) reconstruction for display: each channel divided by its own
    ``percentile`` (the camera's per-channel gains are unknown: no colour calibration) and
    clipped to [0, 1]."""
    img = np.asarray(image, float)
    out = np.zeros_like(img)
    for c in range(img.shape[2]):
        top = np.percentile(img[:, :, c], percentile)
        out[:, :, c] = img[:, :, c] / top if top > 0 else 0.0
    return np.clip(out, 0.0, 1.0)


def plot_capture(path, truth: np.ndarray, images: dict, channels, title: str = "") -> None:
    """The truth beside each reconstruction (``images``: name -> (rows, cols, 3)) in colour
    (:func:`colour_image`) and per channel, PNG at ``path`` (written atomically)."""
    from forward.periscopy import CHANNELS

    plt = pyplot()

    cols = 1 + len(channels)
    fig, axes = plt.subplots(1 + len(images), cols, figsize=(2.6 * cols, 2.2 * (1 + len(images))),
                             squeeze=False)
    rows = [("truth", truth)] + [(name, colour_image(img)) for name, img in images.items()]
    for i, (name, img) in enumerate(rows):
        shown = img.copy()
        shown[:, :, [c for c in range(3) if c not in channels]] = 0.0
        axes[i, 0].imshow(shown, interpolation="nearest")
        axes[i, 0].set_title(name, fontsize=8)
        for j, c in enumerate(channels):
            axes[i, 1 + j].imshow(img[:, :, c], cmap="gray", vmin=0, vmax=1,
                                  interpolation="nearest")
            axes[i, 1 + j].set_title(f"{name}: {CHANNELS[c]}", fontsize=8)
    for ax in axes.ravel():
        ax.axis("off")
    fig.suptitle(title + " (each channel scaled to its 99.5th percentile)", fontsize=7)
    fig.tight_layout()
    save_png(fig, path, dpi=110)


__all__ = ["colour_image", "plot_capture"]
