"""Compiled (numba) kernels of lost in space: its small fits, and the despiking of its frame.

* :func:`gauss_newton_attitude`: the Gauss-Newton steps of
  :func:`extract.identify.weighted_attitude` on the pixel residuals, with the
  along/across rescaling of streak centroids and the 4-sigma outlier cut;
* :func:`streak_irls`: the IRLS of the streak field
  (:func:`extract.streakfield.estimate_streak_field`), and :func:`pair_consensus`, its
  consensus start from pairs of blobs;
* :func:`along_correlation`: the stars' profiles along their own streaks and their
  correlation with the streak's along-track factor, and :func:`across_correlation`, across
  them with the spot's Gaussian (:func:`extract.streakfield.refine_along`);
* :func:`find_spikes`: the single-pixel spikes (hot pixels) of
  :func:`extract.lis.despiked`;
* :func:`rotation_jacobian`: the central differences of the projection of
  :func:`extract.streakfield.streak_jacobian` (the same operations as its numpy form,
  and so the same bits).

Each was a few dozen numpy calls on arrays of a few dozen stars per step, where
the calls' overhead, not the arithmetic, was the cost.  The arithmetic is the
same; sums run in star order, so the last bits can differ from numpy's pairwise
sums (~1e-16 relative).  Compiled with ``cache=True``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..sim.attitude import rotated_row_major
from ..sim.camera import pixel, rotated_pixels

__all__ = ["gauss_newton_attitude", "streak_irls", "pair_consensus", "along_correlation",
           "across_correlation", "find_spikes", "rotation_jacobian"]


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _residuals(refT, C, xy, cam, px, py, r):
    """r[i] = xy[i] - pixel(C ref[i]) (:func:`sim.camera.rotated_pixels`; refT is (3, n))."""
    rotated_pixels(refT, C, cam, px, py)
    for i in range(refT.shape[1]):
        r[i, 0] = xy[i, 0] - px[0, i]
        r[i, 1] = xy[i, 1] - py[0, i]


@njit(cache=True, fastmath=False, error_model="numpy")
def gauss_newton_attitude(ref, C0, xy, R0, J, along, cam, iters):
    """Gauss-Newton steps of the attitude on pixel residuals weighted by their covariances.

    Parameters
    ----------
    ref : (n, 3) catalog unit vectors;  C0 : (3, 3) the starting attitude
    xy : (n, 2) measured pixels;  R0 : (n, 2, 2) their covariances (px^2)
    J : (n, 2, 3) px per rad of rotation at the measured pixels
    along : (n, 2) the streaks' unit directions, or (0, 2): no rescaling
    cam : :func:`sim.camera.camera_constants`
    iters : the steps

    Each step solves F d = g with F = sum J^T R^-1 J and g = sum J^T R^-1 r (r the
    residuals, the stars not in use weighing nothing) and turns C by -d.  With
    ``along`` and n >= 6, from the second step on, the covariances are rescaled along
    and across the streaks by the residuals' own reduced chi^2 (each when above 1), and
    after the second step the stars more than 4 sigma off are left out (unless fewer
    than max(6, n // 2) would remain).  Returns the attitude, the covariances in use
    (n, 2, 2) and the mask of the stars in use.
    """
    n = ref.shape[0]
    C = np.empty((1, 3, 3))          # the layout of rotated_pixels and rotated_row_major
    C[0] = C0
    refT = np.ascontiguousarray(ref.T)
    px, py = np.empty((1, n)), np.empty((1, n))
    R = R0.copy()
    use = np.ones(n, np.bool_)
    r = np.empty((n, 2))
    rescale = along.shape[0] == n and n >= 6
    for it in range(iters):
        _residuals(refT, C, xy, cam, px, py, r)
        F = np.zeros((3, 3))
        g = np.zeros(3)
        for i in range(n):
            if not use[i]:
                continue
            a, b, c, d = R[i, 0, 0], R[i, 0, 1], R[i, 1, 0], R[i, 1, 1]
            det = a * d - b * c
            i00, i01, i10, i11 = d / det, -b / det, -c / det, a / det
            for k in range(3):
                jr0 = J[i, 0, k] * i00 + J[i, 1, k] * i10
                jr1 = J[i, 0, k] * i01 + J[i, 1, k] * i11
                g[k] += jr0 * r[i, 0] + jr1 * r[i, 1]
                for j in range(3):
                    F[k, j] += jr0 * J[i, 0, j] + jr1 * J[i, 1, j]
        dv = np.linalg.solve(F, g)
        rotated_row_major(C[0].copy(), -dv[0], -dv[1], -dv[2], C, 0)     # C <- R(-d) C
        if rescale and it >= 1:
            _residuals(refT, C, xy, cam, px, py, r)
            ra = np.empty(n)
            rc = np.empty(n)
            va = np.empty(n)
            vc = np.empty(n)
            sa = 0.0
            sc = 0.0
            m = 0
            for i in range(n):
                u0, u1 = along[i, 0], along[i, 1]
                v0, v1 = -u1, u0
                ra[i] = r[i, 0] * u0 + r[i, 1] * u1
                rc[i] = r[i, 0] * v0 + r[i, 1] * v1
                va[i] = (u0 * (R0[i, 0, 0] * u0 + R0[i, 0, 1] * u1)
                         + u1 * (R0[i, 1, 0] * u0 + R0[i, 1, 1] * u1))
                vc[i] = (v0 * (R0[i, 0, 0] * v0 + R0[i, 0, 1] * v1)
                         + v1 * (R0[i, 1, 0] * v0 + R0[i, 1, 1] * v1))
                if use[i]:
                    sa += ra[i] * ra[i] / va[i]
                    sc += rc[i] * rc[i] / vc[i]
                    m += 1
            kk = max(1.5, m - 1.5)
            ka = max(1.0, sa / kk)
            kc = max(1.0, sc / kk)
            for i in range(n):
                u0, u1 = along[i, 0], along[i, 1]
                v0, v1 = -u1, u0
                ea, ec = (ka - 1.0) * va[i], (kc - 1.0) * vc[i]
                R[i, 0, 0] = R0[i, 0, 0] + ea * u0 * u0 + ec * v0 * v0
                R[i, 0, 1] = R0[i, 0, 1] + ea * u0 * u1 + ec * v0 * v1
                R[i, 1, 0] = R0[i, 1, 0] + ea * u1 * u0 + ec * v1 * v0
                R[i, 1, 1] = R0[i, 1, 1] + ea * u1 * u1 + ec * v1 * v1
            if it == 1:
                kept = 0
                for i in range(n):
                    use[i] = ra[i] * ra[i] / (ka * va[i]) + rc[i] * rc[i] / (kc * vc[i]) <= 16.0
                    kept += use[i]
                if kept < max(6, n // 2):
                    use[:] = True
    return C[0].copy(), R, use


@njit(cache=True, fastmath=False, error_model="numpy")
def streak_irls(J, m, wt, w0, keep0, outlier_px, iters):
    """IRLS of m_i = +-J_i omega from ``w0`` (see :func:`extract.streakfield._fit`).

    Each step: the sign of each blob from the prediction, its residual, the kept blobs
    (residual <= max(outlier_px, 2.5 median of the residuals of those kept before, 1 px:
    at first of ``keep0``); all if fewer than 3), the weighted normal equations of the kept
    ones solved; it stops when
    omega moves by < 1e-7.  Returns omega, the kept mask and the weighted cost
    sum wt min(r, outlier_px)^2 / sum wt (r the residual of the better sign).
    """
    n = m.shape[0]
    w = w0.copy()
    keep = keep0.copy()
    r = np.empty(n)
    y = np.empty((n, 2))
    for _ in range(iters):
        for i in range(n):
            p0 = J[i, 0, 0] * w[0] + J[i, 0, 1] * w[1] + J[i, 0, 2] * w[2]
            p1 = J[i, 1, 0] * w[0] + J[i, 1, 1] * w[1] + J[i, 1, 2] * w[2]
            sg = 1.0 if p0 * m[i, 0] + p1 * m[i, 1] >= 0 else -1.0
            y[i, 0], y[i, 1] = m[i, 0] * sg, m[i, 1] * sg
            r[i] = math.hypot(y[i, 0] - p0, y[i, 1] - p1)
        rk = r[keep]
        scale = max(1.0, 2.5 * np.median(rk)) if rk.shape[0] else 1.0
        lim = max(outlier_px, scale)
        kept = 0
        for i in range(n):
            keep[i] = r[i] <= lim
            kept += keep[i]
        if kept < 3:
            keep[:] = True
        F = np.zeros((3, 3))
        g = np.zeros(3)
        for i in range(n):
            if not keep[i]:
                continue
            for a in range(3):
                ja0, ja1 = wt[i] * J[i, 0, a], wt[i] * J[i, 1, a]
                g[a] += ja0 * y[i, 0] + ja1 * y[i, 1]
                for b in range(3):
                    F[a, b] += ja0 * J[i, 0, b] + ja1 * J[i, 1, b]
        w_new = np.linalg.lstsq(F, g)[0] if abs(np.linalg.det(F)) == 0.0 \
            else np.linalg.solve(F, g)
        done = np.max(np.abs(w_new - w)) < 1e-7
        w = w_new
        if done:
            break
    cost = 0.0
    sw = 0.0
    for i in range(n):
        p0 = J[i, 0, 0] * w[0] + J[i, 0, 1] * w[1] + J[i, 0, 2] * w[2]
        p1 = J[i, 1, 0] * w[0] + J[i, 1, 1] * w[1] + J[i, 1, 2] * w[2]
        e = min(math.hypot(m[i, 0] - p0, m[i, 1] - p1), math.hypot(m[i, 0] + p0, m[i, 1] + p1))
        e = min(e, outlier_px)
        cost += wt[i] * e * e
        sw += wt[i]
    return w, keep, cost / sw


@njit(cache=True, fastmath=False, error_model="numpy")
def pair_consensus(J, m, wt, outlier_px, top):
    """The consensus start of :func:`extract.streakfield._pair_start`: for every pair of
    the ``top`` first blobs and both relative signs, the least-squares rate of the pair
    (the 3 x 3 normal equations of its 4 equations, by the adjugate; pairs whose
    determinant is below 1e-12 trace^3 are skipped), and the truncated cost of
    :func:`streak_irls` of every blob under it.  Returns the rate of the lowest cost (the
    first of equal ones), that cost, and whether any pair was solvable."""
    n = m.shape[0]
    k = min(n, top)
    sw = 0.0
    for q in range(n):
        sw += wt[q]
    best = np.inf
    wbest = np.zeros(3)
    found = False
    F = np.empty((3, 3))
    g = np.empty(3)
    w = np.empty(3)
    for i in range(k):
        for j in range(i + 1, k):
            for sg in (1.0, -1.0):
                for a in range(3):
                    g[a] = (J[i, 0, a] * m[i, 0] + J[i, 1, a] * m[i, 1]
                            + sg * (J[j, 0, a] * m[j, 0] + J[j, 1, a] * m[j, 1]))
                    for b in range(3):
                        F[a, b] = (J[i, 0, a] * J[i, 0, b] + J[i, 1, a] * J[i, 1, b]
                                   + J[j, 0, a] * J[j, 0, b] + J[j, 1, a] * J[j, 1, b])
                c00 = F[1, 1] * F[2, 2] - F[1, 2] * F[2, 1]
                c01 = F[1, 2] * F[2, 0] - F[1, 0] * F[2, 2]
                c02 = F[1, 0] * F[2, 1] - F[1, 1] * F[2, 0]
                det = F[0, 0] * c00 + F[0, 1] * c01 + F[0, 2] * c02
                tr = F[0, 0] + F[1, 1] + F[2, 2]
                if not abs(det) > 1e-12 * tr * tr * tr:
                    continue
                c11 = F[0, 0] * F[2, 2] - F[0, 2] * F[2, 0]
                c12 = F[0, 1] * F[2, 0] - F[0, 0] * F[2, 1]
                c22 = F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]
                c10 = F[0, 2] * F[2, 1] - F[0, 1] * F[2, 2]
                c20 = F[0, 1] * F[1, 2] - F[0, 2] * F[1, 1]
                c21 = F[0, 2] * F[1, 0] - F[0, 0] * F[1, 2]
                w[0] = (c00 * g[0] + c10 * g[1] + c20 * g[2]) / det
                w[1] = (c01 * g[0] + c11 * g[1] + c21 * g[2]) / det
                w[2] = (c02 * g[0] + c12 * g[1] + c22 * g[2]) / det
                cost = 0.0
                limit = best * sw
                for q in range(n):
                    p0 = J[q, 0, 0] * w[0] + J[q, 0, 1] * w[1] + J[q, 0, 2] * w[2]
                    p1 = J[q, 1, 0] * w[0] + J[q, 1, 1] * w[1] + J[q, 1, 2] * w[2]
                    e = min(math.hypot(m[q, 0] - p0, m[q, 1] - p1),
                            math.hypot(m[q, 0] + p0, m[q, 1] + p1), outlier_px)
                    cost += wt[q] * e * e
                    if cost >= limit:      # no lower than the best: stop early
                        break
                if cost < limit:
                    best = cost / sw
                    wbest[:] = w
                    found = True
    return wbest, best, found


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _spike_at(img, y, x, level, excess_min, frac):
    """(is (y, x) a spike, its brightest neighbour) for :func:`find_spikes` (any pixel)."""
    H, W = img.shape
    p = float(img[y, x])
    m = -np.inf
    for yy in range(max(0, y - 1), min(H, y + 2)):
        for xx in range(max(0, x - 1), min(W, x + 2)):
            if yy != y or xx != x:
                v = float(img[yy, xx])
                m = v if v > m else m
    e = p - m
    return e > excess_min and e > frac * (p - level), m


@njit(cache=True, fastmath=False, error_model="numpy")
def find_spikes(img, level, excess_min, frac, screen, ys, xs, vals):
    """The pixels of ``img`` (H, W) more than ``excess_min`` above the brightest of their
    (up to) 8 neighbours and by more than ``frac`` of their own height over ``level``:
    their rows, columns and that brightest neighbour into ``ys``, ``xs``, ``vals`` (the
    first ``len(ys)`` found, in row order).  Returns how many there are (all of them,
    also beyond ``len(ys)``).  A row none of whose pixels exceeds ``screen`` (of the
    image's type, at most ``level + excess_min``) has none; each other interior row is
    tested as a whole, without branches (passes the compiler vectorises), and only rows
    with a spike, and the frame's border, are examined pixel by pixel."""
    H, W = img.shape
    n = 0
    lev = np.float32(level)
    emin = np.float32(excess_min)
    fr = np.float32(frac)
    for y in range(H):
        above = 0
        row = img[y]
        for x in range(W):
            above += row[x] > screen
        if above == 0:
            continue
        hit = 1
        if 0 < y < H - 1 and W > 2:
            r0, r1, r2 = img[y - 1], img[y], img[y + 1]
            hit = 0
            for x in range(1, W - 1):
                m = r0[x - 1]
                m = r0[x] if r0[x] > m else m
                m = r0[x + 1] if r0[x + 1] > m else m
                m = r1[x - 1] if r1[x - 1] > m else m
                m = r1[x + 1] if r1[x + 1] > m else m
                m = r2[x - 1] if r2[x - 1] > m else m
                m = r2[x] if r2[x] > m else m
                m = r2[x + 1] if r2[x + 1] > m else m
                p = np.float32(r1[x])
                e = p - np.float32(m)
                hit += (e > emin) & (e > fr * (p - lev))
            if hit == 0:                      # the row's two end pixels remain
                for x in (0, W - 1):
                    if row[x] > screen:
                        n = _record_spike(img, y, x, level, excess_min, frac, ys, xs, vals, n)
                continue
        for x in range(W):
            if row[x] > screen:
                n = _record_spike(img, y, x, level, excess_min, frac, ys, xs, vals, n)
    return n


@njit(cache=True, fastmath=False, error_model="numpy")
def _record_spike(img, y, x, level, excess_min, frac, ys, xs, vals, n):
    """Pixel (y, x), if a spike, as the n-th of :func:`find_spikes` (kept while there is
    room); the new count."""
    ok, m = _spike_at(img, y, x, level, excess_min, frac)
    if ok:
        if n < ys.shape[0]:
            ys[n], xs[n], vals[n] = y, x, m
        n += 1
    return n


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _bilinear_replicate(img, X, Y):
    """The image at (X, Y) (px, pixel centres at integers), bilinear, edges replicated."""
    H, W = img.shape
    X = min(max(X, 0.0), W - 1.0)
    Y = min(max(Y, 0.0), H - 1.0)
    x0 = min(int(X), W - 2) if W > 1 else 0
    y0 = min(int(Y), H - 2) if H > 1 else 0
    a, b = X - x0, Y - y0
    x1, y1 = min(x0 + 1, W - 1), min(y0 + 1, H - 1)
    return ((1.0 - b) * ((1.0 - a) * np.float64(img[y0, x0]) + a * np.float64(img[y0, x1]))
            + b * ((1.0 - a) * np.float64(img[y1, x0]) + a * np.float64(img[y1, x1])))


@njit(cache=True, fastmath=False, error_model="numpy")
def along_correlation(img, x, y, u, bkg, half_len, s, t, c, wc, taus):
    """For :func:`extract.streakfield.refine_along`: each star's profile along its streak
    correlated with the streak's along-track factor, at shifts ``taus``.

    Star i's profile at t_j (px along its unit direction u_i from (x_i, y_i)) is the sum
    over the across offsets c_q of wc_q (image - bkg_i) (bilinear samples, edges
    replicated); the template at offset d is erf((d + L/2) / (sqrt2 s)) - erf((d - L/2) /
    (sqrt2 s)) (eq 4 on the line, up to a positive factor of the star: L = 2 ``half_len``
    its streak's length).  ``t`` and ``taus`` are evenly spaced with the same step, so
    t_j - tau_k lies on one lattice: the template is evaluated once per lattice offset.
    Returns (n, len(taus)): sum_j template(t_j - tau_k) profile_j.
    """
    n, nt, nc, nk = x.shape[0], t.shape[0], c.shape[0], taus.shape[0]
    step = t[1] - t[0] if nt > 1 else 1.0
    out = np.zeros((n, nk))
    P = np.empty(nt)
    A = np.empty(nt + nk - 1)
    k = math.sqrt(2.0) * s
    for i in range(n):
        ux, uy = u[i, 0], u[i, 1]
        for j in range(nt):
            acc = 0.0
            for q in range(nc):
                X = x[i] + t[j] * ux - c[q] * uy
                Y = y[i] + t[j] * uy + c[q] * ux
                acc += (_bilinear_replicate(img, X, Y) - bkg[i]) * wc[q]
            P[j] = acc
        h = half_len[i]
        for q in range(nt + nk - 1):          # d = t_j - tau_k with q = j + nk - 1 - k
            d = t[0] - taus[nk - 1] + q * step
            A[q] = math.erf((d + h) / k) - math.erf((d - h) / k)
        _lattice_correlation(A, P, out[i])
    return out


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _lattice_correlation(A, P, o):
    """o[m] = sum_j A[j + nk - 1 - m] P[j] (nk = len(o)): a profile P sampled on the
    lattice of the template A (whose entry q is at offset t_0 - tau_last + q step)."""
    nk, nt = o.shape[0], P.shape[0]
    for m in range(nk):
        acc = 0.0
        for j in range(nt):
            acc += A[j + nk - 1 - m] * P[j]
        o[m] = acc


@njit(cache=True, fastmath=False, error_model="numpy")
def across_correlation(img, x, y, u, bkg, half_len, s, t, taus):
    """For :func:`extract.streakfield.refine_along`: each star's profile across its streak
    correlated with the spot's Gaussian, at shifts ``taus``.

    Star i's profile at t_j (px across, along v_i = (-u_i1, u_i0) from (x_i, y_i)) is the
    sum over the offsets c = -H_i, ..., H_i (1 px apart along u_i, H_i = floor of
    ``half_len``) of (image - bkg_i) (bilinear samples, edges replicated); the template at
    offset d is exp(-d^2 / 2 s^2).  ``t`` and ``taus`` are evenly spaced with the same
    step.  Returns (n, len(taus)): sum_j template(t_j - tau_k) profile_j.
    """
    n, nt, nk = x.shape[0], t.shape[0], taus.shape[0]
    step = t[1] - t[0] if nt > 1 else 1.0
    out = np.zeros((n, nk))
    P = np.empty(nt)
    A = np.empty(nt + nk - 1)
    for q in range(nt + nk - 1):
        d = t[0] - taus[nk - 1] + q * step
        A[q] = math.exp(-d * d / (2.0 * s * s))
    for i in range(n):
        ux, uy = u[i, 0], u[i, 1]
        H = int(math.floor(half_len[i]))
        for j in range(nt):
            acc = 0.0
            for c in range(-H, H + 1):
                X = x[i] - t[j] * uy + c * ux
                Y = y[i] + t[j] * ux + c * uy
                acc += _bilinear_replicate(img, X, Y) - bkg[i]
            P[j] = acc
        _lattice_correlation(A, P, out[i])
    return out


@njit(cache=True, fastmath=False, error_model="numpy")
def rotation_jacobian(s, d, cam, exposure_s, J):
    """J[i] (2, 3) = (pixel(s_i + ds_k) - pixel(s_i - ds_k)) / (2 d) T, ds_k = -(d e_k) x s_i.

    ``s`` (n, 3) unit directions in the sensor frame; ds_0 = (0, d s2, -(d s1)),
    ds_1 = (-(d s2), 0, d s0), ds_2 = (d s1, -(d s0), 0), written out as np.cross would
    give them; :func:`sim.camera.pixel` projects.
    """
    for i in range(s.shape[0]):
        s0, s1, s2 = s[i, 0], s[i, 1], s[i, 2]
        a0, a1, a2 = d * s0, d * s1, d * s2
        for k in range(3):
            if k == 0:
                e0, e1, e2 = 0.0, a2, -a1
            elif k == 1:
                e0, e1, e2 = -a2, 0.0, a0
            else:
                e0, e1, e2 = a1, -a0, 0.0
            xp, yp = pixel(s0 + e0, s1 + e1, s2 + e2, cam)
            xm, ym = pixel(s0 - e0, s1 - e1, s2 - e2, cam)
            J[i, 0, k] = (xp - xm) / (2 * d) * exposure_s
            J[i, 1, k] = (yp - ym) / (2 * d) * exposure_s


@njit(cache=True, fastmath=False, error_model="numpy")
def hc3_meat(J, Rinv, r, A):
    """sum g_i g_i^T of :func:`extract.identify.sandwich_hc3` (the meat of the sandwich):
    per star the symmetric root W of Rinv_i (closed form; 0 for a star not used), the
    whitened Jacobian W J_i and residual W r_i, the leverage block H_i = W J_i A J_i^T W and
    g_i = (W J_i)^T (I - H_i)^-1 W r_i."""
    n = J.shape[0]
    B = np.zeros((3, 3))
    jw = np.empty((2, 3))
    t = np.empty((2, 3))
    for i in range(n):
        a, d = Rinv[i, 0, 0], Rinv[i, 1, 1]
        b = 0.5 * (Rinv[i, 0, 1] + Rinv[i, 1, 0])
        sq = math.sqrt(max(a * d - b * b, 0.0))
        den = math.sqrt(max(a + d + 2.0 * sq, 0.0))
        if not den > 0.0:
            continue
        w00, w01, w11 = (a + sq) / den, b / den, (d + sq) / den
        for k in range(3):
            jw[0, k] = w00 * J[i, 0, k] + w01 * J[i, 1, k]
            jw[1, k] = w01 * J[i, 0, k] + w11 * J[i, 1, k]
        rw0 = w00 * r[i, 0] + w01 * r[i, 1]
        rw1 = w01 * r[i, 0] + w11 * r[i, 1]
        for m in range(2):
            for k in range(3):
                t[m, k] = jw[m, 0] * A[0, k] + jw[m, 1] * A[1, k] + jw[m, 2] * A[2, k]
        h00 = t[0, 0] * jw[0, 0] + t[0, 1] * jw[0, 1] + t[0, 2] * jw[0, 2]
        h01 = t[0, 0] * jw[1, 0] + t[0, 1] * jw[1, 1] + t[0, 2] * jw[1, 2]
        h11 = t[1, 0] * jw[1, 0] + t[1, 1] * jw[1, 1] + t[1, 2] * jw[1, 2]
        e00, e01, e11 = 1.0 - h00, -h01, 1.0 - h11
        det = e00 * e11 - e01 * e01
        if abs(det) < 1e-12:
            det = 1e-12
        rt0 = (e11 * rw0 - e01 * rw1) / det
        rt1 = (e00 * rw1 - e01 * rw0) / det
        g0 = jw[0, 0] * rt0 + jw[1, 0] * rt1
        g1 = jw[0, 1] * rt0 + jw[1, 1] * rt1
        g2 = jw[0, 2] * rt0 + jw[1, 2] * rt1
        B[0, 0] += g0 * g0
        B[0, 1] += g0 * g1
        B[0, 2] += g0 * g2
        B[1, 1] += g1 * g1
        B[1, 2] += g1 * g2
        B[2, 2] += g2 * g2
    B[1, 0], B[2, 0], B[2, 1] = B[0, 1], B[0, 2], B[1, 2]
    return B
