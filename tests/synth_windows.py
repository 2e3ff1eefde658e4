"""Test fixture: synthetic tracking windows holding one smeared star each.

Independent of the extractors' models: the streak is a pixel-integrated
Gaussian (erf differences) moved along a straight line in fine sub-steps
(``substep_px``, default 0.02 px), times the flux, plus a flat background;
then Poisson shot noise, Gaussian read noise and the ADC of eq (3) with the
sensor's gain Q / 2^m (uint16, clipped at 2^m - 1).  Not the renderer in
sim/ (that is another engineer's work); just enough to test extractors.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import erf

from starsmear.sim.sensor import Sensor

DEG = math.pi / 180.0


def blur_from_rate(sensor: Sensor, rate_deg_s: float, angle_deg: float, exposure_s: float):
    """Boresight streak vector (2,) px for a rate magnitude along a direction."""
    L = rate_deg_s * DEG * exposure_s * sensor.focal_length_px
    a = angle_deg * DEG
    return np.array([L * math.cos(a), L * math.sin(a)])


def expected_image(N: int, centre, blur_px, *, flux_e: float, sigma_px: float,
                   bkg_e: float, substep_px: float = 0.02) -> np.ndarray:
    """Expected electrons (N, N) of a streak with mid-exposure ``centre`` (x, y)."""
    b = np.asarray(blur_px, dtype=float)
    L = float(np.hypot(*b))
    k = max(1, int(math.ceil(L / substep_px)))
    t = (np.arange(k) + 0.5) / k - 0.5
    cx = centre[0] + b[0] * t
    cy = centre[1] + b[1] * t
    e = np.arange(N + 1) - 0.5
    s = math.sqrt(2.0) * sigma_px
    gx = 0.5 * np.diff(erf((e[None, :] - cx[:, None]) / s), axis=1)   # (k, N)
    gy = 0.5 * np.diff(erf((e[None, :] - cy[:, None]) / s), axis=1)
    return bkg_e + flux_e * (gy.T @ gx) / k


def make_windows(sensor: Sensor, *, n: int, window_px: int, blur_px, flux_e: float,
                 exposure_s: float, rng, ideal: bool = False, offset_px: float = 1.0,
                 bkg_e_per_px: float | None = None):
    """``n`` windows with one star each.

    Returns
    -------
    windows : (n, N, N) uint16 (or float64 electrons / gain if ``ideal``)
    origins : (n, 2) int, arbitrary frame offsets
    truth : (n, 2) float, mid-exposure centre (x, y) in frame pixels
    """
    rng = np.random.default_rng(rng)
    N = window_px
    if bkg_e_per_px is None:
        bkg_e_per_px = (sensor.background_e_per_px_per_s + sensor.dark_current_e_per_s) * exposure_s
    g = sensor.adc_gain_e_per_dn
    centres = (N - 1) / 2 + rng.uniform(-offset_px, offset_px, size=(n, 2))
    origins = rng.integers(50, 900, size=(n, 2))
    out = np.empty((n, N, N), dtype=np.float64 if ideal else np.uint16)
    for i in range(n):
        mu = expected_image(N, centres[i], blur_px, flux_e=flux_e * (flux_e > 0),
                            sigma_px=sensor.psf_sigma_px, bkg_e=bkg_e_per_px)
        if ideal:
            out[i] = mu / g
        else:
            e = rng.poisson(mu) + rng.normal(0.0, sensor.read_noise_e, size=mu.shape)
            dn = np.floor(e / g + sensor.adc_bias_dn)
            out[i] = np.clip(dn, 0, sensor.max_dn).astype(np.uint16)
    return out, origins, origins + centres


def make_empty_windows(sensor: Sensor, *, n: int, window_px: int, exposure_s: float, rng):
    """Noise-only windows (background + dark + read noise + ADC)."""
    w, o, _ = make_windows(sensor, n=n, window_px=window_px, blur_px=(0.0, 0.0), flux_e=0.0,
                           exposure_s=exposure_s, rng=rng)
    return w, o
