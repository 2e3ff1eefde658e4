"""Compiled (numba) kernels of :mod:`extract.fullframe`.

The per-pixel and per-candidate loops of :func:`extract.fullframe.detect_streaks`
(only the correlation of the wide grids of bright stars stays with OpenCV),
one row or one candidate (patch) at a time instead of many small numpy
calls:

* :func:`background`, :func:`bin2`: the background mesh and robust sigma
  of the 8x-subsampled frame, the 2 x 2-binned frame (transposed if asked);
* :func:`line_filter`: the coarse matched filter of a straight streak,
  separable in sheared coordinates: each row, less the mesh, correlated with
  the streak's Gaussian cut at the row's sub-pixel phase (two phases half a
  pixel apart), then summed along the streak's digital line (a box as a
  difference of running sums, plus end taps), in one pass over the rows
  with rings of the rows in use;
* :func:`candidates`: the maxima of the coarse response and their support;
* :func:`search_patches`: the patch around each candidate (beyond the frame
  edge the background), its matched-filter response over the search grid
  (over the band of the kernel's nonzero taps, :func:`_support`) less the
  filter of its background, divided by the template's norm inside the frame
  where the patch is cut by the edge, the maximum inside the grid's border
  (local-maximum test, least-squares quadratic surface on its 3 x 3), and
  the hill-climb of a response still rising at the border;
* :func:`peel_patches`: the peeling (the star's tabulated response
  subtracted, the residual searched again with the peel guard; then near
  the patch's anchors), the re-fits of the stars of blends with the others
  subtracted (the convergence test is over all patches, as a sweep of all
  of them), and each star's position, SNR, amplitude and raw peak.

Float32 responses; the correlation sums in a different order than OpenCV's
(float32), so responses agree with it to float32 rounding.  Compiled with
``cache=True`` (the machine code is kept in ``__pycache__``; ~20 s to
compile on a first call, once per machine and frame dtype).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_BLOCK = 16   # rows of bin2's transposition at a time; columns of line_filter's block maxima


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
    """P x P patches of f with top-left corners (ox, oy), side by side: (P, n P) float32.

    Beyond the frame, bg0.  (Side by side, OpenCV's DFT correlation of the
    patches is ~20 % faster than stacked.)
    """
    n = ox.shape[0]
    out = np.empty((P, n * P), np.float32)
    for i in range(n):
        patch = out[:, i * P:(i + 1) * P]
        if _gather(f, ox[i], oy[i], patch):
            for y in range(P):
                for x in range(P):
                    if math.isnan(patch[y, x]):
                        patch[y, x] = bg0
    return out


@njit(cache=True, fastmath=False)
def _support(k):
    """Per row of k (K, K), the columns lo..hi - 1 holding its nonzero taps (0, 0 if none)."""
    K = k.shape[0]
    lo = np.zeros(K, np.int64)
    hi = np.zeros(K, np.int64)
    for j in range(K):
        for t in range(K):
            if k[j, t] != 0:
                if hi[j] == 0:
                    lo[j] = t
                hi[j] = t + 1
    return lo, hi


@njit(cache=True, fastmath=True)
def _correlate(buf, k, lo, hi, c):
    """Correlation c (S, S) of the patch buf (P, >= 7 ceil(S / 7) + K - 1) with k (K, K).

    Only the taps lo[j]..hi[j] - 1 of row j (:func:`_support`: the band of
    the streak, not its bounding square).  Seven columns of the grid at a
    time in scalar accumulators, which the compiler keeps in registers and
    vectorises.
    """
    K = k.shape[0]
    S = c.shape[0]
    for x0 in range(0, S, 7):
        for y in range(S):
            a0 = a1 = a2 = a3 = a4 = a5 = a6 = np.float32(0.0)
            for j in range(K):
                t0 = lo[j]
                r = buf[y + j, x0 + t0:]
                kr = k[j, t0:]
                for t in range(hi[j] - t0):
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
def _response(f, ox, oy, k, lo, hi, pbsk, bg0, buf, c):
    """Matched-filter response c (S, S) of the patch of f at (ox, oy), less pbsk; True if cut."""
    P = buf.shape[0]
    cut = _gather(f, ox, oy, buf)
    for y in range(P):
        for x in range(buf.shape[1]):
            if x >= P or math.isnan(buf[y, x]):
                buf[y, x] = bg0
    _correlate(buf, k, lo, hi, c)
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
def _refine(c, ym, xm, pinv):
    """Whether c[ym, xm] is a local maximum of its 3 x 3, and its quadratic-surface offset sy, sx."""
    val = c[ym, xm]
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
    return inner, sy, sx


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
    inner, sy, sx = _refine(c, ym, xm, pinv)
    return ym, xm, val, inner, sy, sx


@njit(cache=True, fastmath=False)
def _local_peak(c, yc, xc, rc, pinv):
    """The largest local maximum of c (S, S) within +-rc of (yc, xc): as :func:`_peak`.

    ``inner`` is False if there is none.
    """
    S = c.shape[0]
    ym, xm = yc, xc
    val = -np.inf
    for y in range(max(1, yc - rc), min(S - 2, yc + rc) + 1):
        for x in range(max(1, xc - rc), min(S - 2, xc + rc) + 1):
            v = c[y, x]
            if v <= val:
                continue
            top = True
            for dy in range(-1, 2):
                for dx in range(-1, 2):
                    if c[y + dy, x + dx] > v:
                        top = False
            if top:
                val = v
                ym, xm = y, x
    if val == -np.inf:
        return yc, xc, c[yc, xc], False, 0.0, 0.0
    inner, sy, sx = _refine(c, ym, xm, pinv)
    return ym, xm, val, inner, sy, sx


@njit(cache=True, fastmath=False)
def search_patches(f, cx, cy, pb, r, k, sk, sigma, bg0, snr_min, climb, pinv, cpre, rc):
    """Full-resolution search around candidates (cx, cy) on a grid of +-r px.

    ``cpre`` (n, S, S), if not empty, holds the correlations of the patches
    (large grids: computed by OpenCV); no hill-climb then, but if the
    grid's maximum is not a local maximum (a brighter neighbour's response
    rising to its border), its largest local maximum within +-``rc`` of the
    middle.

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
    lo, hi = _support(k)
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
        elif _response(f, ox[i], oy[i], k, lo, hi, pbsk, bg0, buf, ci):
            _edge_normalise(ci, ox[i], oy[i], P, k2, H, W)
        y0, x0, v0, inner, s0, s1 = _peak(ci, pinv)
        if pre and not inner:
            # a brighter neighbour's response rising to the border of the
            # wide grid: the candidate's own star is a local maximum near its
            # middle
            y0, x0, v0, inner, s0, s1 = _local_peak(ci, S // 2, S // 2, rc, pinv)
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
            if _response(f, ox[i], oy[i], k, lo, hi, pbsk, bg0, buf, ci):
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
                 snr_min, max_peel, peel_guard, refit_sweeps, pinv, anchors, rc):
    """Peeling and blend re-fits of the patches' responses c (n, S, S) (modified).

    Generation 0 is the given maximum, 1 to ``max_peel`` the peeled ones
    (the residual's maximum, if it is a local maximum above the guarded
    threshold); then, for each of the patch's ``anchors`` (n, A, 2) (grid
    y, x; -1: none) near which (+-``rc``) no star was found (a wide grid
    whose maximum is a brighter neighbour: its own middle, and the bright
    candidates merged into it), generation ``max_peel + 1 + a`` is the
    residual's largest local maximum there, with the same guard.
    Returns per star (generation-major, patches in order): patch index,
    generation, frame x, y (px), val (filter units), amplitude and the raw
    maximum of the frame under the template at the star's grid maximum.
    """
    H, W = f.shape
    n, S, _ = c.shape
    G = 1 + max_peel + anchors.shape[1]
    E = (resp.shape[-1] - 1) // 2
    h = K // 2
    thr = snr_min * sigma
    R = np.empty((n, G, S, S), np.float32)     # slot g written by _star before any use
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
        peeling = True
        for g in range(G):
            if g > max_peel:
                ay, ax = anchors[i, g - 1 - max_peel]
                if ay < 0:
                    continue
                near = False
                for q in range(g):
                    if has[i, q] and abs(Ym[i, q] - ay) <= rc and abs(Xm[i, q] - ax) <= rc:
                        near = True
                if near:
                    continue
                y0, x0, v0, inner, s0, s1 = _local_peak(c[i], ay, ax, rc, pinv)
                if not (inner and v0 >= thr + peel_guard * taken[i, y0, x0]):
                    continue
            elif g > 0:
                if not peeling:
                    continue
                # the residual of a subtracted star is not a star: a fraction
                # of what was subtracted there is added to the threshold
                y0, x0, v0, inner, s0, s1 = _peak(c[i], pinv)
                if not (inner and v0 >= thr + peel_guard * taken[i, y0, x0]):
                    peeling = False
                    continue
            px, py, amp = _star(resp, E, y0, x0, v0, s0, s1, R[i, g])
            has[i, g] = True
            Ym[i, g], Xm[i, g], V[i, g], PX[i, g], PY[i, g], A[i, g] = y0, x0, v0, px, py, amp
            for y in range(S):
                for x in range(S):
                    c[i, y, x] -= R[i, g, y, x]
                    taken[i, y, x] += R[i, g, y, x]
    # blends: each star of a patch with several is fitted again with the
    # others subtracted (its first fit was pulled by them) at the largest
    # local maximum within 2 px of its grid maximum, one generation at a time
    # over all patches, until no star moves by 0.02 px (after the first
    # sweep, a star that moves less keeps its fit)
    nm = 0
    multi = np.empty(n, np.int64)
    for i in range(n):
        if np.sum(has[i]) > 1:
            multi[nm] = i
            nm += 1
    multi = multi[:nm]
    if len(multi) > 0:
        ci = np.empty((S, S), np.float32)
        for sweep in range(refit_sweeps):
            most = 0.0
            for g in range(G):
                for i in multi:
                    if not has[i, g]:
                        continue
                    # the residual plus the star's own response, around its
                    # grid maximum (it may move by 1.5 px at most)
                    yc, xc = Ym[i, g], Xm[i, g]
                    for y in range(max(0, yc - 3), min(S, yc + 4)):
                        for x in range(max(0, xc - 3), min(S, xc + 4)):
                            ci[y, x] = c[i, y, x] + R[i, g, y, x]
                    y0, x0, v0, inner, s0, s1 = _local_peak(ci, yc, xc, 2, pinv)
                    moved = math.hypot(x0 + s1 - PX[i, g], y0 + s0 - PY[i, g])
                    if not (inner and moved <= 1.5 and v0 >= thr):
                        continue
                    most = max(most, moved)
                    if sweep > 0 and moved < 0.02:
                        continue        # converged: it keeps its fit
                    ci_all = c[i]
                    Rg = R[i, g]
                    for y in range(S):
                        for x in range(S):
                            ci_all[y, x] += Rg[y, x]
                    px, py, amp = _star(resp, E, y0, x0, v0, s0, s1, Rg)
                    for y in range(S):
                        for x in range(S):
                            ci_all[y, x] -= Rg[y, x]
                    Ym[i, g], Xm[i, g], V[i, g] = y0, x0, v0
                    PX[i, g], PY[i, g], A[i, g] = px, py, amp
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
def bin2(img, transpose):
    """2 x 2-binned float32 mean of the frame (cv2.resize INTER_AREA by 2), transposed if asked.

    Read without a float copy of the frame; ``transpose`` writes the binned
    frame as (W / 2, H / 2), so that :func:`line_filter` sees its lines along
    the rows.
    """
    Hb, Wb = img.shape[0] // 2, img.shape[1] // 2
    out = np.empty((Wb, Hb) if transpose else (Hb, Wb), np.float32)
    B = _BLOCK
    rows = np.empty((B, Wb), np.float32)
    for y0 in range(0, Hb, B):
        nb = min(B, Hb - y0)
        for q in range(nb):
            r0 = img[2 * (y0 + q)]
            r1 = img[2 * (y0 + q) + 1]
            dst = rows[q] if transpose else out[y0 + q]
            for x in range(Wb):
                dst[x] = (np.float32(r0[2 * x]) + np.float32(r0[2 * x + 1])
                          + np.float32(r1[2 * x]) + np.float32(r1[2 * x + 1])) * np.float32(0.25)
        if transpose:
            # a block of rows at a time: each column written is a run of them
            for x in range(Wb):
                col = out[x, y0:y0 + nb]
                for q in range(nb):
                    col[q] = rows[q, x]
    return out


