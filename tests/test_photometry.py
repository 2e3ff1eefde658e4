"""Eq (2) photometry: constant rho_e and the black-body path, against direct integrals."""

import math

import numpy as np
import pytest
from scipy.integrate import quad

from starsmear.sim.photometry import V_ZERO_POINT_W_M2_NM, electron_rate, rho_e, rho_e_black_body
from starsmear.sim.sensor import Sensor

H, C, K = 6.62607015e-34, 2.99792458e8, 1.380649e-23
# Bessell (1990) V, written out again here as the independent reference
V_NM = np.arange(470.0, 701.0, 10.0)
V_R = np.array([0, .030, .163, .458, .780, .967, 1, .973, .898, .792, .684, .574, .461, .359,
                .270, .197, .135, .081, .045, .025, .017, .013, .009, 0])


def planck_energy(lam_nm, t):  # W m^-2 nm^-1 sr^-1 up to a constant
    lam = lam_nm * 1e-9
    return lam ** -5 / math.expm1(H * C / (lam * K * t))


def test_constant_rho_e_is_eq2():
    s = Sensor(rho_e_per_s_m2=2.0e10, aperture_diameter_mm=30.0)
    rate = electron_rate(s, [0.0, 5.0], [5800.0, 4000.0])
    expect = 2.0e10 * math.pi * 0.015 ** 2 * 2.512 ** -np.array([0.0, 5.0])
    np.testing.assert_allclose(rate, expect, rtol=1e-12)


@pytest.mark.parametrize("teff", [3500.0, 5800.0, 9600.0])
def test_black_body_flat_qe_matches_direct_integral(teff):
    # flat QE, transmission 1: rho = photons/s/m^2 of a V = 0 black body over 350-1100 nm
    def sv(l):
        return float(np.interp(l, V_NM, V_R))
    num = quad(lambda l: planck_energy(l, teff) * sv(l) * l, 470, 700, points=V_NM[1:-1],
               limit=200)[0]
    den = quad(lambda l: sv(l) * l, 470, 700, points=V_NM[1:-1], limit=200)[0]
    scale = V_ZERO_POINT_W_M2_NM / (num / den)
    photons = quad(lambda l: planck_energy(l, teff) * l * 1e-9 / (H * C), 350, 1100,
                   limit=200)[0] * scale
    got = rho_e_black_body([teff], optics_transmission=1.0, qe_curve="flat")[0]
    assert got == pytest.approx(photons, rel=2e-4)  # trapezoid grid vs adaptive quad


def test_black_body_order_of_magnitude_and_colour():
    # a V = 0 star gives ~1e10 photons/s/m^2 in the V band alone (1e8 per nm x ~90 nm)
    s = Sensor()
    r = rho_e(s, [3500.0, 5800.0, 20000.0])
    assert 3e9 < r[1] < 5e10
    assert r[0] > r[1] > r[2]  # red stars give more electrons at equal V for a red-peaked QE


def test_tabulated_rho_matches_direct():
    s = Sensor()
    t = np.array([3100.0, 4321.0, 7777.0, 25000.0])
    direct = rho_e_black_body(t, optics_transmission=s.optics_transmission, qe_curve=s.qe_curve)
    np.testing.assert_allclose(rho_e(s, t), direct, rtol=2e-6)
