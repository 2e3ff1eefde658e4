"""Compiled (numba) kernels of the frame-level (coarse) stage of :mod:`extract.fullframe`.

One pass over the rows of the frame instead of many small numpy calls:

* :func:`background`, :func:`bin2`: the background mesh and robust sigma
  of the 8x-subsampled frame, the 2 x 2-binned frame (transposed if asked);
* :func:`line_filter`: the coarse matched filter of a straight streak,
  separable in sheared coordinates: each row, less the mesh, correlated with
  the streak's Gaussian cut at the row's sub-pixel phase (two phases half a
  pixel apart), then summed along the streak's digital line (a box as a
  difference of running sums, plus end taps), in one pass over the rows
  with rings of the rows in use;
* :func:`candidates`: the maxima of the coarse response and their support.

Compiled with ``cache=True`` (the machine code is kept in ``__pycache__``;
the first call on a machine compiles, once per frame dtype).  The
full-resolution stage is :mod:`extract._patch_kernels`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_BLOCK = 16   # rows of bin2's transposition at a time; columns of line_filter's block maxima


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
            # the recurrence of their ratios (two exponentials a row): the across
            # factor of eq (4) (sim.psf.trail_density) inlined for speed; the filter is
            # tested against that one model in tests/test_fullframe_kernels.py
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
        exact = False                    # residuals from an interpolated mesh
        tm = _mesh_columns(mesh, w)
        for y in range(h):
            j0, j1, b = _mesh_row(y, h, mh)
            for x in range(w):
                r[y * w + x] = sub[y, x] - ((1 - b) * tm[j0, x] + b * tm[j1, x])
    else:
        mesh = np.empty((1, 1), np.float32)
        # the grey levels binned from the smallest (integer levels: one per bin)
        exact = _integral(sub.ravel())
        level = _median_binned(sub.ravel(), np.float64(sub.min()), 1.0, exact)
        mesh[0, 0] = level
        for y in range(h):
            for x in range(w):
                r[y * w + x] = sub[y, x] - np.float32(level)
    # the residuals binned about 0, their absolute values from 0 (integer levels less
    # their median: multiples of 1/2, one per bin)
    r -= np.float32(_median_binned(r, -0.25 * (_COUNT_BINS // 2), 0.25, exact))
    a = np.abs(r)
    mad = 1.4826 * _median_binned(a, 0.0, 0.25, exact)
    return mesh, level, _robust_rms(r, a, mad)


@njit(cache=True, fastmath=False)
def _median_binned(a, lo, width, exact):
    """:func:`_median` of a (not reordered): the values counted in :data:`_COUNT_BINS`
    bins of ``width`` from ``lo`` (and one below, one above), then the middle one(s)
    selected among the values of their bin only, or, if ``exact`` (every value is lo plus
    a whole number of widths: integer grey levels), read off their bin.  The bins keep
    the order of the values (rounding is monotonic), so this is the same order statistic;
    a middle value in the open-ended bins falls back to selecting among all values."""
    n = a.shape[0]
    nb = _COUNT_BINS
    inv = 1.0 / width
    cnt = np.zeros(nb + 2, np.int64)
    for i in range(n):
        cnt[_bin_of(a[i], lo, inv, nb)] += 1
    k = n // 2
    b_top = b_low = -1
    before_top = before_low = 0
    c = 0
    for j in range(nb + 2):
        c2 = c + cnt[j]
        if b_low < 0 and k >= 1 and c2 >= k:
            b_low, before_low = j, c
        if c2 > k:
            b_top, before_top = j, c
            break
        c = c2
    if b_top <= 0 or b_top >= nb + 1 or (n % 2 == 0 and (b_low <= 0 or b_low >= nb + 1)):
        return _median(a.copy())
    if exact:
        top = np.float32(lo + (b_top - 1) * width)
    else:
        top = _select_in_bin(a, lo, inv, nb, b_top, cnt[b_top], k - before_top)
    if n % 2:
        return np.float64(top)
    if exact:
        low = np.float32(lo + (b_low - 1) * width)
    else:
        low = _select_in_bin(a, lo, inv, nb, b_low, cnt[b_low], k - 1 - before_low)
    return (np.float64(low) + top) / 2.0


@njit(cache=True, fastmath=False, inline="always")
def _bin_of(v, lo, inv, nb):
    q = (np.float64(v) - lo) * inv
    if not q >= 0.0:
        return 0
    if q >= nb:
        return nb + 1
    return np.int64(q) + 1


@njit(cache=True, fastmath=False)
def _select_in_bin(a, lo, inv, nb, b, m, rank):
    """The value of the given rank among the m values of a in bin b."""
    buf = np.empty(m, np.float32)
    q = 0
    for i in range(a.shape[0]):
        if _bin_of(a[i], lo, inv, nb) == b:
            buf[q] = a[i]
            q += 1
    return _select(buf, rank)


@njit(cache=True, fastmath=False)
def _robust_rms(r, a, mad):
    """The rms of the residuals r within 4 MAD-sigmas + 1 of 0, for :func:`background`
    (``a`` = |r|; ``mad`` if none is)."""
    s = 0.0
    m = 0
    lim = 4.0 * mad + 1.0
    for i in range(r.shape[0]):
        if a[i] < lim:
            s += np.float64(r[i]) * r[i]
            m += 1
    return math.sqrt(s / m) if m > 0 else mad


#: bins of :func:`_median_binned` (8192 grey levels, or 2048 DN at 1/4 DN)
_COUNT_BINS = 8192


@njit(cache=True, fastmath=False)
def _integral(a):
    """True if a (float32, not empty) holds integers only."""
    if a.shape[0] == 0:
        return False
    for i in range(a.shape[0]):
        if a[i] != np.floor(a[i]):
            return False
    return True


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
