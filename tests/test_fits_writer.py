"""The direct FITS writer against astropy's writer (the reference, kept here as it was).

``write_fits`` writes the bytes itself; these tests build the same frames with
astropy's ``PrimaryHDU`` / ``BinTableHDU`` / ``ImageHDU`` and ``writeto`` and
compare the bytes, then what astropy reads back from both files.
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest
from astropy.io import fits

from starsmear.sim.attitude import AngularMotion
from starsmear.sim.fitsio import read_frame, write_fits
from starsmear.sim.frame import TRUTH_DTYPE
from starsmear.sim.render import render
from starsmear.sim.scene import Scene, _sequence_epochs, epoch_plus, scene_sequence
from starsmear.sim.sensor import Sensor
from starsmear.sim.wcs import wcs_header

_MOTION = ("accel_rad_s2", "jitter_amp_rad", "jitter_freq_hz", "jitter_phase_rad")


def reference_write(frame, path):
    """The astropy writer of starsmear before the direct writer (the reference)."""
    hdr = fits.Header()
    hdr.extend(wcs_header(frame.attitude_mid, frame.sensor), update=True)
    hdr["DATE-OBS"] = (frame.epoch, "mid-exposure, UTC")
    hdr["EXPTIME"] = (float(frame.exposure_s), "[s] exposure time")
    for axis, w in zip("XYZ", np.degrees(frame.motion.rate_rad_s)):
        hdr[f"RATE_{axis}"] = (float(np.round(w, 12)), f"[deg/s] body rate about sensor {axis.lower()}")
    hdr["SEED"] = (-1 if frame.seed is None else int(frame.seed), "noise seed (-1: none given)")
    hdr["IDEAL"] = (bool(frame.ideal), "expected electrons, no noise/quantisation")
    hdr["BUNIT"] = "electron" if frame.ideal else "adu"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fits.verify.VerifyWarning)
        for k, v in frame.sensor.to_mapping().items():
            hdr[f"HIERARCH SENSOR {k.upper()}"] = v
        for name in _MOTION:
            for axis, v in zip("XYZ", getattr(frame.motion, name)):
                hdr[f"HIERARCH MOTION {name.upper()}_{axis}"] = float(v)
    primary = fits.PrimaryHDU(data=np.ascontiguousarray(frame.pixels), header=hdr)
    truth = fits.BinTableHDU(data=np.asarray(frame.truth, dtype=TRUTH_DTYPE), name="TRUTH")
    att = fits.ImageHDU(data=frame.attitudes.astype(np.float64), name="ATTITUDE")
    fits.HDUList([primary, truth, att]).writeto(path, overwrite=True, output_verify="exception",
                                                 checksum=False)


def _frame(sensor, motion, *, ideal=False, seed=11, n=3, epoch="2021-07-31T16:00:00"):
    x = np.linspace(10.0, sensor.width_px - 10.0, n)
    y = np.linspace(12.0, sensor.height_px - 12.0, n)
    scene = Scene.from_pixels(x, y, sensor=sensor, exposure_s=0.05, motion=motion,
                              flux_e_per_s=np.full(n, 4e5), epoch=epoch)
    frame = render(scene, sensor, rng=seed, ideal=ideal)
    return dataclasses.replace(frame, seed=seed)


_SPIN = AngularMotion.constant(np.radians([1.0, -2.0, 0.5]))
_SHAKE = AngularMotion(rate_rad_s=np.radians([0.3, 0.1, -0.2]), accel_rad_s2=[1e-3, 0, 2e-4],
                       jitter_amp_rad=[1e-5, 2e-5, 0], jitter_freq_hz=[7.0, 3.0, 0],
                       jitter_phase_rad=[0.1, 0.2, 0])
CASES = {
    "adu": lambda: _frame(Sensor(width_px=128, height_px=96), _SPIN),
    "ideal": lambda: _frame(Sensor(width_px=128, height_px=96), _SPIN, ideal=True),
    "no-seed": lambda: dataclasses.replace(_frame(Sensor(width_px=64, height_px=64), _SPIN),
                                           seed=None),
    "jitter": lambda: _frame(Sensor(width_px=100, height_px=80), _SHAKE, n=40,
                             epoch="2016-12-31T23:59:59.950000"),
    "distortion": lambda: _frame(Sensor(width_px=160, height_px=120, k1=-0.05, p2=1e-4), _SPIN),
    "rolling": lambda: _frame(Sensor(width_px=96, height_px=96, row_readout_us=20.0), _SPIN),
    "static": lambda: _frame(Sensor(width_px=64, height_px=48), AngularMotion(), n=1),
    "no-stars": lambda: dataclasses.replace(_frame(Sensor(width_px=64, height_px=48), _SPIN),
                                            truth=np.zeros(0, dtype=TRUTH_DTYPE)),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_same_bytes_as_astropy(case, tmp_path):
    frame = CASES[case]()
    write_fits(frame, tmp_path / "fast.fits")
    reference_write(frame, tmp_path / "ref.fits")
    assert (tmp_path / "fast.fits").read_bytes() == (tmp_path / "ref.fits").read_bytes()


def test_same_bytes_as_astropy_at_any_attitude(tmp_path):
    """The WCS cards come from WCSLIB's records and our card formatter: poles, both signs of
    every CD element, RA across 0 / 360 and odd rolls, each against the astropy writer."""
    from starsmear.sim.attitude import attitude_from_radec_roll

    rng = np.random.default_rng(5)
    pointings = [(0.0, 90.0, 0.0), (359.9999, -90.0, 45.0), (180.0, 89.99999, 270.0),
                 (0.0, 0.0, 90.0), (12.3, -45.6, 180.0), (359.999999, 1e-9, -1e-9)]
    pointings += [(rng.uniform(0, 360), np.degrees(np.arcsin(rng.uniform(-1, 1))),
                   rng.uniform(-180, 180)) for _ in range(24)]
    sensor = Sensor(width_px=64, height_px=48, focal_length_mm=rng.uniform(20, 90))
    for ra, dec, roll in pointings:
        C = attitude_from_radec_roll(np.radians(ra), np.radians(dec), np.radians(roll))
        scene = Scene.from_pixels([20.0], [20.0], sensor=sensor, exposure_s=0.05, motion=_SPIN,
                                  flux_e_per_s=[4e5], attitude=C)
        frame = dataclasses.replace(render(scene, sensor, rng=1), seed=1)
        write_fits(frame, tmp_path / "fast.fits")
        reference_write(frame, tmp_path / "ref.fits")
        assert (tmp_path / "fast.fits").read_bytes() == (tmp_path / "ref.fits").read_bytes(), \
            (ra, dec, roll)


def test_card_image_is_astropys_card_or_declines():
    from starsmear.sim.fitsio import card_image

    values = [0.0, -0.0, 1.0, -1.5, 1e-300, -2.2250738585072014e-308, 1.7976931348623157e308,
              0.1 + 0.2, 123456789.123456789, -1e-19, 3, -7, 0, 2 ** 62, True, False,
              "adu", "", "it's", "x" * 60, "x" * 68, "2021-07-31T16:00:00.000000"]
    values += list(np.random.default_rng(2).standard_normal(40) * 10.0 ** np.arange(-20, 20))
    comments = ["", "[deg/px] linear transformation", "c" * 40, "c" * 70]
    declined = 0
    for v in values:
        v = float(v) if isinstance(v, np.floating) else v
        for c in comments:
            got = card_image("KEY-1", v, c)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", fits.verify.VerifyWarning)
                want = fits.Card("KEY-1", v, c).image
            if got is None:
                declined += 1
                assert len(want) > 80 or len(f"KEY-1   = {v!r} / {c}") > 72
            else:
                assert got == want, (v, c)
    assert declined < len(values) * len(comments) // 2  # it formats most cards itself
    assert card_image("HIERARCH SENSOR X", 1.0) is None and card_image("lower", 1) is None
    assert card_image("BUNIT", "caf\u00e9") is None and card_image("KEY", np.float32(1)) is None
    for bad in (float("nan"), float("inf"), -float("inf")):  # astropy refuses them: so do we
        assert card_image("EXPTIME", bad) is None
        with pytest.raises(ValueError):
            fits.Card("EXPTIME", bad)


def test_cached_cards_tell_zero_from_minus_zero(tmp_path):
    """The sensor / motion cards are cached per sequence: -0.0 and 0.0 must not share them."""
    sensor = Sensor(width_px=64, height_px=48)
    for phase in (0.0, -0.0, 0.0):
        motion = AngularMotion(rate_rad_s=[0.01, 0, 0], jitter_phase_rad=[phase, 0, 0])
        frame = _frame(sensor, motion)
        write_fits(frame, tmp_path / "fast.fits")
        reference_write(frame, tmp_path / "ref.fits")
        assert (tmp_path / "fast.fits").read_bytes() == (tmp_path / "ref.fits").read_bytes()


@pytest.mark.parametrize("case", ["adu", "ideal", "distortion"])
def test_astropy_reads_the_same_values(case, tmp_path):
    frame = CASES[case]()
    write_fits(frame, tmp_path / "fast.fits")
    reference_write(frame, tmp_path / "ref.fits")
    with fits.open(tmp_path / "fast.fits") as fast, fits.open(tmp_path / "ref.fits") as ref:
        assert [h.name for h in fast] == [h.name for h in ref] == ["PRIMARY", "TRUTH", "ATTITUDE"]
        for a, b in zip(fast, ref):
            assert list(a.header.items()) == list(b.header.items())
            assert list(a.header.comments) == list(b.header.comments)
        assert np.array_equal(fast[0].data, ref[0].data) and fast[0].data.dtype == ref[0].data.dtype
        assert np.array_equal(fast[0].data, frame.pixels)
        assert fast["TRUTH"].columns.names == ref["TRUTH"].columns.names == list(TRUTH_DTYPE.names)
        assert fast["TRUTH"].columns.formats == ref["TRUTH"].columns.formats
        for name in TRUTH_DTYPE.names:
            assert np.array_equal(fast["TRUTH"].data[name], ref["TRUTH"].data[name]), name
            assert np.array_equal(fast["TRUTH"].data[name], frame.truth[name]), name
        assert np.array_equal(fast["ATTITUDE"].data, frame.attitudes)
    back = read_frame(tmp_path / "fast.fits")
    assert np.array_equal(back.pixels, frame.pixels) and back.epoch == frame.epoch


@pytest.mark.parametrize("epoch", ["2021-07-31T16:00:00", "2016-12-31T23:59:58.5",
                                   "2031-02-03T04:05:06.789"])
def test_sequence_epochs_as_per_frame_astropy(epoch):
    from starsmear.catalog.stars import julian_year_tt

    t = np.arange(25) * 0.1234567
    labels, jyears = _sequence_epochs(epoch, t)
    assert labels == [epoch_plus(epoch, float(dt)) for dt in t]
    assert list(jyears) == [julian_year_tt(label) for label in labels]


def test_scene_sequence_uses_the_labels():
    """Labels and stars as with the per-frame ISO epochs (astropy Time per frame) before."""
    from starsmear.catalog.load import load_catalog
    from starsmear.sim.field import stars_in_field
    from starsmear.sim.scene import _span_s

    sensor = Sensor(width_px=256, height_px=256)
    scenes = scene_sequence(1.4, -0.1, 0.0, sensor=sensor, exposure_s=0.05, frames=3,
                            interval_s=0.5, motion=AngularMotion.constant([0.01, 0.0, 0.0]),
                            epoch="2016-12-31T23:59:59.5")
    assert [s.epoch for s in scenes] == [epoch_plus("2016-12-31T23:59:59.5", 0.5 * k)
                                         for k in range(3)]
    for s in scenes:
        old = stars_in_field(load_catalog(), s.attitude, sensor, epoch=s.epoch, motion=s.motion,
                             exposure_s=_span_s(sensor, 0.05))
        assert len(old) > 0 and np.array_equal(old.index, s.stars.index)
        assert np.array_equal(old.u_icrs, s.stars.u_icrs)
