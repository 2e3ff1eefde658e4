"""Attitude, camera and WCS against hand-checked cases and astropy."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from astropy.coordinates import SkyCoord

from starsmear.core.units import radec_to_unit, unit_to_radec
from starsmear.sim.attitude import (
    AngularMotion,
    attitude_from_radec_roll,
    propagate,
    radec_roll_from_attitude,
)
from starsmear.sim.camera import project, unproject
from starsmear.sim.sensor import Sensor
from starsmear.sim.wcs import make_wcs

SENSOR = Sensor()
DISTORTED = dataclasses.replace(SENSOR, k1=-0.05, k2=0.01, k3=-0.002, p1=1e-4, p2=-2e-4)
POINTINGS = [(83.8, -5.4, 0.0), (10.0, 45.0, 30.0), (250.0, -70.0, -120.0), (0.0, 89.0, 200.0),
             (180.0, 0.0, 90.0)]


def _random_pixels(n, seed):
    rng = np.random.default_rng(seed)  # fixed seed: reproducible pixel sample
    return rng.uniform(-0.5, 1023.5, n), rng.uniform(-0.5, 1023.5, n)


def test_sensor_defaults_are_the_papers_table1():
    assert SENSOR.focal_length_px == pytest.approx(51.957e3 / 18)
    assert np.degrees(SENSOR.pixel_angle_rad) * 3600 == pytest.approx(71.46, abs=0.01)
    assert np.degrees(SENSOR.half_fov_x_rad) == pytest.approx(10.06, abs=0.01)
    assert (SENSOR.cx_px, SENSOR.cy_px) == (511.5, 511.5)


@pytest.mark.parametrize("ra,dec,roll", POINTINGS)
def test_projection_matches_astropy_wcs(ra, dec, roll):
    """Our pixel positions vs astropy all_world2pix on our exported header (1e-6 px)."""
    from astropy.io import fits
    from astropy.wcs import WCS

    from starsmear.sim.wcs import wcs_header

    C = attitude_from_radec_roll(np.radians(ra), np.radians(dec), np.radians(roll))
    w = WCS(fits.Header.fromstring(wcs_header(C, SENSOR).tostring()))  # via the header text
    x, y = _random_pixels(500, 1)
    u = unproject(SENSOR, x, y) @ C  # sensor -> ICRS
    r, d = unit_to_radec(u)
    px, py = w.all_world2pix(np.degrees(r), np.degrees(d), 0)
    assert np.max(np.abs(px - x)) < 1e-6
    assert np.max(np.abs(py - y)) < 1e-6
    xx, yy = project(SENSOR, u @ C.T)
    assert np.max(np.hypot(xx - x, yy - y)) < 1e-9


def test_angular_separations_match_skycoord(hipparcos):
    C = attitude_from_radec_roll(np.radians(83.8), np.radians(-5.4), np.radians(17.0))
    from starsmear.sim.field import stars_in_field

    f = stars_in_field(hipparcos, C, SENSOR, epoch=2021.58, max_vmag=6.5, margin_px=0.0)
    x, y = project(SENSOR, f.u_icrs @ C.T)
    v = unproject(SENSOR, x, y)  # back through the camera model
    ra, dec = unit_to_radec(f.u_icrs)
    sky = SkyCoord(ra, dec, unit="rad")
    i, j = np.triu_indices(len(f), 1)
    ours = np.arccos(np.clip(np.einsum("ij,ij->i", v[i], v[j]), -1, 1))
    ref = sky[i].separation(sky[j]).rad
    assert np.max(np.abs(ours - ref)) * 206264.806 < 1e-6  # below a micro-arcsecond


def test_roll_and_sign_conventions_hand_checked():
    """At roll 0, north is up (-y) and west is +x; roll is right-handed about +z."""
    f = SENSOR.focal_length_px
    t = np.tan(np.radians(1.0))
    C0 = attitude_from_radec_roll(0.0, 0.0, 0.0)
    # one degree east (larger RA) appears on the left, one degree north appears up
    x, y = project(SENSOR, radec_to_unit(np.radians(1.0), 0.0) @ C0.T)
    assert (x, y) == (pytest.approx(511.5 - f * t, abs=1e-9), pytest.approx(511.5, abs=1e-9))
    x, y = project(SENSOR, radec_to_unit(0.0, np.radians(1.0)) @ C0.T)
    assert (x, y) == (pytest.approx(511.5, abs=1e-9), pytest.approx(511.5 - f * t, abs=1e-9))
    # roll +90: the sensor's +x turns onto the old +y (south): a southern star moves to +x
    C90 = attitude_from_radec_roll(0.0, 0.0, np.radians(90.0))
    x, y = project(SENSOR, radec_to_unit(0.0, np.radians(-1.0)) @ C90.T)
    assert (x, y) == (pytest.approx(511.5 + f * t, abs=1e-9), pytest.approx(511.5, abs=1e-9))


@pytest.mark.parametrize("ra,dec,roll", POINTINGS)
def test_radec_roll_round_trip(ra, dec, roll):
    C = attitude_from_radec_roll(np.radians(ra), np.radians(dec), np.radians(roll))
    assert np.allclose(C @ C.T, np.eye(3), atol=1e-14) and np.linalg.det(C) == pytest.approx(1)
    r, d, ro = radec_roll_from_attitude(C)
    C2 = attitude_from_radec_roll(r, d, ro)
    assert np.allclose(C, C2, atol=1e-13)


@pytest.mark.parametrize("sensor", [SENSOR, DISTORTED], ids=["pinhole", "distorted"])
def test_pixel_vector_pixel_round_trip(sensor):
    x, y = _random_pixels(5000, 2)
    x2, y2 = project(sensor, unproject(sensor, x, y))
    assert np.max(np.abs(x2 - x)) < 1e-9 and np.max(np.abs(y2 - y)) < 1e-9
    rng = np.random.default_rng(3)  # fixed seed: directions inside the field
    s = np.column_stack([rng.uniform(-0.17, 0.17, 1000), rng.uniform(-0.17, 0.17, 1000),
                         np.ones(1000)])
    s /= np.linalg.norm(s, axis=1, keepdims=True)
    s2 = unproject(sensor, *project(sensor, s))
    assert np.max(np.linalg.norm(s2 - s, axis=1)) < 1e-9 / sensor.focal_length_px


def test_distorted_wcs_sip_fit_matches_model():
    C = attitude_from_radec_roll(np.radians(40.0), np.radians(20.0), np.radians(10.0))
    w, fit = make_wcs(C, DISTORTED)
    assert fit is not None and fit.forward_max_px < 1e-3 and fit.inverse_max_px < 1e-3
    x, y = _random_pixels(500, 4)
    r, d = unit_to_radec(unproject(DISTORTED, x, y) @ C)
    rr, dd = w.all_pix2world(x, y, 0)
    sep = SkyCoord(rr, dd, unit="deg").separation(SkyCoord(r, d, unit="rad")).arcsec
    assert sep.max() < 1e-3 * 71.46  # within 1e-3 px


def test_body_rate_moves_stars_as_minus_omega_cross_s():
    C0 = attitude_from_radec_roll(0.3, -0.2, 0.1)
    omega = np.radians([3.0, -2.0, 1.0])
    motion = AngularMotion.constant(omega)
    u = radec_to_unit(0.31, -0.19)
    h = 1e-4
    s_p, s_m = (propagate(C0, motion, t) @ u for t in (h, -h))
    ds = (s_p - s_m) / (2 * h)
    assert np.allclose(ds, -np.cross(omega, C0 @ u), rtol=1e-7, atol=1e-12)


def test_integrated_motion_matches_closed_form_for_fixed_axis_acceleration():
    """Rate and acceleration along one fixed axis: rotation angle w t + a t^2 / 2 exactly."""
    axis = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    w, a = np.radians(3.0), np.radians(20.0)
    motion = AngularMotion(rate_rad_s=w * axis, accel_rad_s2=a * axis)
    C0 = attitude_from_radec_roll(1.0, 0.4, 0.2)
    t = np.array([-0.043, -0.01, 0.0, 0.025, 0.05])
    from scipy.spatial.transform import Rotation

    ref = Rotation.from_rotvec(-np.outer(w * t + 0.5 * a * t ** 2, axis)).as_matrix() @ C0
    assert np.allclose(propagate(C0, motion, t), ref, atol=1e-12)


def test_streak_length_matches_eq6():
    """3 deg/s about x for 50 ms: eq (6) gives 7.56 px (magnitude; our sign is +y)."""
    C0 = attitude_from_radec_roll(0.0, 0.0, 0.0)
    motion = AngularMotion.constant(np.radians([3.0, 0.0, 0.0]))
    u = C0.T @ np.array([0.0, 0.0, 1.0])
    xs, ys = project(SENSOR, propagate(C0, motion, np.array([-0.025, 0.025])) @ u)
    eq6 = 3.0 * np.pi / 180 * 0.05 * 51.957 / 0.018
    assert eq6 == pytest.approx(7.556, abs=1e-3)
    assert ys[1] - ys[0] == pytest.approx(eq6, rel=1e-6) and abs(xs[1] - xs[0]) < 1e-9


def test_header_carries_a_cd_matrix_and_reads_back():
    from astropy.io import fits
    from astropy.wcs import WCS

    from starsmear.sim.wcs import wcs_header

    C = attitude_from_radec_roll(np.radians(120.0), np.radians(-30.0), np.radians(25.0))
    for sensor in (SENSOR, DISTORTED):
        hdr = wcs_header(C, sensor)
        assert {"CD1_1", "CD1_2", "CD2_1", "CD2_2"} <= set(hdr) and "PC1_1" not in hdr
        assert hdr["RADESYS"] == "ICRS" and hdr["CTYPE1"].startswith("RA---TAN")
        w = WCS(fits.Header.fromstring(hdr.tostring()))
        x, y = _random_pixels(200, 6)
        r, d = unit_to_radec(unproject(sensor, x, y) @ C)
        px, py = w.all_world2pix(np.degrees(r), np.degrees(d), 0, tolerance=1e-10)
        tol = 1e-6 if sensor is SENSOR else 1e-3
        assert np.max(np.hypot(px - x, py - y)) < tol
