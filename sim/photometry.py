"""Photo-electrons per star: eq (2) of the paper, with a constant or a black-body rho_e.

Eq (2): ``Ne = rho_e * pi (phi/2)^2 * T * 2.512^(-Mv)``.  ``rho_e`` (electrons
per second per m^2 of aperture for a V = 0 star) is either the constant
``Sensor.rho_e_per_s_m2`` or, by default, derived from the star's colour --
the "black-body" model the paper names:

1. B-V -> effective temperature (Ballesteros 2012; ``catalog.photometry``).
2. Planck photon spectrum N_lambda(T) ~ B_lambda(T) * lambda / (h c).
3. Normalised so that its photon-weighted mean flux density through the
   Johnson V passband equals the V = 0 zero point
   f_lambda,0 = 3.631e-11 W m^-2 nm^-1 (Bessell, Castelli & Plez 1998,
   A&A 333, 231, Table A2: 363.1e-11 erg cm^-2 s^-1 A^-1).  The V passband is
   Bessell (1990), PASP 102, 1181, Table 2 (treated as a photon-counting
   response, Bessell & Murphy 2012).
4. Multiplied by the optics transmission and the detector QE(lambda) and
   integrated over 350-1100 nm.

Default QE curve ``"has2"``: QE x fill factor of the ON Semiconductor /
Cypress HAS2 CMOS APS (NOIH2SM1000A, 1024 x 1024 px of 18 um), a curve of the
shape shown in the datasheet's spectral-response figure (front-illuminated
CMOS, peak near 600-650 nm), scaled so its 400-900 nm average is 0.33
(the datasheet quotes QE x FF averaged over that range at roughly one third).
The search tool did not return the datasheet text, so the table below is a
hand digitisation at 50 nm spacing: treat it as representative, not as a
measurement, and replace it with a measured curve when you have one.
``"flat"``: QE = 1 everywhere (for tests and for calibrating rho_e).
"""

from __future__ import annotations

import functools
import logging

import numpy as np

from ..core.errors import StarsmearError
from .sensor import Sensor

__all__ = ["QE_CURVES", "qe", "rho_e_black_body", "rho_e", "electron_rate", "V_ZERO_POINT_W_M2_NM"]

log = logging.getLogger(__name__)

_H = 6.62607015e-34  # J s
_C = 2.99792458e8  # m / s
_KB = 1.380649e-23  # J / K

#: Johnson V = 0 flux density, W m^-2 nm^-1 (Bessell, Castelli & Plez 1998, Table A2).
V_ZERO_POINT_W_M2_NM = 3.631e-11

# Bessell (1990) Table 2, Johnson-Cousins V response, 470-700 nm every 10 nm.
_V_NM = np.arange(470.0, 701.0, 10.0)
_V_RESP = np.array([0.000, 0.030, 0.163, 0.458, 0.780, 0.967, 1.000, 0.973, 0.898, 0.792,
                    0.684, 0.574, 0.461, 0.359, 0.270, 0.197, 0.135, 0.081, 0.045, 0.025,
                    0.017, 0.013, 0.009, 0.000])

_QE_NM = np.arange(350.0, 1101.0, 50.0)
_HAS2_SHAPE = np.array([0.05, 0.15, 0.26, 0.34, 0.40, 0.43, 0.44, 0.41, 0.36, 0.30,
                        0.23, 0.16, 0.09, 0.04, 0.015, 0.0])


def _has2_curve() -> np.ndarray:
    grid = np.linspace(400, 900, 501)
    mean = np.interp(grid, _QE_NM, _HAS2_SHAPE).mean()
    return _HAS2_SHAPE * (0.33 / mean)


#: Bundled QE curves: name -> (wavelength_nm, qe) tables.
QE_CURVES = {
    "has2": (_QE_NM, _has2_curve()),
    "flat": (np.array([300.0, 1200.0]), np.array([1.0, 1.0])),
}

_GRID_NM = np.linspace(350.0, 1100.0, 751)


