"""Full-frame streak detection without a positional prior (lost-in-space style).

A star tracker that has lost its attitude (or a test of lost-in-space
software on synthetic frames) knows the body rate from its gyro, hence the
expected streak, but not where the stars are.  :func:`detect_streaks` finds
them on the whole frame:

1. **Background and noise**: the median of tiles of an 8x-subsampled copy of
   the frame (a coarse mesh, bilinearly interpolated) and one robust sigma
   (1.4826 MAD of the subsample) for the frame.
2. **Coarse matched filter** on the 2 x 2-binned background-subtracted frame
   (``cv2.resize`` INTER_AREA, ``cv2.filter2D``) with the unit-norm expected
   streak (eq 4 in closed form, binned the same way): the binned filter
   costs 1/16 of the full-resolution one and loses ~10 % of the SNR, so it
   thresholds at ``coarse_snr_frac * snr_min``.
3. **Connected components** of the thresholded SNR map
   (``cv2.connectedComponentsWithStats``, 8-connected; smaller than
   ``min_area_px`` is noise); the candidates are the local maxima of each
   component within a streak-shaped neighbourhood (``cv2.dilate``), so two
   stars in one component stay two.
4. **Verification and centroid at full resolution**, on a small patch around
   each candidate: the full-length matched filter again (``cv2.matchTemplate``,
   all patches at once), kept only if its SNR >= ``snr_min``; the position is
   the filter's peak refined by a least-squares quadratic surface on its
   3 x 3 neighbourhood (for a symmetric streak the matched filter peaks at
   the mid-exposure position; the maximum of the correlation is the
   Gaussian-noise ML estimate of the shift on the integer grid).
5. Candidates closer than ``merge_px`` across the streak and 0.6 L along
   it are merged (the higher SNR wins).

The template is the same for the whole frame (the boresight streak of the
context, ``ctx.blur_px`` of shape (2,)); rotation about the boresight makes
streaks vary over the field and is not handled (known limitation), nor are
overlapping streaks deblended.  The result is the extractors' structured
array (:data:`extract.detections.DETECTION_DTYPE`), one row per detection,
in frame pixels.  :func:`match_truth` scores detections against a frame's
truth (recall of guide stars, false alarms).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from extract.context import FrameContext
from extract.detections import FLAG_EDGE, FLAG_SATURATED, empty_detections
from extract.template import smeared_gaussian
from sim.errors import StarsmearError

__all__ = ["FullFrameConfig", "detect_streaks", "streak_kernel", "match_truth", "FrameMatch"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class FullFrameConfig:
    """Parameters of :func:`detect_streaks`.

    Parameters
    ----------
    snr_min : float
        Detection threshold: full-resolution matched-filter SNR (sigma).
    coarse_snr_frac : float
        The binned filter thresholds at this fraction of ``snr_min``.
    tile_px : int
        Background mesh tile size (px, full resolution); 0: one global median.
    merge_px : float
        Detections closer than this across the streak (and than
        max(merge_px, 0.6 L) along it) are one star.
    min_area_px : int
        Components of the coarse (binned) SNR map smaller than this are noise.
    """

    snr_min: float = 6.0
    coarse_snr_frac: float = 0.8
    tile_px: int = 128
    merge_px: float = 3.0
    min_area_px: int = 2

    def __post_init__(self) -> None:
        if not self.snr_min > 0:
            raise StarsmearError("snr_min must be positive")
        if not 0 < self.coarse_snr_frac <= 1:
            raise StarsmearError("coarse_snr_frac must lie in (0, 1]")
        if self.tile_px < 0 or (self.tile_px and self.tile_px % 8):
            raise StarsmearError("tile_px must be 0 or a positive multiple of 8")
        if self.min_area_px < 1:
            raise StarsmearError("min_area_px must be at least 1")
        if not self.merge_px >= 0:
            raise StarsmearError("merge_px must not be negative")


def streak_kernel(blur_px, sigma_px: float) -> np.ndarray:
    """Unit-L2-norm matched filter (K, K) float32 of a streak, odd K, centred on its midpoint."""
    b = np.asarray(blur_px, dtype=float).reshape(2)
    half = int(math.ceil(max(abs(b[0]), abs(b[1])) / 2 + 2.5 * sigma_px))
    c = np.arange(-half, half + 1, dtype=float)
    dx, dy = np.meshgrid(c, c)
    k = smeared_gaussian(dx, dy, b, sigma_px)
    return (k / np.sqrt((k * k).sum())).astype(np.float32)


def _quad_pinv() -> np.ndarray:
    """Least-squares quadratic surface through a 3 x 3 neighbourhood (6, 9)."""
    j, i = np.mgrid[-1:2, -1:2]
    i, j = i.ravel().astype(float), j.ravel().astype(float)
    A = np.stack([np.ones(9), i, j, i * i, i * j, j * j], axis=1)
    return np.linalg.pinv(A)


_QUAD_PINV = _quad_pinv()


def _background(img: np.ndarray, tile_px: int, out_shape: tuple[int, int]):
    """Background (scalar, or map of ``out_shape``; DN) and robust per-pixel sigma (DN).

    From an 8x-subsampled copy of the frame: tile medians (bilinearly
    interpolated) or one global median.
    """
    sub = img[::8, ::8]
    H, W = img.shape
    if tile_px and H % tile_px == 0 and W % tile_px == 0 and H // tile_px > 1:
        t = tile_px // 8
        tiles = sub.reshape(sub.shape[0] // t, t, sub.shape[1] // t, t).swapaxes(1, 2)
        mesh = np.median(tiles.reshape(tiles.shape[0], tiles.shape[1], -1), axis=2)
        mesh = mesh.astype(np.float32)
        resid = sub - cv2.resize(mesh, (sub.shape[1], sub.shape[0]),
                                 interpolation=cv2.INTER_LINEAR)
        bkg = cv2.resize(mesh, (out_shape[1], out_shape[0]), interpolation=cv2.INTER_LINEAR)
    else:
        bkg = float(np.median(sub))
        resid = sub - bkg
    # MAD of integer grey levels is itself an integer: refine it by the rms of
    # the residuals within 4 MAD-sigmas (+ 1 DN)
    r = resid.ravel() - np.median(resid)
    mad = 1.4826 * float(np.median(np.abs(r)))
    inside = r[np.abs(r) < 4.0 * mad + 1.0]
    sigma = float(np.sqrt(np.mean(inside * inside))) if inside.size else mad
    return bkg, max(sigma, 1e-3)


def detect_streaks(image: np.ndarray, ctx: FrameContext, *,
                   config: FullFrameConfig | None = None) -> np.ndarray:
    """Detect the expected streak all over a frame.

    Parameters
    ----------
    image : (H, W) array
        Frame grey levels (uint16) or float, indexed [y, x].
    ctx : FrameContext
        Sensor, exposure and the frame's streak vector ``blur_px`` (2,).
    config : FullFrameConfig, optional

    Returns
    -------
    structured array (m,) of :data:`extract.detections.DETECTION_DTYPE`
        One row per detection (all ``ok``), x, y the mid-exposure centroid in
        frame pixels, ``snr`` the full-resolution matched-filter SNR, ``flux``
        the matched-filter amplitude (DN), ``bkg`` the local background (DN).
    """
    cfg = FullFrameConfig() if config is None else config
    img = np.asarray(image)
    if img.ndim != 2 or min(img.shape) < 8:
        raise StarsmearError("detect_streaks needs a 2-D frame")
    blur = np.asarray(ctx.blur_px, dtype=float)
    if blur.ndim != 1:
        raise StarsmearError("detect_streaks needs one streak vector (2,) for the frame")
    s = ctx.sigma_px
    f = img.astype(np.float32)
    H, W = f.shape
    Hb, Wb = H // 2, W // 2
    bkg_b, sigma = _background(f, cfg.tile_px, (Hb, Wb))
    # --- coarse matched filter on the 2 x 2-binned frame
    k = streak_kernel(blur, s)
    K = k.shape[0]
    kb = cv2.resize(np.pad(k, ((0, 1), (0, 1))), ((K + 1) // 2, (K + 1) // 2),
                    interpolation=cv2.INTER_AREA)
    kb /= np.sqrt((kb * kb).sum())
    db = cv2.resize(f[:2 * Hb, :2 * Wb], (Wb, Hb), interpolation=cv2.INTER_AREA)
    db = db - bkg_b if np.ndim(bkg_b) == 0 else cv2.subtract(db, bkg_b)
    snr_b = cv2.filter2D(db, cv2.CV_32F, kb, anchor=(kb.shape[1] // 2, kb.shape[0] // 2),
                         borderType=cv2.BORDER_CONSTANT) * np.float32(2.0 / sigma)
    mask = (snr_b >= cfg.coarse_snr_frac * cfg.snr_min).astype(np.uint8)
    ncomp, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    out = empty_detections(0)
    if ncomp <= 1:
        return out
    # candidates: the local maxima of each component within a streak-shaped
    # neighbourhood (two stars in one component stay two candidates)
    foot = (kb >= 0.6 * kb.max()).astype(np.uint8)
    peaks = (snr_b >= cv2.dilate(snr_b, foot)) & (mask > 0)
    yb, xb = np.nonzero(peaks)
    area = stats[labels[yb, xb], cv2.CC_STAT_AREA]
    yb, xb = yb[area >= cfg.min_area_px], xb[area >= cfg.min_area_px]
    if len(xb) == 0:
        return out
    # binned pixel I covers full-resolution pixels 2I, 2I + 1 (centre 2I + 1/2);
    # along the streak the coarse peak wanders over the flat top of the
    # filter's response, so the full-resolution search covers L / 2 + 3 px
    r = int(math.ceil(math.hypot(blur[0], blur[1]) / 2)) + 3
    P = K + 2 * r
    ox = np.clip(2 * xb + 1 - P // 2, 0, W - P)
    oy = np.clip(2 * yb + 1 - P // 2, 0, H - P)
    ii = np.arange(P)
    # the background is smooth: one value per patch (at its coarse centre)
    pb = np.full(len(xb), bkg_b, np.float32) if np.ndim(bkg_b) == 0 else bkg_b[yb, xb]
    raw = f[oy[:, None, None] + ii[None, :, None], ox[:, None, None] + ii[None, None, :]]
    patch = raw - pb[:, None, None]
    n = len(ox)
    res = cv2.matchTemplate(np.ascontiguousarray(patch.reshape(n * P, P)), k, cv2.TM_CCORR)
    rows = (np.arange(n)[:, None] * P + np.arange(P - K + 1)[None, :]).ravel()
    c = res[rows].reshape(n, P - K + 1, P - K + 1)
    flat = c.reshape(n, -1).argmax(axis=1)
    ym, xm = np.divmod(flat, c.shape[2])
    snr = c.reshape(n, -1)[np.arange(n), flat] / sigma
    # a maximum on the border of the search region belongs to a neighbour
    inner = (xm > 0) & (ym > 0) & (xm < c.shape[2] - 1) & (ym < c.shape[1] - 1)
    keep = (snr >= cfg.snr_min) & inner
    if not np.any(keep):
        return out
    idx = np.flatnonzero(keep)
    # sub-pixel peak: least-squares quadratic surface on the 3 x 3 around it
    nb = np.stack([c[idx, ym[idx] + j, xm[idx] + i] for j in (-1, 0, 1) for i in (-1, 0, 1)],
                  axis=1)
    qa = _QUAD_PINV @ nb.T.astype(np.float64)          # (6, m): 1, x, y, x^2, xy, y^2
    det = 4 * qa[3] * qa[5] - qa[4] ** 2
    with np.errstate(invalid="ignore", divide="ignore"):
        sx = (-2 * qa[5] * qa[1] + qa[4] * qa[2]) / det
        sy = (-2 * qa[3] * qa[2] + qa[4] * qa[1]) / det
    bad = ~(np.isfinite(sx) & np.isfinite(sy) & (det > 0) & (qa[3] < 0))
    sx = np.clip(np.where(bad, 0.0, sx), -1, 1)
    sy = np.clip(np.where(bad, 0.0, sy), -1, 1)
    x = ox[idx] + xm[idx] + K // 2 + sx
    y = oy[idx] + ym[idx] + K // 2 + sy
    snr = snr[idx]
    # --- merge duplicates (the higher SNR wins)
    order = np.argsort(-snr)
    chosen = np.ones(len(order), dtype=bool)
    if cfg.merge_px > 0 and len(order) > 1:
        # an elliptical neighbourhood: merge_px across the streak, and up to
        # 0.6 L along it (the flat top of a long streak's response can hold
        # several noise maxima)
        Lb = math.hypot(blur[0], blur[1])
        ux, uy = (blur / Lb) if Lb > 1e-6 else (1.0, 0.0)
        along = max(cfg.merge_px, 0.6 * Lb)
        pts = np.stack([(x[order] * ux + y[order] * uy) / along,
                        (y[order] * ux - x[order] * uy) / cfg.merge_px], axis=1)
        for i, j in sorted(cKDTree(pts).query_pairs(1.0)):
            if chosen[i] and chosen[j]:
                chosen[j] = False
    sel = idx[order[chosen]]
    pos = order[chosen]
    m = len(sel)
    out = empty_detections(m)
    out["ok"] = True
    out["x"], out["y"] = x[pos], y[pos]
    out["snr"] = snr[pos]
    out["flux"] = c.reshape(n, -1)[sel, flat[sel]] / float(np.sum(k))  # DN, unit-flux template
    out["bkg"] = pb[sel]
    out["peak"] = raw[sel].max(axis=(1, 2))
    out["npix"] = stats[labels[yb[sel], xb[sel]], cv2.CC_STAT_AREA] * 4
    flags = np.where((ox[sel] == 0) | (oy[sel] == 0) | (ox[sel] == W - P) | (oy[sel] == H - P),
                     FLAG_EDGE, 0).astype(np.uint32)
    flags |= np.where(out["peak"] >= ctx.sensor.max_dn, FLAG_SATURATED, 0).astype(np.uint32)
    out["flags"] = flags
    log.debug("full frame: %d components, %d detections", ncomp - 1, m)
    return out


@dataclass(frozen=True, kw_only=True)
class FrameMatch:
    """Detections matched to a frame's truth.

    Attributes
    ----------
    n_guide : int
        Guide stars on the frame.
    n_found : int
        Guide stars with a detection within the radius.
    n_false : int
        Detections within the radius of no truth star at all (guide or not).
    error_px : (n_found,) array
        Centroid error of each found guide star (px).
    """

    n_guide: int
    n_found: int
    n_false: int
    error_px: np.ndarray

    @property
    def recall(self) -> float:
        return self.n_found / self.n_guide if self.n_guide else float("nan")


def match_truth(x, y, truth: np.ndarray, *, radius_px: float = 2.0) -> FrameMatch:
    """Match detections (x, y) to truth rows (X, Y, GUIDE) by nearest neighbour.

    A guide star is found when a detection lies within ``radius_px`` of its
    mid-exposure position; a detection is false when no truth star (guide or
    fainter) lies within ``radius_px``.
    """
    pts = np.stack([np.asarray(x, float), np.asarray(y, float)], axis=1).reshape(-1, 2)
    tru = np.stack([truth["X"], truth["Y"]], axis=1).reshape(-1, 2)
    guide = truth["GUIDE"] == 1
    if len(pts) == 0:
        return FrameMatch(n_guide=int(guide.sum()), n_found=0, n_false=0, error_px=np.zeros(0))
    dist, _ = cKDTree(pts).query(tru[guide], distance_upper_bound=radius_px)
    found = np.isfinite(dist)
    near, _ = cKDTree(tru).query(pts, distance_upper_bound=radius_px) if len(tru) else (
        np.full(len(pts), np.inf), None)
    return FrameMatch(n_guide=int(guide.sum()), n_found=int(found.sum()),
                      n_false=int(np.sum(~np.isfinite(near))), error_px=dist[found])
