"""Every registered extractor on synthetic streaks: accuracy, false alarms, paper regime.

Windows come from tests/synth_windows.py (pixel-integrated Gaussian moved in
0.02 px sub-steps, Poisson + read noise, eq-3 ADC with the sensor's gain).
Bright stars: 30,000 e- (about V = 4.6 with the default sensor); exposure
86 ms as in the paper's group 1.  Seeds are fixed so that a failure is
reproducible; bounds were set with margin over the measured values
(quoted in comments as "measured").
"""

from __future__ import annotations

import numpy as np
import pytest
from synth_windows import blur_from_rate, make_empty_windows, make_windows

from starsmear.extract.context import FrameContext
from starsmear.extract.detections import DETECTION_DTYPE, FLAG_MULTIPLE
from starsmear.extract.registry import METHODS, get_method
from starsmear.sim.sensor import Sensor

T_EXP = 0.086
RATES = (0, 1, 3, 5, 10)
ANGLES = (0.0, 30.0, 135.0, 250.0)   # several directions incl. negative slopes

# worst-case error (px) over 60 bright noisy windows, per method and rate.
# simple/complex: the 7x7 crop truncates streaks longer than ~7 px (3 deg/s =
# 13 px, 10 deg/s = 43 px) and the coarse region lands anywhere along the
# streak: the bound is then half the streak length + 2 px (the mechanism).
NOISY_MAX_ERR = {
    "traditional": {0: 0.15, 1: 0.2, 3: 0.4, 5: 0.8, 10: 2.0},
    "simple": {0: 0.3, 1: 0.3, 3: None, 5: None, 10: None},
    "complex": {0: 0.15, 1: 0.3, 3: None, 5: None, 10: None},
    "streak": {0: 0.1, 1: 0.12, 3: 0.4, 5: 0.6, 10: 1.5},
    "mlfit": {0: 0.08, 1: 0.1, 3: 0.25, 5: 0.35, 10: 0.8},
    # traditional's pixels and centroid; a broken 43 px streak (10 deg/s) keeps its largest
    # fragment, anywhere along the streak: half the streak + 2 px, as simple's
    "traditional_partial": {0: 0.15, 1: 0.2, 3: 0.4, 5: 0.8, 10: None},
}


def _window_px(rate):
    return 24 if rate <= 5 else 56


def _run(method, rate, angle, *, ideal, seed, n=60, flux_e=3e4, sensor=None):
    sensor = Sensor() if sensor is None else sensor
    b = blur_from_rate(sensor, rate, angle, T_EXP)
    w, o, truth = make_windows(sensor, n=n, window_px=_window_px(rate), blur_px=b,
                               flux_e=flux_e, exposure_s=T_EXP, rng=seed, ideal=ideal)
    ctx = FrameContext(sensor=sensor, exposure_s=T_EXP, blur_px=b)
    det = get_method(method).extract(w, o, ctx)
    err = np.hypot(det["x"] - truth[:, 0], det["y"] - truth[:, 1])
    return det, err, float(np.hypot(*b))


@pytest.mark.parametrize("method", list(METHODS))
# 10 deg/s: 56 px windows, the longest streaks -- most of this file's time: the slow tier
@pytest.mark.parametrize("rate", [r if r < 10 else pytest.param(r, marks=pytest.mark.slow)
                                  for r in RATES])
@pytest.mark.parametrize("ideal", [True, False], ids=["ideal", "noisy"])
def test_accuracy_grid(method, rate, ideal):
    for k, angle in enumerate(ANGLES):
        # seed 100 + k: one fixed noise realisation per direction
        det, err, L = _run(method, rate, angle, ideal=ideal, seed=100 + k)
        assert det.dtype == DETECTION_DTYPE
        if method in ("simple", "complex") and rate == 10:
            # faithful paper behaviour: a 43 px streak along a row leaves only
            # its central row (7 px) above mean(H) + offset, and Np = 7 is not
            # > Th_star = 7, so bright stars can be rejected; no rate bound.
            pass
        elif method == "traditional" and rate == 10:
            # a bright 43 px streak occasionally breaks in two (measured 2/60)
            assert det["ok"].mean() >= 0.9
        else:
            assert det["ok"].all(), f"{method} lost bright stars at {rate} deg/s, {angle} deg"
        bound = NOISY_MAX_ERR[method][rate]
        if bound is None:
            bound = L / 2 + 2.0
        assert np.nanmax(err, initial=0.0) < bound, (method, rate, angle, np.nanmax(err))


