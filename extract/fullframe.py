"""Full-frame streak detection without a positional prior (lost-in-space style).

A star tracker that has lost its attitude (or a test of lost-in-space
software on synthetic frames) knows the body rate from its gyro, hence the
expected streak, but not where the stars are.  :func:`detect_streaks` finds
them on the whole frame:

1. **Background and noise**: the median of tiles of an 8x-subsampled copy of
   the frame (a coarse mesh, bilinearly interpolated where needed) and one
   robust sigma (1.4826 MAD of the subsample, refined) for the frame.
2. **Coarse matched filter** on the 2 x 2-binned frame (the 2 x 2 mean,
   transposed if the streak runs closer to the x axis, less the
   interpolated mesh, extended by reflection), separable in coordinates
   sheared along the streak (:func:`line_filter_tables`,
   :func:`extract._coarse_kernels.line_filter`): each row is correlated
   with the streak's cut along a row (a Gaussian shifted by the line's
   sub-pixel offset in that row), the filtered rows are summed along the
   streak's digital line with its flux per row (a flat part, as a
   difference of running sums along the lines, plus a few end taps).  The
   template is the straight streak (eq 4, spots pixel-integrated:
   sigma^2 + 1/12, binned), unit norm, with no staircase; its cost per
   pixel does not grow with the streak length (a 2-D filter's grows with
   L^2: at 10 deg/s, 25 px streaks, ``cv2.filter2D`` took OpenCV's DFT
   path).  Each row is filtered at two phases half a pixel apart across
   the streak and the better kept, so that a streak between two samples is
   not missed: the coarse response reaches 0.90-0.93 of the
   full-resolution matched filter's SNR on average at 3-10 deg/s (0.86 at
   worst), 0.83 for a static spot, so it thresholds at
   ``coarse_snr_frac * snr_min``.
3. **Candidates**: the maxima of the coarse response within a small square
   with at least ``min_area_px`` coarse pixels above the threshold in their
   5 x 5 (a lone one is a hot pixel or a cosmic-ray hit), in one scan that
   skips the blocks of sky whose maximum (from the filter) is below it.  No
   connected-component pass.
4. **Full resolution, on a patch around each candidate** (a compiled
   correlation per patch over the streak's band of taps, those far from it,
   < 1e-7 of its energy, dropped; the wide grids of bright stars in one
   ``cv2.matchTemplate``; beyond the frame edge the patch holds the
   background and the response is divided by the template's norm inside the
   frame, so a streak cut by the edge is found, unbiased, and flagged
   ``FLAG_EDGE``): the maximum inside the search grid that is a local
   maximum with SNR >= ``snr_min`` is a star, at the filter's peak refined
   by a least-squares quadratic surface on its 3 x 3 (for a symmetric streak
   the matched filter peaks at the mid-exposure position).  Faint candidates
   search +-3 px and climb to a maximum beyond it (twice at most);
   candidates whose coarse response reaches ``peel_snr`` search +-(L + 3)
   px, since their response can hide a fainter star up to a streak length
   along the streak (one such grid per half its radius: the weaker bright
   candidates within it are merged into the strongest's).  When a wide
   grid's maximum is a brighter neighbour's response rising to its border,
   the candidate's own star is the largest local maximum within 3 px of
   the middle.
5. **Peeling (deblending)**: the star's response to the filter (the trail's
   autocorrelation in closed form, :func:`sim.psf.trail_autocorrelation_grid`), tabulated
   (cached per streak) at 1/8 px sub-pixel phases, is subtracted from the
   patch's response and the residual searched again, ``max_peel`` times; a
   residual maximum must be a local maximum and exceed ``snr_min`` plus
   ``peel_guard`` times what was subtracted there (the template mismatch of
   a bright star is not a star).  Then, near the grid's middle and near
   each bright candidate merged into it where no star was found yet (the
   grid's maximum was a brighter neighbour), the residual's largest local
   maximum, with the same guard.  The stars of a patch with several are
   then fitted again, each with the others subtracted, near where they were
   (``refit_sweeps`` times).  No second filtering pass: the peeling works
   on the responses only.
6. Detections from different patches closer than ``merge_px`` are one star
   (the first generation, then the one nearer its grid's middle, wins: a
   star near a grid's border is fitted without its neighbours beyond it).

Steps 1-5 run in compiled (numba) kernels: the frame-level steps 1-3 in
:mod:`extract._coarse_kernels`, steps 4-5 one candidate at a time in
:mod:`extract._patch_kernels` (cached on disk: the first call on a
machine compiles them, ~20 s; a uint16 frame is read as it is, any other as
float32).

The template is the same for the whole frame (the boresight streak of the
context, ``ctx.blur_px`` of shape (2,)); rotation about the boresight makes
streaks vary over the field and is not handled (known limitation).  The filter tables are
built for a new streak vector (1.1-3.4 ms at 0-10 deg/s) and cached.  The result is the
extractors' structured array (:data:`extract.detections.DETECTION_DTYPE`), one row per
detection, in frame pixels; :func:`extract.matching.match_truth` scores it against a frame's
truth (recall of guide stars, false alarms).
"""

