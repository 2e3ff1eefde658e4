"""Fast path: render only N x N tracking windows, statistically identical to cropping a frame.

Windows are placed so that the centre (x, y) lies in the middle pixel (odd
N) or within half a pixel of the middle (even N):
``origin = floor(centre - (N - 1) / 2 + 1/2)``.  A window not fully on the
detector is **dropped** (every window has the same size; ``index`` says which
requested centres were kept).

Star signal: the same spot model as the full frame (the sub-stepped path of
:func:`sim.smear.sample_paths`, the tabulated pixel-integrated profiles of
:mod:`sim.smear`), but evaluated only on the window pixels.  For every
(star, window) pair whose spot box (+-6 sigma around the path, as in the
full frame) meets the window, each sub-step's x and y profiles are taken
over the window's N columns and N rows (:func:`sim.smear.span_profiles`,
the very numbers of the full frame's tables), and the pair's patch is
``sum_k gy_k (x) gx_k`` = one float64 matrix product (the pairs of a window
summed in the same product).  The sub-step count K is the full frame's (the
longest path of all the scene's stars).  Differences from the crop of a full
frame: rounding, and the far tails beyond a star's box (< 3e-9 of its flux per
pixel, which the crop sets to 0) -- within 1e-6 of the peak, tested in
tests/test_render_windows.py.

Negligible pairs are skipped: a pair whose total signal in the window is
bounded (Gaussian tail of the gap between the path and the window) below
``NEGLIGIBLE_E`` = 1e-3 e- is not drawn (against a read noise of tens of e-
per pixel; tested in tests/test_render_windows.py).

Noise: :mod:`sim.noise` applied per window pixel, with the fixed patterns
(PRNU, DSNU, hot pixels) taken at the window's detector coordinates.  Shot
and read noise are independent per pixel, so a window equals the crop of a
full frame in distribution; overlapping windows get independent noise in
their shared pixels (a crop would share it).  Cosmic rays are drawn for the
total window area and clipped to the window they start in.

Truth (``WindowStack.truth``): the stars whose spot box meets a window, as
rows of :data:`sim.frame.TRUTH_DTYPE`; computed on first access (it needs
each star's whole box for ``PEAK_SNR``), so a caller that only wants the
pixels does not pay for it.
"""

from __future__ import annotations

import logging

import numpy as np
from scipy.special import ndtr

from sim.adc import quantize
from sim.errors import StarsmearError
from sim.frame import empty_truth
from sim.noise import DetectorEffects, cosmic_charge, expected_charge, shot_and_read
from sim.render import _truth, normalize_rng, on_detector_peak, star_rates
from sim.scene import Scene
from sim.sensor import Sensor
from sim.smear import (
    _DIRECT_MAX_SUBSTEPS,
    NSIGMA,
    Paths,
    _direct_profiles,
    _row_weights,
    draw_paths,
    path_substeps,
    positions,
    sample_paths,
    span_profiles,
    substep_count,
)

__all__ = ["WindowStack", "render_windows", "window_origins", "NEGLIGIBLE_E"]

log = logging.getLogger(__name__)

#: A (star, window) pair whose signal in the window is provably below this (electrons) is skipped.
NEGLIGIBLE_E = 1e-3
#: Largest number of profile values (pairs x sub-steps x N, per axis) evaluated at once.
_MAX_VALUES = 1_000_000


class WindowStack:
    """Rendered windows.

    pixels : (m, N, N) uint16 grey levels (float32 electrons when ideal), [k, y, x]
    origins_xy : (m, 2) int, detector pixel (x, y) of each window's [0, 0]
    index : (m,) int, which of the requested centres each window belongs to
    truth : structured array (sim.frame.TRUTH_DTYPE) of the stars touching a window
        (computed on first access)
    """

    __slots__ = ("pixels", "origins_xy", "index", "_truth")

    def __init__(self, pixels: np.ndarray, origins_xy: np.ndarray, index: np.ndarray, truth):
        self.pixels = pixels
        self.origins_xy = origins_xy
        self.index = index
        self._truth = truth  # an array, or a function that makes it

    @property
    def truth(self) -> np.ndarray:
        if callable(self._truth):
            self._truth = self._truth()
        return self._truth

    def __iter__(self):  # windows, origins, truth = render_windows(...)
        return iter((self.pixels, self.origins_xy, self.truth))


