"""Tabulated 1-D spot profiles: the one spot model, pixel-integrated, at sub-pixel phases.

The renderer's spots (:mod:`sim.smear`) and the window kernels
(:mod:`sim._window_kernels`) read the same tables of
:func:`sim.psf.pixel_gaussian` (:func:`profile_table`) and interpolate them
linearly in the phase (:func:`profiles`, :func:`table_row`).
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit

from .psf import pixel_gaussian

__all__ = ["profiles", "profile_table", "table_reach_px", "table_row", "PHASES"]


#: Sub-pixel phases of the tabulated 1-D profiles (:func:`profile_table`).
PHASES = 2048
#: Profiles are tabulated out to this many sigmas (beyond, the weights are < 1e-17).
_TAB_NSIGMA = 8.5
#: Boxes wider than this many pixels get their (larger) table built per call, not cached.
_CACHE_MAX_PX = 512


def table_reach_px(sigma_px: float) -> int:
    """J: the tabulated profiles are exactly zero at offsets beyond +-J px from the spot."""
    return int(math.ceil(_TAB_NSIGMA * sigma_px)) + 1


def _table(sigma_px: float, npx: int, integrated: bool, dtype) -> tuple[np.ndarray, np.ndarray]:
    """Value and slope tables (PHASES + 1, 2 npx - 1); see :func:`profile_table`."""
    M = PHASES
    J = table_reach_px(sigma_px)
    o = np.arange(-J, J + 1, dtype=float)
    ph = np.arange(M + 1, dtype=float) / M
    d = o[None, :] - ph[:, None]  # pixel centre minus spot centre
    base = pixel_gaussian(d, sigma_px, integrated=integrated)
    val = np.zeros((M + 1, 2 * npx - 1))
    c0 = npx - 1  # column of offset 0
    lo, hi = max(-J, -c0), min(J, c0)
    val[:, c0 + lo:c0 + hi + 1] = base[:, J + lo:J + hi + 1]
    slope = np.zeros_like(val)
    slope[:-1] = val[1:] - val[:-1]
    val, slope = val.astype(dtype), slope.astype(dtype)
    for a in (val, slope):
        a.setflags(write=False)
    return val, slope


@functools.lru_cache(maxsize=8)
def _cached_table(sigma_px, npx, integrated, dtype):
    return _table(sigma_px, npx, integrated, dtype)


def profile_table(sigma_px: float, npx: int, *, integrated: bool = True,
                  dtype=np.float32) -> tuple[np.ndarray, np.ndarray]:
    """Tabulated 1-D spot profiles for boxes of ``npx`` pixels.

    Row p, column c holds the weight of the pixel at offset ``o = c - (npx - 1)``
    from a spot at sub-pixel phase p / PHASES: Phi((o + 1/2 - p/M) / sigma) -
    Phi((o - 1/2 - p/M) / sigma) (``integrated``) or the density at o.  The
    second table is the forward difference to the next phase (for linear
    interpolation in the phase).  Read-only; cached for boxes up to 512 px.
    """
    key = (float(sigma_px), int(npx), bool(integrated), np.dtype(dtype))
    if npx > _CACHE_MAX_PX:
        return _table(*key)
    return _cached_table(*key)


def profiles(d_px: np.ndarray, npx: int, sigma_px: float, *, integrated: bool = True,
             dtype=np.float32) -> np.ndarray:
    """1-D Gaussian profiles over the pixels 0 .. npx - 1 of spots at ``d_px``.

    Parameters
    ----------
    d_px : (n, K) array
        Spot centres in box coordinates (pixel centres at 0, 1, ...); every
        centre must lie in [0, npx - 1].
    npx : int
        Box length.
    sigma_px : float
    integrated : bool
        Pixel-integrated weights (normal-CDF differences at the pixel edges) or
        the density sampled at the pixel centres.
    dtype : float32 or float64
        Of the table and the result.

    Returns
    -------
    (n, K, npx) array
        Linear interpolation in the sub-pixel phase of :func:`profile_table`:
        the error is below PHASES^-2 / 8 max|d^2 w / dx^2| (~3e-8 of a
        profile's peak for sigma ~ 1 px; tested against direct evaluation in
        tests/test_render_smear.py).  The interpolation is linear in the phase,
        so the sum over a box that holds the spot is that of the table rows
        (1 - 2e-9 for a box of +-6 sigma) to rounding.
    """
    val, slope = profile_table(sigma_px, npx, integrated=integrated, dtype=dtype)
    d = np.ascontiguousarray(d_px, dtype=float)
    out = np.empty(d.shape + (npx,), dtype=val.dtype)
    _profiles_kernel(val, slope, d.reshape(-1), out.reshape(-1, npx))
    return out


@njit(cache=True, fastmath=False)
def _profiles_kernel(val, slope, d, out):
    """Compiled :func:`profiles`: row i of ``out`` is :func:`table_row` of centre d[i] (the
    operations, and so the bits, of the numpy expression it replaces:
    ``s = slope[p, start]; s *= t.astype(dtype); out = val[p, start] + s``)."""
    for i in range(d.shape[0]):
        table_row(val, slope, d[i], out[i])


@njit(inline="always")
def table_row(val, slope, d, o):
    """o[c] = val[p, start + c] + slope[p, start + c] t in the table's precision: the phase
    row p and fraction t of a centre ``d`` in box coordinates, ``start`` the table column of
    the box's pixel 0.  Rows are taken as slices so that the loop vectorises."""
    npx = o.shape[0]
    m = math.floor(d)
    q = (d - m) * PHASES
    p = min(int(q), PHASES - 1)
    t = val.dtype.type(q - p)
    start = (npx - 1) - int(m)
    v, s = val[p, start:start + npx], slope[p, start:start + npx]
    for c in range(npx):
        o[c] = v[c] + s[c] * t
