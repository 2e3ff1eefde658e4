"""Compiled (numba) kernels of the full-resolution search of :mod:`extract.fullframe`.

The per-pixel and per-candidate loops of :func:`extract.fullframe.detect_streaks`
(only the coarse filter, and the correlation of the wide grids of bright
stars, stay with OpenCV), one candidate (patch) at a time instead of many
small numpy calls:

* :func:`background`, :func:`bin2`: the background mesh and robust sigma
  of the 8x-subsampled frame, the 2 x 2-binned frame;
* :func:`candidates`: the maxima of the coarse response and their support;

* :func:`search_patches`: the patch around each candidate (beyond the frame
  edge the background), its matched-filter response over the search grid less
  the filter of its background, divided by the template's norm inside the
  frame where the patch is cut by the edge, the maximum inside the grid's
  border (local-maximum test, least-squares quadratic surface on its 3 x 3),
  and the hill-climb of a response still rising at the border;
* :func:`peel_patches`: the peeling (the star's tabulated response subtracted,
  the residual searched again with the peel guard), the re-fits of the stars
  of blends with the others subtracted (the convergence test is over all
  patches, as a sweep of all of them), and each star's position, SNR,
  amplitude and raw peak.

Float32 responses as in the former numpy/OpenCV version; the correlation
sums in a different order (float32), so responses agree to float32 rounding
(positions to ~1e-3 px, 1e-2 px at 10 deg/s).  Compiled with ``cache=True``
(the machine code is kept in ``__pycache__``; ~12 s to compile on a first
call, once per machine and frame dtype).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, fastmath=False)
def _gather(f, ox, oy, buf):
    """Patch of f with top-left corner (ox, oy) into buf (P, >= P); the background bg0 beyond the frame."""
    H, W = f.shape
    P = buf.shape[0]
    for y in range(P):
        yy = oy + y
        for x in range(P):
            xx = ox + x
            if 0 <= yy < H and 0 <= xx < W:
                buf[y, x] = f[yy, xx]
            else:
                buf[y, x] = np.nan
    return ox < 0 or oy < 0 or ox + P > W or oy + P > H


@njit(cache=True, fastmath=False)
def gather_patches(f, ox, oy, P, bg0):
    """(n, P, P) float32 patches of f with top-left corners (ox, oy); bg0 beyond the frame."""
    out = np.empty((ox.shape[0], P, P), np.float32)
    for i in range(ox.shape[0]):
        if _gather(f, ox[i], oy[i], out[i]):
            for y in range(P):
                for x in range(P):
                    if math.isnan(out[i, y, x]):
                        out[i, y, x] = bg0
    return out


@njit(cache=True, fastmath=True)
def _correlate(buf, k, c):
    """Correlation c (S, S) of the patch buf (P, >= 7 ceil(S / 7) + K - 1) with k (K, K).

    Seven columns of the grid at a time in scalar accumulators, which the
    compiler keeps in registers and vectorises.
    """
    K = k.shape[0]
    S = c.shape[0]
    for x0 in range(0, S, 7):
        for y in range(S):
            a0 = a1 = a2 = a3 = a4 = a5 = a6 = np.float32(0.0)
            for j in range(K):
                r = buf[y + j, x0:]
                kr = k[j]
                for t in range(K):
                    kv = kr[t]
                    a0 += kv * r[t]
                    a1 += kv * r[t + 1]
                    a2 += kv * r[t + 2]
                    a3 += kv * r[t + 3]
                    a4 += kv * r[t + 4]
                    a5 += kv * r[t + 5]
                    a6 += kv * r[t + 6]
            a = (a0, a1, a2, a3, a4, a5, a6)
            for q in range(min(7, S - x0)):
                c[y, x0 + q] = a[q]


@njit(cache=True, fastmath=False)
def _response(f, ox, oy, k, pbsk, bg0, buf, c):
    """Matched-filter response c (S, S) of the patch of f at (ox, oy), less pbsk; True if cut."""
    P = buf.shape[0]
    cut = _gather(f, ox, oy, buf)
    for y in range(P):
        for x in range(buf.shape[1]):
            if x >= P or math.isnan(buf[y, x]):
                buf[y, x] = bg0
    _correlate(buf, k, c)
    S = c.shape[0]
    for y in range(S):
        for x in range(S):
            c[y, x] -= pbsk
    return cut


@njit(cache=True, fastmath=False)
def _edge_normalise(c, ox, oy, P, k2, H, W):
    """Divide the response of a patch cut by the edge by the template's norm in the frame.

    Outside the frame there is no signal (the patch holds the background
    there), so the correlation with the part of the template inside the
    frame, over that part's norm, is the matched filter of the visible
    streak: its peak is not pulled inwards.  Offsets where less than a
    quarter of the template's energy is in the frame are set to 0.  The
    frame mask is separable: norm(y, x) = sum_jt my(y + j) k^2(j, t) mx(x + t).
    """
    K = k2.shape[0]
    S = P - K + 1
    q = np.zeros((K, S))
    for j in range(K):
        for x in range(S):
            for t in range(K):
                if 0 <= ox + x + t < W:
                    q[j, x] += k2[j, t]
    for y in range(S):
        for x in range(S):
            nrm = 0.0
            for j in range(K):
                if 0 <= oy + y + j < H:
                    nrm += q[j, x]
            if nrm >= 0.25:
                c[y, x] = c[y, x] / math.sqrt(nrm)
            else:
                c[y, x] = 0.0


@njit(cache=True, fastmath=False)
def _peak(c, pinv):
    """Maximum of c (S, S) inside its 1-px border: ym, xm, val, local maximum, sy, sx."""
    S = c.shape[0]
    ym, xm = 1, 1
    val = c[1, 1]
    for y in range(1, S - 1):
        for x in range(1, S - 1):
            if c[y, x] > val:
                val = c[y, x]
                ym, xm = y, x
    nb = np.empty(9)
    inner = True
    q = 0
    for dy in range(-1, 2):
        for dx in range(-1, 2):
            v = c[ym + dy, xm + dx]
            nb[q] = v
            if v > val:
                inner = False
            q += 1
    qa = np.zeros(6)
    for a in range(6):
        s = 0.0
        for q in range(9):
            s += pinv[a, q] * nb[q]
        qa[a] = s
    det = 4.0 * qa[3] * qa[5] - qa[4] ** 2
    sx = 0.0
    sy = 0.0
    if det > 0 and qa[3] < 0:
        sx = (-2.0 * qa[5] * qa[1] + qa[4] * qa[2]) / det
        sy = (-2.0 * qa[3] * qa[2] + qa[4] * qa[1]) / det
        if math.isfinite(sx) and math.isfinite(sy):
            sx = min(max(sx, -1.0), 1.0)
            sy = min(max(sy, -1.0), 1.0)
        else:
            sx = 0.0
            sy = 0.0
    return ym, xm, val, inner, sy, sx


@njit(cache=True, fastmath=False)
def search_patches(f, cx, cy, pb, r, k, sk, sigma, bg0, snr_min, climb, pinv, cpre):
    """Full-resolution search around candidates (cx, cy) on a grid of +-r px.

    ``cpre`` (n, S, S), if not empty, holds the correlations of the patches
    (large grids: computed by OpenCV); no hill-climb then.

    Returns the patch origins ox, oy (after the hill-climb), the responses
    c (n, S, S), the maxima ym, xm, val, sy, sx and whether each is a star
    (a local maximum reaching ``snr_min``).
    """
    H, W = f.shape
    n = cx.shape[0]
    K = k.shape[0]
    S = 2 * r + 1
    P = K + 2 * r
    k2 = k.astype(np.float64) ** 2
    thr = snr_min * sigma
    ox = cx - P // 2
    oy = cy - P // 2
    c = np.empty((n, S, S), np.float32)
    ym = np.empty(n, np.int64)
    xm = np.empty(n, np.int64)
    val = np.empty(n, np.float32)
    sy = np.empty(n)
    sx = np.empty(n)
    keep = np.zeros(n, np.bool_)
    buf = np.empty((P, 7 * ((S + 6) // 7) + K - 1), np.float32)
    pre = cpre.shape[0] > 0
    for i in range(n):
        pbsk = np.float32(pb[i] * sk)
        ci = c[i]
        if pre:
            for y in range(S):
                for x in range(S):
                    ci[y, x] = cpre[i, y, x] - pbsk
            if ox[i] < 0 or oy[i] < 0 or ox[i] + P > W or oy[i] + P > H:
                _edge_normalise(ci, ox[i], oy[i], P, k2, H, W)
        elif _response(f, ox[i], oy[i], k, pbsk, bg0, buf, ci):
            _edge_normalise(ci, ox[i], oy[i], P, k2, H, W)
        y0, x0, v0, inner, s0, s1 = _peak(ci, pinv)
        # hill-climb: a response rising to the border of the grid is searched
        # again on a grid centred on its maximum
        for _ in range(0 if pre else climb):
            if inner:
                break
            gy, gx = 0, 0
            mx = ci[0, 0]
            for y in range(S):
                for x in range(S):
                    if ci[y, x] > mx:
                        mx = ci[y, x]
                        gy, gx = y, x
            if not (mx >= thr and (gx != r or gy != r)):
                break
            ox[i] += gx - r
            oy[i] += gy - r
            if _response(f, ox[i], oy[i], k, pbsk, bg0, buf, ci):
                _edge_normalise(ci, ox[i], oy[i], P, k2, H, W)
            y0, x0, v0, inner, s0, s1 = _peak(ci, pinv)
        ym[i], xm[i], val[i], sy[i], sx[i] = y0, x0, v0, s0, s1
        keep[i] = inner and v0 >= thr
    return ox, oy, c, ym, xm, val, sy, sx, keep


@njit(cache=True, fastmath=False)
def _star(resp, E, ym, xm, val, sy, sx, R):
    """Grid position px, py and amplitude of a star at this maximum; its response into R."""
    PH = resp.shape[0]
    S = R.shape[0]
    px = xm + sx
    py = ym + sy
    qx = int(math.floor(px + 0.5))
    qy = int(math.floor(py + 0.5))
    fx = min(max(int((px - qx + 0.5) * PH), 0), PH - 1)
    fy = min(max(int((py - qy + 0.5) * PH), 0), PH - 1)
    amp = np.float32(val / resp[fy, fx, E + ym - qy, E + xm - qx])
    for y in range(S):
        for x in range(S):
            R[y, x] = amp * resp[fy, fx, E - qy + y, E - qx + x]
    return px, py, amp


@njit(cache=True, fastmath=False)
def peel_patches(f, ox, oy, c, ym0, xm0, val0, sy0, sx0, resp, K, sigma, bg0,
                 snr_min, max_peel, peel_guard, refit_sweeps, pinv):
    """Peeling and blend re-fits of the patches' responses c (n, S, S) (modified).

    Returns per star (generation-major, patches in order): patch index,
    generation, frame x, y (px), val (filter units), amplitude and the raw
    maximum of the frame under the template at the star's grid maximum.
    """
    H, W = f.shape
    n, S, _ = c.shape
    G = 1 + max_peel
    E = (resp.shape[-1] - 1) // 2
    h = K // 2
    thr = snr_min * sigma
    R = np.zeros((n, G, S, S), np.float32)
    taken = np.zeros((n, S, S), np.float32)
    has = np.zeros((n, G), np.bool_)
    Ym = np.zeros((n, G), np.int64)
    Xm = np.zeros((n, G), np.int64)
    V = np.zeros((n, G), np.float32)
    PX = np.zeros((n, G))
    PY = np.zeros((n, G))
    A = np.zeros((n, G), np.float32)
    for i in range(n):
        y0, x0, v0, s0, s1 = ym0[i], xm0[i], val0[i], sy0[i], sx0[i]
        for g in range(G):
            if g > 0:
                # the residual of a subtracted star is not a star: a fraction
                # of what was subtracted there is added to the threshold
                y0, x0, v0, inner, s0, s1 = _peak(c[i], pinv)
                if not (inner and v0 >= thr + peel_guard * taken[i, y0, x0]):
                    break
            px, py, amp = _star(resp, E, y0, x0, v0, s0, s1, R[i, g])
            has[i, g] = True
            Ym[i, g], Xm[i, g], V[i, g], PX[i, g], PY[i, g], A[i, g] = y0, x0, v0, px, py, amp
            for y in range(S):
                for x in range(S):
                    c[i, y, x] -= R[i, g, y, x]
                    taken[i, y, x] += R[i, g, y, x]
    # blends: each star of a patch with several is fitted again with the
    # others subtracted (its first fit was pulled by them), one generation at
    # a time over all patches, until no star moves by 0.02 px
    nm = 0
    multi = np.empty(n, np.int64)
    if G > 1:
        for i in range(n):
            if has[i, 1]:
                multi[nm] = i
                nm += 1
    multi = multi[:nm]
    if len(multi) > 0:
        ci = np.empty((S, S), np.float32)
        for _ in range(refit_sweeps):
            most = 0.0
            for g in range(G):
                for i in multi:
                    if not has[i, g]:
                        continue
                    for y in range(S):
                        for x in range(S):
                            ci[y, x] = c[i, y, x] + R[i, g, y, x]
                    y0, x0, v0, inner, s0, s1 = _peak(ci, pinv)
                    moved = math.hypot(x0 + s1 - PX[i, g], y0 + s0 - PY[i, g])
                    ok = inner and moved <= 1.5 and v0 >= thr
                    if ok:
                        most = max(most, moved)
                        px, py, amp = _star(resp, E, y0, x0, v0, s0, s1, R[i, g])
                        Ym[i, g], Xm[i, g], V[i, g] = y0, x0, v0
                        PX[i, g], PY[i, g], A[i, g] = px, py, amp
                    for y in range(S):
                        for x in range(S):
                            c[i, y, x] = ci[y, x] - R[i, g, y, x]
            if most < 0.02:
                break
    m = 0
    for g in range(G):
        for i in range(n):
            if has[i, g]:
                m += 1
    pi = np.empty(m, np.int64)
    gen = np.empty(m, np.int64)
    xs = np.empty(m)
    ys = np.empty(m)
    vs = np.empty(m, np.float32)
    amps = np.empty(m, np.float32)
    peak = np.empty(m, np.float32)
    q = 0
    for g in range(G):
        for i in range(n):
            if not has[i, g]:
                continue
            pi[q], gen[q] = i, g
            xs[q] = ox[i] + PX[i, g] + h
            ys[q] = oy[i] + PY[i, g] + h
            vs[q], amps[q] = V[i, g], A[i, g]
            top = -np.inf
            for y in range(oy[i] + Ym[i, g], oy[i] + Ym[i, g] + K):
                for x in range(ox[i] + Xm[i, g], ox[i] + Xm[i, g] + K):
                    if 0 <= y < H and 0 <= x < W:
                        v = f[y, x]
                    else:
                        v = bg0
                    top = max(top, v)
            peak[q] = top
            q += 1
    return pi, gen, xs, ys, vs, amps, peak


@njit(cache=True, fastmath=False)
def bin2(img):
    """2 x 2-binned float32 mean of the frame (cv2.resize INTER_AREA by 2, without a float copy)."""
    Hb, Wb = img.shape[0] // 2, img.shape[1] // 2
    out = np.empty((Hb, Wb), np.float32)
    for y in range(Hb):
        r0 = img[2 * y]
        r1 = img[2 * y + 1]
        for x in range(Wb):
            out[y, x] = (np.float32(r0[2 * x]) + np.float32(r0[2 * x + 1])
                         + np.float32(r1[2 * x]) + np.float32(r1[2 * x + 1])) * np.float32(0.25)
    return out


@njit(cache=True, fastmath=False)
def _select(a, kth):
    """Partially sort a in place (quickselect) so that a[kth] is its kth smallest value."""
    lo, hi = 0, a.shape[0] - 1
    while lo < hi:
        p = a[(lo + hi) // 2]
        i, j = lo, hi
        while i <= j:
            while a[i] < p:
                i += 1
            while a[j] > p:
                j -= 1
            if i <= j:
                a[i], a[j] = a[j], a[i]
                i += 1
                j -= 1
        if kth <= j:
            hi = j
        elif kth >= i:
            lo = i
        else:
            break
    return a[kth]


@njit(cache=True, fastmath=False)
def _median(a):
    """Median of a 1-D float32 array (the mean of the two middle values if even); reorders a."""
    n = a.shape[0]
    hi = _select(a, n // 2)
    if n % 2:
        return np.float64(hi)
    lo = a[0]
    for i in range(1, n // 2):       # the largest of the lower half
        lo = max(lo, a[i])
    return (np.float64(lo) + hi) / 2.0


@njit(cache=True, fastmath=False)
def _bilinear(mesh, x, y, h, w):
    """Bilinear interpolation (cv2.resize INTER_LINEAR) of mesh over a (h, w) grid, at pixel (x, y)."""
    mh, mw = mesh.shape
    u = min(max((x + 0.5) * (mw / w) - 0.5, 0.0), mw - 1.0)
    v = min(max((y + 0.5) * (mh / h) - 0.5, 0.0), mh - 1.0)
    i0 = min(int(u), mw - 2) if mw > 1 else 0
    j0 = min(int(v), mh - 2) if mh > 1 else 0
    a = u - i0
    b = v - j0
    i1 = min(i0 + 1, mw - 1)
    j1 = min(j0 + 1, mh - 1)
    return np.float32((1 - b) * ((1 - a) * mesh[j0, i0] + a * mesh[j0, i1])
                      + b * ((1 - a) * mesh[j1, i0] + a * mesh[j1, i1]))


@njit(cache=True, fastmath=False)
def background(img, step, t):
    """Background of the frame from a copy subsampled by ``step``.

    Returns the mesh (float32) of the medians of tiles of t x t subsampled
    pixels (1 x 1 if t is 0: no mesh), the median level (the median of the
    mesh, or of the subsample) and the robust per-pixel rms of the subsample
    less the (bilinearly interpolated) mesh: 1.4826 MAD, refined by the rms
    of the residuals within 4 MAD-sigmas (+ 1 DN) (the MAD of integer grey
    levels is itself an integer).
    """
    h = (img.shape[0] + step - 1) // step
    w = (img.shape[1] + step - 1) // step
    sub = np.empty((h, w), np.float32)
    for y in range(h):
        for x in range(w):
            sub[y, x] = img[y * step, x * step]
    r = np.empty(h * w, np.float32)
    if t > 0:
        mh, mw = h // t, w // t
        mesh = np.empty((mh, mw), np.float32)
        v = np.empty(t * t, np.float32)
        for ty in range(mh):
            for tx in range(mw):
                q = 0
                for a in range(ty * t, (ty + 1) * t):
                    for b in range(tx * t, (tx + 1) * t):
                        v[q] = sub[a, b]
                        q += 1
                mesh[ty, tx] = _median(v)
        level = _median(mesh.ravel().copy())
        for y in range(h):
            for x in range(w):
                r[y * w + x] = sub[y, x] - _bilinear(mesh, x, y, h, w)
    else:
        mesh = np.empty((1, 1), np.float32)
        level = _median(sub.ravel().copy())
        mesh[0, 0] = level
        for y in range(h):
            for x in range(w):
                r[y * w + x] = sub[y, x] - np.float32(level)
    r -= np.float32(_median(r.copy()))
    a = np.abs(r)
    mad = 1.4826 * _median(a.copy())
    s = 0.0
    m = 0
    lim = 4.0 * mad + 1.0
    for i in range(r.shape[0]):
        if a[i] < lim:
            s += np.float64(r[i]) * r[i]
            m += 1
    return mesh, level, math.sqrt(s / m) if m > 0 else mad


@njit(cache=True, fastmath=False)
def candidates(resp, rb, thr0, thr, sk, bg0, mesh, has_mesh, min_area):
    """Candidates: maxima of the coarse response within a (2 rb + 1)^2 square, >= thr0.

    Kept those whose response less that of the background mesh (``sk`` times
    the mesh, bilinearly interpolated, less ``bg0``) reaches ``thr`` with at
    least ``min_area`` pixels of their 5 x 5 (indices clipped at the edge) at
    or above it.  Returns xb, yb (row-major order), pb (the mesh there),
    area and the response at the maximum.
    """
    H, W = resp.shape
    t0 = np.float32(thr0)
    cap = 1024
    xs = np.empty(cap, np.int64)
    ys = np.empty(cap, np.int64)
    n = 0
    for y in range(H):
        row = resp[y]
        for x0 in range(0, W, 16):
            x1 = min(x0 + 16, W)
            mx = row[x0]
            for x in range(x0 + 1, x1):
                mx = max(mx, row[x])
            if mx < t0:
                continue
            for x in range(x0, x1):
                v = row[x]
                if v < t0:
                    continue
                ok = True
                for yy in range(max(0, y - rb), min(H, y + rb + 1)):
                    for xx in range(max(0, x - rb), min(W, x + rb + 1)):
                        if resp[yy, xx] > v:
                            ok = False
                            break
                    if not ok:
                        break
                if ok:
                    if n == cap:
                        cap *= 2
                        xs2 = np.empty(cap, np.int64)
                        ys2 = np.empty(cap, np.int64)
                        xs2[:n] = xs[:n]
                        ys2[:n] = ys[:n]
                        xs, ys = xs2, ys2
                    xs[n] = x
                    ys[n] = y
                    n += 1
    keep = np.zeros(n, np.bool_)
    pb = np.empty(n, np.float32)
    area = np.zeros(n, np.int64)
    top = np.empty(n, np.float32)
    t1 = np.float32(thr)
    for i in range(n):
        x, y = xs[i], ys[i]
        pb[i] = _bilinear(mesh, x, y, H, W) if has_mesh else np.float32(bg0)
        # float32 arithmetic, as numpy's with Python scalars
        off = np.float32(sk) * (pb[i] - np.float32(bg0))
        for dy in range(-2, 3):
            yy = min(max(y + dy, 0), H - 1)
            for dx in range(-2, 3):
                xx = min(max(x + dx, 0), W - 1)
                if resp[yy, xx] - off >= t1:
                    area[i] += 1
        top[i] = resp[y, x] - off
        keep[i] = area[i] >= min_area and top[i] >= thr
    return xs[:n][keep], ys[:n][keep], pb[keep], area[keep], top[keep]