from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np
from scipy.spatial import cKDTree
from scipy.special import erf

from ..core.errors import StarsmearError
from ..sim.psf import trail_autocorrelation_grid, trail_density
from . import _coarse_kernels as _coarse
from . import _patch_kernels as _patch
from .context import FrameContext
from .detections import FLAG_EDGE, FLAG_SATURATED, empty_detections

__all__ = ["FullFrameConfig", "LineFilter", "detect_streaks", "line_filter_tables",
           "streak_kernel"]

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
    k = trail_density(dx, dy, b, sigma_px)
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
    (:func:`extract._coarse_kernels.background`).
    """
    H, W = img.shape
    tiled = bool(tile_px and H % tile_px == 0 and W % tile_px == 0 and H // tile_px > 1)
    mesh, level, sigma = _coarse.background(img, 8, tile_px // 8 if tiled else 0)
    return (mesh if tiled else None), max(sigma, 1e-3), float(level)


_PHASES = 8   # sub-pixel phases per pixel of the tabulated star responses
_R_SMALL = 3  # search radius (px) of the faint candidates; a bright one's own star lies within it


class LineFilter(NamedTuple):
    """The coarse matched filter of a straight streak on the 2 x 2-binned frame.

    Attributes
    ----------
    transpose : bool
        The streak runs closer to the x axis than to the y axis: the binned
        frame is filtered transposed, so that its lines advance row by row.
    t : float
        Binned px the streak advances across per row of the (possibly
        transposed) binned frame, |t| <= 1.
    sh : float
        Across profile: sigma (binned px) of the Gaussian cut of the streak
        along a row.
    box : float
        Along profile, its flat part: this weight on rows ``box_rows[0]`` to
        ``box_rows[1]`` (offsets from the middle row, inclusive); 0: none.
    box_rows : tuple of int
    tap_rows : (m,) int64 array
        Along profile, the rest: row offsets and weights ``tap_w`` (float32).
    tap_w : (m,) float32 array
    """

    transpose: bool
    t: float
    sh: float
    box: float
    box_rows: tuple[int, int]
    tap_rows: np.ndarray
    tap_w: np.ndarray

    def along(self) -> tuple[np.ndarray, np.ndarray]:
        """The along profile (unit L2 norm): row offsets and their weights."""
        rows = np.concatenate([self.tap_rows, self.box_rows if self.box else []]).astype(int)
        j = np.arange(rows.min(), rows.max() + 1)
        w = np.where((j >= self.box_rows[0]) & (j <= self.box_rows[1]), self.box, 0.0)
        np.add.at(w, self.tap_rows - j[0], self.tap_w)
        return j, w


_BOX_TOL = 0.01   # along weights within this fraction of the largest are the box's
_BOX_MIN = 6      # rows of the shortest box: it costs two rows' reads and a running sum


def line_filter_tables(blur_px: np.ndarray, sigma_px: float) -> LineFilter:
    """Tables of :func:`extract._coarse_kernels.line_filter` for a streak on the binned frame.

    Parameters
    ----------
    blur_px : (2,) array
        Streak vector (full-resolution px).
    sigma_px : float
        Spot sigma (full-resolution px) of the pixel-integrated frame
        (sigma^2 + 1/12).

    Returns
    -------
    LineFilter
        The streak advances ``t`` per row along its major axis; the binned
        spot is a Gaussian of variance ``sigma_px^2 / 4 + 1/16`` (the
        full-resolution pixel integration and the 2 x 2 mean together are
        the binned pixel's 1/12), so the streak's flux per row is a box of
        its extent in rows convolved with that Gaussian, and its cut along
        a row a Gaussian widened by sqrt(1 + t^2).  The along profile is
        split into a box (the rows within 1 % of the largest weight, if
        six or more) and taps (the rest, those above 1 % of the largest),
        then scaled to unit norm: it differs from the model by < 2e-4 of
        its energy (an SNR loss < 1e-4).
    """
    b = np.asarray(blur_px, dtype=float).reshape(2) / 2.0
    transpose = bool(abs(b[0]) > abs(b[1]))
    major, minor = (b[0], b[1]) if transpose else (b[1], b[0])
    t = float(minor / major) if major != 0 else 0.0
    sb = math.sqrt(sigma_px ** 2 / 4.0 + 1.0 / 16.0)
    ext = abs(major)
    J = int(math.ceil(ext / 2 + 4 * sb))
    j = np.arange(-J, J + 1)
    # the along-track factor of eq (4) (sim.psf.trail_density) on the 2 x 2-binned grid with
    # the binned width sb, up to a constant (normalised below); the coarse filter is an
    # approximation of the one model, checked against it in tests/test_fullframe_kernels.py
    if ext > 1e-6:
        w = erf((j + ext / 2) / (math.sqrt(2) * sb)) - erf((j - ext / 2) / (math.sqrt(2) * sb))
    else:
        w = np.exp(-0.5 * (j / sb) ** 2)
    w /= w.max()
    flat = np.flatnonzero(w >= 1.0 - _BOX_TOL)         # contiguous about the middle
    box = float(np.mean(w[flat])) if len(flat) >= _BOX_MIN else 0.0
    lo, hi = (int(j[flat[0]]), int(j[flat[-1]])) if box else (0, 0)
    rest = w - np.where((j >= lo) & (j <= hi), box, 0.0)
    taps = np.flatnonzero(np.abs(rest) >= _BOX_TOL)
    tap_w = rest[taps]
    scale = 1.0 / math.sqrt(box * box * (hi - lo + 1) * (box != 0) + float(np.sum(tap_w ** 2)))
    tap_rows = j[taps].astype(np.int64)
    tap_w = (tap_w * scale).astype(np.float32)
    for a in (tap_rows, tap_w):
        a.setflags(write=False)
    return LineFilter(transpose, t, sb * math.sqrt(1.0 + t * t), box * scale, (lo, hi),
                      tap_rows, tap_w)


@functools.lru_cache(maxsize=8)
def _filters(bx: float, by: float, sigma_px: float):
    """Everything of the matched filter that depends on the streak only (cached per frame rate).

    Returns the full-resolution kernel ``k`` (K, K) (:func:`streak_kernel`
    less its taps far from the streak), the coarse line filter
    (:func:`line_filter_tables`), ``resp`` (PH, PH, 2K - 1, 2K - 1): the
    matched-filter response to a unit-amplitude star at sub-pixel phase (phy, phx)
    (offsets (i - PH/2 + 1/2) / PH px), ``resp[..., K - 1 + v, K - 1 + u]`` at integer
    offset (u, v) from it (0 beyond: the kernels read it so,
    :func:`extract._patch_kernels._star`), and the L2 norm of the unit-flux streak.
    """
    blur = np.array([bx, by])
    k = streak_kernel(blur, sigma_px)
    # the taps holding together less than 1e-7 of its energy (the corners of
    # its bounding square, far from the streak) are dropped: fewer to correlate
    e = np.sort((k.astype(np.float64) ** 2).ravel())
    tiny = e[np.searchsorted(np.cumsum(e), 1e-7)]
    k = np.where(k.astype(np.float64) ** 2 >= tiny, k, 0.0).astype(np.float32)
    k /= np.sqrt(np.sum(k.astype(np.float64) ** 2)).astype(np.float32)
    K = k.shape[0]
    h = K // 2
    dx0, dy0 = np.meshgrid(*(2 * [np.arange(-h, h + 1, dtype=float)]))
    gnorm = math.sqrt(float(np.sum(trail_density(dx0, dy0, blur, sigma_px) ** 2)))
    ph = (np.arange(_PHASES) + 0.5) / _PHASES - 0.5
    # the response to a star is the trail's autocorrelation (the kernel is the sampled
    # trail), in closed form: the pixel sum and the integral differ by <= 4 exp(-pi^2 s^2)
    # = 3.1e-4 of the peak at s = 0.98 px, ~90x less than the 2.7 % that the table's phase
    # steps (a star up to 1/16 px from its phase) leave.  The phases and the response are
    # symmetric (ph[P - 1 - i] = -ph[i]; phase -ph is +ph turned by 180 degrees): half the
    # table (j P + i < P^2 / 2) is evaluated, the rest mirrored
    jj, ii = np.divmod(np.arange(_PHASES * _PHASES // 2), _PHASES)
    E = 2 * K - 1
    resp = np.zeros((_PHASES, _PHASES, E, E), np.float32)
    trail_autocorrelation_grid(np.arange(E, dtype=float) - (K - 1),
                               np.stack([ph[ii], ph[jj]], axis=1), blur, sigma_px,
                               divide_by=gnorm * gnorm,
                               out=resp.reshape(_PHASES * _PHASES, E, E)[:len(jj)])
    for j, i in zip(jj, ii):
        resp[_PHASES - 1 - j, _PHASES - 1 - i] = resp[j, i, ::-1, ::-1]
    for a in (k, resp):
        a.setflags(write=False)
    return k, line_filter_tables(blur, sigma_px), resp, gnorm


def _search(f: np.ndarray, cx: np.ndarray, cy: np.ndarray, pb: np.ndarray, area: np.ndarray,
            r: int, k: np.ndarray, resp: np.ndarray, sigma: float, bg0: float,
            cfg: FullFrameConfig, climb: int = 0, merged: np.ndarray | None = None) -> list:
    """Full-resolution matched filter and peeling around candidates (cx, cy) (px).

    A patch of the frame around each candidate (beyond the frame edge the
    background ``bg0``, so a streak cut by the edge is matched by the whole
    template), minus its background ``pb``, is correlated with the streak
    ``k`` over a search grid of +-r px.  Its maximum inside the grid's border
    that is a local maximum and reaches ``snr_min`` is a star (on a wide
    grid, ``climb`` = 0, whose maximum is not one, the largest local maximum
    within ``_R_SMALL`` of the middle); its response, tabulated at its
    sub-pixel phase (``resp``), is subtracted and the residual searched
    again, up to ``max_peel`` times (close pairs, clusters; its maximum must
    be a local maximum above ``snr_min`` plus ``peel_guard`` times what was
    subtracted there), with no second filtering pass.  A response still
    rising at the border of the grid is searched again on a grid centred on
    its maximum, up to ``climb`` times.  Then, near the grid's middle and
    near each of the candidates ``merged`` into it where no star was found
    yet, the residual's largest local maximum, with the same guard.  The
    stars of a patch with several are then fitted again, each with the
    others subtracted.  The loops are compiled
    (:mod:`extract._patch_kernels`).

    Parameters
    ----------
    f : (H, W) array
        The frame (uint16 or float32).
    cx, cy : (n,) int64 arrays
        The candidates: the grids' middles (px).
    pb, area : (n,) arrays
        Their background (DN) and coarse area (binned px).
    r : int
        Search radius (px).
    k, resp : arrays
        The kernel and the tabulated responses (:func:`_filters`).
    sigma, bg0 : float
        Per-pixel noise and median background (DN).
    cfg : FullFrameConfig
    climb : int
        Hill-climbs of a response rising to the grid's border.
    merged : (n, A, 2) int64 array, optional
        Offsets (dx, dy) (px) from the middle of the candidates merged into
        each; ``r + 1``: none.

    Returns
    -------
    list of tuple
        Per call, the stars' (x, y, snr, amplitude, generation, bkg, peak,
        npix, distance from the grid's middle (px)) arrays.
    """
    sk = np.float32(np.sum(k))
    K = k.shape[0]
    S = 2 * r + 1
    cpre = np.zeros((0, S, S), np.float32)
    if S > 7 and climb == 0:
        # large grids: all patches side by side in one OpenCV correlation (by DFT)
        P = K + 2 * r
        n = len(cx)
        raw = _patch.gather_patches(f, cx - P // 2, cy - P // 2, P, float(bg0))
        mt = cv2.matchTemplate(raw, k, cv2.TM_CCORR)
        # patch i's grid: columns i P .. i P + S - 1 of the correlation
        cpre = np.lib.stride_tricks.as_strided(mt, (n, S, S), (P * mt.strides[1],) + mt.strides,
                                               writeable=False)
    ox, oy, c, ym, xm, val, sy, sx, keep = _patch.search_patches(
        f, cx, cy, pb, r, k, sk, float(sigma), float(bg0), float(cfg.snr_min), climb, _QUAD_PINV,
        cpre, _R_SMALL)
    if not np.any(keep):
        return []
    # candidates whose maxima coincide and whose search regions nearly do are one
    idx = np.flatnonzero(keep)
    key = ((((oy[idx] + ym[idx]) * 8192 + ox[idx] + xm[idx]) * 1024 + (oy[idx] // 4) % 1024)
           * 1024 + (ox[idx] // 4) % 1024)
    _, first = np.unique(key, return_index=True)
    idx = np.sort(idx[first])
    # the anchors of the peeling, in grid (y, x): the middle, the merged candidates
    n = len(cx)
    m = merged if merged is not None else np.zeros((n, 0, 2), np.int64)
    anchors = np.full((n, 1 + m.shape[1], 2), -1, np.int64)
    anchors[:, 0] = r
    inside = np.all(np.abs(m) <= r - 1, axis=2)
    anchors[:, 1:, 0] = np.where(inside, r + m[:, :, 1], -1)
    anchors[:, 1:, 1] = np.where(inside, r + m[:, :, 0], -1)
    pi, gen, x, y, val, amp, peak = _patch.peel_patches(
        f, ox[idx], oy[idx], c[idx], ym[idx], xm[idx], val[idx], sy[idx], sx[idx], resp,
        k.shape[0], float(sigma), float(bg0), float(cfg.snr_min), cfg.max_peel,
        float(cfg.peel_guard), cfg.refit_sweeps, _QUAD_PINV, anchors[idx], _R_SMALL)
    # the distance of each star from its grid's middle
    off = ox[idx][pi] + r + K // 2, oy[idx][pi] + r + K // 2
    dmid = np.hypot(x - off[0], y - off[1])
    pi = idx[pi]
    return [(x, y, val / sigma, amp, gen, pb[pi], peak, 4 * area[pi], dmid)]


def _merge_bright(xc: np.ndarray, yc: np.ndarray, top: np.ndarray, ib: np.ndarray,
                  radius: float) -> tuple[np.ndarray, np.ndarray]:
    """The bright candidates that lead a wide search, and those merged into each.

    Parameters
    ----------
    xc, yc, top : (n,) arrays
        Candidates (binned px) and their coarse response.
    ib : (m,) int array
        The bright ones.
    radius : float
        In order of decreasing response, a bright candidate within this
        (Chebyshev, binned px) of a stronger leading one is merged into the
        first such.

    Returns
    -------
    lead : (l,) int64 array
        Indices of the leading candidates, by decreasing response.
    members : (l, A) int64 array
        Indices of the candidates merged into each (-1: none); A >= 1.
    """
    ib = ib[np.argsort(-top[ib], kind="stable")]
    owner = np.full(len(ib), -1)
    if len(ib) > 1:
        tree = cKDTree(np.stack([xc[ib], yc[ib]], axis=1))
        for i, j in sorted(tree.query_pairs(radius, p=np.inf)):
            if owner[i] < 0 and owner[j] < 0:
                owner[j] = i
    lead = np.flatnonzero(owner < 0)
    members = [np.flatnonzero(owner == i) for i in lead]
    out = np.full((len(lead), max([1] + [len(q) for q in members])), -1, np.int64)
    for row, q in zip(out, members):
        row[:len(q)] = ib[q]
    return ib[lead].astype(np.int64), out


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
    # the tables are cached per streak, quantised to 1/32 px (a negligible
    # mismatch), so a slowly changing rate reuses them
    bq = np.round(blur * 32.0) / 32.0
    k, lf, resp, gnorm = _filters(float(bq[0]), float(bq[1]), round(s, 4))
    K = k.shape[0]
    h = K // 2
    # the kernels read C-contiguous uint16 frames as they are, others as float32
    # (two compiled variants)
    f = np.ascontiguousarray(img, dtype=np.uint16 if img.dtype == np.uint16 else np.float32)
    H, W = f.shape
    mesh, sigma, bg0 = _background(f, cfg.tile_px)
    # --- coarse matched filter on the 2 x 2-binned frame (transposed if the
    # streak is closer to the x axis), less the background mesh; the frame is
    # extended by reflection, so the edges see the sky too
    mesh_b = np.full((1, 1), bg0, np.float32) if mesh is None else (
        np.ascontiguousarray(mesh.T) if lf.transpose else mesh)
    resp_b, phase, bmax = _coarse.line_filter(_coarse.bin2(f, lf.transpose), mesh_b, lf.t, lf.sh,
                                            lf.box, *lf.box_rows, lf.tap_rows, lf.tap_w)
    thr = float(cfg.coarse_snr_frac * cfg.snr_min * sigma / 2.0)   # filter units
    # --- candidates: the maxima of the coarse response above the threshold
    # within a square of a quarter of the full-resolution search radius r
    # (the search then covers every maximum suppressed here), with at least
    # min_area_px coarse pixels above the threshold in their 5 x 5 (a lone one
    # is noise, a hot pixel or a cosmic-ray hit)
    out = empty_detections(0)
    xb, yb, pb, area, top = _coarse.candidates(resp_b, bmax, max(1, r // 4), thr, mesh_b,
                                             cfg.min_area_px)
    if len(xb) == 0:
        return out
    # the streak's middle in binned px: the response at (x, y) is that of a
    # streak at x + e(y) + phase / 2 (line_filter), back in frame axes
    u = xb + (yb * lf.t - np.floor(yb * lf.t + 0.5)) + 0.5 * phase[yb, xb]
    xc, yc = (yb.astype(float), u) if lf.transpose else (u, yb.astype(float))
    # --- full resolution, then peeling (see _search); binned pixel I covers
    # full-resolution pixels 2I and 2I + 1
    cx = np.floor(2.0 * xc + 1.0).astype(np.int64)
    cy = np.floor(2.0 * yc + 1.0).astype(np.int64)
    bright = top >= cfg.peel_snr * sigma / 2.0
    # a bright star's wide response holds several maxima: one wide search
    # per half its radius (the strongest), the others merged into it (its
    # peeling looks for a star near each of them)
    lead, members = _merge_bright(xc, yc, top, np.flatnonzero(bright), max(1, r_big // 4))
    merged = np.where((members >= 0)[:, :, None],
                      np.stack([cx[members] - cx[lead, None], cy[members] - cy[lead, None]], axis=2),
                      r_big + 1)
    faint = np.flatnonzero(~bright)
    rows = []
    if len(faint):
        rows += _search(f, cx[faint], cy[faint], pb[faint], area[faint], _R_SMALL, k, resp,
                        sigma, bg0, cfg, 2)
    if len(lead):
        rows += _search(f, cx[lead], cy[lead], pb[lead], area[lead], r_big, k, resp, sigma,
                        bg0, cfg, 0, merged)
    if not rows:
        return out
    x, y, snr, amp, gen, bkg, peak, npix, dmid = (np.concatenate([q[i] for q in rows])
                                                  for i in range(9))
    # --- duplicates (a star peeled in one patch is the primary of another;
    # one near a grid's border is fitted without its neighbours beyond it):
    # the primary, then the one nearer its grid's middle, wins
    order = np.lexsort((dmid, gen))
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
