"""Full-frame streak detection without a positional prior (lost-in-space style).

A star tracker that has lost its attitude (or a test of lost-in-space
software on synthetic frames) knows the body rate from its gyro, hence the
expected streak, but not where the stars are.  :func:`detect_streaks` finds
them on the whole frame:

1. **Background and noise**: the median of tiles of an 8x-subsampled copy of
   the frame (a coarse mesh, bilinearly interpolated where needed) and one
   robust sigma (1.4826 MAD of the subsample, refined) for the frame.
2. **Coarse matched filter** on the 2 x 2-binned frame (the 2 x 2 mean,
   one ``cv2.filter2D`` whose ``delta`` removes the median background; the
   frame is extended by reflection) with the unit-norm expected streak
   (eq 4 in closed form, spots pixel-integrated: sigma^2 + 1/12, binned the
   same way, cropped to its support): 1/16 of the cost of the
   full-resolution filter for ~10 % of the SNR, so it thresholds at
   ``coarse_snr_frac * snr_min`` (after the background mesh, at the
   candidates only).
3. **Candidates**: the maxima of the coarse response within a small square
   with at least ``min_area_px`` coarse pixels above the threshold in their
   5 x 5 (a lone one is a hot pixel or a cosmic-ray hit), in one scan.  No
   connected-component pass.
4. **Full resolution, on a patch around each candidate** (a compiled
   correlation per patch; the wide grids of bright stars in one
   ``cv2.matchTemplate``; beyond the frame edge the patch holds the
   background and the response is divided by the template's norm inside the
   frame, so a streak cut by the edge is found, unbiased, and flagged
   ``FLAG_EDGE``): the maximum inside the search grid that is a local
   maximum with SNR >= ``snr_min`` is a star, at the filter's peak refined
   by a least-squares quadratic surface on its 3 x 3 (for a symmetric streak
   the matched filter peaks at the mid-exposure position).  Faint candidates
   search +-(L/4 + 3) px and climb to a maximum beyond it (twice at most);
   candidates whose coarse response reaches ``peel_snr`` search +-(L + 3)
   px, since their response can hide a fainter star up to a streak length
   along the streak.
5. **Peeling (deblending)**: the star's response to the filter, tabulated
   (cached per streak) at 1/8 px sub-pixel phases, is subtracted from the
   patch's response and the residual searched again, ``max_peel`` times; a
   residual maximum must exceed ``snr_min`` plus ``peel_guard`` times what
   was subtracted there (the template mismatch of a bright star is not a
   star).  The stars of a patch with several are then fitted again, each
   with the others subtracted (``refit_sweeps`` times).  No second filtering
   pass: the peeling works on the responses only.
6. Detections from different patches closer than ``merge_px`` are one star
   (the first generation, then the higher SNR, wins).

Steps 1, 3, 4 and 5 run in compiled (numba) kernels, one candidate at a
time (:mod:`extract._fullframe_kernels`, cached on disk: the first call on
a machine compiles them, ~12 s; a uint16 frame is read as it is, any other
as float32).

The template is the same for the whole frame (the boresight streak of the
context, ``ctx.blur_px`` of shape (2,)); rotation about the boresight makes
streaks vary over the field and is not handled (known limitation).  The
filter tables are built at the first frame of a new streak vector (8-24 ms at
3-10 deg/s, reported by the bench) and cached.  The result is the extractors'
structured array (:data:`extract.detections.DETECTION_DTYPE`), one row per
detection, in frame pixels.  :func:`match_truth` scores detections against a
frame's truth (recall of guide stars, false alarms).
"""

from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from extract import _fullframe_kernels as _kern
from extract.context import FrameContext
from extract.detections import FLAG_EDGE, FLAG_SATURATED, empty_detections
from extract.template import smeared_gaussian
from sim.errors import StarsmearError