@pytest.mark.parametrize("method", list(METHODS))
def test_schema_and_none_found_on_empty(method):
    # 1,000 noise-only windows (seed 7); the false-alarm rate is bounded per method
    # at the detector's 100 ke- on 12 bits (24.4 e-/DN): measured 0 for all methods.  (At the
    # paper's 11.0 e-/DN, offset 4 DN is ~1.5 sigma of the noise: see the next test.)
    sensor = Sensor.load("has2-100ke")
    w, o = make_empty_windows(sensor, n=1000, window_px=24, exposure_s=T_EXP, rng=7)
    ctx = FrameContext(sensor=sensor, exposure_s=T_EXP, blur_px=blur_from_rate(sensor, 3, 30, T_EXP))
    det = get_method(method).extract(w, o, ctx)
    assert det.dtype == DETECTION_DTYPE and det.shape == (1000,)
    assert det["ok"].mean() <= 0.005
    assert np.all(np.isnan(det["x"][~det["ok"]]))


def test_false_alarm_rate_of_rejection_at_paper_gain():
    # eqs (12)-(13) are in grey levels: at 12.2 e-/DN (13-bit ADC, the gain at
    # which the paper's extraction rates are reproduced) offset 4 DN is only
    # ~1.5 sigma of the noise.  Measured over 2,000 empty windows (seed 11):
    # ~0.5 %; bound 2 %.  At 6.1 e-/DN (14 bits) it fails on ~90 % of empty
    # windows -- the rejection test only works in a gain range.
    sensor = Sensor(full_well_e=100_000.0, adc_bits=13)
    w, o = make_empty_windows(sensor, n=2000, window_px=24, exposure_s=T_EXP, rng=11)
    ctx = FrameContext(sensor=sensor, exposure_s=T_EXP, blur_px=blur_from_rate(sensor, 3, 30, T_EXP))
    fa = get_method("simple").extract(w, o, ctx)["ok"].mean()
    assert fa <= 0.02
    s14 = Sensor(full_well_e=100_000.0, adc_bits=14)
    fa14 = get_method("simple").extract(
        *make_empty_windows(s14, n=300, window_px=24, exposure_s=T_EXP, rng=12),
        FrameContext(sensor=s14, exposure_s=T_EXP, blur_px=(11.0, 6.0)))["ok"].mean()
    assert fa14 > 0.5


def test_paper_regime_traditional_fragments_simple_keeps():
    # 3 deg/s, 86 ms: 13 px streak; faint guide star 5,000 e- (V ~ 6.5),
    # background + dark 700 e-/px/s, read noise 30 e-, 13-bit ADC (12.2 e-/DN).
    # Measured (seed 21, 300 windows): traditional keeps ~19 % (most lost to
    # "more than one component"), simple ~99.7 %.
    sensor = Sensor(full_well_e=100_000.0, adc_bits=13)
    det_t, _, _ = _run("traditional", 3, 30.0, ideal=False, seed=21, n=300, flux_e=5e3, sensor=sensor)
    det_s, err_s, L = _run("simple", 3, 30.0, ideal=False, seed=21, n=300, flux_e=5e3, sensor=sensor)
    assert det_t["ok"].mean() < 0.6
    assert ((det_t["flags"] & FLAG_MULTIPLE) != 0).mean() > 0.2
    assert det_s["ok"].mean() > 0.95
    assert np.nanmax(err_s) < L / 2 + 2.0
    # the streak-aware methods keep them too, and more accurately
    for m in ("streak", "mlfit"):
        det, err, _ = _run(m, 3, 30.0, ideal=False, seed=21, n=300, flux_e=5e3, sensor=sensor)
        assert det["ok"].mean() > 0.97
        assert np.sqrt(np.nanmean(err ** 2)) < 0.5 * np.sqrt(np.nanmean(err_s ** 2))


def test_partial_centroids_keep_broken_streaks_and_are_biased():
    """The paper regime again: where traditional loses the broken faint streaks, the
    partial variant keeps them, and its centroid is that of one fragment: off the
    streak's middle by a fraction of the streak length L, where simple stays within L/2."""
    sensor = Sensor(full_well_e=100_000.0, adc_bits=13)
    det_t, err_t, L = _run("traditional", 3, 30.0, ideal=False, seed=21, n=300, flux_e=5e3,
                           sensor=sensor)
    det_p, err_p, _ = _run("traditional_partial", 3, 30.0, ideal=False, seed=21, n=300,
                           flux_e=5e3, sensor=sensor)
    assert det_p["ok"].mean() > det_t["ok"].mean() + 0.3
    broken = det_p["ok"] & ~det_t["ok"]
    # a fragment of length l of the streak lies (L - l) / 2 off its middle: L / 8 or more
    # for l <= 3L/4, and never more than half the streak (+ 2 px for the spot)
    assert np.median(err_p[broken]) > L / 8 and np.max(err_p[broken]) < L / 2 + 2
    assert np.nanmedian(err_p[det_t["ok"]]) == pytest.approx(np.nanmedian(err_t[det_t["ok"]]))


