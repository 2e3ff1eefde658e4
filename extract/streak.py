"""``streak``: full-length matched filter + template-weighted iterative centroid.

No 7 x 7 truncation: the whole streak is used.

1. Background and noise per window: median and robust sigma (1.4826 MAD).
2. Detection: correlate the background-subtracted window with the full-length
   smeared-Gaussian template (eq 4 in closed form, pixel centres, covering
   the streak plus 3 sigma).  The peak's matched-filter SNR is
   c_max / (sigma * ||w||_2); a star is present only if SNR >= ``snr_min``.
3. Centroid: an iteratively weighted centroid with the same template as the
   weight, re-centred on the current estimate each iteration (the XWIN idea
   of SExtractor, along a streak):

       c <- c + gain * sum w(x - c) d(x) (x - c) / sum w(x - c) d(x)

   with d = grey - median (negative values kept, so noise does not bias the
   centroid) and gain 2 (for a Gaussian weight of the same width as the spot
   the plain weighted centroid moves only half way).  For a symmetric streak
   the fixed point is the mid-exposure position.

Why this and not Richardson-Lucy: RL needs tens of convolutions per window
and amplifies noise at the faint end; the matched-filter weighting is the
low-SNR optimal linear weighting and costs one correlation plus a few
vectorised template evaluations.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..core.errors import StarsmearError
from ..sim.psf import trail_density
from .context import FrameContext
from .detections import (
    FLAG_EDGE,
    FLAG_REJECTED,
    FLAG_SATURATED,
    start_batch,
)
from .traditional import robust_background

__all__ = ["StreakConfig", "StreakExtractor", "full_template"]


@dataclass(frozen=True, kw_only=True)
class StreakConfig:
    """Parameters of ``streak``.

    Parameters
    ----------
    snr_min : float
        Matched-filter detection threshold (sigma).
    iterations : int
        Iterations of the weighted centroid.
    support_frac : float
        Pixels where the weight is below this fraction of its maximum are
        left out of the centroid (they carry noise only).
    """

    snr_min: float = 5.0
    iterations: int = 8
    support_frac: float = 0.02

    def __post_init__(self) -> None:
        if not self.snr_min > 0:
            raise StarsmearError("snr_min must be positive")
        if self.iterations < 0:
            raise StarsmearError("iterations must not be negative")
        if not 0 <= self.support_frac < 1:
            raise StarsmearError("support_frac must lie in [0, 1)")


def full_template(blur_px, sigma_px: float, *, max_px: int | None = None) -> np.ndarray:
    """The full-length template (K, K) float32, unit flux, odd K, centred on the midpoint.

    K covers the streak plus 3 sigma on each side (capped at ``max_px``).
    """
    b = np.asarray(blur_px, dtype=float).reshape(2)
    half = int(np.ceil(max(abs(b[0]), abs(b[1])) / 2 + 3 * sigma_px))
    K = 2 * half + 1
    if max_px is not None and K > max_px:
        K = max_px if max_px % 2 else max_px - 1
        half = K // 2
    c = np.arange(-half, half + 1, dtype=float)
    dx, dy = np.meshgrid(c, c)
    return trail_density(dx, dy, b, sigma_px).astype(np.float32)


class StreakExtractor:
    """Full-streak matched filter, then template-weighted centroid."""

    Config = StreakConfig
    name = "streak"

    def __init__(self, config: StreakConfig | None = None):
        self.config = StreakConfig() if config is None else config

    def extract(self, windows: np.ndarray, origins: np.ndarray, ctx: FrameContext) -> np.ndarray:
        """Centroids of the windows (see :mod:`extract.registry` for the arguments)."""
        windows, origins, out = start_batch(windows, origins)
        n, N, Nx = windows.shape
        if n == 0:
            return out
        cfg = self.config
        s = ctx.sigma_px
        f = windows.astype(np.float64)
        med, sig = robust_background(f)
        d = f - med[:, None, None]
        blur = ctx.blur_for(n)
        # --- detection by the full-length matched filter, windows grouped by template
        keys = np.round(blur * 4.0) / 4.0
        cx0 = np.empty(n)
        cy0 = np.empty(n)
        snr = np.empty(n)
        uniq, inv = np.unique(keys, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        d32 = d.astype(np.float32)
        for g, key in enumerate(uniq):
            idx = np.flatnonzero(inv == g)
            T = full_template(key, s, max_px=min(N, Nx))
            K = T.shape[0]
            tall = np.ascontiguousarray(d32[idx].reshape(len(idx) * N, Nx))
            res = cv2.matchTemplate(tall, T, cv2.TM_CCORR)
            rows = (np.arange(len(idx))[:, None] * N + np.arange(N - K + 1)[None, :]).ravel()
            c = res[rows].reshape(len(idx), N - K + 1, Nx - K + 1)
            flat = c.reshape(len(idx), -1).argmax(axis=1)
            ym, xm = np.divmod(flat, c.shape[2])
            cmax = c.reshape(len(idx), -1)[np.arange(len(idx)), flat]
            snr[idx] = cmax / (sig[idx] * float(np.sqrt((T.astype(np.float64) ** 2).sum())))
            cx0[idx] = xm + K // 2
            cy0[idx] = ym + K // 2
        ok = snr >= cfg.snr_min
        # --- iteratively weighted centroid with the exact per-window template
        yy, xx = np.indices((N, Nx), dtype=float)
        cx, cy = cx0.copy(), cy0.copy()
        b3 = blur[:, None, None, :]
        for _ in range(cfg.iterations):
            w = trail_density(xx - cx[:, None, None], yy - cy[:, None, None], b3, s)
            w = np.where(w >= cfg.support_frac * w.max(axis=(1, 2), keepdims=True), w, 0.0)
            wd = w * d
            sw = wd.sum(axis=(1, 2))
            good = sw > 0
            with np.errstate(invalid="ignore", divide="ignore"):
                dx = (wd * (xx - cx[:, None, None])).sum(axis=(1, 2)) / sw
                dy = (wd * (yy - cy[:, None, None])).sum(axis=(1, 2)) / sw
            step = np.where(good, 1.0, 0.0)
            cx = np.clip(cx + step * np.clip(2.0 * np.nan_to_num(dx), -2, 2), 0, Nx - 1)
            cy = np.clip(cy + step * np.clip(2.0 * np.nan_to_num(dy), -2, 2), 0, N - 1)
        w = trail_density(xx - cx[:, None, None], yy - cy[:, None, None], b3, s)
        supp = w >= cfg.support_frac * w.max(axis=(1, 2), keepdims=True)
        # flux: matched-filter amplitude estimate sum(w d) / sum(w^2) (unit-flux w)
        flux = (w * d).sum(axis=(1, 2)) / (w * w).sum(axis=(1, 2))
        border = np.zeros((N, Nx), dtype=bool)
        border[0, :] = border[-1, :] = border[:, 0] = border[:, -1] = True
        edge = (supp & border).any(axis=(1, 2))
        sat = (supp & (f >= ctx.sensor.max_dn)).any(axis=(1, 2))
        flags = np.where(ok, 0, FLAG_REJECTED).astype(np.uint32)
        flags |= np.where(edge, FLAG_EDGE, 0).astype(np.uint32)
        flags |= np.where(sat, FLAG_SATURATED, 0).astype(np.uint32)
        out["ok"] = ok
        out["x"] = np.where(ok, origins[:, 0] + cx, np.nan)
        out["y"] = np.where(ok, origins[:, 1] + cy, np.nan)
        out["flux"] = flux
        out["peak"] = np.where(supp, f, -np.inf).max(axis=(1, 2))
        out["npix"] = supp.sum(axis=(1, 2))
        out["snr"] = snr
        out["bkg"] = med
        out["flags"] = flags
        return out
