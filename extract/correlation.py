"""The paper's correlation template-matching extractors, ``simple`` and ``complex``.

Pipeline (section 2 of the paper), for every N x N window f and the M x M
template w of the frame:

1. eq (10): c = sum_st w(s, t) f(x + s, y + t) (``cv2.matchTemplate``,
   ``TM_CCORR``: plain correlation, no normalisation);
2. eq (11): the maximum of c is the top-left corner of the M x M coarse
   region H;
3. eqs (12)-(13): H' = H - mean(H) - offset; Np = #(H' > 0); a star is
   present only if Np > Th_star (offset 4, Th_star 7 grey levels / pixels
   by default, as in the paper);
4. eq (14): grey-weighted centroid over the pixels of H where w != 0.

Eq (14)'s weights: ``centroid_weights="eq12"`` (default) uses the
background-subtracted H' of eq (12) with negatives set to 0; ``"raw"`` uses
the raw grey levels of H, which pulls the centroid towards the middle of H
through the background (see tests/test_extract_correlation.py, which shows
the difference on one window).

The fixed M x M crop truncates long streaks: along a uniform streak the
correlation peak is ambiguous and H can land anywhere on it; the centroid
follows.  This is the paper's mechanism and is kept on purpose.

``simple`` builds w by the Bresenham accumulation of eqs (6)-(9) from the
stored static 3 x 3 template (integers only); ``complex`` evaluates eq (4)
in closed form.  Both templates are integer grey levels for a nominal star
of ``template_flux_e`` electrons (the correlation peak and the support do not
depend on the scale, only on rounding).  Windows with different rounded
streak vectors get different templates (grouped).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..core.errors import StarsmearError
from .context import FrameContext, boresight_blur_px
from .detections import (
    FLAG_EDGE,
    FLAG_REJECTED,
    FLAG_SATURATED,
    start_batch,
)
from .template import complex_template, simple_template, static_template

__all__ = ["CorrelationConfig", "SimpleTemplateExtractor", "ComplexTemplateExtractor",
           "match_template_batch"]


@dataclass(frozen=True, kw_only=True)
class CorrelationConfig:
    """Parameters of the correlation template-matching methods.

    Parameters
    ----------
    template_px : int
        Odd template size M (7 in the paper).
    offset_dn : float
        Offset of eq (12), grey levels (4 in the paper).
    th_star_px : int
        False-star threshold Th_star of eq (13): a star needs Np > Th_star.
    template_flux_e : float
        Nominal flux (electrons) of the stored static template / eq (4).
    static_px : int
        Size of the stored static template (3 in the paper); simple only.
    static_sampling : {"integrated", "centre"}
        How eq (1) is evaluated for the static template; simple only.
    centroid_weights : {"eq12", "raw"}
        Weights of eq (14), see the module docstring.
    per_window_template : bool
        False (the paper): one template per frame, from the gyro rate at the
        boresight by eq (6) (or the mean of the windows' streak vectors when
        the context has no rate).  True: a template per window from its own
        streak vector (position-dependent, includes roll).
    """

    template_px: int = 7
    offset_dn: float = 4.0
    th_star_px: int = 7
    template_flux_e: float = 20_000.0
    static_px: int = 3
    static_sampling: str = "integrated"
    centroid_weights: str = "eq12"
    per_window_template: bool = False

    def __post_init__(self) -> None:
        if self.template_px < 1 or self.template_px % 2 == 0:
            raise StarsmearError(f"template_px must be odd and positive, got {self.template_px}")
        if self.static_px < 1 or self.static_px % 2 == 0:
            raise StarsmearError(f"static_px must be odd and positive, got {self.static_px}")
        if self.th_star_px < 0:
            raise StarsmearError("th_star_px must not be negative")
        if not self.template_flux_e > 0:
            raise StarsmearError("template_flux_e must be positive")
        if self.centroid_weights not in ("eq12", "raw"):
            raise StarsmearError("centroid_weights must be 'eq12' or 'raw'")
        if self.static_sampling not in ("integrated", "centre"):
            raise StarsmearError("static_sampling must be 'integrated' or 'centre'")


def match_template_batch(windows: np.ndarray, template: np.ndarray) -> np.ndarray:
    """Eq (10) for a batch: correlation maps (n, N - M + 1, N - M + 1).

    The windows are stacked into one tall image and correlated in a single
    ``cv2.matchTemplate`` call; the rows that straddle two windows are
    discarded.
    """
    n, N, Nx = windows.shape
    M = template.shape[0]
    if N < M or Nx < M:
        raise StarsmearError(f"windows ({N} x {Nx}) are smaller than the template ({M} x {M})")
    tall = np.ascontiguousarray(windows.reshape(n * N, Nx), dtype=np.float32)
    res = cv2.matchTemplate(tall, template.astype(np.float32), cv2.TM_CCORR)
    rows = (np.arange(n)[:, None] * N + np.arange(N - M + 1)[None, :]).ravel()
    return res[rows].reshape(n, N - M + 1, Nx - M + 1)


class _CorrelationExtractor:
    """Shared eqs (10)-(14); subclasses provide the template."""

    Config = CorrelationConfig
    name = "correlation"

    def __init__(self, config: CorrelationConfig | None = None):
        self.config = CorrelationConfig() if config is None else config

    # subclasses: a template and the key that groups windows sharing it
    def _key(self, blur: np.ndarray) -> tuple:
        raise NotImplementedError

    def template(self, ctx: FrameContext, blur_px) -> np.ndarray:
        """The (M, M) integer template for one streak vector."""
        raise NotImplementedError

    def extract(self, windows: np.ndarray, origins: np.ndarray, ctx: FrameContext) -> np.ndarray:
        """Centroids of the windows (see :mod:`extract.registry` for the arguments)."""
        windows, origins, out = start_batch(windows, origins)
        n = windows.shape[0]
        if n == 0:
            return out
        blur = ctx.blur_for(n)
        if not self.config.per_window_template:
            if ctx.omega_rad_s is not None:
                frame_blur = boresight_blur_px(ctx.sensor, ctx.omega_rad_s, ctx.exposure_s)
            else:
                frame_blur = blur.mean(axis=0)
            blur = np.broadcast_to(frame_blur, (n, 2))
        keys = [self._key(b) for b in blur]
        groups: dict[tuple, list[int]] = {}
        for i, k in enumerate(keys):
            groups.setdefault(k, []).append(i)
        for idx in groups.values():
            idx = np.asarray(idx)
            w = self.template(ctx, blur[idx[0]])
            self._run(windows[idx], origins[idx], w, ctx, out, idx)
        return out

    def _run(self, win, org, w, ctx, out, idx) -> None:
        cfg = self.config
        M = w.shape[0]
        n, N, Nx = win.shape
        f = win.astype(np.float64)
        c = match_template_batch(win, w)
        flat = c.reshape(n, -1).argmax(axis=1)
        ym, xm = np.divmod(flat, c.shape[2])                    # eq (11): top-left of H
        ii = np.arange(M)
        rows = ym[:, None, None] + ii[None, :, None]
        cols = xm[:, None, None] + ii[None, None, :]
        H = f[np.arange(n)[:, None, None], rows, cols]          # (n, M, M)
        bkg = H.mean(axis=(1, 2))
        Hs = H - bkg[:, None, None] - cfg.offset_dn             # eq (12)
        npix = (Hs > 0).sum(axis=(1, 2))                        # eq (13)
        support = w > 0
        if cfg.centroid_weights == "eq12":
            g = np.where(support, np.maximum(Hs, 0.0), 0.0)
        else:
            g = np.where(support, H, 0.0)
        sg = g.sum(axis=(1, 2))
        ok = (npix > cfg.th_star_px) & (sg > 0)
        with np.errstate(invalid="ignore", divide="ignore"):
            cx = (g * ii[None, None, :]).sum(axis=(1, 2)) / sg
            cy = (g * ii[None, :, None]).sum(axis=(1, 2)) / sg
        x = org[:, 0] + xm + cx
        y = org[:, 1] + ym + cy
        flags = np.where(ok, 0, FLAG_REJECTED).astype(np.uint32)
        sat = ((H >= ctx.sensor.max_dn) & support).any(axis=(1, 2))
        flags |= np.where(sat, FLAG_SATURATED, 0).astype(np.uint32)
        edge = (xm == 0) | (ym == 0) | (xm == Nx - M) | (ym == N - M)
        flags |= np.where(edge, FLAG_EDGE, 0).astype(np.uint32)
        rec = out[idx]
        rec["ok"] = ok
        rec["x"] = np.where(ok, x, np.nan)
        rec["y"] = np.where(ok, y, np.nan)
        rec["flux"] = np.where(support, H - bkg[:, None, None], 0.0).sum(axis=(1, 2))
        rec["peak"] = np.where(support, H, -np.inf).max(axis=(1, 2))
        rec["npix"] = npix
        rec["bkg"] = bkg
        rec["flags"] = flags
        out[idx] = rec


class SimpleTemplateExtractor(_CorrelationExtractor):
    """``simple``: Bresenham dynamic template (eqs 6-9) + eqs (10)-(14)."""

    name = "simple"

    def _key(self, blur):
        # the template only depends on the rounded line, up to its direction
        lx, ly = (int(v) for v in np.sign(blur) * np.floor(np.abs(blur) + 0.5))
        if ly < 0 or (ly == 0 and lx < 0):
            lx, ly = -lx, -ly
        return (lx, ly)

    def template(self, ctx, blur_px):
        cfg = self.config
        st = static_template(ctx.sensor, flux_e=cfg.template_flux_e, size_px=cfg.static_px,
                             sampling=cfg.static_sampling)
        return simple_template(st, blur_px, size_px=cfg.template_px)


class ComplexTemplateExtractor(_CorrelationExtractor):
    """``complex``: eq (4) template in closed form + eqs (10)-(14)."""

    name = "complex"

    def _key(self, blur):
        b = np.round(np.asarray(blur, dtype=float) * 10.0) / 10.0   # 0.1 px groups
        if b[1] < 0 or (b[1] == 0 and b[0] < 0):
            b = -b
        return (float(b[0]), float(b[1]))

    def template(self, ctx, blur_px):
        cfg = self.config
        return complex_template(ctx.sensor, np.asarray(self._key(blur_px)),
                                flux_e=cfg.template_flux_e, size_px=cfg.template_px)
