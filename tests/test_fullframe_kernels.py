"""The compiled kernels of the full-frame detector (extract._coarse_kernels,
extract._patch_kernels) against independent references.

* ``line_filter``, the coarse filter separable in sheared coordinates, equals
  a direct sum of shifted rows written out in numpy (each row less the mesh
  interpolated by ``cv2.resize``, extended by ``np.pad(mode="reflect")``,
  i.e. OpenCV's BORDER_REFLECT_101, times its Gaussian taps), and for an
  axis-aligned streak the separable 2-D correlation of ``scipy.ndimage``, to
  float32 rounding of its running sums: 1e-5 of the response's range.
* Its tables: the along profile is the streak's flux per row (the row sums
  of ``sim.psf.trail_density`` on the binned grid) to < 2e-4 of
  its energy, unit norm; the across profile is the cut of a long streak
  along a row.
* On a noiseless streak (pixel-integrated by oversampling, then binned) its
  maximum reaches 0.88 of the full-resolution matched filter's SNR on average
  at 3-10 deg/s (measured 0.90-0.93; 0.86 at worst, bound 0.84), 0.78 for a
  static spot (measured 0.83), within a binned px of the streak's middle.
* ``bin2`` equals ``cv2.resize(INTER_AREA)`` (transposed too), the correlation
  over the streak's band of taps equals ``cv2.matchTemplate``.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from scipy import ndimage

from starsmear.extract import _coarse_kernels as coarse
from starsmear.extract import _patch_kernels as patch
from starsmear.extract.fullframe import _filters, line_filter_tables
from starsmear.sim.psf import trail_density

SIGMA = math.sqrt(0.98 ** 2 + 1.0 / 12.0)   # pixel-integrated spot of the default sensor


def _frame(shape, seed):
    """A binned frame: a sloped sky, noise and two bright spots (one at the edge), and a mesh."""
    rng = np.random.default_rng(seed)
    H, W = shape
    y, x = np.mgrid[0:H, 0:W]
    d = 100.0 + 0.2 * x - 0.1 * y + rng.normal(0.0, 3.0, shape)
    d[H // 3, W // 2] += 800.0
    d[H - 2, 1] += 500.0
    mesh = (100.0 + rng.normal(0.0, 2.0, (4, 5))).astype(np.float32)
    return d.astype(np.float32), mesh


def _reference(d, mesh, lf):
    """Both phases of the line filter as a direct sum of shifted, Gaussian-filtered rows."""
    H, W = d.shape
    sky = d.astype(np.float64) - cv2.resize(mesh, (W, H), interpolation=cv2.INTER_LINEAR)
    j, w = lf.along()
    I = int(math.ceil(3.0 * lf.sh))
    pr = int(np.abs(j).max()) + 1
    pc = int(math.ceil(pr * abs(lf.t))) + I + 2
    P = np.pad(sky, ((pr, pr), (pc, pc)), mode="reflect")
    taps = np.arange(-I, I + 1)

    def rnd(v):
        return math.floor(v + 0.5)

    out = np.zeros((2, H, W))
    for Y in range(H):
        for p in range(2):
            for jj, wj in zip(j, w):
                y = Y + jj
                e = y * lf.t - rnd(y * lf.t)
                g = np.exp(-0.5 * ((taps - e - 0.5 * p) / lf.sh) ** 2)
                g /= np.sqrt(np.sum(g * g))
                D = rnd(y * lf.t) - rnd(Y * lf.t)
                for i, gi in zip(taps, g):
                    out[p, Y] += wj * gi * P[y + pr, pc + D + i:pc + D + i + W]
    return out


BLURS = {
    "10 deg/s at 30 deg": (-12.59, 21.81),
    "3 deg/s at 30 deg": (-3.78, 6.54),
    "along x (transposed)": (21.0, -4.0),
    "diagonal, t = 1": (10.0, 10.0),
    "along y, t = 0": (0.0, 14.0),
    "static": (0.0, 0.0),
}


@pytest.mark.parametrize("blur", BLURS.values(), ids=BLURS.keys())
def test_line_filter_equals_a_direct_sum_of_shifted_rows(blur):
    lf = line_filter_tables(np.array(blur), SIGMA)
    d, mesh = _frame((48, 41), seed=1)
    resp, phase, bmax = coarse.line_filter(d, mesh, lf.t, lf.sh, lf.box, *lf.box_rows,
                                         lf.tap_rows, lf.tap_w)
    ref = _reference(d, mesh, lf)
    best = ref.max(axis=0)
    tol = 1e-5 * (best.max() - best.min())
    np.testing.assert_allclose(resp, best, rtol=0, atol=tol)
    clear = np.abs(ref[1] - ref[0]) > 2 * tol
    assert np.array_equal(phase[clear], (ref[1] > ref[0])[clear])
    # the block maxima the candidates' scan skips the sky with
    blocks = np.pad(resp, ((0, 0), (0, -resp.shape[1] % coarse._BLOCK)), constant_values=-np.inf)
    assert np.array_equal(bmax, blocks.reshape(resp.shape[0], -1, coarse._BLOCK).max(axis=2))


def test_line_filter_of_an_axis_aligned_streak_is_a_separable_correlation():
    # t = 0: every row has the same phase, the template is outer(w, h)
    lf = line_filter_tables(np.array([0.0, 14.0]), SIGMA)
    assert lf.t == 0.0 and not lf.transpose
    d, mesh = _frame((40, 36), seed=2)
    flat = np.full((1, 1), 100.0, np.float32)
    resp, _, _ = coarse.line_filter(d, flat, lf.t, lf.sh, lf.box, *lf.box_rows, lf.tap_rows,
                                  lf.tap_w)
    j, w = lf.along()
    assert np.array_equal(j, -j[::-1])
    I = int(math.ceil(3.0 * lf.sh))
    i = np.arange(-I, I + 1)
    phases = []
    for p in range(2):
        h = np.exp(-0.5 * ((i - 0.5 * p) / lf.sh) ** 2)
        k2 = np.outer(w, h / np.sqrt(np.sum(h * h)))
        phases.append(ndimage.correlate(d.astype(np.float64) - 100.0, k2, mode="mirror"))
    best = np.maximum(*phases)
    np.testing.assert_allclose(resp, best, rtol=0, atol=1e-5 * (best.max() - best.min()))


@pytest.mark.parametrize("blur", [(-12.59, 21.81), (21.0, -4.0), (-3.78, 6.54), (0.0, 0.0)])
def test_line_filter_tables_model_the_binned_streak(blur):
    b = np.array(blur)
    lf = line_filter_tables(b, SIGMA)
    j, w = lf.along()
    assert math.isclose(float(np.sum(w.astype(np.float64) ** 2)), 1.0, rel_tol=1e-6)
    # the binned streak (2 x 2 mean: variance sigma^2 / 4 + 1/16 binned px^2
    # for the pixel-integrated sigma), its major axis along the rows
    sb = math.sqrt(SIGMA ** 2 / 4 + 1.0 / 16.0)
    bb = b / 2.0 if not lf.transpose else b[::-1] / 2.0
    x = np.arange(-60.0, 60.0, 1.0 / 16.0)
    rows = np.arange(j.min() - 3, j.max() + 4)
    F = trail_density(x[None, :], rows[:, None], bb, sb)
    flux = F.sum(axis=1)
    ours = np.zeros(len(rows))
    ours[j - rows[0]] = w
    match = (flux @ ours) ** 2 / (flux @ flux) / (ours @ ours)
    assert match > 1.0 - 2e-4
    if np.hypot(*b) > 20:
        # the cut of a long streak along its middle row: a Gaussian of sigma sh
        cut = F[-rows[0]] / F[-rows[0]].sum()
        mean = float(np.sum(x * cut))
        assert math.isclose(math.sqrt(float(np.sum((x - mean) ** 2 * cut))), lf.sh,
                            rel_tol=0.01)


def _binned_streak(b, px, py, n=40, over=4):
    """Noiseless unit-flux streak, pixel-integrated (oversampled) on a 2n x 2n frame, and binned."""
    c = (np.arange(2 * n * over) + 0.5) / over - 0.5
    X, Y = np.meshgrid(c, c)
    full = trail_density(X - px, Y - py, b, 0.98).reshape(2 * n, over, 2 * n, over)
    full = full.mean(axis=(1, 3))
    return full, full.reshape(n, 2, n, 2).mean(axis=(1, 3)).astype(np.float32)


@pytest.mark.parametrize("blur, mean_min", [((-3.78, 6.54), 0.88), ((-12.59, 21.81), 0.88),
                                            ((21.81, -12.59), 0.88), ((0.0, 0.0), 0.78)])
def test_line_filter_snr_and_position_on_a_noiseless_streak(blur, mean_min):
    b = np.array(blur)
    lf = line_filter_tables(b, SIGMA)
    rng = np.random.default_rng(4)
    flat = np.zeros((1, 1), np.float32)
    eff = []
    for _ in range(24):
        px, py = 40.0 + rng.uniform(0.0, 2.0, 2)
        full, binned = _binned_streak(b, px, py)
        d = np.ascontiguousarray(binned.T) if lf.transpose else binned
        resp, phase, _ = coarse.line_filter(d, flat, lf.t, lf.sh, lf.box, *lf.box_rows,
                                          lf.tap_rows, lf.tap_w)
        # the binned mean has half the per-pixel noise: SNR = 2 <binned, t> / sigma
        eff.append(2.0 * resp.max() / np.sqrt(np.sum(full ** 2)))
        y, x = np.unravel_index(np.argmax(resp), resp.shape)
        u = x + (y * lf.t - math.floor(y * lf.t + 0.5)) + 0.5 * phase[y, x]
        xb, yb = (y, u) if lf.transpose else (u, y)
        # binned pixel I covers full-resolution pixels 2I and 2I + 1
        assert math.hypot(2 * xb + 0.5 - px, 2 * yb + 0.5 - py) < 2.0
    assert np.mean(eff) >= mean_min
    assert np.min(eff) >= (0.84 if np.hypot(*b) > 0 else 0.65)


@pytest.mark.parametrize("shape", [(64, 48), (33, 50)])
def test_bin2_is_the_2x2_mean_transposed_or_not(shape):
    img = np.random.default_rng(3).integers(0, 4096, shape).astype(np.uint16)
    H, W = shape[0] // 2 * 2, shape[1] // 2 * 2
    ref = cv2.resize(img[:H, :W].astype(np.float32), (W // 2, H // 2),
                     interpolation=cv2.INTER_AREA)
    np.testing.assert_array_equal(coarse.bin2(img, False), ref)
    np.testing.assert_array_equal(coarse.bin2(img, True), ref.T)


@pytest.mark.parametrize("blur", [(-12.59, 21.81), (-3.78, 6.54), (0.0, 0.0)])
def test_correlation_over_the_band_of_taps_is_opencvs(blur):
    k = _filters(blur[0], blur[1], round(SIGMA, 4))[0]
    K, S = k.shape[0], 7
    assert np.sum(k.astype(np.float64) ** 2) == pytest.approx(1.0, abs=1e-6)
    lo, hi = patch._support(k)
    buf = np.random.default_rng(5).normal(100.0, 3.0, (S + K - 1, 7 + K - 1)).astype(np.float32)
    c = np.empty((S, S), np.float32)
    patch._correlate(buf, k, lo, hi, c)
    ref = cv2.matchTemplate(buf[:, :S + K - 1], k, cv2.TM_CCORR)
    np.testing.assert_allclose(c, ref, rtol=1e-5)


def test_binned_medians_are_numpys():
    """The background's medians by bins (integer levels one per bin from the smallest,
    residuals by 1/4 about 0) against np.median (the mean of the two middle values for an
    even count), including ties, medians outside the bins (the quickselect fallback) and
    odd sizes."""
    rng = np.random.default_rng(8)
    cases = [rng.poisson(300, 16384), rng.poisson(300, 16385), np.full(1000, 7),
             np.r_[rng.poisson(5, 500), np.full(600, 65535)],       # median beyond the bins
             rng.integers(0, 3, 10), np.array([4.0]), np.array([3.0, 9.0])]
    def med(a):             # the mean of the two middle values exactly (float64)
        return float(np.median(np.asarray(a, np.float64)))

    for c in cases:
        a = np.asarray(c, np.float32)
        for exact in (True, False):                                 # read off, or selected
            assert coarse._median_binned(a, float(a.min()), 1.0, exact) == med(a)
            h = np.abs(a - np.float32(med(a)))                      # multiples of 1/2
            assert coarse._median_binned(h, 0.0, 0.5, exact) == med(h)
    floats = [rng.normal(0, 10, 16384), rng.normal(0, 10, 16383), rng.standard_cauchy(5000),
              rng.normal(3000, 1, 100), rng.normal(0, 1e-3, 999), np.zeros(64)]
    for c in floats:
        a = np.asarray(c, np.float32)
        for lo in (-1024.0, 0.0):
            assert coarse._median_binned(a, lo, 0.25, False) == med(a)
            assert coarse._median_binned(np.abs(a), lo, 0.25, False) == med(np.abs(a))