def window_origins(centres_xy, size_px: int, sensor: Sensor) -> tuple[np.ndarray, np.ndarray]:
    """Origins (m, 2) of the windows fully on the detector, and their indices."""
    c = np.asarray(centres_xy, dtype=float).reshape(-1, 2)
    org = np.floor(c - (size_px - 1) / 2 + 0.5).astype(np.int64)
    ok = (np.all(np.isfinite(c), axis=1) & (org[:, 0] >= 0) & (org[:, 1] >= 0)
          & (org[:, 0] + size_px <= sensor.width_px) & (org[:, 1] + size_px <= sensor.height_px))
    return org[ok], np.flatnonzero(ok)


def render_windows(scene: Scene, sensor: Sensor, centres_xy, size_px: int, *, rng=None,
                   ideal: bool = False, integrated: bool = True,
                   effects: DetectorEffects | None = None,
                   max_skew: float = 0.02) -> WindowStack:
    """Render N x N windows around ``centres_xy`` (n, 2) pixel positions.

    Parameters as :func:`sim.render.render`; ``size_px`` is N.
    """
    if int(size_px) != size_px or size_px < 1:
        raise StarsmearError(f"window size must be a positive whole number, got {size_px!r}")
    N = int(size_px)
    gen, _ = normalize_rng(rng)
    effects = effects or DetectorEffects()
    org, index = window_origins(centres_xy, N, sensor)
    m = len(org)
    T = scene.exposure_s
    stack, truth = window_signal(scene, sensor, org, N, integrated=integrated)
    if ideal:
        bg = ((sensor.background_e_per_px_per_s if effects.background else 0.0)
              + (sensor.dark_current_e_per_s if effects.dark_current else 0.0)) * T
        pixels = (stack + bg).astype(np.float32)
    else:
        lam = expected_charge(stack, sensor, exposure_s=T, effects=effects, origins_xy=org)
        e = shot_and_read(lam, sensor, effects=effects, rng=gen, max_skew=max_skew)
        if effects.cosmic_rays and m:
            cr = cosmic_charge(e.shape, sensor, exposure_s=T, rng=gen)
            if cr is not None:
                e += cr
        pixels = quantize(e, sensor, full_well=effects.full_well)
    return WindowStack(pixels=pixels, origins_xy=org, index=index, truth=truth)


#: Cell size (px) of the coverage grid of :func:`_near_windows`.
_CELL_PX = 8.0