@njit(cache=True, fastmath=False)
def _reflect(i, n):
    """Index i reflected into [0, n) about the end pixels (OpenCV's BORDER_REFLECT_101)."""
    if n == 1:
        return 0
    i = i % (2 * n - 2)
    return 2 * n - 2 - i if i >= n else i


@njit(cache=True, fastmath=True)
def _madd(a, first, R, ys, os, ws):
    """a = a (0 if ``first``) + sum_q ws[q] R[ys[q], os[q]:os[q] + len(a)], up to five rows a pass."""
    W = a.shape[0]
    n = ys.shape[0]
    for q in range(0, n, 5):
        m = min(5, n - q)
        init = first and q == 0
        r0 = R[ys[q], os[q]:os[q] + W]
        w0 = ws[q]
        if m == 1:
            if init:
                for x in range(W):
                    a[x] = w0 * r0[x]
            else:
                for x in range(W):
                    a[x] += w0 * r0[x]
            continue
        r1 = R[ys[q + 1], os[q + 1]:os[q + 1] + W]
        w1 = ws[q + 1]
        if m == 2:
            if init:
                for x in range(W):
                    a[x] = w0 * r0[x] + w1 * r1[x]
            else:
                for x in range(W):
                    a[x] += w0 * r0[x] + w1 * r1[x]
            continue
        r2 = R[ys[q + 2], os[q + 2]:os[q + 2] + W]
        w2 = ws[q + 2]
        if m == 3:
            if init:
                for x in range(W):
                    a[x] = w0 * r0[x] + w1 * r1[x] + w2 * r2[x]
            else:
                for x in range(W):
                    a[x] += w0 * r0[x] + w1 * r1[x] + w2 * r2[x]
            continue
        r3 = R[ys[q + 3], os[q + 3]:os[q + 3] + W]
        w3 = ws[q + 3]
        if m == 4:
            if init:
                for x in range(W):
                    a[x] = w0 * r0[x] + w1 * r1[x] + w2 * r2[x] + w3 * r3[x]
            else:
                for x in range(W):
                    a[x] += w0 * r0[x] + w1 * r1[x] + w2 * r2[x] + w3 * r3[x]
            continue
        r4 = R[ys[q + 4], os[q + 4]:os[q + 4] + W]
        w4 = ws[q + 4]
        if init:
            for x in range(W):
                a[x] = w0 * r0[x] + w1 * r1[x] + w2 * r2[x] + w3 * r3[x] + w4 * r4[x]
        else:
            for x in range(W):
                a[x] += w0 * r0[x] + w1 * r1[x] + w2 * r2[x] + w3 * r3[x] + w4 * r4[x]


