"""The one copy of each physical model against independent references.

* the spot, :func:`sim.psf.pixel_gaussian` / :func:`sim.psf.pixel_gaussian_rows`
  (pixel-integrated and point-sampled Gaussian): GalSim, real-space drawing;
* eq (4), :func:`sim.psf.trail_density`: scipy quadrature over time of the
  moving Gaussian; its pixel-integrated form (the renderer's sub-steps, the
  mlfit / CRLB model): scipy vector quadrature over time of the
  GalSim-pinned pixel integrals;
* the noise variance, :func:`sim.noise.pixel_variance`: a Monte Carlo of the
  detector chain (:func:`sim.detector.detector_chain`), and of the truth's
  ``PEAK_SNR`` through the window renderer;
* the detector chain is the one both renderers use.

Each user of a model is also checked against the reference (or against the
model, when it is the model's number by construction), so the references
cover every user.
"""

from __future__ import annotations

import dataclasses
import math

import galsim
import numpy as np
import pytest
from scipy import integrate

from starsmear.extract.crlb import fisher_information
from starsmear.extract.model import smeared_model
from starsmear.extract.template import _to_grey, complex_template, static_template
from starsmear.sim.attitude import AngularMotion
from starsmear.sim.detector import detector_chain
from starsmear.sim.noise import DetectorEffects, pixel_variance
from starsmear.sim.profiles import profiles
from starsmear.sim.psf import (
    GaussianSpot,
    SpotModel,
    StraightTrail,
    pixel_gaussian,
    pixel_gaussian_rows,
    trail_autocorrelation_grid,
    trail_density,
    trail_density_grid,
)
from starsmear.sim.render import render, star_signal
from starsmear.sim.scene import Scene
from starsmear.sim.sensor import Sensor
from starsmear.sim.smear import accumulate
from starsmear.sim.windows import render_windows, window_origins, window_signal

GSP = galsim.GSParams(kvalue_accuracy=1e-12, xvalue_accuracy=1e-12, folding_threshold=1e-8,
                      maxk_threshold=1e-8, realspace_relerr=1e-10, integration_relerr=1e-10,
                      integration_abserr=1e-14)
SIGMAS = (0.6, 0.98, 2.5)
CENTRES = ((0.0, 0.0), (0.3, -0.27), (0.5, 0.5), (-0.49, 0.11))


def galsim_spot(n: int, x: float, y: float, sigma: float, *, integrated: bool) -> np.ndarray:
    """GalSim's unit Gaussian at (x, y) on the n x n pixels centred on (0, 0) (our convention)."""
    h = n // 2
    g = galsim.Gaussian(sigma=sigma, flux=1.0, gsparams=GSP)
    im = galsim.ImageD(galsim.BoundsI(-h + 1, h + 1, -h + 1, h + 1), scale=1.0)
    # GalSim's pixel i (1-based bounds) is our pixel i - 1; draw at true_center + offset
    g.drawImage(im, method="real_space" if integrated else "no_pixel",
                offset=galsim.PositionD(x + 1, y + 1) - im.true_center)
    return im.array


# --------------------------------------------------------------------------- the spot


