"""Tracking windows (prediction, size policy, dropping) and the method registry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from starsmear.core.errors import StarsmearError
from starsmear.extract.context import FrameContext, boresight_blur_px
from starsmear.extract.registry import METHODS, Extractor, get_method
from starsmear.extract.tracking import (
    TrackingConfig,
    cut_windows,
    plan_windows,
    streak_vectors_px,
    window_size_px,
)
from starsmear.sim.attitude import attitude_from_radec_roll
from starsmear.sim.camera import unproject
from starsmear.sim.sensor import Sensor

SENSOR = Sensor()
C = attitude_from_radec_roll(1.0, 0.5, 0.2)


def _stars(n=80, seed=0):
    # seed 0: a fixed set of star positions spread over the detector
    xy = np.random.default_rng(seed).uniform(0, 1023, (n, 2))
    return unproject(SENSOR, xy[:, 0], xy[:, 1]) @ C, xy


def test_truth_windows_are_centred_on_truth():
    u, xy = _stars()
    tw = plan_windows(C, u, SENSOR, omega_rad_s=np.radians([2, -2, 0]), exposure_s=0.086,
                      frame_interval_s=0.1, mode="truth", rng=1)
    assert np.allclose(tw.true_px, xy[tw.star_index], atol=1e-9)
    c = tw.origins + (tw.window_px - 1) / 2
    assert np.all(np.abs(c - tw.true_px) <= 0.5 + 1e-9)


def test_predicted_windows_miss_by_the_prediction_error():
    u, _ = _stars()
    cfg = TrackingConfig(attitude_error_rad=math.radians(20 / 3600), gyro_noise_rad_s=0.0)
    errs = []
    for seed in range(20):    # 20 fixed seeds: a distribution of the per-frame error
        tw = plan_windows(C, u, SENSOR, omega_rad_s=np.radians([0, 3, 0]), exposure_s=0.086,
                          frame_interval_s=0.1, config=cfg, rng=seed)
        errs.append(np.hypot(*(tw.centre_px - tw.true_px).T).mean())
    # 20" per axis ~ 0.28 px per axis (x, y), plus roll: mean miss 0.2-0.6 px
    assert 0.15 < np.mean(errs) < 0.7
    perfect = TrackingConfig(attitude_error_rad=0.0, gyro_noise_rad_s=0.0)
    tw = plan_windows(C, u, SENSOR, omega_rad_s=np.radians([1, 3, 0.5]), exposure_s=0.086,
                      frame_interval_s=0.1, config=perfect, rng=0)
    assert np.abs(tw.centre_px - tw.true_px).max() < 1e-6


def test_gyro_bias_shifts_prediction():
    u, _ = _stars()
    cfg = TrackingConfig(attitude_error_rad=0.0, gyro_noise_rad_s=0.0,
                         gyro_bias_rad_s=(0.0, math.radians(0.1), 0.0))
    tw = plan_windows(C, u, SENSOR, omega_rad_s=np.zeros(3), exposure_s=0.086,
                      frame_interval_s=0.1, config=cfg, rng=0)
    shift = (tw.centre_px - tw.true_px).mean(axis=0)
    # omega_y bias b moves stars by -b dt f in x: 0.1 deg/s * 0.1 s = 0.01 deg = 0.50 px
    assert abs(shift[0] + math.radians(0.01) * SENSOR.focal_length_px) < 0.02


def test_window_size_policy_grows_with_rate_and_drops_outside():
    cfg = TrackingConfig()
    n0 = window_size_px(SENSOR, cfg, omega_rad_s=np.zeros(3), exposure_s=0.086, frame_interval_s=0.1)
    n3 = window_size_px(SENSOR, cfg, omega_rad_s=np.radians([0, 3, 0]), exposure_s=0.086,
                        frame_interval_s=0.1)
    n10 = window_size_px(SENSOR, cfg, omega_rad_s=np.radians([0, 10, 0]), exposure_s=0.086,
                         frame_interval_s=0.1)
    assert n0 == 10 and 13 + 6 < n3 < 30 and n10 > 43
    fixed = window_size_px(SENSOR, TrackingConfig(window_px=16), omega_rad_s=np.radians([0, 10, 0]),
                           exposure_s=0.086, frame_interval_s=0.1)
    assert fixed == 16
    u = unproject(SENSOR, np.array([2.0, 500.0]), np.array([500.0, 1021.0])) @ C
    tw = plan_windows(C, u, SENSOR, omega_rad_s=np.zeros(3), exposure_s=0.086,
                      frame_interval_s=0.1, mode="truth", rng=0)
    assert len(tw.star_index) == 0 and tw.origins.shape == (0, 2)
    with pytest.raises(StarsmearError):
        TrackingConfig(window_px=2)


def test_streak_vectors_match_boresight_formula_and_cut():
    s = unproject(SENSOR, np.array([511.5]), np.array([511.5])) @ C
    w = np.radians([1.0, 3.0, 0.0])
    b = streak_vectors_px(SENSOR, C, s, w, 0.086)[0]
    assert np.allclose(b, boresight_blur_px(SENSOR, w, 0.086), rtol=1e-3)
    assert b[0] < 0 and b[1] > 0   # (Lx, Ly) = (-wy, +wx) T f: opposite sign of paper eq (6)
    img = np.arange(100 * 120).reshape(100, 120)
    win = cut_windows(img, np.array([[3, 5], [100, 80]]), 20)
    assert win.shape == (2, 20, 20) and win[1, 0, 0] == img[80, 100] and win[0, 2, 7] == img[7, 10]
    with pytest.raises(StarsmearError):
        cut_windows(img, np.array([[101, 0]]), 20)


def test_registry():
    assert {"traditional", "simple", "complex", "streak", "mlfit"} <= set(METHODS)
    for name in METHODS:
        m = get_method(name)
        assert isinstance(m, Extractor) and m.name == name
    assert get_method("simple", offset_dn=6).config.offset_dn == 6
    with pytest.raises(StarsmearError, match="did you mean 'simple'"):
        get_method("simpel")
    with pytest.raises(StarsmearError, match="unknown parameter"):
        get_method("simple", ofset_dn=3)
    ctx = FrameContext(sensor=SENSOR, exposure_s=0.05, blur_px=np.zeros((3, 2)))
    with pytest.raises(StarsmearError):
        ctx.blur_for(4)
