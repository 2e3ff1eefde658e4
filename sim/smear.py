"""Smear along the true attitude path: sub-stepped star trajectories, drawn in batches.

The exposure is integrated over time at the nodes of :func:`smear_paths`: Gauss-Legendre
nodes over each star's own exposure (:mod:`sim.quadrature`: ~1.3 per sigma of the
frame's longest path, within 1e-6 of a spot's peak), or where that does not hold (a slow
rolling shutter and a fast star) K equal sub-steps (midpoint rule) whose spacing on the
detector is at most ``sigma / 4`` for the fastest-moving star of the frame (~1e-3 of
the peak; :func:`sample_paths`).  Every node's
star position comes from the propagated attitude (:func:`sim.attitude.propagate`,
so boresight roll, angular acceleration and jitter are all included) and the
camera model (:func:`sim.camera.project`); the pixel-integrated (or
point-sampled) Gaussian spots of all sub-steps are summed.  Per star this is
:class:`sim.psf.SampledTrail`; here it is vectorised over stars: separable
x and y profiles (n, K, nx) and (n, K, ny) and one batched matrix product.
The profiles are the one spot model, :func:`sim.psf.pixel_gaussian`:
evaluated directly for K <= 4, otherwise interpolated in tables of it
(:func:`sim.profiles.profile_table`, also read by the window kernels).

Rolling shutter (``row_time_s > 0``): row y integrates over
[t_y - T/2, t_y + T/2] with t_y = (y - (H - 1)/2) * row_time_s.  The Gauss-Legendre
nodes are offsets from each star's own row time, and each row of its box corrects for
its few rows' difference to first order (:func:`node_weights`); the midpoint sub-steps
cover the whole read-out span, and each (sub-step, row) pair is weighted by the exact
overlap of the sub-step with that row's window.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .attitude import AngularMotion, propagate, rotated_row_major
from .camera import camera_constants, pixel, project, project_rotated
from .profiles import profile_table, table_row
from .psf import pixel_gaussian
from .quadrature import gauss_nodes, node_weight, use_gauss
from .sensor import Sensor

__all__ = ["Paths", "positions", "positions_each", "positions_about", "sample_paths",
           "smear_paths", "longest_path_px", "node_weights",
           "substep_times", "substep_count", "path_substeps", "boxes", "draw_paths", "accumulate",
           "on_detector_max", "path_lengths", "NSIGMA"]

log = logging.getLogger(__name__)

#: Half-size of a spot's box in sigmas (the flux outside is < 2e-9 per axis).
NSIGMA = 6.0
_MAX_SUBSTEPS = 20_000


@dataclass(frozen=True, eq=False)
class Paths:
    """Sub-step positions of n stars.

    t_s : (K,) sub-step centre times (s from the frame's mid-exposure), or with ``w`` the
        node offsets from each star's reference instant (:mod:`sim.quadrature`)
    dt_s : sub-step duration (midpoint rule; unused with ``w``)
    x_px, y_px : (n, K) positions (NaN behind the camera)
    w : (K,) Gauss-Legendre weights (fractions of the exposure; the two end nodes 0), or
        None for the midpoint rule
    t_ref_s : (n,) each star's reference instant (rolling shutter), or None (0)
    """

    t_s: np.ndarray
    dt_s: float
    x_px: np.ndarray
    y_px: np.ndarray
    w: np.ndarray | None = None
    t_ref_s: np.ndarray | None = None

    def select(self, keep) -> Paths:
        """The paths of the stars ``keep`` (a mask or indices)."""
        ref = None if self.t_ref_s is None else self.t_ref_s[keep]
        return Paths(t_s=self.t_s, dt_s=self.dt_s, x_px=self.x_px[keep], y_px=self.y_px[keep],
                     w=self.w, t_ref_s=ref)


def positions(u_icrs: np.ndarray, C_mid: np.ndarray, motion: AngularMotion, sensor: Sensor,
              t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel positions (n, len(t)) of ICRS unit vectors at times ``t_s``."""
    t_s = np.atleast_1d(np.asarray(t_s, dtype=float))
    return project_rotated(sensor, u_icrs, propagate(C_mid, motion, t_s))


def positions_each(u_icrs: np.ndarray, C_mid: np.ndarray, motion, sensor: Sensor,
                   t_each: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel positions of star i at its own times ``t_each[i]`` ((n,) or (n, m) s).

    The numbers of ``project(sensor, propagate(C_mid, motion, t)[i] @ u[i])``; at a
    constant rate in one compiled pass (Rodrigues' rotation of each instant, the
    rotated direction and its pixel, no (n m, 3, 3) array of attitudes).
    """
    u = np.ascontiguousarray(np.reshape(u_icrs, (-1, 3)), dtype=float)
    t = np.asarray(t_each, dtype=float)
    t2 = np.ascontiguousarray(t.reshape(len(u), -1))
    if motion.is_constant:
        x, y = np.empty(t2.shape), np.empty(t2.shape)
        _positions_each(u, np.ascontiguousarray(C_mid, dtype=float),
                        np.ascontiguousarray(motion.rate_rad_s, dtype=float), t2,
                        camera_constants(sensor), x, y)
    else:
        Cs = propagate(C_mid, motion, t2.reshape(-1))
        x, y = project(sensor, np.einsum("nij,nj->ni", Cs,
                                         np.repeat(u, t2.shape[1], axis=0)))
    return x.reshape(t.shape), y.reshape(t.shape)


def positions_about(u_icrs: np.ndarray, C_mid: np.ndarray, motion, sensor: Sensor,
                    t_mid: np.ndarray, offsets_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel positions (n, m) of star i at the instants ``t_mid[i] + offsets_s[j]``.

    :func:`positions_each` of those instants.  At a constant rate the rotations about
    one axis compose, R(-w (t + q)) = R(-w q) R(-w t): each star's direction is turned to
    its own ``t_mid`` once and then by the m rotations of the offsets, shared by every
    star (m + n Rodrigues rotations instead of n m; the directions differ from
    :func:`positions_each`'s by rounding, ~1e-16, i.e. ~1e-12 px).
    """
    u = np.ascontiguousarray(np.reshape(u_icrs, (-1, 3)), dtype=float)
    t = np.ascontiguousarray(np.reshape(t_mid, -1), dtype=float)
    q = np.ascontiguousarray(np.reshape(offsets_s, -1), dtype=float)
    if not motion.is_constant:
        return positions_each(u, C_mid, motion, sensor, t[:, None] + q[None, :])
    Cs = propagate(C_mid, motion, t)                        # (n, 3, 3)
    s = np.einsum("nij,nj->ni", Cs, u)                      # each star at its own t_mid
    Rq = propagate(np.eye(3), motion, q)                    # (m, 3, 3): R(-w q_j)
    x, y = np.empty((len(u), len(q))), np.empty((len(u), len(q)))
    _rotate_project(np.ascontiguousarray(s), np.ascontiguousarray(Rq), camera_constants(sensor),
                    x, y)
    return x, y


@njit(cache=True, fastmath=False)
def _rotate_project(s, R, cam, x, y):
    for i in range(s.shape[0]):
        s0, s1, s2 = s[i, 0], s[i, 1], s[i, 2]
        for j in range(R.shape[0]):
            sx = R[j, 0, 0] * s0 + R[j, 0, 1] * s1 + R[j, 0, 2] * s2
            sy = R[j, 1, 0] * s0 + R[j, 1, 1] * s1 + R[j, 1, 2] * s2
            sz = R[j, 2, 0] * s0 + R[j, 2, 1] * s1 + R[j, 2, 2] * s2
            x[i, j], y[i, j] = pixel(sx, sy, sz, cam)


@njit(cache=True, fastmath=False)
def _positions_each(u, C, w, t, cam, x, y):
    M = np.empty((1, 3, 3))
    for i in range(t.shape[0]):
        u0, u1, u2 = u[i, 0], u[i, 1], u[i, 2]
        for j in range(t.shape[1]):
            rotated_row_major(C, -w[0] * t[i, j], -w[1] * t[i, j], -w[2] * t[i, j], M, 0)
            # in numpy einsum's order ("nij,nj->ni": terms 0 and 2, then 1), so the
            # same bits as the propagate + einsum path
            sx = (M[0, 0, 0] * u0 + M[0, 0, 2] * u2) + M[0, 0, 1] * u1
            sy = (M[0, 1, 0] * u0 + M[0, 1, 2] * u2) + M[0, 1, 1] * u1
            sz = (M[0, 2, 0] * u0 + M[0, 2, 2] * u2) + M[0, 2, 1] * u1
            x[i, j], y[i, j] = pixel(sx, sy, sz, cam)


def substep_count(longest_px: float, sensor: Sensor, *, max_step_px: float | None = None) -> int:
    """Sub-steps K for a longest path of ``longest_px`` (spacing <= sigma / 4, 5 % margin)."""
    step = sensor.psf_sigma_px / 4.0 if max_step_px is None else max_step_px
    return int(min(_MAX_SUBSTEPS, max(1, math.ceil(1.05 * longest_px / step))))


def path_substeps(u_icrs: np.ndarray, C_mid: np.ndarray, motion: AngularMotion, sensor: Sensor,
                  *, t_lo_s: float, t_hi_s: float, max_step_px: float | None = None) -> int:
    """K of :func:`sample_paths`: from the longest 33-point polyline of the stars' paths."""
    longest = longest_path_px(u_icrs, C_mid, motion, sensor, t_lo_s=t_lo_s, t_hi_s=t_hi_s)
    if longest is None:
        return 1
    return substep_count(longest, sensor, max_step_px=max_step_px)


def longest_path_px(u_icrs: np.ndarray, C_mid: np.ndarray, motion: AngularMotion,
                    sensor: Sensor, *, t_lo_s: float, t_hi_s: float) -> float | None:
    """Length (px) of the longest 33-point polyline of the stars' paths over [t_lo_s,
    t_hi_s]; None when nothing moves (no stars, no span or no rate)."""
    u = np.asarray(u_icrs, dtype=float).reshape(-1, 3)
    if not (t_hi_s > t_lo_s and len(u) and np.any(motion.omega(np.linspace(t_lo_s, t_hi_s, 9)))):
        return None
    tc = np.linspace(t_lo_s, t_hi_s, 33)
    xc, yc = positions(u, C_mid, motion, sensor, tc)
    seg = path_lengths(xc, yc)
    seg = seg[np.isfinite(seg)]
    return float(seg.max()) if seg.size else 0.0


def substep_times(t_lo_s: float, t_hi_s: float, k: int) -> tuple[np.ndarray, float]:
    """Centres (k,) and duration of the k equal sub-steps of [t_lo_s, t_hi_s] (midpoint rule)."""
    dt = (t_hi_s - t_lo_s) / k
    return t_lo_s + (np.arange(k) + 0.5) * dt, dt


def sample_paths(u_icrs: np.ndarray, C_mid: np.ndarray, motion: AngularMotion, sensor: Sensor,
                 *, t_lo_s: float, t_hi_s: float, max_step_px: float | None = None,
                 substeps: int | None = None) -> Paths:
    """Sub-stepped trajectories over [t_lo_s, t_hi_s].

    Parameters
    ----------
    u_icrs : (n, 3) array
    C_mid : (3, 3) array
        Attitude at t = 0 (the frame's mid-exposure).
    motion : AngularMotion
        Referenced to t = 0.
    sensor : Sensor
    t_lo_s, t_hi_s : float
        Time span.
    max_step_px : float, optional
        Largest detector spacing between sub-steps; default sigma / 4.
    substeps : int, optional
        K itself (then ``max_step_px`` is not used): the tracking-window path
        takes the K of the whole frame's stars.
    """
    u = np.asarray(u_icrs, dtype=float).reshape(-1, 3)
    if substeps is not None:
        k = int(substeps)
    else:
        k = path_substeps(u, C_mid, motion, sensor, t_lo_s=t_lo_s, t_hi_s=t_hi_s,
                          max_step_px=max_step_px)
    t, dt = substep_times(t_lo_s, t_hi_s, k)
    x, y = positions(u, C_mid, motion, sensor, t)
    log.debug("smear: %d stars, %d sub-steps", len(u), k)
    return Paths(t_s=t, dt_s=dt, x_px=x, y_px=y)


def smear_paths(u_icrs: np.ndarray, C_mid: np.ndarray, motion: AngularMotion, sensor: Sensor,
                *, exposure_s: float, longest_px: float | None = None) -> Paths:
    """The stars' paths at the nodes of the frame's time quadrature (:mod:`sim.quadrature`).

    Gauss-Legendre nodes over each star's own exposure (its reference instant: its row's
    read-out time at mid-exposure with a rolling shutter) when :func:`use_gauss` holds,
    else :func:`sample_paths`' midpoint sub-steps over the whole read-out span.
    ``longest_px``: the longest path over that span (default :func:`longest_path_px`;
    None or 0 for a static frame).
    """
    u = np.asarray(u_icrs, dtype=float).reshape(-1, 3)
    T = float(exposure_s)
    tr = sensor.row_readout_us * 1e-6
    R = (sensor.height_px - 1) / 2 * tr
    if longest_px is None:
        longest_px = longest_path_px(u, C_mid, motion, sensor, t_lo_s=-T / 2 - R,
                                     t_hi_s=T / 2 + R)
    L = float(longest_px or 0.0)
    sigma = sensor.psf_sigma_px
    if not use_gauss(L, sigma, T, tr):
        k = substep_count(L, sensor) if L > 0 else 1
        return sample_paths(u, C_mid, motion, sensor, t_lo_s=-T / 2 - R, t_hi_s=T / 2 + R,
                            substeps=k)
    q, w = gauss_nodes(L, sigma, T)
    if tr > 0 and len(u):
        _, y_mid = positions(u, C_mid, motion, sensor, np.zeros(1))
        t_ref = np.where(np.isfinite(y_mid[:, 0]), (y_mid[:, 0] - sensor.cy_px) * tr, 0.0)
        x, y = positions_about(u, C_mid, motion, sensor, t_ref, q)
    else:
        t_ref = None
        x, y = positions(u, C_mid, motion, sensor, q)
    log.debug("smear: %d stars, %d Gauss-Legendre nodes", len(u), len(q))
    return Paths(t_s=q, dt_s=0.0, x_px=x, y_px=y, w=w, t_ref_s=t_ref)


def _row_weights(rows: np.ndarray, t_s: np.ndarray, dt_s: float, *, exposure_s: float,
                 row_time_s: float, cy_rows: float) -> np.ndarray:
    """Fraction of the exposure that sub-step k spends inside row y's window.

    rows : (c, ny) absolute row indices; returns (c, K, ny).
    """
    rows = np.ascontiguousarray(rows, dtype=np.float64)
    t_s = np.ascontiguousarray(t_s, dtype=np.float64)
    out = np.empty((rows.shape[0], t_s.shape[0], rows.shape[1]))
    _row_weights_kernel(rows, t_s, float(dt_s) / 2, float(exposure_s), float(row_time_s),
                        float(cy_rows), out)
    return out


@njit(cache=True, fastmath=False)
def _row_weights_kernel(rows, t_s, half_dt, exposure_s, row_time_s, cy_rows, out):
    """Compiled: the operations of the numpy expression
    clip(min(t + dt/2, t_row + T/2) - max(t - dt/2, t_row - T/2), 0) / T, element by
    element in the same order (the same float64 results)."""
    half_T = exposure_s / 2
    for c in range(rows.shape[0]):
        for k in range(t_s.shape[0]):
            a_lo = t_s[k] - half_dt
            a_hi = t_s[k] + half_dt
            for y in range(rows.shape[1]):
                t_row = (rows[c, y] - cy_rows) * row_time_s
                out[c, k, y] = _overlap(a_lo, a_hi, t_row, half_T, exposure_s)


@njit(inline="always")
def _overlap(a_lo, a_hi, t_row, half_T, exposure_s):
    """Fraction of the exposure that the sub-step [a_lo, a_hi] spends in the window of the
    row read at t_row: clip(min(a_hi, t_row + T/2) - max(a_lo, t_row - T/2), 0) / T."""
    d = min(a_hi, t_row + half_T) - max(a_lo, t_row - half_T)
    return (d if d > 0.0 else 0.0) / exposure_s


#: Paths with at most this many sub-steps are evaluated directly (exact normal CDF, float64).
_DIRECT_MAX_SUBSTEPS = 4


def _direct_profiles(d_px: np.ndarray, npx: int, sigma_px: float, integrated: bool):
    """(n, K, npx) float64 profiles by direct evaluation (:func:`sim.psf.pixel_gaussian`)."""
    c = np.arange(npx, dtype=float)[None, None, :] - np.asarray(d_px, dtype=float)[..., None]
    return pixel_gaussian(c, sigma_px, integrated=integrated)


def boxes(paths: Paths, sigma_px: float, *, nsigma: float = NSIGMA):
    """First pixel (x0, y0) of each star's box and the common box size (nx, ny): the path's
    extent plus ``nsigma`` sigma on every side, the largest over the stars."""
    x, y = paths.x_px, paths.y_px
    pad = nsigma * sigma_px
    ext = np.empty((4, x.shape[0]))  # min x, max x, min y, max y of each path (compiled)
    _extents(x, y, ext)
    x0 = np.floor(ext[0] - pad).astype(np.int64)
    y0 = np.floor(ext[2] - pad).astype(np.int64)
    nx = int(np.max(np.ceil(ext[1] + pad).astype(np.int64) - x0)) + 1
    ny = int(np.max(np.ceil(ext[3] + pad).astype(np.int64) - y0)) + 1
    return x0, y0, nx, ny


@njit(cache=True, fastmath=False)
def _extents(x, y, ext):
    """ext[:, i] = min, max of x[i] and of y[i] (as numpy's min / max: NaN if one is NaN)."""
    for i in range(x.shape[0]):
        a, b, c, d = np.inf, -np.inf, np.inf, -np.inf
        nx_, ny_ = False, False
        for k in range(x.shape[1]):
            u, v = x[i, k], y[i, k]
            nx_ |= u != u
            ny_ |= v != v
            a = u if u < a else a
            b = u if u > b else b
            c = v if v < c else c
            d = v if v > d else d
        ext[0, i], ext[1, i] = (np.nan, np.nan) if nx_ else (a, b)
        ext[2, i], ext[3, i] = (np.nan, np.nan) if ny_ else (c, d)


def draw_paths(paths: Paths, flux_e: np.ndarray, sigma_px: float, *, exposure_s: float,
               integrated: bool = True, row_time_s: float = 0.0, cy_rows: float = 0.0,
               nsigma: float = NSIGMA, max_chunk: int = 200_000, layout: tuple | None = None):
    """Draw every star's smeared spot in its own box: ``layout`` = (x0, y0, nx, ny), by
    default :func:`boxes` of these paths (a caller may pass those of a superset of them).

    With more than 4 sub-steps, each sub-step's x and y profiles come from
    the float32 tables of :func:`sim.profiles.profiles` (within ~1e-7 of a profile's
    peak); static and slow paths (K <= 4; with Gauss-Legendre nodes, only static ones)
    are evaluated directly in float64.
    The sum over sub-steps of the outer products is one float64 batched
    matrix product per chunk of stars (float32 accumulation over many
    sub-steps would add ~4e-7 of the peak).  A chunk holds about ``max_chunk``
    profile values (~1.6 MB by default, so that they are still in cache for the
    product: 8 % faster than 16 MB chunks; the result does not depend on it).

    Returns
    -------
    patches : (n, ny, nx) float64
        Electrons; all boxes have the same size.
    x0, y0 : (n,) int
        Pixel of each box's first element.
    """
    x, y = paths.x_px, paths.y_px
    n, K = x.shape
    flux = np.asarray(flux_e, dtype=float)
    if n == 0:
        return np.zeros((0, 1, 1)), np.zeros(0, int), np.zeros(0, int)
    x0, y0, nx, ny = boxes(paths, sigma_px, nsigma=nsigma) if layout is None else layout
    patches = np.empty((n, ny, nx))
    rolling = row_time_s > 0
    gauss = paths.w is not None
    if rolling or gauss:
        scale = flux
    else:
        scale = flux * (paths.dt_s / exposure_s if exposure_s > 0 else 1.0 / K)
    if gauss:
        w = np.ascontiguousarray(paths.w, dtype=np.float64)
        t_ref = np.zeros(n) if paths.t_ref_s is None else np.asarray(paths.t_ref_s, float)
        inv_T = 1.0 / exposure_s if exposure_s > 0 else 0.0
    direct = K <= _DIRECT_MAX_SUBSTEPS
    if not direct:
        xv, xs = profile_table(sigma_px, nx, integrated=integrated)
        yv, ys = profile_table(sigma_px, ny, integrated=integrated)
    chunk = max(1, max_chunk // (K * (nx + ny + 2) * (2 if rolling else 1)))
    for s in range(0, n, chunk):
        sl = slice(s, min(n, s + chunk))
        if direct:
            gx = _direct_profiles(x[sl] - x0[sl, None], nx, sigma_px, integrated)
            gy = _direct_profiles(y[sl] - y0[sl, None], ny, sigma_px, integrated)
            if gauss:
                gy = gy * node_weights(w, t_ref[sl], y0[sl, None] + np.arange(ny)[None, :],
                                       inv_T=inv_T, row_time_s=row_time_s, cy_rows=cy_rows)
            elif rolling:
                rows = y0[sl, None] + np.arange(ny)[None, :]
                gy = gy * _row_weights(rows, paths.t_s, paths.dt_s, exposure_s=exposure_s,
                                       row_time_s=row_time_s, cy_rows=cy_rows)
        elif gauss:  # tabulated profiles, times the node weights, in one compiled pass
            m = sl.stop - sl.start
            gx, gy = np.empty((m, K, nx)), np.empty((m, K, ny))
            _gauss_profiles(xv, xs, yv, ys, np.ascontiguousarray(x[sl] - x0[sl, None]),
                            np.ascontiguousarray(y[sl] - y0[sl, None]), w, t_ref[sl], inv_T,
                            float(row_time_s), float(cy_rows), y0[sl], gx, gy)
        else:  # tabulated profiles, times the row weights, in one compiled pass
            m = sl.stop - sl.start
            gx, gy = np.empty((m, K, nx)), np.empty((m, K, ny))
            _weighted_profiles(xv, xs, yv, ys, np.ascontiguousarray(x[sl] - x0[sl, None]),
                               np.ascontiguousarray(y[sl] - y0[sl, None]),
                               np.ascontiguousarray(paths.t_s, dtype=np.float64),
                               float(paths.dt_s) / 2, float(exposure_s), float(row_time_s),
                               float(cy_rows), y0[sl], rolling, gx, gy)
        np.matmul(gy.transpose(0, 2, 1), gx, out=patches[sl])
        patches[sl] *= scale[sl, None, None]
    return patches, x0, y0


@njit(cache=True, fastmath=False)
def _weighted_profiles(xval, xslope, yval, yslope, dx, dy, t_s, half_dt, exposure_s,
                       row_time_s, cy_rows, y0, rolling, gx, gy):
    """Compiled, for :func:`draw_paths`: gx, gy (m, K, nx | ny) float64 = the profiles of
    :func:`profiles` (the same float32 operations, then widened), gy times the row weights
    of :func:`_row_weights` with a rolling shutter (the same float64 operations): the
    matrices the numpy expressions gave, without their float32 / float64 temporaries.
    Rows of the tables are taken as slices so that the inner loops vectorise."""
    m, K = dx.shape
    ny = gy.shape[2]
    half_T = exposure_s / 2
    t_row = np.empty(ny)
    w = np.empty(ny)
    for i in range(m):
        if rolling:
            for r in range(ny):
                t_row[r] = (np.float64(y0[i] + r) - cy_rows) * row_time_s
        for k in range(K):
            table_row(xval, xslope, dx[i, k], gx[i, k])  # float32 values, widened
            o = gy[i, k]
            table_row(yval, yslope, dy[i, k], o)
            if rolling:
                a_lo = t_s[k] - half_dt
                a_hi = t_s[k] + half_dt
                if a_lo >= t_row[ny - 1] - half_T and a_hi <= t_row[0] + half_T:
                    # the sub-step lies within every row's window (t_row increases, and
                    # rounding is monotonic): each row's _overlap is this one, bit for bit
                    wc = _overlap(a_lo, a_hi, t_row[0], half_T, exposure_s)
                    for r in range(ny):
                        o[r] = o[r] * wc
                    continue
                for r in range(ny):
                    w[r] = _overlap(a_lo, a_hi, t_row[r], half_T, exposure_s)
                for r in range(ny):
                    o[r] = o[r] * w[r]


def node_weights(w: np.ndarray, t_ref: np.ndarray, rows: np.ndarray, *, inv_T: float,
                 row_time_s: float, cy_rows: float) -> np.ndarray:
    """Weight (n, K, ny) of Gauss-Legendre node k in each row of star i's box (``rows``
    (n, ny) absolute): :func:`sim.quadrature.node_weight`."""
    rows = np.ascontiguousarray(rows, dtype=np.int64)
    out = np.empty((rows.shape[0], len(w), rows.shape[1]))
    _node_weights(np.ascontiguousarray(w, dtype=np.float64),
                  np.ascontiguousarray(t_ref, dtype=np.float64), rows, float(inv_T),
                  float(row_time_s), float(cy_rows), out)
    return out


@njit(cache=True, fastmath=False)
def _node_weights(w, t_ref, rows, inv_T, row_time_s, cy_rows, out):
    K = w.shape[0]
    for i in range(rows.shape[0]):
        for k in range(K):
            for r in range(rows.shape[1]):
                out[i, k, r] = node_weight(w[k], k, K, rows[i, r], t_ref[i], inv_T,
                                           row_time_s, cy_rows)


@njit(cache=True, fastmath=False)
def _gauss_profiles(xval, xslope, yval, yslope, dx, dy, w, t_ref, inv_T, row_time_s, cy_rows,
                    y0, gx, gy):
    """Compiled, for :func:`draw_paths`: gx, gy (m, K, nx | ny) float64 = the profiles of
    :func:`profiles` (float32, widened), gy times the node weights
    (:func:`sim.quadrature.node_weight`)."""
    m, K = dx.shape
    ny = gy.shape[2]
    for i in range(m):
        for k in range(K):
            table_row(xval, xslope, dx[i, k], gx[i, k])
            o = gy[i, k]
            table_row(yval, yslope, dy[i, k], o)
            for r in range(ny):
                o[r] = o[r] * node_weight(w[k], k, K, y0[i] + r, t_ref[i], inv_T, row_time_s,
                                          cy_rows)


def on_detector_max(patches: np.ndarray, x0: np.ndarray, y0: np.ndarray, *, width: int,
                    height: int) -> np.ndarray:
    """Largest on-detector value (n,) of each box at (x0, y0): ``max(axis=(1, 2))`` for a box
    on the detector, the largest of its on-detector pixels and 0 for a box across an edge
    (0 when none is on it); NaN where an on-detector pixel is NaN.  Compiled."""
    p = np.ascontiguousarray(patches, dtype=np.float64)
    out = np.empty(p.shape[0])
    _on_detector_max(p, np.ascontiguousarray(x0, dtype=np.int64),
                     np.ascontiguousarray(y0, dtype=np.int64), width, height, out)
    return out


@njit(cache=True, fastmath=False)
def _on_detector_max(p, x0, y0, width, height, out):
    n, ny, nx = p.shape
    for i in range(n):
        inside = x0[i] >= 0 and x0[i] + nx <= width and y0[i] >= 0 and y0[i] + ny <= height
        m = -np.inf if inside else 0.0
        nan = False
        c0, c1 = max(0, -x0[i]), min(nx, width - x0[i])
        for r in range(max(0, -y0[i]), min(ny, height - y0[i])):
            row = p[i, r]
            for c in range(c0, c1):
                v = row[c]
                nan |= v != v
                m = v if v > m else m
        out[i] = np.nan if nan else m  # as numpy's max: a NaN on the detector wins


def path_lengths(x_px: np.ndarray, y_px: np.ndarray) -> np.ndarray:
    """Length (n,) of each polyline of (n, K) points: the sum of its K - 1 segments.

    Compiled; the segments sqrt(dx^2 + dy^2) summed in order (numpy's hypot and
    pairwise sum agree to ~1e-16 of a length; tested).
    """
    x = np.ascontiguousarray(x_px, dtype=np.float64)
    y = np.ascontiguousarray(y_px, dtype=np.float64)
    out = np.empty(x.shape[0])
    _path_lengths(x, y, out)
    return out


@njit(cache=True, fastmath=False)
def _path_lengths(x, y, out):
    # a path's segments first (their square roots vectorise), then their sum in order:
    # the very additions of the one-loop form, ~4x faster (1249 x 65 points: 0.18 -> 0.04 ms)
    seg = np.empty(max(0, x.shape[1] - 1))
    for i in range(x.shape[0]):
        xi, yi = x[i], y[i]
        for k in range(seg.shape[0]):
            dx = xi[k + 1] - xi[k]
            dy = yi[k + 1] - yi[k]
            seg[k] = math.sqrt(dx * dx + dy * dy)
        s = 0.0
        for k in range(seg.shape[0]):
            s += seg[k]
        out[i] = s


def accumulate(patches: np.ndarray, x0: np.ndarray, y0: np.ndarray, *, width: int,
               height: int) -> np.ndarray:
    """Sum boxes into a (height, width) float64 image, clipping at the edges.

    The additions of one ``bincount`` over all box pixels (compiled); pixels off the
    detector go to one extra element after the image, which is cut off (the result is
    a C-contiguous view of height * width + 1 values).
    """
    n, ny, nx = patches.shape
    if n == 0:
        return np.zeros((height, width))
    flat = np.zeros(height * width + 1)
    _accumulate(np.ascontiguousarray(patches, dtype=np.float64),
                np.ascontiguousarray(x0, dtype=np.int64), np.ascontiguousarray(y0, dtype=np.int64),
                height, width, flat)
    return flat[:height * width].reshape(height, width)


@njit(cache=True, fastmath=False)
def _accumulate(patches, x0, y0, height, width, flat):
    """Compiled :func:`accumulate`: the additions of ``np.bincount`` over the boxes in
    C order (box, row, column), so the same sums bit for bit; off-detector pixels go to
    the last element."""
    n, ny, nx = patches.shape
    off = height * width
    for i in range(n):
        if x0[i] >= 0 and x0[i] + nx <= width and y0[i] >= 0 and y0[i] + ny <= height:
            for r in range(ny):  # a box on the detector: whole rows (they vectorise)
                at = (y0[i] + r) * width + x0[i]
                src, dst = patches[i, r], flat[at:at + nx]
                for c in range(nx):
                    dst[c] += src[c]
            continue
        for r in range(ny):
            row = y0[i] + r
            for c in range(nx):
                col = x0[i] + c
                on = row >= 0 and row < height and col >= 0 and col < width
                flat[row * width + col if on else off] += patches[i, r, c]