@pytest.mark.parametrize("integrated", [True, False])
@pytest.mark.parametrize("sigma", SIGMAS)
def test_pixel_gaussian_equals_galsim(sigma, integrated):
    n = 25
    c = np.arange(n) - n // 2
    for x, y in CENTRES:
        ref = galsim_spot(n, x, y, sigma, integrated=integrated)
        ours = np.outer(pixel_gaussian(c - y, sigma, integrated=integrated),
                        pixel_gaussian(c - x, sigma, integrated=integrated))
        # real-space drawing agrees to ~1e-15 of the peak; 1e-12 leaves room for the
        # quadrature tolerance set in GSP
        assert np.abs(ours - ref).max() < 1e-12 * ref.max()
        spot = GaussianSpot(x_px=x, y_px=y, sigma_px=sigma, flux_e=1.0, integrated=integrated)
        assert isinstance(spot, SpotModel)
        assert np.abs(spot.draw(-(n // 2), -(n // 2), n, n) - ref).max() < 1e-12 * ref.max()


@pytest.mark.parametrize("sigma", SIGMAS)
def test_pixel_gaussian_rows_and_slope(sigma):
    rng = np.random.default_rng(21)  # seed 21: arbitrary spot positions in and around the row
    npx = 23
    d = rng.uniform(-3, npx + 3, (7, 11))
    w, dw = pixel_gaussian_rows(d, npx, sigma)
    point = pixel_gaussian(np.arange(npx) - d[..., None], sigma)
    assert w.shape == dw.shape == (7, 11, npx)
    assert np.abs(w - point).max() < 1e-15  # the edge evaluation is the pointwise one
    # against GalSim: the outer product of a column and a row
    n = 31
    for x, y in CENTRES:
        ref = galsim_spot(n, x, y, sigma, integrated=True)
        (gx, gy), _ = pixel_gaussian_rows(np.array([x, y]) + n // 2, n, sigma)
        assert np.abs(np.outer(gy, gx) - ref).max() < 1e-12 * ref.max()
    # the slope: a central difference of the (GalSim-pinned) weights, h = 1e-5 px
    h = 1e-5
    fd = (pixel_gaussian_rows(d + h, npx, sigma)[0] - pixel_gaussian_rows(d - h, npx, sigma)[0])
    assert np.abs(dw - fd / (2 * h)).max() < 1e-8


def test_users_of_the_static_spot_match_galsim():
    s = Sensor()
    sig = s.psf_sigma_px
    # the renderer's direct profiles (static frames) and its float32 tables (smeared ones)
    sc = Scene.from_pixels([511.3], [510.77], sensor=s, exposure_s=1.0, flux_e_per_s=[1e4])
    img = render(sc, s, ideal=True, effects=DetectorEffects.none()).pixels.astype(float)
    ref = 1e4 * galsim_spot(21, 0.3, -0.23, sig, integrated=True)
    assert np.abs(img[501:522, 501:522] - ref).max() < 1e-6 * ref.max()  # float32 image
    d = np.array([[6.3, 9.77]])
    tab = profiles(d, 17, sig, dtype=np.float64)[0]
    for k, x in enumerate(d[0]):
        r = galsim_spot(35, x - 17, 0.0, sig, integrated=True).sum(axis=0)[:17]
        assert np.abs(tab[k] - r).max() < 5e-8 * r.max()  # phase interpolation, 2048 phases
    # the static template: GalSim's spot in grey levels, eq (3) (rounding half up)
    for sampling, integrated in (("integrated", True), ("centre", False)):
        st = static_template(s, flux_e=2e4, sampling=sampling)
        g = _to_grey(2e4 * galsim_spot(3, 0.0, 0.0, sig, integrated=integrated), s)
        np.testing.assert_array_equal(st, g)
    # the mlfit / CRLB model of a static spot
    P, _, _ = smeared_model([10.3], [9.77], [[0.0, 0.0]], shape=(21, 21), sigma_px=sig)
    ref = galsim_spot(21, 0.3, -0.23, sig, integrated=True)
    assert np.abs(P[0] - ref).max() < 1e-12 * ref.max()


# --------------------------------------------------------------------------- eq (4)


def moving_gaussian(dx: float, dy: float, blur, sigma: float) -> float:
    """Eq (4) by quadrature: the unit Gaussian's density averaged over its uniform motion."""
    bx, by = blur

    def f(t):
        return math.exp(-((dx - bx * t) ** 2 + (dy - by * t) ** 2) / (2 * sigma * sigma))

    v, _ = integrate.quad(f, -0.5, 0.5, epsabs=1e-15, epsrel=1e-12, limit=200)
    return v / (2 * math.pi * sigma * sigma)


BLURS = [(0.0, 0.0), (1e-7, 0.0), (0.3, -0.2), (6.5, 3.75), (-3.0, 7.5), (13.0, 0.0)]


@pytest.mark.parametrize("blur", BLURS)
def test_trail_density_equals_quadrature(blur):
    s = 0.98
    c = np.arange(-9, 10, dtype=float)
    dx, dy = np.meshgrid(c * 0.9 + 0.13, c * 0.8 - 0.21)
    ref = np.vectorize(lambda a, b: moving_gaussian(a, b, blur, s))(dx, dy)
    one = trail_density(dx, dy, blur, s)
    assert np.abs(one - ref).max() < 1e-12 * ref.max()
    # the broadcasting path (several streak vectors) gives the very same numbers
    many = trail_density(dx[None], dy[None], np.array([blur, (1.0, 2.0)])[:, None, None, :], s)
    np.testing.assert_array_equal(many[0], one)
    # users: the complex template (grey levels of the density) and StraightTrail
    st = Sensor()
    a = complex_template(st, blur, flux_e=2e4)
    g = np.arange(-3, 4, dtype=float)
    gx, gy = np.meshgrid(g, g)
    q = np.vectorize(lambda u, v: moving_gaussian(u, v, blur, st.psf_sigma_px))(gx, gy)
    assert np.abs(a - _to_grey(2e4 * q, st)).max() <= 1  # rounding at .5 only
    tr = StraightTrail(x_start_px=5.0 - blur[0] / 2, y_start_px=7.0 - blur[1] / 2,
                       x_end_px=5.0 + blur[0] / 2, y_end_px=7.0 + blur[1] / 2, sigma_px=s,
                       flux_e=3.0)
    assert tr.density(5.0 + dx, 7.0 + dy) == pytest.approx(3.0 * ref, rel=1e-10, abs=1e-14)


@pytest.mark.parametrize("blur", BLURS + [(-21.0, 18.0), (0.0, 25.0)])
def test_trail_density_grid_equals_quadrature(blur):
    """The compiled phase table (the full-frame detector's): eq (4) by quadrature at a few
    points, and trail_density everywhere (0 beyond its cutoff band)."""
    s = 1.02
    grid = np.arange(-20, 21, dtype=float)
    shifts = np.array([(0.0, 0.0), (0.4375, -0.0625), (-0.3125, 0.1875)])
    out = trail_density_grid(grid, shifts, blur, s)
    assert out.shape == (3, 41, 41)
    for n, (sx, sy) in enumerate(shifts):
        dx, dy = np.meshgrid(grid - sx, grid - sy)
        ref = trail_density(dx, dy, blur, s)
        assert np.abs(out[n] - ref).max() < 1e-12 * ref.max()
        for r, c in [(20, 20), (22, 17), (25, 31)]:
            q = moving_gaussian(grid[c] - sx, grid[r] - sy, blur, s)
            assert abs(out[n, r, c] - q) < 1e-12 * ref.max()
    with pytest.raises(ValueError, match="evenly spaced"):
        trail_density_grid(np.array([0.0, 1.0, 3.0]), shifts, blur, s)


@pytest.mark.parametrize("blur", [(0.0, 0.0), (0.3, -0.2)] + BLURS + [(-21.0, 18.0)])
def test_trail_autocorrelation_grid(blur):
    """The detector's response table (the trail's autocorrelation, closed form): against
    the integral of T(x) T(x - w) as a Riemann sum every 1/4 px (its aliasing is
    exp(-16 pi^2 s^2) ~ 1e-70: exact; tolerance 4e-5 of the peak, the interpolation's bound
    3e-5), and against the pixel sum the matched filter computes (4 aliased terms of
    exp(-pi^2 s^2) = 3.6e-5 each at s = 1.02: tolerance 2e-4 of the peak)."""
    s = 1.02
    b = np.asarray(blur, float)
    L = float(np.hypot(*b))
    grid = np.arange(-(12 + int(L)), 13 + int(L), dtype=float)
    shifts = np.array([(0.0, 0.0), (0.4375, -0.0625), (-0.3125, 0.1875)])
    out = trail_autocorrelation_grid(grid, shifts, blur, s, divide_by=2.0)
    assert out.shape == (3, len(grid), len(grid))
    reach = int(L / 2 + 9 * s) + 1

    def lattice_sum(step, w):  # sum over x of T(x) T(x - w) step^2, x on a lattice
        c = np.arange(-reach, reach + step / 2, step)
        x, y = np.meshgrid(c, c)
        t0 = trail_density(x, y, b, s)
        return np.array([np.sum(t0 * trail_density(x - wx, y - wy, b, s)) * step * step
                         for wx, wy in w])

    rng = np.random.default_rng(5)
    peak = 0.0
    for n, (sx, sy) in enumerate(shifts):
        r, c = rng.integers(0, len(grid), 30), rng.integers(0, len(grid), 30)
        mid = len(grid) // 2  # and the points about the middle, where the peak is
        r, c = np.r_[r, mid, mid + 1, mid, mid - 2], np.r_[c, mid, mid, mid + 3, mid - 1]
        w = np.stack([grid[c] - sx, grid[r] - sy], axis=1)
        exact = lattice_sum(0.25, w)
        pixel = lattice_sum(1.0, w)
        peak = max(peak, exact.max())
        got = 2.0 * out[n, r, c]
        assert np.abs(got - exact).max() < 4e-5 * exact.max()
        assert np.abs(got - pixel).max() < 2e-4 * exact.max()
    # the whole table integrates to the trail's squared norm (integral of C = 1)
    assert 2.0 * out[0].sum() == pytest.approx(1.0, abs=2e-4)
    assert peak > 0


def pixel_trail_quadrature(cx, cy, blur, sigma, n) -> np.ndarray:
    """Pixel-integrated eq (4) by vector quadrature over time of the pixel integrals."""
    c = np.arange(n, dtype=float)

    def f(t):
        return np.outer(pixel_gaussian(c - cy - blur[1] * t, sigma),
                        pixel_gaussian(c - cx - blur[0] * t, sigma))

    v, _ = integrate.quad_vec(f, -0.5, 0.5, epsabs=1e-14, epsrel=1e-12)
    return v


@pytest.mark.parametrize("blur", [(6.5, 3.75), (0.0, -4.3), (1.2, 0.4)])
def test_pixel_integrated_trail_equals_quadrature(blur):
    s = Sensor().psf_sigma_px
    N = 25
    ref = pixel_trail_quadrature(12.3, 11.8, blur, s, N)
    # the mlfit / CRLB model: a midpoint rule of spacing 0.02 px, relative error
    # ~(h / s)^2 / 24 < 2e-5 of the peak
    P, Px, Py = smeared_model([12.3], [11.8], [blur], shape=(N, N), sigma_px=s, substep_px=0.02)
    assert np.abs(P[0] - ref).max() < 2e-5 * ref.max()
    # its derivatives: central differences of the quadrature reference
    h = 1e-4
    dx = (pixel_trail_quadrature(12.3 + h, 11.8, blur, s, N)
          - pixel_trail_quadrature(12.3 - h, 11.8, blur, s, N)) / (2 * h)
    assert np.abs(Px[0] - dx).max() < 1e-4 * np.abs(dx).max()
    # the CRLB's Fisher information uses it: at the reference it is 1 / variance-weighted
    I = fisher_information(1e4, 30.0, [12.3], [11.8], blur, shape=(N, N), sigma_px=s,
                           read_noise_e=30.0, substep_px=0.02)
    var = pixel_variance(1e4 * ref, 30.0, read_noise_e=30.0)
    assert I[0, 2, 2] == pytest.approx(float(np.sum(ref * ref / var)), rel=1e-4)


def test_renderer_trail_equals_quadrature():
    # a star near the boresight, 3 and 2 deg/s about x and y, 50 ms: the renderer's
    # sub-stepped path (spacing sigma / 4) against quadrature of the straight trail from
    # its truth's start to end (the true path is straight to ~1e-8 px here)
    s = dataclasses.replace(Sensor(), background_e_per_px_per_s=0.0, dark_current_e_per_s=0.0,
                            row_readout_us=0.0)  # global shutter: one trail for every row
    sc = Scene.from_pixels([511.5], [511.5], sensor=s, exposure_s=0.05, flux_e_per_s=[1e6],
                           motion=AngularMotion.constant(np.radians([3.0, 2.0, 0.0])))
    fr = render(sc, s, ideal=True)
    t = fr.truth[0]
    blur = (t["X_END"] - t["X_START"], t["Y_END"] - t["Y_START"])
    x0, y0, N = 490, 490, 45
    ref = 5e4 * pixel_trail_quadrature(t["X"] - x0, t["Y"] - y0, blur, s.psf_sigma_px, N)
    img = fr.pixels.astype(float)[y0:y0 + N, x0:x0 + N]
    # midpoint rule in time, ~(h / sigma)^2 / 24 at the trail's ends
    assert np.abs(img - ref).max() < 1e-3 * ref.max()
    assert img.sum() == pytest.approx(ref.sum(), rel=1e-6)


# --------------------------------------------------------------------------- noise variance


@pytest.mark.parametrize("signal_e,read_e", [(0.0, 30.0), (400.0, 30.0), (2e4, 30.0),
                                             (3.0, 2.0), (60.0, 0.0)])
def test_pixel_variance_equals_monte_carlo_of_the_detector_chain(signal_e, read_e):
    # 16-bit ADC: gain 1.53 e-/DN, fine enough for the uniform-quantisation term;
    # no fixed patterns (they are not random from frame to frame)
    s = dataclasses.replace(Sensor(), adc_bits=16, read_noise_e=read_e)
    eff = DetectorEffects(prnu=False, dsnu=False, cosmic_rays=False)
    T = 0.05
    bg = (s.background_e_per_px_per_s + s.dark_current_e_per_s) * T
    S = np.full((s.height_px, s.width_px), signal_e)
    rng = np.random.default_rng(33)  # seed 33: any fixed seed; tolerances are 5 sigma
    dn = detector_chain(S, s, exposure_s=T, rng=rng, effects=eff).astype(float)
    e = (dn - s.adc_bias_dn) * s.adc_gain_e_per_dn
    var = float(pixel_variance(signal_e, bg, read_noise_e=read_e,
                               adc_gain_e_per_dn=s.adc_gain_e_per_dn))
    n = e.size
    assert e.var() == pytest.approx(var, rel=5 * math.sqrt(2 / n) + 2e-3)
    # the ADC truncates: the mean sits half a step low
    assert e.mean() + 0.5 * s.adc_gain_e_per_dn == pytest.approx(
        signal_e + bg, abs=5 * math.sqrt(var / n) + 1e-3 * s.adc_gain_e_per_dn)


def test_pixel_variance_terms():
    v = pixel_variance(np.array([0.0, 100.0]), 10.0, read_noise_e=3.0, adc_gain_e_per_dn=2.0,
                       prnu_rms=0.1, fixed_offset_rms_e=4.0)
    np.testing.assert_allclose(v, [10 + 9 + 4 / 12 + 16, 110 + 9 + 4 / 12 + 100 + 16])


def test_peak_snr_equals_monte_carlo():
    # 3000 independent realisations of one static star's window (overlapping windows get
    # independent noise): the brightest pixel's mean over its standard deviation
    s = dataclasses.replace(Sensor(), adc_bits=16)
    eff = DetectorEffects(prnu=False, dsnu=False)
    sc = Scene.from_pixels([500.2], [400.1], sensor=s, exposure_s=0.05, flux_e_per_s=[2e5])
    truth = render(sc, s, ideal=True).truth[0]
    n = 3000
    w = render_windows(sc, s, np.tile([[500.2, 400.1]], (n, 1)), 7, rng=5, effects=eff)
    e = (w.pixels[:, 3, 3].astype(float) - s.adc_bias_dn) * s.adc_gain_e_per_dn
    bg = (s.background_e_per_px_per_s + s.dark_current_e_per_s) * 0.05
    snr = (e.mean() + 0.5 * s.adc_gain_e_per_dn - bg) / e.std()
    assert snr == pytest.approx(truth["PEAK_SNR"], rel=5 * math.sqrt(0.5 / n) + 0.01)
    assert truth["PEAK_SNR"] == pytest.approx(
        w.truth[0]["PEAK_SNR"], rel=1e-12)  # the window truth is the frame's


# --------------------------------------------------------------------------- detector chain


def test_both_renderers_use_the_one_detector_chain():
    s = dataclasses.replace(Sensor(), hot_pixel_fraction=1e-3, cosmic_rate_per_cm2_s=50.0)
    sc = Scene.from_pointing(np.radians(80.0), np.radians(30.0), sensor=s, exposure_s=0.05,
                             motion=AngularMotion.constant(np.radians([3.0, 0.0, 0.0])))
    eff = DetectorEffects()
    sig = star_signal(sc, s)
    img = accumulate(sig.patches, sig.x0, sig.y0, width=s.width_px, height=s.height_px)
    for ideal in (False, True):
        got = render(sc, s, rng=3, ideal=ideal).pixels
        ref = detector_chain(img, s, exposure_s=0.05, rng=np.random.default_rng(3), effects=eff,
                             ideal=ideal)
        assert got.dtype == ref.dtype and got.tobytes() == ref.tobytes()
    g = render(sc, s, ideal=True).guide
    c = np.c_[g["X"], g["Y"]]
    org, _ = window_origins(c, 20, s)
    stack, _ = window_signal(sc, s, org, 20)
    for ideal in (False, True):
        got = render_windows(sc, s, c, 20, rng=4, ideal=ideal).pixels
        ref = detector_chain(stack, s, exposure_s=0.05, rng=np.random.default_rng(4),
                             effects=eff, ideal=ideal, origins_xy=org)
        assert got.tobytes() == ref.tobytes()


def test_ideal_chain_draws_no_random_numbers():
    s = Sensor()
    rng = np.random.default_rng(1)
    state = rng.bit_generator.state
    out = detector_chain(np.ones((4, 5)), s, exposure_s=0.05, rng=rng,
                         effects=DetectorEffects(), ideal=True)
    assert rng.bit_generator.state == state
    bg = (s.background_e_per_px_per_s + s.dark_current_e_per_s) * 0.05
    np.testing.assert_array_equal(out, np.float32(1.0 + bg))
    # no pixels: nothing drawn either (a window stack with no window on the detector)
    detector_chain(np.zeros((0, 5, 5)), dataclasses.replace(s, cosmic_rate_per_cm2_s=50.0),
                   exposure_s=0.05, rng=rng, effects=DetectorEffects(),
                   origins_xy=np.zeros((0, 2), np.int64))
    assert rng.bit_generator.state == state