def qe(name: str, wavelength_nm) -> np.ndarray:
    """Quantum efficiency of the bundled curve ``name`` at ``wavelength_nm`` (0 outside)."""
    try:
        nm, q = QE_CURVES[name]
    except KeyError:
        raise StarsmearError(f"unknown qe_curve {name!r}; bundled: {sorted(QE_CURVES)}") from None
    return np.interp(np.asarray(wavelength_nm, dtype=float), nm, q, left=0.0, right=0.0)


def _planck_photons(wavelength_nm: np.ndarray, teff_k: np.ndarray) -> np.ndarray:
    """Photon spectral radiance up to a constant, shape (n, n_lambda)."""
    lam = wavelength_nm * 1e-9
    x = _H * _C / (lam[None, :] * _KB * np.asarray(teff_k, dtype=float)[:, None])
    # B_lambda * lambda / (h c) ~ lambda^-4 / (exp(x) - 1)
    return lam[None, :] ** -4 / np.expm1(x)


def rho_e_black_body(teff_k, *, optics_transmission: float, qe_curve: str) -> np.ndarray:
    """rho_e (e-/s/m^2 for a V = 0 star) of black bodies of temperature ``teff_k`` (K).

    Parameters
    ----------
    teff_k : array_like, shape (n,)
        Effective temperatures.
    optics_transmission : float
        Flat optics throughput.
    qe_curve : str
        Key of :data:`QE_CURVES`.

    Returns
    -------
    ndarray, shape (n,)
    """
    t = np.atleast_1d(np.asarray(teff_k, dtype=float))
    if not np.all(np.isfinite(t)) or np.any(t <= 0):
        raise StarsmearError("effective temperatures must be positive and finite")
    lam = _GRID_NM
    n_ph = _planck_photons(lam, t)  # photons, arbitrary scale
    s_v = np.interp(lam, _V_NM, _V_RESP, left=0.0, right=0.0)
    # photon-weighted mean energy flux density in V: <F_lambda> = <N_lambda h c / lambda>
    f_lambda = n_ph * (_H * _C / (lam * 1e-9))
    mean_f_v = np.trapezoid(f_lambda * s_v * lam, lam, axis=1) / np.trapezoid(s_v * lam, lam)
    scale = V_ZERO_POINT_W_M2_NM / mean_f_v  # -> W m^-2 nm^-1 of a V = 0 star
    resp = optics_transmission * qe(qe_curve, lam)
    return scale * np.trapezoid(n_ph * resp, lam, axis=1)


def rho_e(sensor: Sensor, teff_k) -> np.ndarray:
    """rho_e of eq (2) for ``sensor``: the constant if set, else the black-body value."""
    t = np.atleast_1d(np.asarray(teff_k, dtype=float))
    if sensor.rho_e_per_s_m2 is not None:
        return np.full(t.shape, float(sensor.rho_e_per_s_m2))
    t = np.where(np.isfinite(t) & (t > 0), t, 5800.0)  # unknown colour: solar
    log_t, log_rho = _rho_table(sensor.optics_transmission, sensor.qe_curve)
    # log-log interpolation on a 2048-point grid: relative error < 2e-6
    return np.exp(np.interp(np.log(np.clip(t, _T_MIN, _T_MAX)), log_t, log_rho))


_T_MIN, _T_MAX = 1000.0, 100_000.0


@functools.lru_cache(maxsize=16)
def _rho_table(optics_transmission: float, qe_curve: str):
    log_t = np.linspace(np.log(_T_MIN), np.log(_T_MAX), 2048)
    rho = rho_e_black_body(np.exp(log_t), optics_transmission=optics_transmission,
                           qe_curve=qe_curve)
    return log_t, np.log(rho)


def electron_rate(sensor: Sensor, vmag, teff_k) -> np.ndarray:
    """Photo-electrons per second of stars of V magnitude ``vmag`` (eq 2 without T).

    Returns
    -------
    ndarray, shape (n,)
        e-/s collected by the whole aperture (before PRNU).
    """
    v = np.atleast_1d(np.asarray(vmag, dtype=float))
    area = np.pi * (sensor.aperture_diameter_mm * 1e-3 / 2.0) ** 2
    return rho_e(sensor, teff_k) * area * 2.512 ** (-v)
