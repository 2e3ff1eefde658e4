"""Full-frame streak detection without a positional prior (lost-in-space style).

A star tracker that has lost its attitude (or a test of lost-in-space
software on synthetic frames) knows the body rate from its gyro, hence the
expected streak, but not where the stars are.  :func:`detect_streaks` finds
them on the whole frame:

1. **Background and noise**: the median of tiles of an 8x-subsampled copy of
   the frame (a coarse mesh, bilinearly interpolated where needed) and one
   robust sigma (1.4826 MAD of the subsample, refined) for the frame.
2. **Coarse matched filter** on the 2 x 2-binned frame (``cv2.resize``
   INTER_AREA, one ``cv2.filter2D`` whose ``delta`` removes the median
   background; the frame is extended by reflection) with the unit-norm
   expected streak (eq 4 in closed form, spots pixel-integrated:
   sigma^2 + 1/12, binned the same way): 1/16 of the cost of the
   full-resolution filter for ~10 % of the SNR, so it thresholds at
   ``coarse_snr_frac * snr_min`` (after the background mesh, at the
   candidates only).
3. **Candidates**: the maxima of the coarse response within a small square
   (``cv2.dilate``, ``cv2.findNonZero``) with at least ``min_area_px``
   coarse pixels above the threshold in their 5 x 5 (a lone one is a hot
   pixel or a cosmic-ray hit).  No connected-component pass.
4. **Full resolution, on a patch around each candidate** (all patches in one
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
    ``tile_px`` (bilinearly interpolated by :func:`_mesh_at`) or one global
    median.
    """
    sub = img[::8, ::8].astype(np.float32)
    H, W = img.shape
    mesh = None
    if tile_px and H % tile_px == 0 and W % tile_px == 0 and H // tile_px > 1:
        t = tile_px // 8
        tiles = sub.reshape(sub.shape[0] // t, t, sub.shape[1] // t, t).swapaxes(1, 2)
        mesh = np.median(tiles.reshape(tiles.shape[0], tiles.shape[1], -1), axis=2)
        mesh = mesh.astype(np.float32)
        resid = sub - cv2.resize(mesh, (sub.shape[1], sub.shape[0]),
                                 interpolation=cv2.INTER_LINEAR)
        level = float(np.median(mesh))
    else:
        level = float(np.median(sub))
        resid = sub - level
    # MAD of integer grey levels is itself an integer: refine it by the rms of
    # the residuals within 4 MAD-sigmas (+ 1 DN)
    r = resid.ravel() - np.median(resid)
    mad = 1.4826 * float(np.median(np.abs(r)))
    inside = r[np.abs(r) < 4.0 * mad + 1.0]
    sigma = float(np.sqrt(np.mean(inside * inside))) if inside.size else mad
    return mesh, max(sigma, 1e-3), level


def _mesh_at(mesh, level: float, x, y, shape) -> np.ndarray:
    """Background (DN) at pixels (x, y) of a grid of ``shape`` covering the frame.

    The bilinear interpolation of ``cv2.resize(mesh, shape[::-1], INTER_LINEAR)``,
    evaluated at those pixels only.
    """
    if mesh is None:
        return np.full(len(x), level, np.float32)
    mh, mw = mesh.shape
    u = np.clip((np.asarray(x) + 0.5) * (mw / shape[1]) - 0.5, 0, mw - 1)
    v = np.clip((np.asarray(y) + 0.5) * (mh / shape[0]) - 0.5, 0, mh - 1)
    i0 = np.minimum(u.astype(np.int64), mw - 2) if mw > 1 else np.zeros(len(u), np.int64)
    j0 = np.minimum(v.astype(np.int64), mh - 2) if mh > 1 else np.zeros(len(v), np.int64)
    a, b = u - i0, v - j0
    i1, j1 = np.minimum(i0 + 1, mw - 1), np.minimum(j0 + 1, mh - 1)
    return ((1 - b) * ((1 - a) * mesh[j0, i0] + a * mesh[j0, i1])
            + b * ((1 - a) * mesh[j1, i0] + a * mesh[j1, i1])).astype(np.float32)


_PHASES = 8   # sub-pixel phases per pixel of the tabulated star responses


@functools.lru_cache(maxsize=8)
def _filters(bx: float, by: float, sigma_px: float, half_px: int):
    """Everything of the matched filter that depends on the streak only (cached per frame rate).

    Returns the full-resolution kernel ``k`` (K, K), the 2 x 2-binned kernel
    ``kb``, ``resp`` (PH, PH, 2E + 1, 2E + 1), E = max(K - 1, half_px) (the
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
    return k, kb, resp, gnorm


def _gather(f: np.ndarray, ox: np.ndarray, oy: np.ndarray, P: int, fill: float) -> np.ndarray:
    """(n, P, P) float32 patches of ``f`` with top-left corners (ox, oy).

    A patch reaching beyond the frame is filled there with ``fill`` (the
    background), so a streak cut by the frame edge is still matched by the
    whole template.
    """
    H, W = f.shape
    win = np.lib.stride_tricks.sliding_window_view(f, (P, P))
    inside = (ox >= 0) & (oy >= 0) & (ox + P <= W) & (oy + P <= H)
    if inside.all():
        return win[oy, ox]
    out = np.empty((len(ox), P, P), np.float32)
    out[inside] = win[oy[inside], ox[inside]]
    for i in np.flatnonzero(~inside):
        out[i] = fill
        y0, x0 = max(oy[i], 0), max(ox[i], 0)
        y1, x1 = min(oy[i] + P, H), min(ox[i] + P, W)
        if y1 > y0 and x1 > x0:
            out[i, y0 - oy[i]:y1 - oy[i], x0 - ox[i]:x1 - ox[i]] = f[y0:y1, x0:x1]
    return out


def _edge_normalise(c: np.ndarray, ox, oy, P: int, k: np.ndarray, shape) -> np.ndarray:
    """Divide the responses of patches cut by the frame edge by the template's norm in the frame.

    Outside the frame there is no signal (the patch holds the background
    there), so the correlation with the part of the template inside the frame,
    over that part's norm, is the matched filter of the visible streak: its
    peak is not pulled inwards.  Offsets where less than a quarter of the
    template's energy is in the frame are left out (0).  Returns whether each
    patch is cut.
    """
    H, W = shape
    cut = (ox < 0) | (oy < 0) | (ox + P > W) | (oy + P > H)
    if not cut.any():
        return cut
    K = k.shape[0]
    S = P - K + 1
    w = np.flatnonzero(cut)
    # the frame mask is separable: norm(y, x) = sum_jl my(y + j) k^2(j, l) mx(x + l)
    ij = np.arange(S)[:, None] + np.arange(K)[None, :]            # (S, K)
    yy, xx = oy[w][:, None, None] + ij, ox[w][:, None, None] + ij
    my = ((yy >= 0) & (yy < H)).astype(np.float64)
    mx = ((xx >= 0) & (xx < W)).astype(np.float64)
    nrm = np.einsum("mak,kl,mbl->mab", my, (k * k).astype(np.float64), mx, optimize=True)
    c[w] = np.where(nrm >= 0.25, c[w] / np.sqrt(np.maximum(nrm, 0.25)), 0.0)
    return cut


def _correlate(patch: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Matched-filter response (n, S, S), S = P - K + 1, of each patch (one cv2 call)."""
    n, P, _ = patch.shape
    K = k.shape[0]
    S = P - K + 1
    res = cv2.matchTemplate(patch.reshape(n * P, P), k, cv2.TM_CCORR)
    c = np.empty((n * P, S), np.float32)
    c[:n * P - K + 1] = res
    c[n * P - K + 1:] = 0.0
    return c.reshape(n, P, S)[:, :S]


def _peak(c: np.ndarray):
    """Maximum of each response (n, S, S) inside its 1-px border.

    Returns its position (ym, xm), value, whether it is a local maximum (not
    the foot of a slope rising to a brighter star outside the search region)
    and its sub-pixel offset (sy, sx) from a least-squares quadratic surface
    on the 3 x 3 around it.
    """
    n, S, _ = c.shape
    flat = c[:, 1:-1, 1:-1].reshape(n, -1).argmax(axis=1)
    ym, xm = np.divmod(flat, S - 2)
    ym += 1
    xm += 1
    d = np.array([-S - 1, -S, -S + 1, -1, 0, 1, S - 1, S, S + 1])
    nb = np.take_along_axis(c.reshape(n, S * S), (ym * S + xm)[:, None] + d[None, :], axis=1)
    val = nb[:, 4]
    inner = val >= nb.max(axis=1)
    qa = _QUAD_PINV @ nb.T.astype(np.float64)          # (6, n): 1, x, y, x^2, xy, y^2
    det = 4 * qa[3] * qa[5] - qa[4] ** 2
    with np.errstate(invalid="ignore", divide="ignore"):
        sx = (-2 * qa[5] * qa[1] + qa[4] * qa[2]) / det
        sy = (-2 * qa[3] * qa[2] + qa[4] * qa[1]) / det
    good = np.isfinite(sx) & np.isfinite(sy) & (det > 0) & (qa[3] < 0)
    sx = np.where(good, np.minimum(np.maximum(sx, -1.0), 1.0), 0.0)
    sy = np.where(good, np.minimum(np.maximum(sy, -1.0), 1.0), 0.0)
    return ym, xm, val, inner, sy, sx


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
    Returns a list of per-generation tuples (x, y, snr,
    amplitude, generation, bkg, peak, npix).
    """
    K = k.shape[0]
    h = K // 2
    S = 2 * r + 1
    P = K + 2 * r
    ox = cx - P // 2
    oy = cy - P // 2
    sk = np.float32(np.sum(k))
    raw = _gather(f, ox, oy, P, bg0)
    c = _correlate(raw, k)
    c -= (pb * sk)[:, None, None]                      # the filter of the background
    _edge_normalise(c, ox, oy, P, k, f.shape)
    ym, xm, val, inner, sy, sx = _peak(c)
    # hill-climb: a response rising to the border of the search grid is
    # searched again on a grid centred on its maximum (twice at most)
    for _ in range(climb):
        flat = c.reshape(len(c), -1).argmax(axis=1)
        gy, gx = np.divmod(flat, S)
        up = np.flatnonzero(~inner & (c.reshape(len(c), -1).max(axis=1) >= cfg.snr_min * sigma)
                            & ((gx != r) | (gy != r)))
        if len(up) == 0:
            break
        ox[up] += gx[up] - r
        oy[up] += gy[up] - r
        raw[up] = _gather(f, ox[up], oy[up], P, bg0)
        c2 = _correlate(raw[up], k) - (pb[up] * sk)[:, None, None]
        _edge_normalise(c2, ox[up], oy[up], P, k, f.shape)
        c[up] = c2
        res = _peak(c2)
        for a, b in zip((ym, xm, val, inner, sy, sx), res):
            a[up] = b
    # a slope rising to the border belongs to a star outside the search grid
    keep = inner & (val >= cfg.snr_min * sigma)
    if not np.any(keep):
        return []
    # candidates whose maxima coincide and whose search regions nearly do are one
    idx = np.flatnonzero(keep)
    key = ((((oy[idx] + ym[idx]) * 8192 + ox[idx] + xm[idx]) * 1024 + (oy[idx] // 4) % 1024)
           * 1024 + (ox[idx] // 4) % 1024)
    _, first = np.unique(key, return_index=True)
    idx = np.sort(idx[first])
    ox, oy, pb, raw, area = ox[idx], oy[idx], pb[idx], raw[idx], area[idx]
    ym, xm, val, sy, sx = ym[idx], xm[idx], val[idx], sy[idx], sx[idx]
    n = len(idx)
    blocks = np.lib.stride_tricks.sliding_window_view(raw, (K, K), axis=(1, 2))
    # --- peel
    E = (resp.shape[-1] - 1) // 2
    c = c[idx]
    rwin = np.lib.stride_tricks.sliding_window_view(resp, (S, S), axis=(2, 3))
    ar = np.arange(n)

    def star(ym, xm, val, sy, sx):
        """Position on the grid, amplitude and response (m, S, S) of stars at these maxima."""
        px, py = xm + sx, ym + sy
        qx, qy = np.floor(px + 0.5).astype(np.int64), np.floor(py + 0.5).astype(np.int64)
        fx = np.clip(((px - qx + 0.5) * _PHASES).astype(np.int64), 0, _PHASES - 1)
        fy = np.clip(((py - qy + 0.5) * _PHASES).astype(np.int64), 0, _PHASES - 1)
        amp = val / resp[fy, fx, E + ym - qy, E + xm - qx]
        return px, py, amp, amp[:, None, None].astype(np.float32) * rwin[fy, fx, E - qy, E - qx]

    comps = []          # per generation: patches, ym, xm, val, px, py, amp, response
    active = ar
    taken = np.zeros_like(c)                           # the responses subtracted so far
    for gen in range(1 + cfg.max_peel):
        if gen > 0:
            ym, xm, val, inner, sy, sx = _peak(c[active])
            # the residual of a subtracted star is not a star: a fraction of
            # what was subtracted there is added to the threshold
            ok = inner & (val >= cfg.snr_min * sigma
                          + cfg.peel_guard * taken[active, ym, xm])
            active, ym, xm, val, sy, sx = (a[ok] for a in (active, ym, xm, val, sy, sx))
            if len(active) == 0:
                break
        px, py, amp, Rg = star(ym, xm, val, sy, sx)
        comps.append([active, ym, xm, val, px, py, amp, Rg])
        c[active] -= Rg
        taken[active] += Rg
    # --- blends: each star of a patch with several is fitted again with the
    # others subtracted (its first fit was pulled by them), refit_sweeps times
    if len(comps) > 1 and cfg.refit_sweeps > 0:
        multi = np.zeros(n, dtype=bool)
        multi[comps[1][0]] = True
        sel = [multi[cp[0]] for cp in comps]
        pa = np.concatenate([cp[0][m] for cp, m in zip(comps, sel)])
        cur = [np.concatenate([cp[q][m] for cp, m in zip(comps, sel)]) for q in range(1, 8)]
        gen = np.concatenate([np.full(int(m.sum()), g) for g, m in enumerate(sel)])
        ws = [np.flatnonzero(gen == g) for g in range(len(comps))]
        for _ in range(cfg.refit_sweeps):
            most = 0.0
            for w in ws:                      # one star per patch at a time
                ci = c[pa[w]] + cur[6][w]
                ym, xm, val, inner, sy, sx = _peak(ci)
                moved = np.hypot(xm + sx - cur[3][w], ym + sy - cur[4][w])
                ok = inner & (moved <= 1.5) & (val >= cfg.snr_min * sigma)
                most = max(most, float(moved[ok].max(initial=0.0)))
                px, py, amp, Rg = star(ym, xm, val, sy, sx)
                Rg[~ok] = cur[6][w][~ok]
                c[pa[w]] = ci - Rg
                for q, new in enumerate((ym, xm, val, px, py, amp, Rg)):
                    cur[q][w[ok]] = new[ok]
            if most < 0.02:                   # converged
                break
        o = 0
        for cp, m in zip(comps, sel):
            w = np.flatnonzero(m)
            for q in range(1, 8):
                cp[q][w] = cur[q - 1][o:o + len(w)]
            o += len(w)
    return [(ox[a] + px + h, oy[a] + py + h, val / sigma, amp, np.full(len(a), gen), pb[a],
             blocks[a, ym, xm].max(axis=(1, 2)), 4 * area[a])
            for gen, (a, ym, xm, val, px, py, amp, _) in enumerate(comps)]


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
    k, kb, resp, gnorm = _filters(float(bq[0]), float(bq[1]), round(s, 4), 2 * r_big + 1)
    K = k.shape[0]
    h = K // 2
    f = img.astype(np.float32)
    H, W = f.shape
    Hb, Wb = H // 2, W // 2
    mesh, sigma, bg0 = _background(img, cfg.tile_px)
    # --- coarse matched filter on the 2 x 2-binned frame, less the filter of
    # the median background level; the frame is extended by reflection, so
    # the edges see the sky too
    sk = float(np.sum(kb))
    db = cv2.resize(f[:2 * Hb, :2 * Wb], (Wb, Hb), interpolation=cv2.INTER_AREA)
    resp_b = cv2.filter2D(db, cv2.CV_32F, kb, dst=db,
                          anchor=(kb.shape[1] // 2, kb.shape[0] // 2), delta=-sk * bg0,
                          borderType=cv2.BORDER_REFLECT_101)
    thr = float(cfg.coarse_snr_frac * cfg.snr_min * sigma / 2.0)   # filter units
    # the response less that of the background mesh reaches thr where this does
    thr0 = thr + sk * ((float(mesh.min()) - bg0) if mesh is not None else 0.0)
    # --- candidates: the maxima of the coarse response above the threshold
    # within a square of a quarter of the full-resolution search radius r
    # (the search then covers every maximum suppressed here)
    rb = max(1, r // 4)
    dil = cv2.dilate(resp_b, np.ones((2 * rb + 1, 2 * rb + 1), np.uint8))
    cv2.max(dil, thr0, dst=dil)
    pts = cv2.findNonZero(cv2.compare(resp_b, dil, cv2.CMP_GE))
    out = empty_detections(0)
    if pts is None:
        return out
    pts = pts.reshape(-1, 2).astype(np.int64)
    xb, yb = pts[:, 0], pts[:, 1]
    pb = _mesh_at(mesh, bg0, xb, yb, (Hb, Wb))
    # support: coarse pixels above the threshold in the 5 x 5 around each
    # maximum (a lone one is noise, a hot pixel or a cosmic-ray hit)
    d5 = np.arange(-2, 3)
    yy = np.clip(yb[:, None, None] + d5[None, :, None], 0, Hb - 1)
    xx = np.clip(xb[:, None, None] + d5[None, None, :], 0, Wb - 1)
    loc = resp_b[yy, xx] - (sk * (pb - bg0))[:, None, None]
    area = np.count_nonzero(loc >= thr, axis=(1, 2))
    big = (area >= cfg.min_area_px) & (loc[:, 2, 2] >= thr)
    yb, xb, area, pb, top = yb[big], xb[big], area[big], pb[big], loc[big, 2, 2]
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
    off = K // 2 - 2 * (kb.shape[0] // 2)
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
