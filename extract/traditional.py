"""``traditional``: threshold segmentation + 4-connected components (paper ref. [5]).

Threshold rule: per window, T = median + k * sigma, with the robust
sigma = 1.4826 * MAD of the window (k = 3 by default).  Pixels above T are
grouped into 4-connected components; components of fewer than
``min_component_px`` pixels (default 2) are discarded as noise (a single hot
noise pixel would otherwise veto every faint star).  Success only when
exactly one component remains; its centroid is weighted by grey - median
(the background-subtracted grey levels).  Nothing is tuned towards streaks:
a faint streak breaks into several components (the window is lost, flag
``multiple``) or into none (flag ``nothing``), as the paper describes.

``fragments="largest"`` is the variant that keeps a broken streak: the
centroid of its largest component (flag ``multiple`` still set) -- a partial
centroid, biased towards the fragment's end of the streak.  It measures what
the paper's traditional errors suggest its implementation did (report.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from ..core.errors import StarsmearError
from .context import FrameContext
from .detections import (
    FLAG_EDGE,
    FLAG_MULTIPLE,
    FLAG_NOTHING,
    FLAG_SATURATED,
    start_batch,
)

__all__ = ["TraditionalConfig", "TraditionalExtractor", "PartialTraditionalExtractor",
           "robust_background"]

# 4-connectivity inside each window, no connection between windows
_STRUCTURE = np.zeros((3, 3, 3), dtype=bool)
_STRUCTURE[1] = ndimage.generate_binary_structure(2, 1)


def robust_background(f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-window median and robust sigma (1.4826 MAD) of (n, N, N) pixels (DN).

    The sigma is floored at 1/sqrt(12) DN (quantisation) so that a flat
    quantised window does not get sigma 0.
    """
    flat = f.reshape(f.shape[0], -1)
    med = np.median(flat, axis=1)
    mad = np.median(np.abs(flat - med[:, None]), axis=1)
    return med, np.maximum(1.4826 * mad, 1.0 / np.sqrt(12.0))


@dataclass(frozen=True, kw_only=True)
class TraditionalConfig:
    """Parameters of ``traditional``.

    Parameters
    ----------
    k_sigma : float
        Threshold T = median + k_sigma * robust sigma.
    min_component_px : int
        Components smaller than this are discarded as noise.
    fragments : {"reject", "largest"}
        Several components: reject the window (the method as specified), or keep the
        centroid of the largest one (a partial centroid).
    """

    k_sigma: float = 3.0
    min_component_px: int = 2
    fragments: str = "reject"

    def __post_init__(self) -> None:
        if not self.k_sigma > 0:
            raise StarsmearError("k_sigma must be positive")
        if self.min_component_px < 1:
            raise StarsmearError("min_component_px must be at least 1")
        if self.fragments not in ("reject", "largest"):
            raise StarsmearError(f"fragments must be 'reject' or 'largest', got {self.fragments!r}")


class TraditionalExtractor:
    """Threshold + 4-connected components; exactly one component or nothing."""

    Config = TraditionalConfig
    name = "traditional"

    def __init__(self, config: TraditionalConfig | None = None):
        self.config = TraditionalConfig() if config is None else config

    def extract(self, windows: np.ndarray, origins: np.ndarray, ctx: FrameContext) -> np.ndarray:
        """Centroids of the windows (see :mod:`extract.registry` for the arguments)."""
        windows, origins, out = start_batch(windows, origins)
        n, N, Nx = windows.shape
        if n == 0:
            return out
        f = windows.astype(np.float64)
        med, sig = robust_background(f)
        mask = f > (med + self.config.k_sigma * sig)[:, None, None]
        labels, nlab = ndimage.label(mask, structure=_STRUCTURE)
        lab = labels.ravel()
        sizes = np.bincount(lab, minlength=nlab + 1)
        win_of = np.zeros(nlab + 1, dtype=np.int64)
        kk = np.broadcast_to(np.arange(n)[:, None, None], f.shape).ravel()
        win_of[lab] = kk
        keep = sizes >= self.config.min_component_px
        keep[0] = False
        ncomp = np.bincount(win_of[keep], minlength=n)
        ok = ncomp == 1 if self.config.fragments == "reject" else ncomp >= 1
        # grey - median weights of the kept pixels, accumulated per label
        g = (f - med[:, None, None]).ravel()
        yy, xx = np.indices((N, Nx))
        xs = np.broadcast_to(xx, f.shape).ravel()
        ys = np.broadcast_to(yy, f.shape).ravel()
        sw = np.bincount(lab, weights=g, minlength=nlab + 1)
        sx = np.bincount(lab, weights=g * xs, minlength=nlab + 1)
        sy = np.bincount(lab, weights=g * ys, minlength=nlab + 1)
        pk = np.full(nlab + 1, -np.inf)
        np.maximum.at(pk, lab, f.ravel())
        edge_lab = np.zeros(nlab + 1, dtype=bool)
        border = np.zeros((N, Nx), dtype=bool)
        border[0, :] = border[-1, :] = border[:, 0] = border[:, -1] = True
        edge_lab[np.unique(labels[:, border])] = True
        # the single kept label of each ok window
        the_label = np.zeros(n, dtype=np.int64)
        kept_labels = np.flatnonzero(keep)
        # unique where ncomp == 1; else the largest: sorted by window then size, the last
        # label of each window's run
        kept_labels = kept_labels[np.lexsort((sizes[kept_labels], win_of[kept_labels]))]
        wk = win_of[kept_labels]
        last = np.ones(len(wk), dtype=bool)
        last[:-1] = wk[:-1] != wk[1:]
        the_label[wk[last]] = kept_labels[last]
        L = np.where(ok, the_label, 0)
        with np.errstate(invalid="ignore", divide="ignore"):
            x = origins[:, 0] + sx[L] / sw[L]
            y = origins[:, 1] + sy[L] / sw[L]
        ok &= sw[L] > 0
        flags = np.zeros(n, dtype=np.uint32)
        flags |= np.where(ncomp == 0, FLAG_NOTHING, 0).astype(np.uint32)
        flags |= np.where(ncomp > 1, FLAG_MULTIPLE, 0).astype(np.uint32)
        flags |= np.where(ok & edge_lab[L], FLAG_EDGE, 0).astype(np.uint32)
        flags |= np.where(ok & (pk[L] >= ctx.sensor.max_dn), FLAG_SATURATED, 0).astype(np.uint32)
        out["ok"] = ok
        out["x"] = np.where(ok, x, np.nan)
        out["y"] = np.where(ok, y, np.nan)
        out["flux"] = np.where(ok, sw[L], np.nan)
        out["peak"] = np.where(ok, pk[L], np.nan)
        out["npix"] = np.where(ok, sizes[L], 0)
        out["bkg"] = med
        out["flags"] = flags
        return out


@dataclass(frozen=True, kw_only=True)
class PartialTraditionalConfig(TraditionalConfig):
    """``traditional``'s parameters with broken streaks kept (their largest fragment)."""

    fragments: str = "largest"


class PartialTraditionalExtractor(TraditionalExtractor):
    """``traditional_partial``: ``traditional`` keeping the largest fragment of a broken
    streak (a partial centroid) instead of rejecting the window."""

    Config = PartialTraditionalConfig
    name = "traditional_partial"

    def __init__(self, config: TraditionalConfig | None = None):
        super().__init__(PartialTraditionalConfig() if config is None else config)