@njit(cache=True, fastmath=True)
def line_filter(d, mesh, t, sh, box, jb0, jb1, tj, tw):
    """Matched filter of a straight streak that advances ``t`` px in x per row (|t| <= 1).

    The filter is separable in sheared coordinates.  Each row y of the frame
    ``d`` (H, W), less the background ``mesh`` (bilinearly interpolated over
    the frame, as :func:`_bilinear`) and extended by reflection, is
    correlated with the streak's across profile: a Gaussian of sigma ``sh``
    px shifted by the fractional part e(y) = y t - round(y t) of the line's
    offset (and by a further 1/2 px in the second phase), unit L2 norm.  The
    filtered rows are then summed with the along profile along the digital
    line x + round((y + j) t) - round(y t): ``box`` times rows j = jb0..jb1
    (a difference of two running sums along the digital lines, whatever its
    length) plus the rows ``tj`` with weights ``tw``.  Each row being
    sampled on the straight line, the template has no staircase; its norm
    is that of the along profile.  The response at (x, y) is that of a
    streak whose middle is at (x + e(y) + phase / 2, y).

    Returns the response (H, W) float32 of the better of the two phases,
    that phase (0 or 1, uint8) and the maxima of the response's blocks of
    ``_BLOCK`` columns (H, ceil(W / _BLOCK)) (for :func:`candidates`).
    """
    H, W = d.shape
    mh = mesh.shape[0]
    J = max(abs(jb0) + 1, abs(jb1))
    for j in tj:
        J = max(J, abs(j))
    I = int(math.ceil(3.0 * sh))
    T = 2 * I + 1
    M = int(math.ceil(J * abs(t))) + 1      # margin for the lines' horizontal excursion
    Wp = W + 2 * M
    # filtered rows R and their running sums C along the digital lines, for
    # the padded rows yp = y + J, y = -J..H + J - 1, kept in rings of the
    # 2J + 1 rows that an output row needs
    NB = 2 * J + 1
    R = np.empty((2, NB, Wp), np.float32)
    C = np.empty((2, NB if box != 0 else 1, Wp), np.float32)
    row = np.empty((1, Wp + 2 * I), np.float32)
    hk = np.empty(T, np.float32)
    hv = np.empty(T)
    step = math.exp(-1.0 / (sh * sh))
    hy = np.zeros(T, np.int64)
    ho = np.arange(T)
    # the mesh's bilinear interpolation, separable: its rows interpolated
    # over the frame's columns once, then per row two of them
    tm = _mesh_columns(mesh, W)
    out = np.empty((H, W), np.float32)
    phase = np.empty((H, W), np.uint8)
    nblk = (W + _BLOCK - 1) // _BLOCK
    bmax = np.empty((H, nblk), np.float32)
    acc = np.empty((2, W), np.float32)
    nt = tj.shape[0]
    ty = np.empty(nt, np.int64)
    to = np.empty(nt, np.int64)
    by = np.empty(2, np.int64)
    bo = np.empty(2, np.int64)
    bwt = np.array([box, -box], np.float32)
    for yp in range(H + 2 * J):
        # --- row y: less the mesh, extended by reflection, the across profile
        y = yp - J
        yr = _reflect(y, H)
        j0, j1, bw = _mesh_row(yr, H, mh)
        src = d[yr]
        m0 = tm[j0]
        m1 = tm[j1]
        buf = row[0]
        mid = buf[M + I:M + I + W]
        for x in range(W):
            mid[x] = src[x] - ((1 - bw) * m0[x] + bw * m1[x])
        for x in range(M + I):
            buf[x] = mid[_reflect(x - M - I, W)]
        for x in range(M + I + W, Wp + 2 * I):
            buf[x] = mid[_reflect(x - M - I, W)]
        e = y * t - math.floor(y * t + 0.5)
        # the digital line through (x, y) came from (x - dl, y - 1)
        dl = int(math.floor(y * t + 0.5) - math.floor((y - 1) * t + 0.5))
        q = yp % NB
        for p in range(2):
            # the Gaussian taps exp(-z^2 / 2 sh^2), z = i - I - e - p / 2, by
            # the recurrence of their ratios (two exponentials a row)
            z = -I - e - 0.5 * p
            g = math.exp(-0.5 * z * z / (sh * sh))
            ratio = math.exp(-(2.0 * z + 1.0) / (2.0 * sh * sh))
            s2 = 0.0
            for i in range(T):
                hv[i] = g
                s2 += g * g
                g *= ratio
                ratio *= step
            nrm = 1.0 / math.sqrt(s2)
            for i in range(T):
                hk[i] = hv[i] * nrm
            Rp = R[p, q]
            _madd(Rp, True, row, hy, ho, hk)
            if box == 0:
                continue
            Cp = C[p, q]
            if yp == 0:
                Cp[:] = Rp
            else:
                # a line entering at the side starts there
                lo = max(dl, 0)
                hi = Wp + min(dl, 0)
                Cp[:lo] = Rp[:lo]
                Cp[hi:] = Rp[hi:]
                cm = Cp[lo:hi]
                rm = Rp[lo:hi]
                pm = C[p, (yp - 1) % NB, lo - dl:hi - dl]
                for x in range(hi - lo):
                    cm[x] = rm[x] + pm[x]
        # --- output row Y, whose rows Y - J..Y + J are all filtered now
        Y = yp - 2 * J
        if Y < 0:
            continue
        r0 = math.floor(Y * t + 0.5)
        for k in range(nt):
            ty[k] = (Y + J + tj[k]) % NB
            to[k] = M + int(math.floor((Y + tj[k]) * t + 0.5) - r0)
        by[0] = (Y + J + jb1) % NB
        bo[0] = M + int(math.floor((Y + jb1) * t + 0.5) - r0)
        by[1] = (Y + J + jb0 - 1) % NB
        bo[1] = M + int(math.floor((Y + jb0 - 1) * t + 0.5) - r0)
        for p in range(2):
            a = acc[p]
            if box != 0:
                _madd(a, True, C[p], by, bo, bwt)
            _madd(a, box == 0, R[p], ty, to, tw)
        a0 = acc[0]
        a1 = acc[1]
        orow = out[Y]
        prow = phase[Y]
        for x in range(W):
            better = a1[x] > a0[x]
            orow[x] = a1[x] if better else a0[x]
            prow[x] = better
        for b in range(nblk):
            blk = orow[b * _BLOCK:min((b + 1) * _BLOCK, W)]
            mx = blk[0]
            for x in range(blk.shape[0]):
                mx = blk[x] if blk[x] > mx else mx
            bmax[Y, b] = mx
    return out, phase, bmax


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
def _mesh_columns(mesh, w):
    """The mesh's rows interpolated (as :func:`_bilinear`) over a grid of w columns: (mh, w) float32."""
    mh, mw = mesh.shape
    out = np.empty((mh, w), np.float32)
    for x in range(w):
        u = min(max((x + 0.5) * (mw / w) - 0.5, 0.0), mw - 1.0)
        i0 = min(int(u), mw - 2) if mw > 1 else 0
        i1 = min(i0 + 1, mw - 1)
        a = u - i0
        for k in range(mh):
            out[k, x] = (1 - a) * mesh[k, i0] + a * mesh[k, i1]
    return out


