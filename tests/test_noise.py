"""Noise statistics against the model: Poisson, read noise, PRNU, ADC; window = crop."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.stats import poisson

from starsmear.sim.adc import quantize
from starsmear.sim.attitude import AngularMotion
from starsmear.sim.noise import DetectorEffects, exact_poisson_range, fixed_patterns, shot_and_read
from starsmear.sim.render import render
from starsmear.sim.scene import Scene
from starsmear.sim.sensor import Sensor
from starsmear.sim.windows import render_windows

N = 400_000
ON = DetectorEffects()


def test_exact_poisson_where_lambda_is_small():
    s = dataclasses.replace(Sensor(), read_noise_e=0.0)
    rng = np.random.default_rng(1)  # seed 1: any fixed seed; tolerances are ~5 sigma
    e = shot_and_read(np.full(N, 3.0, np.float32), s, effects=ON, rng=rng)
    assert np.all(e == np.round(e))  # whole electrons
    for k in range(8):
        p = poisson.pmf(k, 3.0)
        assert np.mean(e == k) == pytest.approx(p, abs=5 * math.sqrt(p * (1 - p) / N))
    assert e.mean() == pytest.approx(3.0, abs=5 * math.sqrt(3 / N))
    assert e.var() == pytest.approx(3.0, rel=0.02)


@pytest.mark.parametrize("lam,sr", [(200.0, 30.0), (5.0, 75.0), (5000.0, 0.0)])
def test_shot_plus_read_mean_and_variance(lam, sr):
    s = dataclasses.replace(Sensor(), read_noise_e=sr)
    rng = np.random.default_rng(2)  # seed 2: any fixed seed
    e = shot_and_read(np.full(N, lam, np.float32), s, effects=ON, rng=rng).astype(float)
    var = lam + sr * sr
    assert e.mean() == pytest.approx(lam, abs=5 * math.sqrt(var / N))
    assert e.var() == pytest.approx(var, rel=5 * math.sqrt(2 / N))


def test_read_noise_alone():
    s = dataclasses.replace(Sensor(), read_noise_e=40.0)
    rng = np.random.default_rng(3)  # seed 3: any fixed seed
    e = shot_and_read(np.zeros(N, np.float32), s, effects=dataclasses.replace(ON, shot_noise=False),
                      rng=rng)
    assert e.std() == pytest.approx(40.0, rel=5 * math.sqrt(0.5 / N))


def test_normal_approximation_range():
    # gamma = lam / (lam + s^2)^1.5 peaks at 0.385 / s: with 30 e- read noise nothing is exact
    assert exact_poisson_range(30.0, 0.02) == (0.0, 0.0)
    lo, hi = exact_poisson_range(5.0, 0.02)
    for lam in (lo, hi):
        assert lam / (lam + 25.0) ** 1.5 == pytest.approx(0.02, rel=1e-6)
    assert exact_poisson_range(0.0, 0.02) == (0.0, 2500.0)


def test_prnu_and_dsnu_fixed_patterns():
    s = dataclasses.replace(Sensor(), prnu_rms=0.02, dsnu_rms_e_per_s=50.0, fpn_seed=5)
    fp = fixed_patterns(s)
    assert fp.gain.std() == pytest.approx(0.02, rel=0.01)
    assert fp.gain.mean() == pytest.approx(1.0, abs=1e-4)
    assert fp.dsnu_e_per_s.std() == pytest.approx(50.0, rel=0.01)
    other = fixed_patterns(dataclasses.replace(s, fpn_seed=6))
    assert not np.array_equal(fp.gain, other.gain)
    # a uniform illumination through PRNU only: the frame is exactly the gain map
    sc = Scene.from_pixels([], [], sensor=s, exposure_s=1.0)
    eff = dataclasses.replace(DetectorEffects.none(), background=True, prnu=True)
    s_bg = dataclasses.replace(s, background_e_per_px_per_s=1000.0, full_well_e=1e6, adc_bits=16)
    a = render(sc, s_bg, rng=0, effects=eff).pixels
    b = render(sc, s_bg, rng=99, effects=eff).pixels
    assert np.array_equal(a, b)  # same sensor, same pattern in every frame
    g = s_bg.adc_gain_e_per_dn
    dn = np.float32(1000.0) * fixed_patterns(s_bg).gain * np.float32(1 / g)
    if s_bg.adc_bias_dn:
        dn += np.float32(s_bg.adc_bias_dn)
    np.testing.assert_array_equal(a, np.floor(dn).astype(np.uint16))


def test_adc_eq3():
    s = Sensor(full_well_e=4096.0 * 10, adc_bits=12, adc_bias_dn=0.0)  # gain 10 e-/DN
    dn = quantize(np.array([-5.0, 0.0, 9.99, 10.0, 25.0, 5e4]), s)
    np.testing.assert_array_equal(dn, [0, 0, 0, 1, 2, 4095])
    assert dn.dtype == np.uint16
    biased = quantize(np.array([0.0, 10.0]), dataclasses.replace(s, adc_bias_dn=100.0))
    np.testing.assert_array_equal(biased, [100, 101])


def test_cosmic_rays_appear_at_the_rate():
    s = dataclasses.replace(Sensor(), cosmic_rate_per_cm2_s=2000.0, adc_bias_dn=0.0)
    sc = Scene.from_pixels([], [], sensor=s, exposure_s=0.05)
    eff = dataclasses.replace(DetectorEffects.none(), cosmic_rays=True)
    fr = render(sc, s, rng=4, ideal=False, effects=eff)  # seed 4: any fixed seed
    area_cm2 = (1024 * 18e-4) ** 2
    assert fr.pixels.any()
    off = render(sc, s, rng=4, effects=DetectorEffects.none()).pixels
    assert not off.any()
    assert area_cm2 * 2000 * 0.05 > 100  # ~340 expected hits, so "any" is certain


def test_windows_equal_crops_of_the_full_frame():
    s = Sensor()
    rng = np.random.default_rng(8)  # seed 8: fixes the star layout
    x, y = rng.uniform(30, 990, 40), rng.uniform(30, 990, 40)
    sc = Scene.from_pixels(x, y, sensor=s, exposure_s=0.05, flux_e_per_s=np.full(40, 2e5),
                           motion=AngularMotion.constant(np.radians([2.0, 1.0, 3.0])))
    full = render(sc, s, ideal=True)
    centres = np.c_[x, y]
    centres[0] = (3.0, 500.0)  # not fully on the detector: dropped
    w = render_windows(sc, s, centres, 21, ideal=True)
    assert 0 not in w.index and len(w.index) == 39
    for k, (ox, oy) in enumerate(w.origins_xy):
        np.testing.assert_allclose(w.pixels[k], full.pixels[oy:oy + 21, ox:ox + 21], rtol=1e-6,
                                   atol=1e-3)
    # fixed patterns at the window's coordinates: PRNU-only frames crop exactly too
    eff = dataclasses.replace(DetectorEffects.none(), background=True, prnu=True)
    fr = render(sc, s, rng=0, effects=eff).pixels
    wn = render_windows(sc, s, centres, 21, rng=0, effects=eff)
    for k, (ox, oy) in enumerate(wn.origins_xy):
        np.testing.assert_array_equal(wn.pixels[k], fr[oy:oy + 21, ox:ox + 21])


def test_noisy_windows_are_distributed_as_crops_of_the_full_frame():
    # every effect on, hot pixels too: per pixel, the grey levels of the windows and of the
    # full frame's crops over independent seeds have the same mean and the same variance
    s = dataclasses.replace(Sensor(), hot_pixel_fraction=0.01)
    rng = np.random.default_rng(12)  # seed 12: fixes the star layout
    x, y = rng.uniform(30, 990, 30), rng.uniform(30, 990, 30)
    sc = Scene.from_pixels(x, y, sensor=s, exposure_s=0.05,
                           flux_e_per_s=2e5 * 10 ** rng.uniform(-2, 0.5, 30),
                           motion=AngularMotion.constant(np.radians([2.6, 1.5, 0.0])))
    n, c = 40, np.c_[x, y]
    org = render_windows(sc, s, c, 21, ideal=True).origins_xy
    win = np.array([render_windows(sc, s, c, 21, rng=k).pixels for k in range(n)], float)
    crop = np.array([[fr[oy:oy + 21, ox:ox + 21] for ox, oy in org]
                     for fr in (render(sc, s, rng=1000 + k).pixels for k in range(n))], float)
    vw, vc = win.var(0, ddof=1), crop.var(0, ddof=1)
    z = (win.mean(0) - crop.mean(0)) / np.sqrt((vw + vc) / n)  # ~N(0, 1), 13,000 pixels
    assert abs(z.mean()) < 0.05 and 0.93 < z.std() < 1.1
    assert abs(np.log(vw / vc).mean()) < 0.02  # log F(39, 39): mean 0, sd 0.3 per pixel


def test_box_muller_normals():
    from scipy import stats

    from starsmear.sim.noise import standard_normal
    rng = np.random.default_rng(9)  # seed 9: any fixed seed; tolerances are ~5 sigma
    n = 2_000_001  # odd: the last pair is cut
    z = standard_normal(rng, n).astype(float)
    assert z.shape == (n,) and np.all(np.isfinite(z))
    assert abs(z.mean()) < 5 / math.sqrt(n)
    assert z.var() == pytest.approx(1.0, abs=5 * math.sqrt(2 / n))
    assert abs(stats.skew(z)) < 5 * math.sqrt(6 / n)
    assert abs(stats.kurtosis(z)) < 5 * math.sqrt(24 / n)
    assert stats.kstest(z, "norm").pvalue > 1e-4
    for q in (1e-4, 0.01, 0.1, 0.5, 0.9, 0.99, 1 - 1e-4):  # quantile by quantile
        p = np.mean(z < stats.norm.ppf(q))
        assert p == pytest.approx(q, abs=5 * math.sqrt(q * (1 - q) / n))
    assert np.abs(z).max() <= math.sqrt(2 * 33 * math.log(2)) + 1e-5  # the documented bound
    # tail mass beyond 4 sigma (p = 6.3e-5): the transform is exact out there too
    p4 = 2 * stats.norm.sf(4.0)
    assert np.mean(np.abs(z) > 4) == pytest.approx(p4, abs=5 * math.sqrt(p4 / n))
    # the two halves of each pair (cos, sin) are uncorrelated, as are neighbours
    h = (n + 1) // 2
    assert abs(np.corrcoef(z[:h - 1], z[h:2 * h - 1])[0, 1]) < 5 / math.sqrt(h)
    assert abs(np.corrcoef(z[:-1], z[1:])[0, 1]) < 5 / math.sqrt(n)
    # deterministic; shapes
    a = standard_normal(np.random.default_rng(1), (3, 5))
    b = standard_normal(np.random.default_rng(1), (3, 5))
    assert a.shape == (3, 5) and a.dtype == np.float32 and a.tobytes() == b.tobytes()


def test_box_muller_normals_are_the_float64_formula_to_float32_rounding():
    from starsmear.sim.noise import standard_normal
    n = 1 << 21
    # the words standard_normal draws: ceil(n / 2) raw words, radius halves then angle halves
    w = np.random.default_rng(3).bit_generator.random_raw(n // 2).view(np.uint32)
    h = n // 2
    u1 = (w[:h].astype(float) + 0.5) * 2.0 ** -32
    theta = 2 * np.pi * w[h:].astype(float) * 2.0 ** -32
    r = np.sqrt(-2 * np.log(u1))  # numpy's float64 log, cos, sin: the reference
    ref = np.concatenate([r * np.cos(theta), r * np.sin(theta)])
    z = standard_normal(np.random.default_rng(3), n).astype(float)
    err = np.abs(z - ref)
    inner = np.concatenate([u1, u1]) <= 0.99
    assert err[inner].max() < 1e-6  # float32 rounding (~6e-8 of |z| <= 6.8) and the polynomials
    # u1 rounded to float32 (documented): |z| < 1e-3 there, so its error stays below 5e-5
    assert err.max() < 5e-5
    assert np.mean(np.float32(ref) == z.astype(np.float32)) > 0.4  # often correctly rounded


def test_exact_poisson_plus_read_noise_keeps_the_third_cumulant():
    # lam = 4, sigma_r = 2: skew 4 / 8^1.5 = 0.18 > 0.02, so the pixels are exact Poisson + N(0, 4)
    s = dataclasses.replace(Sensor(), read_noise_e=2.0)
    lo, hi = exact_poisson_range(2.0, 0.02)
    assert lo < 4.0 < hi
    lam = np.full(N, 4.0, np.float32)
    lam[::2] = 5000.0  # half the pixels on the normal path (skew 7e-5)
    e = shot_and_read(lam, s, effects=ON, rng=np.random.default_rng(10)).astype(float)
    ex, nm = e[1::2], e[::2]
    n = ex.size
    assert ex.mean() == pytest.approx(4.0, abs=5 * math.sqrt(8 / n))
    assert ex.var() == pytest.approx(8.0, rel=5 * math.sqrt(2 / n))
    k3 = np.mean((ex - ex.mean()) ** 3)  # Poisson's third cumulant is lam; the normal's is 0
    assert k3 == pytest.approx(4.0, abs=0.35)
    assert nm.mean() == pytest.approx(5000.0, abs=5 * math.sqrt(5004 / n))
    assert nm.var() == pytest.approx(5004.0, rel=5 * math.sqrt(2 / n))
    assert abs(np.corrcoef(ex, nm)[0, 1]) < 5 / math.sqrt(n)


def test_quantize_equals_clip_then_convert():
    rng = np.random.default_rng(12)  # seed 12: arbitrary charges around the full well
    for bias in (0.0, 100.0, 7.5):
        s = dataclasses.replace(Sensor(), adc_bias_dn=bias)
        e = np.concatenate([rng.uniform(-200, 1.2 * s.full_well_e, 100_000),
                            np.float32(s.full_well_e) + np.array([-1, 0, 1], np.float32)])
        e = e.astype(np.float32)
        for fw in (True, False):
            c = np.minimum(e, np.float32(s.full_well_e)) if fw else e
            dn = c * np.float32(1.0 / s.adc_gain_e_per_dn)
            if bias:
                dn += np.float32(bias)
            ref = np.clip(np.floor(dn), 0, s.max_dn).astype(np.uint16)
            np.testing.assert_array_equal(quantize(e, s, full_well=fw), ref)


@pytest.mark.parametrize("change", [{}, {"prnu_rms": 0.0}, {"dsnu_rms_e_per_s": 0.0, "hot_pixel_fraction": 0.0},
                                    {"background_e_per_px_per_s": 0.0}, {"adc_bias_dn": 0.0},
                                    {"full_well_e": 2000.0}])
def test_fused_detector_chain_is_the_steps_one_by_one(change):
    """With every pixel on the normal path and no cosmic rays, detector_chain runs charge,
    noise and ADC in one compiled pass; it must give the bytes of the separate steps."""
    from starsmear.sim.adc import quantize
    from starsmear.sim.detector import detector_chain
    from starsmear.sim.noise import DetectorEffects, expected_charge, shot_and_read

    s = dataclasses.replace(Sensor(width_px=96, height_px=64), **change)
    eff = DetectorEffects()
    assert exact_poisson_range(s.read_noise_e, 0.02)[1] <= exact_poisson_range(s.read_noise_e, 0.02)[0]
    rng = np.random.default_rng(8)
    S = rng.exponential(300.0, (64, 96)) * (rng.random((64, 96)) < 0.3)  # stars on some pixels
    S[5, 7] = 1e6  # saturates
    org = np.array([[0, 0], [50, 20], [80, 40]])
    stack = np.stack([S[y:y + 16, x:x + 16] for x, y in org])
    odd = np.stack([S[y:y + 15, x:x + 15] for x, y in org])  # 675 pixels: the last pair cut
    for signal, origins in ((S, None), (stack, org), (odd, org), (S[:63, :95], None)):
        got = detector_chain(signal, s, exposure_s=0.05, rng=np.random.default_rng(1), effects=eff,
                             origins_xy=origins)
        lam = expected_charge(signal, s, exposure_s=0.05, effects=eff, origins_xy=origins)
        e = shot_and_read(lam, s, effects=eff, rng=np.random.default_rng(1))
        want = quantize(e, s, full_well=eff.full_well)
        assert got.dtype == np.uint16 and got.tobytes() == want.tobytes()
        assert 0 < np.mean(want == want.max()) < 0.01  # the saturated pixels are there