def test_default_gain_rejects_faint_stars():
    # the MISSION pitfall, measured: at the detector's 24.4 e-/DN (100 ke- on 12 bits),
    # offset 4 DN ~ 98 e-, the same faint streak fails the false-star test (measured ~1 %
    # kept) although the streak method sees it at SNR > 10.
    has2 = Sensor.load("has2-100ke")
    det, _, _ = _run("simple", 3, 30.0, ideal=False, seed=22, n=200, flux_e=5e3, sensor=has2)
    assert det["ok"].mean() < 0.2
    det, _, _ = _run("streak", 3, 30.0, ideal=False, seed=22, n=200, flux_e=5e3, sensor=has2)
    assert det["ok"].mean() > 0.97


def test_eq14_raw_grey_weights_pull_to_region_centre():
    # Static star 0.4 px off a pixel centre on a 300 DN background, ideal.
    # Raw grey weights (eq 14 read literally) pull the centroid towards the
    # middle of H through the background; the eq-12 background-subtracted
    # weights do not.  Measured (max over 20): simple raw 0.56 px, eq12 0.18 px
    # (the 3x3 support truncates the spot); complex raw 0.58 px, eq12 0.035 px.
    sensor = Sensor()
    w, o, truth = make_windows(sensor, n=20, window_px=16, blur_px=(0.0, 0.0), flux_e=3e4,
                               exposure_s=T_EXP, rng=5, ideal=True, bkg_e_per_px=300 * 24.4)
    ctx = FrameContext(sensor=sensor, exposure_s=T_EXP, blur_px=(0.0, 0.0))
    e = {}
    for weights in ("eq12", "raw"):
        d = get_method("simple", centroid_weights=weights).extract(w, o, ctx)
        e[weights] = np.hypot(d["x"] - truth[:, 0], d["y"] - truth[:, 1]).max()
    assert e["eq12"] < 0.25
    assert e["raw"] > 0.45 and e["raw"] > 2 * e["eq12"]


def test_mlfit_approaches_cramer_rao():
    # 1 deg/s (4.3 px streak), 30,000 e-: the rms error of mlfit per axis is
    # within 30 % of the CRB computed from the Fisher information of the
    # same model at the truth (Gaussian approximation of Poisson + read noise).
    from starsmear.extract.model import smeared_model
    sensor = Sensor()
    b = blur_from_rate(sensor, 1, 30.0, T_EXP)
    n = 300
    w, o, truth = make_windows(sensor, n=n, window_px=20, blur_px=b, flux_e=3e4,
                               exposure_s=T_EXP, rng=31)     # seed 31: fixed realisation
    ctx = FrameContext(sensor=sensor, exposure_s=T_EXP, blur_px=b)
    det = get_method("mlfit").extract(w, o, ctx)
    g = sensor.adc_gain_e_per_dn
    c = truth - o
    P, Px, Py = smeared_model(c[:, 0], c[:, 1], np.tile(b, (n, 1)), shape=(20, 20),
                              sigma_px=sensor.psf_sigma_px, substep_px=0.1)
    F = 3e4 / g
    B = (sensor.background_e_per_px_per_s + sensor.dark_current_e_per_s) * T_EXP / g
    var = (B + F * P) / g + (sensor.read_noise_e / g) ** 2 + 1 / 12
    J = np.stack([F * Px, F * Py, P, np.ones_like(P)], 1).reshape(n, 4, -1)
    fisher = (J / var.reshape(n, 1, -1)) @ np.swapaxes(J, 1, 2)
    crb = np.sqrt(np.linalg.inv(fisher)[:, [0, 1], [0, 1]].mean(axis=0))
    rms = np.sqrt(np.mean((np.stack([det["x"], det["y"]], 1) - truth) ** 2, axis=0))
    assert det["ok"].all()
    assert np.all(rms < 1.3 * crb), (rms, crb)
