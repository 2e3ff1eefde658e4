"""Flux conservation and the two pixel modes of eq (1)."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.special import ndtr

from starsmear.sim.attitude import AngularMotion
from starsmear.sim.noise import DetectorEffects
from starsmear.sim.psf import GaussianSpot, encircled_energy_3x3
from starsmear.sim.render import render
from starsmear.sim.scene import Scene
from starsmear.sim.sensor import Sensor

# a global shutter: every row sees the same instants (the physics of these tests)
DARK = dataclasses.replace(Sensor(), background_e_per_px_per_s=0.0, dark_current_e_per_s=0.0,
                           row_readout_us=0.0)


def ideal(scene, sensor=DARK, **kw):
    return render(scene, sensor, ideal=True, **kw).pixels.astype(float)


def test_static_frame_sums_to_flux():
    rng = np.random.default_rng(11)  # seed 11: arbitrary, fixes the star layout
    x = rng.uniform(20, 1000, 50)
    y = rng.uniform(20, 1000, 50)
    f = rng.uniform(1e3, 1e5, 50)
    sc = Scene.from_pixels(x, y, sensor=DARK, exposure_s=0.05, flux_e_per_s=f)
    img = render(sc, DARK, ideal=True).pixels.astype(np.float64)
    assert img.sum() == pytest.approx(f.sum() * 0.05, rel=1e-6)


def test_smeared_frame_sums_to_flux_with_edge_star_clipped():
    # one interior star (smeared) plus a static star centred exactly on the left edge x = -0.5
    sc = Scene.from_pixels([500.0, -0.5], [400.0, 300.0], sensor=DARK, exposure_s=0.05,
                           flux_e_per_s=[2e5, 2e5])
    img = ideal(sc)
    assert img.sum() == pytest.approx(1e4 * 1.5, rel=1e-6)
    moving = Scene.from_pixels([500.0], [400.0], sensor=DARK, exposure_s=0.05,
                               flux_e_per_s=[2e5], motion=AngularMotion.constant(
                                   np.radians([3.0, 2.0, 5.0])))
    assert ideal(moving).sum() == pytest.approx(1e4, rel=1e-6)


def test_point_sampled_vs_integrated_centred_spot():
    s = DARK.psf_sigma_px
    F = 1e4
    sc = Scene.from_pixels([512.0], [512.0], sensor=DARK, exposure_s=1.0, flux_e_per_s=[F])
    integ = ideal(sc)
    point = ideal(sc, integrated=False)
    # pixel-integrated centre: F (2 Phi(0.5/s) - 1)^2 ; point-sampled: F / (2 pi s^2)
    assert integ[512, 512] == pytest.approx(F * (2 * ndtr(0.5 / s) - 1) ** 2, rel=1e-7)
    assert point[512, 512] == pytest.approx(F / (2 * math.pi * s * s), rel=1e-7)
    # a neighbour one pixel right: F (Phi(1.5/s) - Phi(0.5/s)) (2 Phi(0.5/s) - 1) vs density
    assert integ[512, 513] == pytest.approx(
        F * (ndtr(1.5 / s) - ndtr(0.5 / s)) * (2 * ndtr(0.5 / s) - 1), rel=1e-7)
    assert point[512, 513] == pytest.approx(F * math.exp(-0.5 / s ** 2) / (2 * math.pi * s * s),
                                            rel=1e-7)
    # the point-sampled total is a Riemann sum of the Gaussian: equal to F to ~1e-6 for s ~ 1
    assert point.sum() == pytest.approx(F, rel=1e-4)


def test_encircled_energy_3x3_of_the_paper_sensor():
    s = Sensor().psf_sigma_px
    assert s == pytest.approx(25 / math.sqrt(2) / 18)
    ee = encircled_energy_3x3(s)
    assert ee == pytest.approx((2 * ndtr(1.5 / s) - 1) ** 2)
    assert 0.75 < ee < 0.78  # 76 %, not the paper's "> 80 %"
    spot = GaussianSpot(x_px=0.0, y_px=0.0, sigma_px=s, flux_e=1.0)
    assert spot.draw(-1, -1, 3, 3).sum() == pytest.approx(ee, rel=1e-12)


def test_rolling_shutter_records_flux_of_the_lengthened_exposure():
    # a star moving along +y at v px/s with rows read every t_r s stays in its open rows
    # for T / (1 - v t_r): the recorded flux grows by that factor (the sweep "tracks" it);
    # 1e-4: the spot is held at each sub-step centre while the row windows open and close
    rs = dataclasses.replace(DARK, row_readout_us=20.0)
    wx = np.radians(3.0)
    sc = Scene.from_pixels([511.5], [511.5], sensor=rs, exposure_s=0.05, flux_e_per_s=[1e5],
                           motion=AngularMotion.constant([wx, 0.0, 0.0]))
    fr = render(sc, rs, ideal=True, effects=DetectorEffects.none())
    v = wx * rs.focal_length_px  # px/s at the principal point (+y for +omega_x)
    assert fr.pixels.astype(float).sum() == pytest.approx(5e3 / (1 - v * 20e-6), rel=1e-4)
    static = Scene.from_pixels([300.0], [900.0], sensor=rs, exposure_s=0.05, flux_e_per_s=[1e5])
    assert render(static, rs, ideal=True).pixels.astype(float).sum() == pytest.approx(5e3,
                                                                                       rel=1e-6)
