"""Scoring: eq (15) by hand and against astropy, Wahba, rates and summaries."""

from __future__ import annotations

import numpy as np
import pytest
from astropy.coordinates import SkyCoord
from scipy.spatial.transform import Rotation

from starsmear.core.units import RAD_TO_ARCSEC, radec_to_unit
from starsmear.extract.attitude import attitude_error_arcsec, solve_wahba
from starsmear.pipeline.scoring import angular_distance_error, score_frame, summarise
from starsmear.sim.attitude import attitude_from_radec_roll
from starsmear.sim.camera import project
from starsmear.sim.sensor import Sensor

EPS = np.radians(10.0 / 3600.0)  # a 10 arcsec perturbation


def _equator(*deg):
    return radec_to_unit(np.radians(deg), np.zeros(len(deg)))


def test_eq15_hand_computed_three_stars():
    # stars at 0, 1, 3 deg along the equator; the third measured EPS further out:
    # pair errors (0, -EPS, -EPS) -> sqrt(2/(3*2) * 2 EPS^2) / sqrt(3) = EPS sqrt(2) / 3
    b = _equator(0.0, 1.0, 3.0)
    v = radec_to_unit(np.radians([0.0, 1.0, 3.0]) + [0, 0, EPS], np.zeros(3))
    assert angular_distance_error(b, v) == pytest.approx(EPS * np.sqrt(2) / 3, rel=1e-9)


def test_eq15_hand_computed_four_stars():
    # 0, 1, 2, 4 deg; the last one off by EPS: three pairs err by EPS
    # -> sqrt(2/(4*3) * 3 EPS^2) / 2 = EPS / (2 sqrt 2)
    b = _equator(0.0, 1.0, 2.0, 4.0)
    v = radec_to_unit(np.radians([0.0, 1.0, 2.0, 4.0]) + [0, 0, 0, EPS], np.zeros(4))
    assert angular_distance_error(b, v) == pytest.approx(EPS / (2 * np.sqrt(2)), rel=1e-9)
    # a common rotation of all measured vectors changes nothing
    R = Rotation.from_rotvec([0.1, -0.2, 0.3]).as_matrix()
    assert angular_distance_error(b, v @ R.T) == pytest.approx(EPS / (2 * np.sqrt(2)), rel=1e-7)


def test_eq15_against_astropy_separations():
    rng = np.random.default_rng(5)  # fixed seed: 25 random stars in a 20 deg field
    ra = rng.uniform(80, 100, 25)
    dec = rng.uniform(-10, 10, 25)
    dra = rng.normal(0, 20 / 3600, 25)
    ddec = rng.normal(0, 20 / 3600, 25)
    b_sky = SkyCoord(ra, dec, unit="deg")
    v_sky = SkyCoord(ra + dra, dec + ddec, unit="deg")
    n = 25
    total = 0.0
    for i in range(n):
        for j in range(i + 1, n):
            d = b_sky[i].separation(b_sky[j]).rad - v_sky[i].separation(v_sky[j]).rad
            total += d * d
    ref = np.sqrt(2.0 / (n * (n - 1)) * total) / np.sqrt(n)
    ours = angular_distance_error(radec_to_unit(np.radians(ra), np.radians(dec)),
                                  radec_to_unit(np.radians(ra + dra), np.radians(dec + ddec)))
    assert ours == pytest.approx(ref, rel=1e-8)


def test_eq15_needs_two_stars():
    assert np.isnan(angular_distance_error(_equator(1.0), _equator(1.0)))


def test_wahba_recovers_attitude_and_reports_errors():
    C = attitude_from_radec_roll(1.2, -0.3, 0.7)
    rng = np.random.default_rng(9)  # fixed seed: random field stars
    ref = radec_to_unit(rng.uniform(1.1, 1.3, 12), rng.uniform(-0.4, -0.2, 12))
    est = solve_wahba(ref @ C.T, ref)
    assert np.allclose(est, C, atol=1e-12)
    # a known 5" roll and 3" tilt
    err = Rotation.from_rotvec(np.radians(np.array([3.0, 0.0, 5.0]) / 3600)).as_matrix()
    cb, roll = attitude_error_arcsec(err @ C, C)
    assert cb == pytest.approx(3.0, rel=1e-6) and roll == pytest.approx(5.0, rel=1e-6)


def _det(ok, x, y):
    d = np.zeros(len(ok), dtype=[("ok", bool), ("x", float), ("y", float)])
    d["ok"], d["x"], d["y"] = ok, x, y
    return d


def _truth(x, y):
    t = np.zeros(len(x), dtype=[("X", float), ("Y", float)])
    t["X"], t["Y"] = x, y
    return t


def test_score_frame_rates_and_correctness():
    sensor = Sensor()
    C = attitude_from_radec_roll(np.radians(83.8), np.radians(-5.4), 0.0)
    rng = np.random.default_rng(2)  # fixed seed: ten stars in the field
    u = radec_to_unit(np.radians(rng.uniform(80, 88, 10)), np.radians(rng.uniform(-9, -2, 10)))
    xt, yt = project(sensor, u @ C.T)
    ok = np.ones(10, dtype=bool)
    ok[[3, 7]] = False  # two windows lost
    x, y = xt.copy(), yt.copy()
    x[0] += 5.0  # one wrong centroid: counted extracted (paper) but not correct
    s = score_frame(_det(ok, x, y), truth=_truth(xt, yt), u_catalog=u, C_true=C, sensor=sensor)
    assert (s.n_guide, s.n_extracted, s.n_correct) == (10, 8, 7)
    assert s.rate == pytest.approx(0.8) and s.correct_rate == pytest.approx(0.7)
    assert s.false_rate == pytest.approx(0.1)
    assert s.err_arcsec > 0 and s.star_err_px.max() == pytest.approx(5.0)
    exact = score_frame(_det(ok, xt, yt), truth=_truth(xt, yt), u_catalog=u, C_true=C,
                        sensor=sensor)
    assert exact.err_arcsec < 1e-6 and exact.cross_boresight_arcsec < 1e-6


def test_summary_counts_frames_with_too_few_stars():
    sensor = Sensor()
    C = attitude_from_radec_roll(0.0, 0.0, 0.0)
    u = _equator(0.0, 1.0, 2.0)
    xt, yt = project(sensor, u @ C.T)
    frames = [score_frame(_det(np.array(m, bool), xt + 0.1, yt), truth=_truth(xt, yt),
                          u_catalog=u, C_true=C, sensor=sensor)
              for m in ([1, 1, 1], [1, 0, 0], [1, 1, 0])]
    s = summarise(frames, pixel_arcsec=sensor.pixel_angle_rad * RAD_TO_ARCSEC)
    assert s["frames"] == 3 and s["frames_below_2_stars"] == 1
    assert s["rate_max"] == 1.0 and s["rate_min"] == pytest.approx(1 / 3)
    assert s["rate_mean"] == pytest.approx(2 / 3)
    # every extracted centroid is 0.1 px off in x: the distribution is a spike at 0.1 px
    pix = sensor.pixel_angle_rad * RAD_TO_ARCSEC
    for q in ("median", "p68", "p95", "max"):
        assert s[f"star_err_{q}_px"] == pytest.approx(0.1, abs=1e-9)
    assert s["star_err_p95_arcsec"] == pytest.approx(0.1 * pix, rel=1e-9)
