"""Compiled (numba) kernels of the full-resolution stage of :mod:`extract.fullframe`.

One candidate (patch) at a time instead of many small numpy calls (only the
correlation of the wide grids of bright stars stays with OpenCV):

* :func:`gather_patches`: the patch around each candidate (beyond the frame
  edge, the background);
* :func:`search_patches`: its matched-filter response over the search grid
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
``cache=True`` (the machine code is kept in ``__pycache__``; the first call
on a machine compiles, once per frame dtype).  The frame-level stage is
:mod:`extract._coarse_kernels`.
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
    # resp holds offsets up to E = K - 1 from the star (the response's support); 0 beyond
    for y in range(S):
        v = E - qy + y
        for x in range(S):
            u = E - qx + x
            inside = v >= 0 and v <= 2 * E and u >= 0 and u <= 2 * E
            R[y, x] = amp * resp[fy, fx, v, u] if inside else np.float32(0.0)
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