def _near_windows(lox, hix, loy, hiy, org: np.ndarray, N: int, sensor: Sensor) -> np.ndarray:
    """Indices of (a superset of) the boxes [lox, hix] x [loy, hiy] that meet a window.

    A box meets window w iff its centre lies in w's pixel area grown by the
    box's half sizes; the windows grown by the largest half sizes are painted
    on a grid of 8 px cells (a 2-D difference array and two cumulative sums),
    and each box's centre is looked up: a few false candidates, no misses.
    Boxes with NaN never meet a window; boxes larger than a quarter of the
    detector are always candidates.
    """
    cx, cy = 0.5 * (lox + hix), 0.5 * (loy + hiy)
    hx, hy = 0.5 * (hix - lox), 0.5 * (hiy - loy)
    W, H = sensor.width_px, sensor.height_px
    lim = 0.25 * max(W, H)
    with np.errstate(invalid="ignore"):
        small = (hx < lim) & (hy < lim) & np.isfinite(cx) & np.isfinite(cy)
        big = ~small & np.isfinite(hx + hy + cx + cy)
    if not small.any():
        return np.flatnonzero(big)
    ax, ay = float(hx[small].max()), float(hy[small].max())
    g = 1.0 / _CELL_PX
    ncx = int((W + N + 2 * ax) * g) + 4
    ncy = int((H + N + 2 * ay) * g) + 4
    fx, fy = org[:, 0].astype(float), org[:, 1].astype(float)
    # grown window x in [fx - 1/2 - ax, fx + N - 1/2 + ax], cells offset by 1 (and clipped)
    i0 = np.clip(np.floor((fx - 0.5 - ax) * g) + 1, 0, ncx - 1)
    i1 = np.clip(np.floor((fx + (N - 0.5) + ax) * g) + 2, 0, ncx)
    j0 = np.clip(np.floor((fy - 0.5 - ay) * g) + 1, 0, ncy - 1)
    j1 = np.clip(np.floor((fy + (N - 0.5) + ay) * g) + 2, 0, ncy)  # exclusive
    # each grown window: +1 at its first cell and -1 past its last in each of its cell rows
    rows = j0[:, None] + np.arange(int((N + 2 * ay) * g) + 3)
    rows = np.where(rows < j1[:, None], rows, ncy) * (ncx + 1)  # unused rows: a spare row
    ends = np.concatenate([rows + i0[:, None], rows + i1[:, None]]).astype(np.intp).reshape(-1)
    sign = np.repeat(np.array([1.0, -1.0]), ends.size // 2)
    cover = np.bincount(ends, weights=sign, minlength=(ncy + 1) * (ncx + 1))
    cover = cover.astype(np.int32).reshape(ncy + 1, ncx + 1).cumsum(axis=1)
    with np.errstate(invalid="ignore"):
        sx = np.clip(np.floor(cx * g) + 1, 0, ncx - 1)
        sy = np.clip(np.floor(cy * g) + 1, 0, ncy - 1)
    sx[~small] = 0
    sy[~small] = 0
    near = (cover.reshape(-1)[(sy * (ncx + 1) + sx).astype(np.intp)] > 0) & small
    return np.flatnonzero(near | big)


def window_signal(scene: Scene, sensor: Sensor, org: np.ndarray, N: int, *,
                  integrated: bool = True):
    """Expected star electrons (m, N, N) float64 in the windows at ``org``, and the truth.

    Candidates: the stars whose path (ends and middle, +- 6 sigma + 2 px)
    comes near a window.  Sub-steps: the K of the full frame (from the longest
    path of *all* the scene's stars, so that a window is the crop of a full
    frame).  For a constant rate the path length is that of the start-middle-end
    polyline (the paths are straight to ~1e-7, so K differs from the 33-point
    rule of :func:`sim.smear.path_substeps` only if 1.05 L / step is that close
    to a whole number); otherwise the 33-point rule itself.
    The truth is returned as a function (evaluated by :class:`WindowStack` on
    first access).
    """
    m = len(org)
    stack = np.zeros((m, N, N))
    st = scene.stars
    if not len(st) or not m:
        return stack, empty_truth
    T = scene.exposure_s
    tr = sensor.row_readout_us * 1e-6
    R = (sensor.height_px - 1) / 2 * tr
    t_lo, t_hi = -T / 2 - R, T / 2 + R
    motion = scene.motion
    xs, ys = positions(st.u_icrs, scene.attitude, motion, sensor, np.array([t_lo, 0.0, t_hi]))
    x0, x1, x2 = xs.T
    y0, y1, y2 = ys.T
    if motion.is_constant:
        seg = np.hypot(x1 - x0, y1 - y0) + np.hypot(x2 - x1, y2 - y1)
        seg = seg[np.isfinite(seg)]
        K = substep_count(float(seg.max()) if seg.size else 0.0, sensor)
    else:
        K = path_substeps(st.u_icrs, scene.attitude, motion, sensor, t_lo_s=t_lo, t_hi_s=t_hi)
    reach = NSIGMA * sensor.psf_sigma_px + 2.0
    cand = _near_windows(np.fmin(np.fmin(x0, x1), x2) - reach, np.fmax(np.fmax(x0, x1), x2) + reach,
                         np.fmin(np.fmin(y0, y1), y2) - reach, np.fmax(np.fmax(y0, y1), y2) + reach,
                         org, N, sensor)
    if not len(cand):
        return stack, empty_truth
    u = st.u_icrs[cand]
    paths = sample_paths(u, scene.attitude, motion, sensor, t_lo_s=t_lo, t_hi_s=t_hi,
                         substeps=K)
    x, y = paths.x_px, paths.y_px
    finite = np.isfinite(x.sum(axis=1) + y.sum(axis=1))
    if not finite.all():
        cand, u, x, y = cand[finite], u[finite], x[finite], y[finite]
        paths = Paths(t_s=paths.t_s, dt_s=paths.dt_s, x_px=x, y_px=y)
    flux = star_rates(scene, sensor, cand) * T
    # each star's own box, as in the full frame: +-6 sigma around its sub-step centres
    sigma = sensor.psf_sigma_px
    pad = NSIGMA * sigma
    xlo, xhi = x.min(axis=1), x.max(axis=1)
    ylo, yhi = y.min(axis=1), y.max(axis=1)
    fx, fy = org[:, 0].astype(float), org[:, 1].astype(float)
    ovl = ((np.floor(xlo - pad) <= fx[:, None] + (N - 1)) & (np.ceil(xhi + pad) >= fx[:, None])
           & (np.floor(ylo - pad) <= fy[:, None] + (N - 1))
           & (np.ceil(yhi + pad) >= fy[:, None]))  # (m, n)

    def truth():
        t = np.flatnonzero(ovl.any(axis=0))
        sub = Paths(t_s=paths.t_s, dt_s=paths.dt_s, x_px=x[t], y_px=y[t])
        patches, px0, py0 = draw_paths(sub, flux[t], sigma, exposure_s=T,
                                       integrated=integrated, row_time_s=tr,
                                       cy_rows=sensor.cy_px)
        peak = on_detector_peak(patches, px0, py0, sensor)
        lit = peak > 0
        return _truth(scene, sensor, cand[t[lit]], u[t[lit]], flux[t[lit]], peak[lit])

    wi, si = np.nonzero(ovl)  # sorted by window
    # skip pairs whose whole signal in the window is provably negligible: per sub-step the
    # spot's mass in the window is at most Phi(-gap_x / sigma) Phi(-gap_y / sigma), the gaps
    # from the path's bounding box to the window's pixel edges (less 1/2 px for point sampling)
    slack = 0.5 if integrated else 1.0
    gx = np.maximum(np.maximum(fx[wi] - slack - xhi[si], xlo[si] - (fx[wi] + N - 1 + slack)), 0)
    gy = np.maximum(np.maximum(fy[wi] - slack - yhi[si], ylo[si] - (fy[wi] + N - 1 + slack)), 0)
    big = flux[si] * ndtr(gx * (-1 / sigma)) * ndtr(gy * (-1 / sigma)) >= NEGLIGIBLE_E
    if not big.all():
        wi, si = wi[big], si[big]
    if len(wi):
        _draw_pairs(stack, x, y, paths, flux, si, wi, org, N, sigma=sigma, exposure_s=T,
                    integrated=integrated, row_time_s=tr, cy_rows=sensor.cy_px)
    return stack, truth


def _draw_pairs(stack, x, y, paths, flux, si, wi, org, N, *, sigma, exposure_s, integrated,
                row_time_s, cy_rows):
    """Add the spots of the (star si, window wi) pairs (sorted by window) into ``stack``.

    The pairs are grouped by how many share a window (c); the windows of a
    group are one batched product (n_c, N, c K) @ (n_c, c K, N), which also
    sums their stars.  Profiles of at most ``_MAX_VALUES`` values at a time.
    """
    K = x.shape[1]
    p = len(si)
    first = np.flatnonzero(np.r_[True, wi[1:] != wi[:-1]])
    count = np.diff(np.r_[first, p])
    if count.max() > 1:  # order the pairs by (count, window, star)
        order = np.argsort(np.repeat(count, count), kind="stable")
        si, wi = si[order], wi[order]
    rolling = row_time_s > 0
    direct = K <= _DIRECT_MAX_SUBSTEPS

    def factors(sl):  # (pairs, K, N) float64: scaled y profiles, x profiles
        s, w = si[sl], wi[sl]
        n = len(s)
        d = np.concatenate([x[s] - org[w, 0, None], y[s] - org[w, 1, None]])  # x, then y
        if direct:
            g = _direct_profiles(d, N, sigma, integrated)
        else:
            g = span_profiles(d, N, sigma, integrated=integrated)
        gx, gy = g[:n], g[n:]
        if rolling:
            rows = org[w, 1, None] + np.arange(N)[None, :]
            gy = gy * _row_weights(rows, paths.t_s, paths.dt_s, exposure_s=exposure_s,
                                   row_time_s=row_time_s, cy_rows=cy_rows)
            scale = flux[s]
        else:
            scale = flux[s] * (paths.dt_s / exposure_s if exposure_s > 0 else 1.0 / K)
        return (np.multiply(gy, scale[:, None, None], dtype=np.float64),
                np.asarray(gx, dtype=np.float64))

    cap = max(1, _MAX_VALUES // (K * N))  # pairs per evaluation
    whole = factors(slice(None)) if p <= cap else None
    a = 0
    for c in np.unique(count):
        nw_all = int(np.count_nonzero(count == c))
        step = nw_all if whole is not None else max(1, cap // c)
        for j in range(0, nw_all, step):
            nw = min(step, nw_all - j)
            sl = slice(a, a + nw * c)
            gy, gx = (whole[0][sl], whole[1][sl]) if whole is not None else factors(sl)
            stack[wi[sl][::c]] = np.matmul(gy.reshape(nw, c * K, N).transpose(0, 2, 1),
                                           gx.reshape(nw, c * K, N))
            a += nw * c
