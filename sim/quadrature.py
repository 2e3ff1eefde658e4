"""The time quadrature of the smear: Gauss-Legendre nodes over each star's own exposure.

A pixel's signal is the integral over the exposure of a smooth function of time (the
spot profiles along the star's path).  The midpoint rule on K equal sub-steps converges
as K^-2, and with a rolling shutter, whose rows' windows cut sub-steps, as K^-1: at the
sigma / 4 spacing of :func:`sim.smear.substep_count` it leaves ~1e-3 of a spot's peak
(measured on the 3 deg/s, 50 ms frame of ``starsmear bench``: 1.0e-3 with the default
rolling shutter, 5e-4 without).  Gauss-Legendre nodes converge exponentially for such a
function: with ``1.3 L / sigma + 3`` of them (L the path's length in pixels, at most
20 sigma of path per panel) a straight streak is within 1e-6 of its peak of the
integral, measured for L / sigma from 0.25 to 32 and sigma 0.6, 0.98 and 2 px
(14 nodes and the two ends for that frame instead of 35 sub-steps).

The nodes are offsets from each star's *reference instant*: 0 with a global shutter;
with a rolling shutter the read-out time of the star's row at mid-exposure, t_ref =
(y - cy) * row_time.  Row y of the star's box integrates over [t_ref + delta - T/2,
t_ref + delta + T/2] with delta = (y - cy) * row_time - t_ref (a few rows' read-out
times): the nodes cover delta = 0 and the two ends of the exposure (nodes of weight 0)
correct to first order, + delta f(T/2) - delta f(-T/2).  What is left is ~0.03 (delta v /
sigma)^2 of a spot's peak (v the star's speed in px/s; measured against the midpoint rule
with 20,000 sub-steps: 4.8e-5 at delta v / sigma = 0.053, 2.7e-4 at 0.115, 4.4e-3 at
0.38); where delta v / sigma would exceed :data:`MAX_SKEW` (a slow read-out and a fast
star) the midpoint rule with exact row overlaps is used instead (:func:`use_gauss`).
On the default sensor (2 us a row) that is beyond ~16.5 deg/s at 50 ms (26 deg/s at 10 ms,
12.5 deg/s at 100 ms).
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit

__all__ = ["gauss_nodes", "use_gauss", "node_weight", "MAX_SKEW"]

#: Gauss-Legendre nodes per sigma of path, plus this many (1e-6 of the peak, measured).
NODES_PER_SIGMA, EXTRA_NODES = 1.3, 3
#: Longest path of one panel of nodes (sigmas); longer paths get several panels.
PANEL_SIGMAS = 20.0
#: Largest delta v / sigma of the first-order row correction (its error ~7.5e-5 of the peak).
MAX_SKEW = 0.05
_MAX_NODES = 20_000


@functools.lru_cache(maxsize=64)
def _legendre(n: int) -> tuple[np.ndarray, np.ndarray]:
    x, w = np.polynomial.legendre.leggauss(n)
    for a in (x, w):
        a.setflags(write=False)
    return x, w


def gauss_nodes(longest_px: float, sigma_px: float,
                exposure_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Node offsets q (K,) s from the reference instant and weights w (K,) (sum 1).

    q[0] = -T/2 and q[-1] = T/2 are the ends of the exposure, with weight 0 (for the
    rolling-shutter correction and the boxes' extent); between them the composite
    Gauss-Legendre nodes of ``ceil(L / (20 sigma))`` equal panels, ``ceil(1.3 L' /
    sigma + 3)`` each (L' a panel's share of the path), in increasing time, at most
    20,000 in all.  A static path (L = 0) has one node at 0 between the ends.
    """
    T = float(exposure_s)
    s = max(0.0, float(longest_px)) / float(sigma_px)
    if s == 0.0 or not math.isfinite(s):
        panels, n = 1, 1
    else:
        panels = max(1, math.ceil(s / PANEL_SIGMAS))
        n = math.ceil(NODES_PER_SIGMA * s / panels + EXTRA_NODES)
        if panels * n > _MAX_NODES:  # an extreme path: at most _MAX_NODES nodes in all
            panels = min(panels, _MAX_NODES)
            n = max(1, _MAX_NODES // panels)
    x, w = _legendre(n)
    edges = np.linspace(-T / 2, T / 2, panels + 1)
    mid, half = (edges[1:] + edges[:-1]) / 2, (edges[1:] - edges[:-1]) / 2
    q = np.concatenate([[-T / 2], (mid[:, None] + half[:, None] * x[None, :]).ravel(), [T / 2]])
    wt = np.concatenate([[0.0], np.tile(w / (2 * panels), panels), [0.0]])
    return q, wt


def use_gauss(longest_px: float, sigma_px: float, exposure_s: float, row_time_s: float) -> bool:
    """Whether the Gauss-Legendre nodes hold (see the module docstring): always with a
    global shutter; with a rolling shutter when the rows of a star's box (its path's
    height plus 6 sigma and 2 px each side, at most ``longest_px`` + 12 sigma + 4 rows)
    lie within ``MAX_SKEW`` sigma / v of read-out time of its reference row."""
    if row_time_s <= 0 or exposure_s <= 0:
        return True
    # px/s: the speed at a constant rate; an accelerating star's mean speed (it may move up
    # to ~2x faster at an end of its exposure, where the correction's error grows ~4x)
    v = max(0.0, float(longest_px)) / exposure_s
    delta = (longest_px / 2 + 6 * sigma_px + 2) * row_time_s
    return delta * v <= MAX_SKEW * sigma_px


@njit(inline="always")
def node_weight(wk, k, K, row, t_ref, inv_T, row_time_s, cy_rows):
    """Weight of node k (of K, base weight ``wk``) in detector row ``row`` of a star whose
    reference instant is ``t_ref``: ``wk``, and with a rolling shutter on the two end nodes
    the first-order correction of the row's window, -delta / T on the first and + delta / T
    on the last, delta = (row - cy) row_time - t_ref.  The one formula of the full-frame
    and the window kernels (:func:`sim.smear.draw_paths`, :mod:`sim._window_kernels`)."""
    if row_time_s > 0 and (k == 0 or k == K - 1):
        sgn = -inv_T if k == 0 else inv_T
        return wk + sgn * ((np.float64(row) - cy_rows) * row_time_s - t_ref)
    return wk
