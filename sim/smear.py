"""Smear along the true attitude path: sub-stepped star trajectories, drawn in batches.

The exposure is cut into K equal sub-steps (midpoint rule) whose spacing on
the detector is at most ``sigma / 4`` for the fastest-moving star of the
frame (adaptive to the rate: a static frame has K = 1).  Every sub-step's
star position comes from the propagated attitude (:func:`sim.attitude.propagate`,
so boresight roll, angular acceleration and jitter are all included) and the
camera model (:func:`sim.camera.project`); the pixel-integrated (or
point-sampled) Gaussian spots of all sub-steps are summed.  Per star this is
:class:`sim.psf.SampledTrail`; here it is vectorised over stars: separable
x and y profiles (n, K, nx) and (n, K, ny) and one batched matrix product.

Rolling shutter (``row_time_s > 0``): row y integrates over
[t_y - T/2, t_y + T/2] with t_y = (y - (H - 1)/2) * row_time_s.  The
sub-steps then cover the whole read-out span, and each (sub-step, row) pair
is weighted by the exact overlap of the sub-step with that row's window, so
flux is conserved row by row.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from sim.attitude import AngularMotion, propagate
from sim.camera import project
from sim.sensor import Sensor

__all__ = ["Paths", "positions", "sample_paths", "draw_paths", "accumulate", "fast_ndtr", "NSIGMA"]

log = logging.getLogger(__name__)

#: Half-size of a spot's box in sigmas (the flux outside is < 2e-9 per axis).
NSIGMA = 6.0
_MAX_SUBSTEPS = 20_000


@dataclass(frozen=True, eq=False)
class Paths:
    """Sub-step positions of n stars.

    t_s : (K,) sub-step centre times (s from the frame's mid-exposure)
    dt_s : sub-step duration
    x_px, y_px : (n, K) positions (NaN behind the camera)
    """

    t_s: np.ndarray
    dt_s: float
    x_px: np.ndarray
    y_px: np.ndarray


def positions(u_icrs: np.ndarray, C_mid: np.ndarray, motion: AngularMotion, sensor: Sensor,
              t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel positions (n, len(t)) of ICRS unit vectors at times ``t_s``."""
    t_s = np.atleast_1d(np.asarray(t_s, dtype=float))
    Cs = propagate(C_mid, motion, t_s)  # (K, 3, 3)
    s = np.einsum("kij,nj->nki", Cs, np.asarray(u_icrs, dtype=float))
    return project(sensor, s)


def sample_paths(u_icrs: np.ndarray, C_mid: np.ndarray, motion: AngularMotion, sensor: Sensor,
                 *, t_lo_s: float, t_hi_s: float, max_step_px: float | None = None) -> Paths:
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
    """
    step = sensor.psf_sigma_px / 4.0 if max_step_px is None else max_step_px
    span = t_hi_s - t_lo_s
    u = np.asarray(u_icrs, dtype=float).reshape(-1, 3)
    k = 1
    if span > 0 and len(u) and np.any(motion.omega(np.linspace(t_lo_s, t_hi_s, 9))):
        tc = np.linspace(t_lo_s, t_hi_s, 33)
        xc, yc = positions(u, C_mid, motion, sensor, tc)
        seg = np.hypot(np.diff(xc, axis=1), np.diff(yc, axis=1)).sum(axis=1)
        seg = seg[np.isfinite(seg)]
        longest = float(seg.max()) if seg.size else 0.0
        k = int(min(_MAX_SUBSTEPS, max(1, math.ceil(1.05 * longest / step))))
    dt = span / k
    t = t_lo_s + (np.arange(k) + 0.5) * dt
    x, y = positions(u, C_mid, motion, sensor, t)
    log.debug("smear: %d stars, %d sub-steps", len(u), k)
    return Paths(t_s=t, dt_s=dt, x_px=x, y_px=y)


_CDF_LIM = 8.5
_CDF_STEP = 1.0 / 2048
_CDF_Z = np.arange(-_CDF_LIM, _CDF_LIM + _CDF_STEP / 2, _CDF_STEP)
_CDF_TAB = ndtr(_CDF_Z)
_CDF_TAB[0], _CDF_TAB[-1] = 0.0, 1.0  # exact ends keep boxes summing to their full flux
_CDF_SLOPE = np.append(np.diff(_CDF_TAB), 0.0)


def fast_ndtr(z: np.ndarray) -> np.ndarray:
    """The standard normal CDF by linear interpolation in a table of step 1/2048.

    Absolute error below 4e-9 (h^2/8 max|phi'|), ~4x faster than
    ``scipy.special.ndtr``; exactly 0 / 1 beyond |z| = 8.5 (true tails < 1e-17).
    Differences of it over consecutive pixel edges telescope, so a box's sum is
    exactly Phi(last edge) - Phi(first edge) of the table.
    """
    f = (np.asarray(z, dtype=float) + _CDF_LIM) * (1.0 / _CDF_STEP)
    np.clip(f, 0.0, len(_CDF_TAB) - 1.0, out=f)
    i = f.astype(np.intp)
    f -= i
    return _CDF_TAB[i] + f * _CDF_SLOPE[i]


def _row_weights(rows: np.ndarray, t_s: np.ndarray, dt_s: float, *, exposure_s: float,
                 row_time_s: float, cy_rows: float) -> np.ndarray:
    """Fraction of the exposure that sub-step k spends inside row y's window.

    rows : (c, ny) absolute row indices; returns (c, K, ny).
    """
    t_row = (rows - cy_rows) * row_time_s
    lo = np.maximum(t_s[None, :, None] - dt_s / 2, t_row[:, None, :] - exposure_s / 2)
    hi = np.minimum(t_s[None, :, None] + dt_s / 2, t_row[:, None, :] + exposure_s / 2)
    return np.clip(hi - lo, 0.0, None) / exposure_s


def draw_paths(paths: Paths, flux_e: np.ndarray, sigma_px: float, *, exposure_s: float,
               integrated: bool = True, row_time_s: float = 0.0, cy_rows: float = 0.0,
               nsigma: float = NSIGMA, max_chunk: int = 2_000_000):
    """Draw every star's smeared spot in its own box.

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
    pad = nsigma * sigma_px
    x0 = np.floor(np.min(x, axis=1) - pad).astype(np.int64)
    y0 = np.floor(np.min(y, axis=1) - pad).astype(np.int64)
    nx = int(np.max(np.ceil(np.max(x, axis=1) + pad).astype(np.int64) - x0)) + 1
    ny = int(np.max(np.ceil(np.max(y, axis=1) + pad).astype(np.int64) - y0)) + 1
    patches = np.empty((n, ny, nx))
    rolling = row_time_s > 0
    chunk = max(1, max_chunk // (K * (nx + ny + 2) * (2 if rolling else 1)))
    ix = np.arange(nx + 1 if integrated else nx, dtype=float)
    iy = np.arange(ny + 1 if integrated else ny, dtype=float)
    off = -0.5 if integrated else 0.0
    for s in range(0, n, chunk):
        sl = slice(s, min(n, s + chunk))
        dx = (x0[sl, None, None] + ix[None, None, :] + off - x[sl, :, None]) / sigma_px
        dy = (y0[sl, None, None] + iy[None, None, :] + off - y[sl, :, None]) / sigma_px
        if integrated:
            cx = fast_ndtr(dx)
            cy = fast_ndtr(dy)
            gx = cx[:, :, 1:] - cx[:, :, :-1]
            gy = cy[:, :, 1:] - cy[:, :, :-1]
        else:
            gx = np.exp(-0.5 * dx * dx) / (math.sqrt(2 * math.pi) * sigma_px)
            gy = np.exp(-0.5 * dy * dy) / (math.sqrt(2 * math.pi) * sigma_px)
        if rolling:
            rows = y0[sl, None] + np.arange(ny)[None, :]
            gy = gy * _row_weights(rows, paths.t_s, paths.dt_s, exposure_s=exposure_s,
                                   row_time_s=row_time_s, cy_rows=cy_rows)
            scale = flux[sl]
        else:
            scale = flux[sl] * (paths.dt_s / exposure_s if exposure_s > 0 else 1.0 / K)
        patches[sl] = np.matmul(gy.transpose(0, 2, 1), gx) * scale[:, None, None]
    return patches, x0, y0


def accumulate(patches: np.ndarray, x0: np.ndarray, y0: np.ndarray, *, width: int,
               height: int) -> np.ndarray:
    """Sum boxes into a (height, width) float64 image, clipping at the edges."""
    n, ny, nx = patches.shape
    if n == 0:
        return np.zeros((height, width))
    inside = (x0 >= 0) & (x0 + nx <= width) & (y0 >= 0) & (y0 + ny <= height)
    offsets = (np.arange(ny)[:, None] * width + np.arange(nx)[None, :]).reshape(-1)
    flat_in = ((y0[inside] * width + x0[inside])[:, None] + offsets[None, :]).reshape(-1)
    idx = [flat_in]
    w = [patches[inside].reshape(-1)]
    edge = ~inside
    if np.any(edge):
        cols = x0[edge, None] + np.arange(nx)[None, :]
        rows = y0[edge, None] + np.arange(ny)[None, :]
        ok = (((rows >= 0) & (rows < height))[:, :, None]
              & ((cols >= 0) & (cols < width))[:, None, :])
        flat = rows[:, :, None] * width + cols[:, None, :]
        idx.append(flat[ok])
        w.append(patches[edge][ok])
    img = np.bincount(np.concatenate(idx), weights=np.concatenate(w), minlength=width * height)
    return img.reshape(height, width)
