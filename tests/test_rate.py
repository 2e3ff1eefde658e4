"""The body rate from the image: streak fit, rate from streaks and from attitudes."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from starsmear.core.errors import StarsmearError
from starsmear.extract.rate import (
    fuse_rates,
    marginal_blur_information,
    rate_crlb,
    rate_from_attitudes,
    rate_from_streaks,
    streak_model_px,
)
from starsmear.extract.streakfit import fit_streaks, streak_fisher_information
from starsmear.sim.attitude import AngularMotion, propagate
from starsmear.sim.sensor import Sensor

DEG = math.pi / 180


def _field(n=40, seed=0, sensor=None):
    sensor = sensor or Sensor()
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(40, sensor.width_px - 40, n),
                     rng.uniform(40, sensor.height_px - 40, n)], axis=1)


def test_streak_model_against_first_order_analytics():
    # at the boresight b = f T (-w_y, w_x); a pure roll moves a star at radius r
    # tangentially by w_z T r (first order in w T; 3 deg/s x 50 ms = 2.6 mrad, so the
    # second-order terms are < 0.3 % of b)
    s = dataclasses.replace(Sensor(), row_readout_us=0.0)
    T = 0.05
    f = s.focal_length_px
    w = np.array([2.0, -1.0, 0.0]) * DEG
    b = streak_model_px(s, [[s.cx_px, s.cy_px]], w, T)[0]
    np.testing.assert_allclose(b, f * T * np.array([-w[1], w[0]]), rtol=3e-3)
    r = 400.0
    b = streak_model_px(s, [[s.cx_px + r, s.cy_px]], [0, 0, 3 * DEG], T)[0]
    # ds/dt = -w x s: about +z a star on +x moves to -y
    np.testing.assert_allclose(b, [0.0, -3 * DEG * T * r], atol=3e-3 * 3 * DEG * T * r)


@pytest.mark.parametrize("w_deg", [(2.6, 1.5, 0.0), (0.0, 0.0, 10.0), (5.77, 5.77, 5.77),
                                   (-1.0, 0.3, 0.5)])
@pytest.mark.parametrize("row_us", [0.0, 20.0])
def test_rate_from_exact_streaks_is_exact(w_deg, row_us):
    s = dataclasses.replace(Sensor(), row_readout_us=row_us)
    xy = _field(sensor=s)
    w = np.array(w_deg) * DEG
    b = streak_model_px(s, xy, w, 0.05)
    b[::3] *= -1  # a streak has no arrow: the fit must not care
    cov = np.broadcast_to(np.eye(2) * 0.01, (len(xy), 2, 2))
    est = rate_from_streaks(s, xy, b, cov, 0.05, sign_reference=w)
    np.testing.assert_allclose(est.omega_rad_s, w, atol=1e-7)
    blind = rate_from_streaks(s, xy, b, cov, 0.05)
    sign = np.sign(np.dot(blind.omega_rad_s, w))
    np.testing.assert_allclose(sign * blind.omega_rad_s, w, atol=1e-7)
    assert blind.chi2_dof < 1e-6


def test_rolling_shutter_stretch_matters():
    # without the 1 / (1 - v_y tau) stretch the exact rolling-shutter streaks fit worse:
    # the test can tell the two models apart
    s = dataclasses.replace(Sensor(), row_readout_us=20.0)
    g = dataclasses.replace(s, row_readout_us=0.0)
    xy = _field()
    w = np.array([0.0, 0.0, 0.0])
    w[0] = 6 * DEG
    b_rs = streak_model_px(s, xy, w, 0.05)
    b_gs = streak_model_px(g, xy, w, 0.05)
    # v_y = f w_x ~ 300 px/s: stretch 1 / (1 - 300 * 20e-6) ~ 1.006
    ratio = np.hypot(*b_rs.T) / np.hypot(*b_gs.T)
    np.testing.assert_allclose(ratio, 1 / (1 - b_gs[:, 1] * 20e-6 / 0.05), rtol=1e-9)
    assert np.all(ratio > 1.004)


def test_rate_from_attitudes_recovers_a_constant_rate():
    w = np.array([0.02, -0.05, 0.03])
    C0 = Rotation.from_euler("zyx", [10, 20, 30], degrees=True).as_matrix()
    t = np.arange(5) * 0.1
    Cs = propagate(C0, AngularMotion.constant(w), t)
    est = rate_from_attitudes(t, Cs)
    np.testing.assert_allclose(est.omega_rad_s, w, atol=1e-12)
    # noisy attitudes: the stated covariance matches the scatter (chi^2 test over trials)
    rng = np.random.default_rng(1)
    sig = 5 / 206265
    z = []
    for _ in range(200):
        noisy = np.stack([Rotation.from_rotvec(rng.normal(0, sig, 3)).as_matrix() @ C for C in Cs])
        e = rate_from_attitudes(t, noisy, np.broadcast_to(np.eye(3) * sig ** 2, (5, 3, 3)))
        d = e.omega_rad_s - w
        z.append(d @ np.linalg.solve(e.cov, d))
    assert 2.4 < np.mean(z) < 3.6  # chi^2 with 3 dof: mean 3, sd of the mean 0.17
    with pytest.raises(StarsmearError, match="increase"):
        rate_from_attitudes(t[::-1], Cs)


def test_rate_from_attitudes_follows_an_acceleration():
    # a slew speeding up at 5 deg/s^2: the constant-rate line lags by alpha * (span / 2);
    # the fitted acceleration gives the rate at the last attitude (to the integration's
    # second order)
    alpha = np.array([4.33, 2.5, 0.0]) * DEG
    C0 = Rotation.from_euler("zyx", [10, 20, 30], degrees=True).as_matrix()
    t = np.arange(5) * 0.1 + 1.0
    Cs = propagate(C0, AngularMotion(accel_rad_s2=alpha), t)
    w_last = alpha * t[-1]
    line = rate_from_attitudes(t, Cs, accel=False)
    fit = rate_from_attitudes(t, Cs)
    assert fit.accel_rad_s2 is not None
    lag = np.abs(line.omega_rad_s - w_last)
    np.testing.assert_allclose(lag, np.abs(alpha) * 0.2, rtol=0.05, atol=1e-6)
    np.testing.assert_allclose(fit.omega_rad_s, w_last, atol=2e-3 * DEG)
    np.testing.assert_allclose(fit.accel_rad_s2, alpha, atol=0.02 * DEG)
    # a constant rate keeps no acceleration
    const = propagate(C0, AngularMotion.constant(alpha), t)
    assert rate_from_attitudes(t, const).accel_rad_s2 is None


def test_fuse_takes_the_sign_from_the_signed_estimate():
    w = np.array([0.05, 0.0, 0.01])
    from starsmear.extract.rate import RateEstimate
    a = RateEstimate(omega_rad_s=-w, cov=np.eye(3) * 1e-8, n_stars=30, sign_resolved=False)
    b = RateEstimate(omega_rad_s=w + 1e-3, cov=np.eye(3) * 1e-6, n_stars=2)
    f = fuse_rates(a, b)
    assert f.sign_resolved
    np.testing.assert_allclose(f.omega_rad_s, w + 1e-3 * 1e-8 / (1e-8 + 1e-6), atol=1e-9)


@pytest.fixture(scope="module")
def rendered_frames():
    """Six frames at 3 deg/s (30 deg from +x), 50 ms, every guide star in a truth window."""
    from starsmear.experiments.grid import Grid
    from starsmear.experiments.runner import frame_input, grid_pipeline
    grid = Grid(rates_deg_s=(3.0,), exposures_ms=(50.0,), methods=("mlfit",), frames=6,
                windows="truth")
    cond = grid.conditions()[0]
    pipe = grid_pipeline(grid)
    return [pipe.run(frame_input(grid, cond, k)) for k in range(6)]


def test_streak_fit_and_rate_reach_their_bounds(rendered_frames):
    errs, bounds, stated = [], [], []
    for out in rendered_frames:
        w, s = out.windows, out.sensor
        det = out.extractions[0].detections
        ok = np.flatnonzero(det["ok"])[:30]
        fit = fit_streaks(w.pixels[ok], w.origins[ok], np.stack([det["x"], det["y"]], 1)[ok],
                          w.ctx.blur_for(len(w))[ok], s)
        g = fit["ok"]
        assert g.mean() > 0.9
        xy = np.stack([fit["x"], fit["y"]], 1)[g]
        est = rate_from_streaks(s, xy, np.stack([fit["bx"], fit["by"]], 1)[g],
                                fit["cov"][g][:, 2:4, 2:4], out.exposure_s,
                                sign_reference=out.rate_rad_s)
        errs.append(est.omega_rad_s - out.rate_rad_s)
        stated.append(est.sigma_rad_s)
        tr = w.truth[ok][g]
        org = w.origins[ok][g]
        tb = np.stack([tr["X_END"] - tr["X_START"], tr["Y_END"] - tr["Y_START"]], 1)
        bkg = (s.background_e_per_px_per_s + s.dark_current_e_per_s) * out.exposure_s
        I6 = streak_fisher_information(tr["FLUX_E"], bkg, tr["X"] - org[:, 0], tr["Y"] - org[:, 1],
                                       tb, shape=w.pixels.shape[1:], sensor=s)
        bounds.append(np.sqrt(np.diag(rate_crlb(s, np.stack([tr["X"], tr["Y"]], 1),
                                                out.rate_rad_s, out.exposure_s,
                                                marginal_blur_information(I6)))))
    errs, bounds, stated = np.array(errs), np.array(bounds), np.array(stated)
    rms = np.sqrt((errs ** 2).mean(axis=0))
    # across the boresight: <= 0.01 deg/s 1 sigma, within 1.5x of the bound (six frames:
    # the rms of six draws is within 0.55-1.45 of sigma at ~90 %, hence the margin 2.2)
    assert np.all(bounds[:, :2].mean(0) < 0.01 * DEG)
    assert np.all(rms[:2] < 2.2 * bounds[:, :2].mean(0))
    # the stated errors are the bound's size (fitted covariance vs Fisher information)
    np.testing.assert_allclose(stated.mean(0), bounds.mean(0), rtol=0.35)


@pytest.fixture(scope="module")
def rolling_frame():
    """A full rendered frame, 20 us/row rolling shutter, 3 deg/s, 50 ms."""
    from starsmear.sim.render import render
    from starsmear.sim.scene import scene_sequence
    s = dataclasses.replace(Sensor(), row_readout_us=20.0)
    w = np.array([2.6, 1.5, 0.3]) * DEG
    sc = scene_sequence(2.0, -0.3, 1.0, sensor=s, exposure_s=0.05, frames=1, interval_s=0.1,
                        motion=AngularMotion.constant(w))[0]
    return s, w, sc, render(sc, s, rng=7)


def test_rolling_shutter_gives_the_sign_and_the_attitude(rolling_frame):
    from starsmear.core.units import radec_to_unit
    from starsmear.extract.attitude import attitude_error_arcsec, solve_wahba
    from starsmear.extract.rate import RateEstimate, rolling_shutter_sign
    from starsmear.sim.camera import unproject
    s, w, sc, frame = rolling_frame
    g = frame.guide
    xy = np.stack([g["X"], g["Y"]], 1) + np.random.default_rng(0).normal(0, 0.1, (len(g), 2))
    u = radec_to_unit(np.radians(g["RA_DEG"]), np.radians(g["DEC_DEG"]))
    for sign in (1, -1):
        unsigned = RateEstimate(omega_rad_s=sign * w, cov=np.eye(3) * 1e-8, n_stars=30,
                                sign_resolved=False)
        rate, C, dchi2 = rolling_shutter_sign(s, xy, u, 0.1, unsigned)
        assert rate.sign_resolved and dchi2 > 100
        np.testing.assert_allclose(rate.omega_rad_s, w)
    # the skew-corrected attitude beats the plain solution, which mixes the rows' times
    plain = solve_wahba(unproject(s, xy[:, 0], xy[:, 1]), u)
    e_rs = attitude_error_arcsec(C, sc.attitude)
    e_plain = attitude_error_arcsec(plain, sc.attitude)
    # 114 stars at 0.1 px: ~1" across, ~7" in roll; the plain solution is off by the skew
    # (the frame's rows span 20 ms, 0.06 deg at 3 deg/s)
    assert e_rs[0] < 2.0 and e_rs[0] < 0.4 * e_plain[0]
    assert e_rs[1] < 20.0 and e_rs[1] < 0.1 * e_plain[1]


def test_rate_from_image_around_detections(rolling_frame):
    from starsmear.extract.rate import rate_from_image
    s, w, sc, frame = rolling_frame
    g = frame.guide[np.argsort(frame.guide["VMAG"])]
    xy = np.stack([g["X"], g["Y"]], 1) + 0.3  # detections a little off
    est = rate_from_image(frame.pixels, xy, s, 0.05, omega_hint=-1.1 * w, sign_reference=w)
    assert est is not None and est.sign_resolved
    z = (est.omega_rad_s - w) / est.sigma_rad_s
    assert np.all(np.abs(z) < 4), z
    assert np.all(est.sigma_rad_s[:2] < 0.012 * DEG)


def test_pure_roll_from_a_rendered_frame():
    # 10 deg/s about the boresight: streaks are tangential, |b| = w_z T r (4.4 px at r = 500);
    # the field's variation gives w_z, the across components stay near zero
    from starsmear.extract.rate import rate_from_image
    from starsmear.sim.render import render
    from starsmear.sim.scene import scene_sequence
    s = dataclasses.replace(Sensor(), row_readout_us=0.0)
    w = np.array([0.0, 0.0, 10.0]) * DEG
    sc = scene_sequence(3.0, 0.4, 0.0, sensor=s, exposure_s=0.05, frames=1, interval_s=0.1,
                        motion=AngularMotion.constant(w))[0]
    frame = render(sc, s, rng=11)
    g = frame.guide[np.argsort(frame.guide["VMAG"])]
    est = rate_from_image(frame.pixels, np.stack([g["X"], g["Y"]], 1), s, 0.05,
                          omega_hint=[0.0, 0.0, 9.0 * DEG], max_stars=60)
    assert est is not None
    e = est.omega_rad_s * np.sign(est.omega_rad_s[2])
    z = (e - w) / est.sigma_rad_s
    assert np.all(np.abs(z) < 4), z
    assert est.sigma_rad_s[2] < 0.1 * DEG
