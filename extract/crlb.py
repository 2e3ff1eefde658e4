"""Cramér-Rao lower bound of a star's mid-exposure position in a tracking window.

The expected electrons of pixel (x, y) (centres at integers) of a window are

    mu(x, y) = F * P(x - cx, y - cy; blur, s) + B,

P the unit-flux **pixel-integrated** smeared Gaussian: the static spot of
rms width s (Gaussian sigma ``sigma_px``) integrated over the pixel and
averaged over a uniform motion from -blur/2 to +blur/2 about the
mid-exposure position (cx, cy), i.e. the expectation the renderer draws
(eqs 1 and 4 with pixel integration).  The time average is a midpoint rule
with spacing ``substep_px`` (default 0.02 px: the rule's relative error on
P is ~(h / s)^2 / 24 < 2e-5).  The free parameters are
theta = (cx, cy, F, B): position, total flux (e-) and background (e- per
pixel: sky + dark).  The streak vector and the PSF are known (the gyro and
the calibration give them), as in the ``mlfit`` extractor.

Pixel noise is Poisson shot noise of mu plus Gaussian read noise sigma_r
plus uniform quantisation of an ADC step g (variance g^2 / 12), in the
Gaussian approximation of the sum (the one variance model,
:func:`sim.noise.pixel_variance`), so that the Fisher information is

    I = sum_pixels (d mu / d theta)(d mu / d theta)^T / (mu + sigma_r^2 + g^2 / 12)

(Winick 1986, JOSA A 3:1809, for static spots; Bouquillon et al. 2017,
A&A 606:A27, for trailed ones).  The derivatives are analytic: d P / d cx of
a pixel integral is the difference of the Gaussian density at the pixel's
two edges.  Pixels whose expected charge reaches the full well carry no
information and are left out.  Fixed patterns (PRNU, DSNU) are not part of
the bound unless ``fixed_pattern=True``, which adds their variance
(prnu_rms * F P)^2 + (dsnu_rms * T)^2 as if they were random from star to
star (they are, over an ensemble of star positions).

The covariance bound C = I^-1 is also reported along and across the streak:
sigma_along^2 = u^T C_xy u with u = blur / |blur| (x for a static spot),
sigma_across^2 = v^T C_xy v with v perpendicular to u.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from ..core.errors import StarsmearError
from ..sim.noise import pixel_variance
from ..sim.sensor import Sensor
from .model import smeared_model

__all__ = ["CRLB_DTYPE", "pixelated_streak", "fisher_information", "position_crlb",
           "crlb_for_truth", "along_across"]

log = logging.getLogger(__name__)


#: One row per star.  sigma_* are 1-sigma bounds: px for positions, e- for
#: flux and background; rho_xy is the bound's x-y correlation coefficient.
CRLB_DTYPE = np.dtype([
    ("sigma_x_px", "f8"), ("sigma_y_px", "f8"),
    ("sigma_along_px", "f8"), ("sigma_across_px", "f8"),
    ("sigma_flux_e", "f8"), ("sigma_bkg_e", "f8"), ("rho_xy", "f8"),
])


def pixelated_streak(cx, cy, blur_px, *, shape: tuple[int, int], sigma_px: float,
                     substep_px: float = 0.02):
    """Unit-flux pixel-integrated smeared spot and its derivatives.

    Parameters
    ----------
    cx, cy : (n,) arrays
        Mid-exposure centres (px, window coordinates: pixel [0, 0] is at (0, 0)).
    blur_px : (2,) or (n, 2) array
        Streak vectors end - start (px).
    shape : (Ny, Nx)
        Window shape.
    sigma_px : float
        Gaussian sigma of the static spot (px).
    substep_px : float
        Spacing of the midpoint rule along the streak (px).

    Returns
    -------
    P, dP_dcx, dP_dcy : (n, Ny, Nx) arrays
        Fraction of the flux in each pixel, and its derivatives (1 / px).
    """
    return smeared_model(cx, cy, blur_px, shape=shape, sigma_px=sigma_px, substep_px=substep_px)


def fisher_information(flux_e, background_e, cx, cy, blur_px, *, shape: tuple[int, int],
                       sigma_px: float, read_noise_e: float, adc_gain_e_per_dn: float = 0.0,
                       full_well_e: float = np.inf, prnu_rms: float = 0.0,
                       fixed_offset_rms_e: float = 0.0, substep_px: float = 0.02) -> np.ndarray:
    """Fisher information (n, 4, 4) of theta = (cx, cy, F, B) for n windows.

    Parameters
    ----------
    flux_e : (n,) array
        Total electrons F of the whole exposure.
    background_e : (n,) array or float
        Expected background B per pixel (sky + dark, e-).
    cx, cy, blur_px, shape, sigma_px, substep_px
        As :func:`pixelated_streak`.
    read_noise_e : float
        Read noise sigma_r (e- rms).
    adc_gain_e_per_dn : float
        ADC step g (e-/DN); adds g^2 / 12 to the variance (0: no quantisation).
    full_well_e : float
        Pixels whose expected charge reaches it are left out.
    prnu_rms, fixed_offset_rms_e : float
        Optional fixed-pattern variance (prnu_rms F P)^2 + fixed_offset_rms_e^2.
    """
    cx = np.atleast_1d(np.asarray(cx, dtype=float))
    n = len(cx)
    F = np.broadcast_to(np.asarray(flux_e, dtype=float), (n,))
    B = np.broadcast_to(np.asarray(background_e, dtype=float), (n,))
    if np.any(F <= 0) or np.any(B < 0):
        raise StarsmearError("flux must be positive and background not negative")
    P, Px, Py = pixelated_streak(cx, cy, blur_px, shape=shape, sigma_px=sigma_px,
                                 substep_px=substep_px)
    S = F[:, None, None] * P
    mu = S + B[:, None, None]
    var = pixel_variance(S, B[:, None, None], read_noise_e=read_noise_e,
                         adc_gain_e_per_dn=adc_gain_e_per_dn, prnu_rms=prnu_rms,
                         fixed_offset_rms_e=fixed_offset_rms_e)
    w = np.where(mu < full_well_e, 1.0 / var, 0.0).reshape(n, -1)
    J = np.stack([F[:, None, None] * Px, F[:, None, None] * Py, P, np.ones_like(P)],
                 axis=1).reshape(n, 4, -1)
    return (J * w[:, None, :]) @ np.swapaxes(J, 1, 2)


def along_across(cov_xy: np.ndarray, blur_px) -> tuple[np.ndarray, np.ndarray]:
    """1-sigma values along and across the streak of (n, 2, 2) position covariances.

    A streak shorter than 1e-6 px counts as along x.
    """
    cov_xy = np.asarray(cov_xy, dtype=float).reshape(-1, 2, 2)
    n = len(cov_xy)
    b = np.broadcast_to(np.asarray(blur_px, dtype=float), (n, 2))
    L = np.hypot(b[:, 0], b[:, 1])
    small = L < 1e-6
    u = np.where(small[:, None], [1.0, 0.0], b / np.where(small, 1.0, L)[:, None])
    v = np.stack([-u[:, 1], u[:, 0]], axis=1)
    along = np.einsum("ni,nij,nj->n", u, cov_xy, u)
    across = np.einsum("ni,nij,nj->n", v, cov_xy, v)
    return np.sqrt(along), np.sqrt(across)


def _window_for(blur: np.ndarray, sigma_px: float) -> int:
    """Window size holding the whole streak with 5 sigma margins (odd)."""
    ext = float(np.max(np.abs(blur), initial=0.0))
    return int(2 * math.ceil(ext / 2 + 5 * sigma_px) + 1)


def position_crlb(flux_e, blur_px, *, sensor: Sensor, exposure_s: float,
                  centre_px=None, window_px: int | None = None, background_e=None,
                  sigma_px: float | None = None, fixed_pattern: bool = False,
                  substep_px: float = 0.02) -> np.ndarray:
    """CRLB of the mid-exposure position of n stars, each alone in its window.

    Parameters
    ----------
    flux_e : (n,) array or float
        Total electrons of the exposure (truth column ``FLUX_E``).
    blur_px : (2,) or (n, 2) array
        Streak vectors end - start (px).
    sensor : Sensor
        Read noise, ADC gain, full well, PSF sigma, background and dark rates.
    exposure_s : float
        Exposure T (s); background B = (sky + dark) * T unless ``background_e``.
    centre_px : (n, 2) array, optional
        Star centres in window coordinates; default the middle pixel of the
        window plus nothing (a star centred on a pixel).
    window_px : int, optional
        Window size N; default: the whole streak with 5 sigma margins.
    background_e : (n,) array or float, optional
        Background per pixel (e-), overriding the sensor's.
    sigma_px : float, optional
        PSF sigma (px); default the sensor's.
    fixed_pattern : bool
        Add the sensor's PRNU and DSNU variance (see the module docstring).
    substep_px : float
        Midpoint-rule spacing along the streak.

    Returns
    -------
    structured array (n,) of :data:`CRLB_DTYPE`
    """
    F = np.atleast_1d(np.asarray(flux_e, dtype=float))
    n = len(F)
    b = np.broadcast_to(np.asarray(blur_px, dtype=float), (n, 2))
    s = sensor.psf_sigma_px if sigma_px is None else float(sigma_px)
    N = _window_for(b, s) if window_px is None else int(window_px)
    if centre_px is None:
        c = np.full((n, 2), (N - 1) / 2.0)
    else:
        c = np.broadcast_to(np.asarray(centre_px, dtype=float), (n, 2))
    if background_e is None:
        background_e = (sensor.background_e_per_px_per_s + sensor.dark_current_e_per_s) * exposure_s
    I = fisher_information(
        F, background_e, c[:, 0], c[:, 1], b, shape=(N, N), sigma_px=s,
        read_noise_e=sensor.read_noise_e, adc_gain_e_per_dn=sensor.adc_gain_e_per_dn,
        full_well_e=sensor.full_well_e,
        prnu_rms=sensor.prnu_rms if fixed_pattern else 0.0,
        fixed_offset_rms_e=sensor.dsnu_rms_e_per_s * exposure_s if fixed_pattern else 0.0,
        substep_px=substep_px)
    cov = np.linalg.inv(I)
    out = np.zeros(n, dtype=CRLB_DTYPE)
    out["sigma_x_px"] = np.sqrt(cov[:, 0, 0])
    out["sigma_y_px"] = np.sqrt(cov[:, 1, 1])
    out["sigma_along_px"], out["sigma_across_px"] = along_across(cov[:, :2, :2], b)
    out["sigma_flux_e"] = np.sqrt(cov[:, 2, 2])
    out["sigma_bkg_e"] = np.sqrt(cov[:, 3, 3])
    out["rho_xy"] = cov[:, 0, 1] / np.sqrt(cov[:, 0, 0] * cov[:, 1, 1])
    return out


def crlb_for_truth(truth: np.ndarray, origins: np.ndarray, window_px: int, *, sensor: Sensor,
                   exposure_s: float, fixed_pattern: bool = False) -> np.ndarray:
    """CRLB of guide stars in their tracking windows, from the frame's truth rows.

    Parameters
    ----------
    truth : structured array (n,) of :data:`sim.frame.TRUTH_DTYPE`
        One row per window: X, Y, X/Y_START/END, FLUX_E.
    origins : (n, 2) int array
        Frame pixel (x0, y0) of each window's [0, 0].
    window_px : int
        N.

    The streak vector is the straight line start -> end of the truth (curved
    trails, e.g. with boresight roll, are approximated by their chord), and
    the star is assumed alone in its window.
    """
    o = np.asarray(origins, dtype=float).reshape(-1, 2)
    blur = np.stack([truth["X_END"] - truth["X_START"], truth["Y_END"] - truth["Y_START"]],
                    axis=1)
    centre = np.stack([truth["X"] - o[:, 0], truth["Y"] - o[:, 1]], axis=1)
    return position_crlb(truth["FLUX_E"], blur, sensor=sensor, exposure_s=exposure_s,
                         centre_px=centre, window_px=window_px, fixed_pattern=fixed_pattern)
