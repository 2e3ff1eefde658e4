"""The Cramér-Rao bound of extract.crlb: analytic limits and a Monte Carlo of the ML fit.

Tier 1: two textbook limits of a static Gaussian spot (read-noise and
photon-noise dominated).  Tier 2: the bound against the empirical scatter of
the maximum-likelihood estimator (``mlfit``) on windows drawn here with an
independent generator (fine sub-stepped ``scipy.special.erf``, Poisson +
Gaussian read noise, floor ADC), at high SNR where the ML estimator is
efficient: they must agree within 10 %.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import erf

from starsmear.extract.context import FrameContext
from starsmear.extract.crlb import along_across, fisher_information, position_crlb
from starsmear.extract.registry import get_method
from starsmear.sim.sensor import Sensor


def test_read_noise_limit_matches_continuous_gaussian():
    # sigma_x = sigma_r sqrt(8 pi) s^2 / F when the read noise dominates every
    # pixel and the spot is wide (pixelation ~ 1 / (12 s^2) < 1 %)
    s, F, sr = 3.0, 1e4, 1000.0
    I = fisher_information(F, 0.0, [15.0], [15.0], (0.0, 0.0), shape=(31, 31), sigma_px=s,
                           read_noise_e=sr)
    sx = math.sqrt(np.linalg.inv(I)[0, 0, 0])
    assert sx == pytest.approx(sr * math.sqrt(8 * math.pi) * s * s / F, rel=0.02)


def test_photon_noise_limit_is_sigma_over_sqrt_n():
    # pure Poisson, no background: sigma_x^2 = (s^2 + 1/12) / F for a pixelated
    # Gaussian (the +1/12 is the pixel's own variance; exact to < 1 % for s >= 2)
    s, F = 2.0, 5e4
    I = fisher_information(F, 1e-3, [15.3], [14.8], (0.0, 0.0), shape=(31, 31), sigma_px=s,
                           read_noise_e=0.0)
    cov = np.linalg.inv(I)
    assert math.sqrt(cov[0, 0, 0]) == pytest.approx(math.sqrt((s * s + 1 / 12) / F), rel=0.01)
    assert math.sqrt(cov[0, 1, 1]) == pytest.approx(math.sqrt((s * s + 1 / 12) / F), rel=0.01)


def test_along_across_rotation():
    # a covariance diagonal in the streak frame comes back as its two axes
    th = math.radians(30.0)
    R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    cov = R @ np.diag([0.04, 0.01]) @ R.T
    a, c = along_across(cov[None], (math.cos(th) * 5, math.sin(th) * 5))
    assert a[0] == pytest.approx(0.2, rel=1e-9)
    assert c[0] == pytest.approx(0.1, rel=1e-9)


def test_streak_is_worse_along_than_across():
    # a long streak spreads the flux along the track: the along-track bound
    # exceeds the across-track one, and both exceed the static spot's
    sensor = Sensor()
    static = position_crlb(5e4, (0.0, 0.0), sensor=sensor, exposure_s=0.05)[0]
    streak = position_crlb(5e4, (7.5, 0.0), sensor=sensor, exposure_s=0.05)[0]
    assert streak["sigma_along_px"] > 1.5 * streak["sigma_across_px"]
    assert streak["sigma_across_px"] > static["sigma_across_px"]


def _windows(sensor, n, N, blur, flux_e, bkg_e, rng):
    """Independent generator: 400 sub-steps of erf-integrated Gaussians, Poisson + read, floor ADC."""
    s2 = math.sqrt(2) * sensor.psf_sigma_px
    t = (np.arange(400) + 0.5) / 400 - 0.5
    e = np.arange(N + 1) - 0.5
    g = sensor.adc_gain_e_per_dn
    c = (N - 1) / 2 + rng.uniform(-0.5, 0.5, (n, 2))
    out = np.empty((n, N, N), dtype=np.uint16)
    for i in range(n):
        gx = 0.5 * np.diff(erf((e[None] - c[i, 0] - blur[0] * t[:, None]) / s2), axis=1)
        gy = 0.5 * np.diff(erf((e[None] - c[i, 1] - blur[1] * t[:, None]) / s2), axis=1)
        mu = bkg_e + flux_e * gy.T @ gx / len(t)
        el = rng.poisson(mu) + rng.normal(0.0, sensor.read_noise_e, mu.shape)
        out[i] = np.clip(np.floor(el / g), 0, sensor.max_dn)
    return out, c


@pytest.mark.parametrize("blur", [pytest.param((6.5, 3.75), marks=pytest.mark.slow), (0.0, 0.0)],
                         ids=["streak-7.5px", "static"])
def test_bound_matches_ml_monte_carlo(blur):
    # 3 deg/s, 50 ms: a 7.5 px streak at 30 deg, and a static spot; F = 2e5 e-
    # (V ~ 2.3) gives a peak SNR ~ 50 where the ML fit is efficient.  800 trials
    # put the standard error of an rms at 2.5 %, so 10 % is a 4-sigma band.
    sensor = Sensor()
    T, F, N, n = 0.05, 2e5, 21, 800
    bkg = (sensor.background_e_per_px_per_s + sensor.dark_current_e_per_s) * T
    rng = np.random.default_rng(20240613)  # fixed: a reproducible noise sample
    win, c = _windows(sensor, n, N, blur, F, bkg, rng)
    ctx = FrameContext(sensor=sensor, exposure_s=T, blur_px=np.array(blur))
    det = get_method("mlfit", iterations=12, substep_px=0.05).extract(
        win, np.zeros((n, 2), dtype=np.int64), ctx)
    assert det["ok"].all() and not np.any(det["flags"] & 32)
    err = np.stack([det["x"] - c[:, 0], det["y"] - c[:, 1]], axis=1)
    bound = position_crlb(np.full(n, F), blur, sensor=sensor, exposure_s=T, centre_px=c,
                          window_px=N)
    L = math.hypot(*blur)
    u = np.array(blur) / L if L > 0 else np.array([1.0, 0.0])
    along, across = err @ u, err @ np.array([-u[1], u[0]])
    assert np.abs(along.mean()) < 0.2 * along.std()     # unbiased
    assert np.sqrt(np.mean(along ** 2)) == pytest.approx(
        np.sqrt(np.mean(bound["sigma_along_px"] ** 2)), rel=0.10)
    assert np.sqrt(np.mean(across ** 2)) == pytest.approx(
        np.sqrt(np.mean(bound["sigma_across_px"] ** 2)), rel=0.10)