__all__ = ["FullFrameConfig", "detect_streaks", "streak_kernel"]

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
        Detections (of different patches) closer than this are one star.
    min_area_px : int
        Candidates with fewer coarse (binned) pixels above the threshold in
        their 5 x 5 are noise.
    max_peel : int
        Stars subtracted and searched again per patch after the first.
    peel_snr : float
        Candidates whose coarse SNR reaches this search a whole streak length
        around them (hidden fainter neighbours).
    peel_guard : float
        A peeled residual maximum must exceed ``snr_min`` plus this fraction
        of the response subtracted at its position.
    refit_sweeps : int
        Sweeps of re-fitting each star of a blend with the others subtracted.
    """

    snr_min: float = 6.0
    coarse_snr_frac: float = 0.8
    tile_px: int = 128
    merge_px: float = 1.5
    min_area_px: int = 2
    max_peel: int = 2
    peel_snr: float = 40.0
    peel_guard: float = 0.1
    refit_sweeps: int = 3

    def __post_init__(self) -> None:
        if not self.snr_min > 0:
            raise StarsmearError("snr_min must be positive")
        if not 0 < self.coarse_snr_frac <= 1:
            raise StarsmearError("coarse_snr_frac must lie in (0, 1]")
        if self.tile_px < 0 or (self.tile_px and self.tile_px % 8):
            raise StarsmearError("tile_px must be 0 or a positive multiple of 8")
        if not 1 <= self.min_area_px <= 25:
            raise StarsmearError("min_area_px must lie in [1, 25]")
        if not self.merge_px >= 0:
            raise StarsmearError("merge_px must not be negative")
        if self.max_peel < 0 or self.refit_sweeps < 0:
            raise StarsmearError("max_peel and refit_sweeps must not be negative")
        if not self.peel_snr > 0 or not self.peel_guard >= 0:
            raise StarsmearError("peel_snr must be positive and peel_guard not negative")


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


def _background(img: np.ndarray, tile_px: int):
    """Background mesh (DN; None: uniform), robust per-pixel sigma (DN) and median level (DN).

    From an 8x-subsampled copy of the frame: the medians of tiles of
    ``tile_px`` (bilinearly interpolated) or one global median
    (:func:`extract._fullframe_kernels.background`).
    """
    H, W = img.shape
    tiled = bool(tile_px and H % tile_px == 0 and W % tile_px == 0 and H // tile_px > 1)
    mesh, level, sigma = _kern.background(img, 8, tile_px // 8 if tiled else 0)
    return (mesh if tiled else None), max(sigma, 1e-3), float(level)


_PHASES = 8   # sub-pixel phases per pixel of the tabulated star responses


@functools.lru_cache(maxsize=8)
def _filters(bx: float, by: float, sigma_px: float, half_px: int):
    """Everything of the matched filter that depends on the streak only (cached per frame rate).

    Returns the full-resolution kernel ``k`` (K, K), the 2 x 2-binned kernel
    ``kb`` cropped to its support (outer rows and columns holding less than
    1e-7 of its energy dropped: fewer taps to filter) and the anchor (x, y) in
    it of the uncropped kernel's centre, ``resp`` (PH, PH, 2E + 1, 2E + 1),
    E = max(K - 1, half_px) (the
    largest search grid, so a star anywhere on it has its response there): the
    matched-filter response to a unit-amplitude star at sub-pixel phase
    (phy, phx) (offsets (i - PH/2 + 1/2) / PH px), ``resp[..., E + v, E + u]``
    at integer offset (u, v) from it, and the L2 norm of the unit-flux streak.
    """
    blur = np.array([bx, by])
    k = streak_kernel(blur, sigma_px)
    K = k.shape[0]
    kb = cv2.resize(np.pad(k, ((0, 1), (0, 1))), ((K + 1) // 2, (K + 1) // 2),
                    interpolation=cv2.INTER_AREA)
    kb /= np.sqrt((kb * kb).sum())
    lo, hi = [0, 0], [kb.shape[0], kb.shape[1]]
    for ax in (0, 1):
        e = (kb.astype(np.float64) ** 2).sum(axis=1 - ax)
        while lo[ax] < hi[ax] - 1 and e[:lo[ax] + 1].sum() < 1e-7:
            lo[ax] += 1
        while hi[ax] - 1 > lo[ax] and e[hi[ax] - 1:].sum() < 1e-7:
            hi[ax] -= 1
    anchor = (kb.shape[1] // 2 - lo[1], kb.shape[0] // 2 - lo[0])
    kb = np.ascontiguousarray(kb[lo[0]:hi[0], lo[1]:hi[1]])
    h = K // 2
    c0 = np.arange(-h, h + 1, dtype=float)
    dx0, dy0 = np.meshgrid(c0, c0)
    gnorm = math.sqrt(float(np.sum(smeared_gaussian(dx0, dy0, blur, sigma_px) ** 2)))
    M = 3 * K - 2
    cg = np.arange(M, dtype=float) - (M // 2)
    ph = (np.arange(_PHASES) + 0.5) / _PHASES - 0.5
    E = max(K - 1, half_px)
    resp = np.zeros((_PHASES, _PHASES, 2 * E + 1, 2 * E + 1), np.float32)
    for j, fy in enumerate(ph):
        for i, fx in enumerate(ph):
            dx, dy = np.meshgrid(cg - fx, cg - fy)
            g = (smeared_gaussian(dx, dy, blur, sigma_px) / gnorm).astype(np.float32)
            resp[j, i, E - K + 1:E + K, E - K + 1:E + K] = cv2.matchTemplate(g, k, cv2.TM_CCORR)
    for a in (k, kb, resp):
        a.setflags(write=False)
    return k, kb, anchor, resp, gnorm


def _search(f, cx, cy, pb, area, r, k, resp, sigma, bg0, cfg, climb=0) -> list:
    """Full-resolution matched filter and peeling around candidates (cx, cy) (px).

    A patch of the frame around each candidate (beyond the frame edge the background
    ``bg0``, so a streak cut by the edge is matched by the whole template),
    minus its background ``pb``, is correlated with the streak ``k`` over a
    search grid of +-r px.  Its maximum inside the grid's border that is a
    local maximum and reaches ``snr_min`` is a star; its response, tabulated
    at its sub-pixel phase (``resp``), is subtracted and the residual searched
    again, up to ``max_peel`` times (close pairs, clusters), with no second
    filtering pass.  A response still rising at the border of the grid is
    searched again on a grid centred on its maximum, up to ``climb`` times.
    The stars of a patch with several are then fitted again, each with the
    others subtracted.  The loops are compiled (:mod:`extract._fullframe_kernels`).
    Returns a list of per-generation tuples (x, y, snr,
    amplitude, generation, bkg, peak, npix).
    """
    sk = np.float32(np.sum(k))
    K = k.shape[0]
    S = 2 * r + 1
    cpre = np.zeros((0, S, S), np.float32)
    if S > 7 and climb == 0:
        # large grids: all patches in one OpenCV correlation (it uses the DFT)
        P = K + 2 * r
        n = len(cx)
        raw = _kern.gather_patches(f, cx - P // 2, cy - P // 2, P, float(bg0))
        cpre = np.zeros((n * P, S), np.float32)
        cpre[:n * P - K + 1] = cv2.matchTemplate(raw.reshape(n * P, P), k, cv2.TM_CCORR)
        cpre = cpre.reshape(n, P, S)[:, :S]
    ox, oy, c, ym, xm, val, sy, sx, keep = _kern.search_patches(
        f, cx, cy, pb, r, k, sk, float(sigma), float(bg0), float(cfg.snr_min), climb, _QUAD_PINV,
        cpre)
    if not np.any(keep):
        return []
    # candidates whose maxima coincide and whose search regions nearly do are one
    idx = np.flatnonzero(keep)
    key = ((((oy[idx] + ym[idx]) * 8192 + ox[idx] + xm[idx]) * 1024 + (oy[idx] // 4) % 1024)
           * 1024 + (ox[idx] // 4) % 1024)
    _, first = np.unique(key, return_index=True)
    idx = np.sort(idx[first])
    pi, gen, x, y, val, amp, peak = _kern.peel_patches(
        f, ox[idx], oy[idx], c[idx], ym[idx], xm[idx], val[idx], sy[idx], sx[idx], resp,
        k.shape[0], float(sigma), float(bg0), float(cfg.snr_min), cfg.max_peel,
        float(cfg.peel_guard), cfg.refit_sweeps, _QUAD_PINV)
    pi = idx[pi]
    return [(x, y, val / sigma, amp, gen, pb[pi], peak, 4 * area[pi])]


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
        the matched-filter amplitude of the unit-flux streak (DN), ``bkg`` the
        local background (DN).
    """
    cfg = FullFrameConfig() if config is None else config
    img = np.asarray(image)
    if img.ndim != 2 or min(img.shape) < 8:
        raise StarsmearError("detect_streaks needs a 2-D frame")
    blur = np.asarray(ctx.blur_px, dtype=float)
    if blur.ndim != 1:
        raise StarsmearError("detect_streaks needs one streak vector (2,) for the frame")
    # the frames' spots are pixel-integrated Gaussians: sigma^2 + 1/12
    s = math.sqrt(ctx.sigma_px ** 2 + 1.0 / 12.0)
    L = math.hypot(blur[0], blur[1])
    # full-resolution search radius around each candidate: half a streak
    # (+3 px), a whole one (+3 px) around bright stars, whose response can
    # hide a fainter neighbour up to a streak length away along the streak
    r = int(math.ceil(L / 4)) + 3
    r_big = int(math.ceil(L)) + 3
    r_small = 3
    # the tables are cached per streak, quantised to 1/32 px (a negligible
    # mismatch), so a slowly changing rate reuses them
    bq = np.round(blur * 32.0) / 32.0
    k, kb, anchor, resp, gnorm = _filters(float(bq[0]), float(bq[1]), round(s, 4), 2 * r_big + 1)
    K = k.shape[0]
    h = K // 2
    # the kernels read C-contiguous uint16 frames as they are, others as float32
    # (two compiled variants)
    f = np.ascontiguousarray(img, dtype=np.uint16 if img.dtype == np.uint16 else np.float32)
    H, W = f.shape
    mesh, sigma, bg0 = _background(f, cfg.tile_px)
    # --- coarse matched filter on the 2 x 2-binned frame, less the filter of
    # the median background level; the frame is extended by reflection, so
    # the edges see the sky too
    sk = float(np.sum(kb))
    db = _kern.bin2(f)
    resp_b = cv2.filter2D(db, cv2.CV_32F, kb, dst=db,
                          anchor=anchor, delta=-sk * bg0,
                          borderType=cv2.BORDER_REFLECT_101)
    thr = float(cfg.coarse_snr_frac * cfg.snr_min * sigma / 2.0)   # filter units
    # the response less that of the background mesh reaches thr where this does
    thr0 = thr + sk * ((float(mesh.min()) - bg0) if mesh is not None else 0.0)
    # --- candidates: the maxima of the coarse response above the threshold
    # within a square of a quarter of the full-resolution search radius r
    # (the search then covers every maximum suppressed here), with at least
    # min_area_px coarse pixels above the threshold in their 5 x 5 (a lone one
    # is noise, a hot pixel or a cosmic-ray hit)
    out = empty_detections(0)
    xb, yb, pb, area, top = _kern.candidates(
        resp_b, max(1, r // 4), thr0, thr, sk, float(bg0),
        mesh if mesh is not None else np.zeros((1, 1), np.float32), mesh is not None,
        cfg.min_area_px)
    if len(xb) == 0:
        return out
    # --- full resolution, then peeling (see _search)
    bright = top >= cfg.peel_snr * sigma / 2.0
    # a bright star's wide response holds several maxima: one wide search
    # per half its radius (the strongest; the others are inside its grid)
    ib = np.flatnonzero(bright)
    if len(ib) > 1:
        ib = ib[np.argsort(-top[ib], kind="stable")]
        tree = cKDTree(np.stack([xb[ib], yb[ib]], axis=1))
        drop = np.zeros(len(ib), dtype=bool)
        for i, j in sorted(tree.query_pairs(max(1, r_big // 4), p=np.inf)):
            if not drop[i]:
                drop[j] = True
        bright[ib[drop]] = False
        xb, yb, pb, area, bright = (a[~np.isin(np.arange(len(xb)), ib[drop])]
                                    for a in (xb, yb, pb, area, bright))
    rows = []
    # binned pixel I covers full-resolution pixels 2I, 2I + 1, and the binned
    # kernel's anchor is off its centre by (K - 1) / 2 - 2 (Kb // 2) full px
    off = K // 2 - 2 * ((K + 1) // 4)
    for sel, rr, climb in ((~bright, r_small, 2), (bright, r_big, 0)):
        if np.any(sel):
            rows += _search(f, 2 * xb[sel] + off, 2 * yb[sel] + off, pb[sel], area[sel], rr, k,
                            resp, sigma, bg0, cfg, climb)
    if not rows:
        return out
    x, y, snr, amp, gen, bkg, peak, npix = (np.concatenate([q[i] for q in rows])
                                            for i in range(8))
    # --- duplicates (a star peeled in one patch is the primary of another):
    # the primary, then the higher SNR, wins
    order = np.lexsort((-snr, gen))
    chosen = np.ones(len(order), dtype=bool)
    if cfg.merge_px > 0 and len(order) > 1:
        pts = np.stack([x[order], y[order]], axis=1)
        for i, j in sorted(cKDTree(pts).query_pairs(cfg.merge_px)):
            if chosen[i] and chosen[j]:
                chosen[j] = False
    pos = order[chosen]
    m = len(pos)
    out = empty_detections(m)
    out["ok"] = True
    out["x"], out["y"] = x[pos], y[pos]
    out["snr"] = snr[pos]
    out["flux"] = amp[pos] / gnorm                      # DN of the unit-flux streak
    out["bkg"] = bkg[pos]
    out["peak"] = peak[pos]
    out["npix"] = npix[pos]
    cx = np.floor(x[pos] + 0.5).astype(np.int64)
    cy = np.floor(y[pos] + 0.5).astype(np.int64)
    edge = (cx - h < 0) | (cy - h < 0) | (cx + h >= W) | (cy + h >= H)
    flags = np.where(edge, FLAG_EDGE, 0).astype(np.uint32)
    flags |= np.where(out["peak"] >= ctx.sensor.max_dn, FLAG_SATURATED, 0).astype(np.uint32)
    out["flags"] = flags
    log.debug("full frame: %d candidates (%d bright), %d detections", len(xb), bright.sum(), m)
    return out
