"""Compiled (numba) kernels of the tracking-window renderer (:mod:`sim.windows`).

* :func:`origins_on_detector`: the windows on the detector;
* :func:`near_windows`: the stars whose (grown) path box can meet a window,
  from a coverage grid of the windows and its summed-area table;
* :func:`window_pairs`: the (star, window) pairs whose spot box meets the
  window, less those whose signal there is provably negligible;
* :func:`draw_pairs`: every pair's spot in the star's box, ``sum_k gy_k (x)
  gx_k`` over the sub-steps, one float64 matrix product per pair (BLAS);

The profiles read the float32 tables of :func:`sim.profiles.profile_table`
(beyond +-J px from the spot, J = :func:`sim.profiles.table_reach_px`, they are
exactly zero; the weights there are below 1e-17); the value is
``val + slope * t`` in float32 at the same phase as :func:`sim.profiles.profiles`,
so the numbers are those of the full frame bit for bit.  No copy of the spot
model here: the tables are built from the one model, :func:`sim.psf.pixel_gaussian`
(the negligible-pair test in :func:`window_pairs` uses only a Gaussian tail
bound, Phi(-g / sigma) via ``math.erfc``).  Compiled with
``cache=True`` (the machine code is kept in ``__pycache__``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .camera import rotated_pixels
from .quadrature import node_weight

_SQRT1_2 = 0.70710678118654752440


@njit(cache=True, fastmath=False)
def origins_on_detector(c, N, W, H):
    """Origins (k, 2) of the N x N windows centred on ``c`` (m, 2) that are on the detector.

    ``origin = floor(centre - (N - 1) / 2 + 1/2)``; also the indices (k,) of
    the centres kept (non-finite centres are dropped).
    """
    m = c.shape[0]
    org = np.empty((m, 2), np.int64)
    index = np.empty(m, np.int64)
    k = 0
    h = (N - 1) / 2
    for i in range(m):
        ox = np.floor(c[i, 0] - h + 0.5)
        oy = np.floor(c[i, 1] - h + 0.5)
        if ox >= 0 and oy >= 0 and ox + N <= W and oy + N <= H:  # False for NaN
            org[k, 0], org[k, 1] = int(ox), int(oy)
            index[k] = i
            k += 1
    return org[:k], index[:k]


@njit(cache=True, fastmath=False)
def near_windows(uT, Cs, cam, reach, org, N, W, H, cell):
    """The stars whose box can meet a window (a superset).

    Parameters
    ----------
    uT : (3, n) float64
        ICRS directions of the stars.
    Cs : (P, 3, 3) float64
        Attitudes at a few times in order (start, middle, end); a star's box
        is the min / max of its finite pixels (:func:`sim.camera.rotated_pixels`,
        NaN behind the camera) grown by ``reach`` px on every side.
    cam : tuple
        :func:`sim.camera.camera_constants`.
    reach : float
    org : (m, 2) int64
        Window origins (x, y); windows are N x N and on the W x H detector.
    cell : int
        Cell size (px) of the coverage grid.

    Returns
    -------
    index : (c,) int64
        The stars kept, increasing.

    A window covers the cells of its pixel area [x0 - 1/2, x0 + N - 1/2]; a
    star is kept when a cell of its box is covered (summed-area table of the
    coverage), so every star whose box meets a window is kept.  Stars with
    no finite pixel are dropped.
    """
    n = uT.shape[1]
    P = Cs.shape[0]
    xs, ys = np.empty((P, n)), np.empty((P, n))
    rotated_pixels(uT, Cs, cam, xs, ys)
    gw = W // cell + 1
    gh = H // cell + 1
    sat = np.zeros((gh + 1, gw + 1), np.int32)  # sat[j + 1, i + 1]: cells [0, j] x [0, i]
    for w in range(org.shape[0]):
        i0, i1 = org[w, 0] // cell, (org[w, 0] + N) // cell
        j0, j1 = org[w, 1] // cell, (org[w, 1] + N) // cell
        for j in range(j0, j1 + 1):
            for i in range(i0, i1 + 1):
                sat[j + 1, i + 1] = 1
    for j in range(1, gh + 1):
        for i in range(1, gw + 1):
            sat[j, i] += sat[j - 1, i] + sat[j, i - 1] - sat[j - 1, i - 1]
    out = np.empty(n, np.int64)
    c = 0
    for s in range(n):
        lox = hix = loy = hiy = np.nan
        for q in range(P):
            a, b = xs[q, s], ys[q, s]
            if math.isfinite(a) and math.isfinite(b):
                if not lox <= a:  # also the first finite point (lox NaN)
                    lox = a
                if not hix >= a:
                    hix = a
                if not loy <= b:
                    loy = b
                if not hiy >= b:
                    hiy = b
        if math.isnan(lox):
            continue
        # cell of a coordinate X: floor((X + 1/2) / cell), clipped to the grid (in float:
        # a star far off the detector has huge coordinates)
        i0 = max(np.floor((lox - reach + 0.5) / cell), 0.0)
        i1 = min(np.floor((hix + reach + 0.5) / cell), gw - 1.0)
        j0 = max(np.floor((loy - reach + 0.5) / cell), 0.0)
        j1 = min(np.floor((hiy + reach + 0.5) / cell), gh - 1.0)
        if i0 > i1 or j0 > j1:
            continue
        i0, i1, j0, j1 = int(i0), int(i1), int(j0), int(j1)
        if sat[j1 + 1, i1 + 1] - sat[j0, i1 + 1] - sat[j1 + 1, i0] + sat[j0, i0] > 0:
            out[c] = s
            c += 1
    return out[:c]


@njit(cache=True, fastmath=False)
def window_pairs(xT, yT, flux, org, N, pad, slack, sigma, negligible):
    """The stars' sub-step pixels, their (window, star) pairs to draw, and the stars touching.

    Parameters
    ----------
    xT, yT : (K, n) float64
        The stars' pixels at the time nodes (:func:`sim.smear.smear_paths`); a star with
        one behind the camera (NaN) touches no window.
    flux : (n,) float64
        Electrons of each star over the exposure.
    org : (m, 2) int64
        Window origins (x, y).
    N : int
    pad : float
        Half size of a star's box beyond its path (NSIGMA sigma).
    slack : float
        1/2 px (pixel-integrated spots) or 1 px (point-sampled).
    sigma : float
    negligible : float
        Pairs with a signal bound below this (electrons) are not drawn.

    Returns
    -------
    xT, yT : (K, n) float64
        The same arrays.
    box : (4, n) float64
        Each star's box: first and last column, first and last row.
    wi, si : (p,) int64
        Window and star of each pair, sorted by window.
    touch : (n,) bool
        Stars whose box meets a window (drawn or not).

    A star's box is floor / ceil of its path's bounding box -+ ``pad``, as in
    the full frame (:func:`sim.smear.draw_paths`).  Per sub-step a spot's mass
    in the window is at most Phi(-gap_x / sigma) Phi(-gap_y / sigma), the gaps
    from the path's bounding box to the window's pixel edges (less ``slack``).
    """
    K, n = xT.shape
    m = org.shape[0]
    xlo, xhi = xT[0].copy(), xT[0].copy()
    ylo, yhi = yT[0].copy(), yT[0].copy()
    bad = np.zeros(n)  # NaN for a star with a non-finite pixel
    for k in range(K):
        for s in range(n):
            a, b = xT[k, s], yT[k, s]
            xlo[s] = min(xlo[s], a)
            xhi[s] = max(xhi[s], a)
            ylo[s] = min(ylo[s], b)
            yhi[s] = max(yhi[s], b)
            bad[s] += a * 0.0 + b * 0.0
    box = np.empty((4, n))
    bx0, bx1, by0, by1 = box[0], box[1], box[2], box[3]
    for s in range(n):
        if bad[s] == 0.0:
            bx0[s], bx1[s] = np.floor(xlo[s] - pad), np.ceil(xhi[s] + pad)
            by0[s], by1[s] = np.floor(ylo[s] - pad), np.ceil(yhi[s] + pad)
        else:  # a box that meets no window
            bx0[s], bx1[s], by0[s], by1[s] = np.inf, -np.inf, np.inf, -np.inf
    touch = np.zeros(n, np.bool_)
    cap = max(16, 4 * m)
    wi = np.empty(cap, np.int64)
    si = np.empty(cap, np.int64)
    p = 0
    scale = _SQRT1_2 / sigma
    for w in range(m):
        fx, fy = float(org[w, 0]), float(org[w, 1])
        ex, ey = fx + (N - 1), fy + (N - 1)
        for s in range(n):
            if not (bx0[s] <= ex and bx1[s] >= fx and by0[s] <= ey and by1[s] >= fy):
                continue
            touch[s] = True
            gx = max(fx - slack - xhi[s], xlo[s] - (ex + slack), 0.0)
            gy = max(fy - slack - yhi[s], ylo[s] - (ey + slack), 0.0)
            # Phi(-g / sigma) = erfc(g / (sigma sqrt 2)) / 2
            if flux[s] * (0.5 * math.erfc(gx * scale)) * (0.5 * math.erfc(gy * scale)) < negligible:
                continue
            if p == cap:
                cap *= 2
                wi = _grow(wi, cap)
                si = _grow(si, cap)
            wi[p] = w
            si[p] = s
            p += 1
    return xT, yT, box, wi[:p], si[:p], touch


@njit(cache=True, fastmath=False)
def _grow(a, n):
    out = np.empty(n, a.dtype)
    out[:a.shape[0]] = a
    return out


@njit(cache=True, fastmath=False, inline="always")
def _profiles(g, d, n, npx, val, slope, L, J, scale, o, t):
    """``scale`` x the profiles over pixels 0 .. npx - 1 of the n spots at ``d[:n]``, into g.

    Spot k into g[k npx:(k + 1) npx].  ``val``, ``slope``: the flattened
    (PHASES + 1, L) tables of :func:`sim.profiles.profile_table` for boxes of
    (L + 1) / 2 >= J + npx + 1 px, whose columns beyond offsets +-J are zero:
    pixel i at offset i - floor(d) from the spot is column (L - 1) / 2 + i -
    floor(d), so the pixels of a spot within J + 1 px of the span are one run
    of a row, and those of a farther spot a run of zeros.  The phase and its
    float32 weight are those of :func:`sim.profiles.profiles`.  ``o``, ``t``:
    work arrays (>= n) for the table entries and weights, computed first (a
    loop that vectorises); unsigned indices (no negative-index wrap-around)
    let the row loop vectorise too.
    """
    M = val.shape[0] // L - 1  # PHASES
    c0 = (L - 1) // 2
    for k in range(n):
        mm = np.floor(d[k])
        q = (d[k] - mm) * M
        p = min(np.int64(q), M - 1)
        t[k] = np.float32(q - p)
        im = min(max(np.int64(mm), -J - 1), npx + J)
        o[k] = np.uint64(p * L + c0 - im)
    for k in range(n):
        ok, tk = o[k], t[k]
        b = np.uint64(k * npx)
        for i in range(np.uint64(npx)):
            g[b + i] = (val[ok + i] + slope[ok + i] * tk) * scale


@njit(cache=True, fastmath=False)
def draw_pairs(stack, xT, yT, box, org, wi, si, scale, val, slope, J, gxd, gyd, rw, wk, tref,
               inv_T, row_time_s, cy_rows):
    """Add the spot of every (window, star) pair, in the star's box, into ``stack``.

    Parameters
    ----------
    stack : (m, N, N) float64
        Windows (zero, or what is to be added to).
    xT, yT : (K, n) float64
        Sub-step positions.
    box : (4, n) float64
        Each star's box (:func:`window_pairs`).
    org : (m, 2) int64
    wi, si : (p,) int64
        Pairs (window, star).
    scale : (n,) float64
        Factor of each star's y profiles (its electrons per sub-step; its
        electrons with a rolling shutter or Gauss-Legendre nodes).
    val, slope : (PHASES + 1, L >= 2 (J + N) + 1) float32
        Profile tables (see :func:`_profiles`).
    J : int
        Reach of the tables (:func:`sim.profiles.table_reach_px`).
    gxd, gyd : (p, K, N) float64
        Directly evaluated profiles of the pairs over the window's columns and
        rows, used instead of the tables when given (p > 0).
    rw : (m, K, N) float64
        Rolling shutter: weight of sub-step k in each window row (none: m = 0).
    wk, tref, inv_T, row_time_s, cy_rows :
        Gauss-Legendre nodes (``wk`` (K,) not empty): their weights, each star's
        reference instant (n,), 1 / T and the row timing; the y profiles are multiplied
        by the node weights of :func:`sim.smear.node_weights` (the same operations).

    Each pair's patch covers the part of the star's box in the window (nr
    rows, nc columns): the scaled y profiles (K, nr) and the x profiles
    (K, nc) there, summed over the sub-steps by one float64 product
    ``gy^T gx`` (BLAS).
    """
    N = stack.shape[1]
    K = xT.shape[0]
    p = wi.shape[0]
    direct = gxd.shape[0] > 0
    rolling = rw.shape[0] > 0
    gauss = wk.shape[0] > 0
    L = val.shape[1]
    vf = val.reshape(-1)
    sf = slope.reshape(-1)
    gx = np.empty(K * N)
    gy = np.empty(K * N)
    patch = np.empty(N * N)
    d = np.empty(K)
    o = np.empty(K, np.uint64)
    t = np.empty(K, np.float32)
    for q in range(p):
        w, s = wi[q], si[q]
        fx, fy = org[w, 0], org[w, 1]
        c0 = max(int(box[0, s]) - fx, 0)
        nc = min(int(box[1, s]) - fx, N - 1) + 1 - c0
        r0 = max(int(box[2, s]) - fy, 0)
        nr = min(int(box[3, s]) - fy, N - 1) + 1 - r0
        f = scale[s]
        if direct:
            for k in range(K):
                for i in range(nc):
                    gx[k * nc + i] = gxd[q, k, c0 + i]
                for i in range(nr):
                    gy[k * nr + i] = gyd[q, k, r0 + i] * f
        else:
            for k in range(K):
                d[k] = xT[k, s] - (fx + c0)
            _profiles(gx, d, K, nc, vf, sf, L, J, 1.0, o, t)
            for k in range(K):
                d[k] = yT[k, s] - (fy + r0)
            _profiles(gy, d, K, nr, vf, sf, L, J, f, o, t)
        if gauss:
            for k in range(K):
                for i in range(nr):
                    gy[k * nr + i] *= node_weight(wk[k], k, K, fy + r0 + i, tref[s], inv_T,
                                                  row_time_s, cy_rows)
        elif rolling:
            for k in range(K):
                for i in range(nr):
                    gy[k * nr + i] *= rw[w, k, r0 + i]
        pm = patch[:nr * nc].reshape(nr, nc)
        np.dot(gy[:K * nr].reshape(K, nr).T, gx[:K * nc].reshape(K, nc), pm)
        win = stack[w]
        for r in range(nr):
            for c in range(nc):
                win[r0 + r, c0 + c] += pm[r, c]