@njit(cache=True, fastmath=False)
def _mesh_row(y, h, mh):
    """Rows j0, j1 of :func:`_mesh_columns` and the weight of j1 at row y of a grid of h rows."""
    v = min(max((y + 0.5) * (mh / h) - 0.5, 0.0), mh - 1.0)
    j0 = min(int(v), mh - 2) if mh > 1 else 0
    return j0, min(j0 + 1, mh - 1), np.float32(v - j0)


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
        tm = _mesh_columns(mesh, w)
        for y in range(h):
            j0, j1, b = _mesh_row(y, h, mh)
            for x in range(w):
                r[y * w + x] = sub[y, x] - ((1 - b) * tm[j0, x] + b * tm[j1, x])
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
def candidates(resp, bmax, rb, thr, mesh, min_area):
    """Candidates: maxima of the coarse response within a (2 rb + 1)^2 square, >= thr.

    Kept those with at least ``min_area`` pixels of their 5 x 5 (indices
    clipped at the edge) at or above ``thr``.  ``bmax`` holds the maxima of
    the response's blocks of ``_BLOCK`` columns (:func:`line_filter`): the
    blocks below ``thr`` are skipped.  Returns xb, yb (row-major order), pb
    (the background ``mesh`` there, bilinearly interpolated over the
    response's grid), area and the response at the maximum.
    """
    H, W = resp.shape
    t0 = np.float32(thr)
    cap = 1024
    xs = np.empty(cap, np.int64)
    ys = np.empty(cap, np.int64)
    n = 0
    for y in range(H):
        row = resp[y]
        for b in range(bmax.shape[1]):
            if bmax[y, b] < t0:
                continue
            for x in range(b * _BLOCK, min((b + 1) * _BLOCK, W)):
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
    for i in range(n):
        x, y = xs[i], ys[i]
        pb[i] = _bilinear(mesh, x, y, H, W)
        for dy in range(-2, 3):
            yy = min(max(y + dy, 0), H - 1)
            for dx in range(-2, 3):
                xx = min(max(x + dx, 0), W - 1)
                if resp[yy, xx] >= t0:
                    area[i] += 1
        top[i] = resp[y, x]
        keep[i] = area[i] >= min_area
    return xs[:n][keep], ys[:n][keep], pb[keep], area[keep], top[keep]
