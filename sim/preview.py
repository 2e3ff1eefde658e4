"""PNG preview of a frame: asinh stretch, optional truth overlay (matplotlib, Agg)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .frame import Frame

__all__ = ["asinh_stretch", "write_png"]


def asinh_stretch(image: np.ndarray, *, soft: float = 3.0) -> np.ndarray:
    """Map an image to [0, 1]: asinh((I - median) / (soft * MAD-sigma)), scaled to its 99.9th percentile."""
    a = np.asarray(image, dtype=float)
    med = np.median(a)
    mad = 1.4826 * np.median(np.abs(a - med)) or 1.0
    s = np.arcsinh(np.clip(a - med, 0, None) / (soft * mad))
    top = np.percentile(s, 99.9) or 1.0
    return np.clip(s / top, 0, 1)


def write_png(frame: Frame, path: str | Path, *, overlay: bool = True, dpi: int = 100) -> None:
    """Write a grey-scale preview; with ``overlay`` the guide stars' trajectories in red."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    h, w = frame.pixels.shape
    fig = plt.figure(figsize=(w / dpi, h / dpi), dpi=dpi)
    ax = fig.add_axes([0, 0, 1, 1])
    ax.imshow(asinh_stretch(frame.pixels), cmap="gray", origin="upper", interpolation="nearest",
              extent=(-0.5, w - 0.5, h - 0.5, -0.5))
    if overlay and len(frame.truth):
        g = frame.guide
        for row in g:
            ax.plot([row["X_START"], row["X_END"]], [row["Y_START"], row["Y_END"]], "r-", lw=0.8)
        ax.scatter(g["X"], g["Y"], s=60, facecolors="none", edgecolors="r", linewidths=0.6)
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.axis("off")
    fig.savefig(path, dpi=dpi, format="png")
    plt.close(fig)
