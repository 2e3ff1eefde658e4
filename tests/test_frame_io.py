"""Frame writers: .npz round trip, FITS round trip against astropy, PNG preview."""

from __future__ import annotations

import numpy as np
import pytest
from astropy.io import fits

from starsmear.sim.attitude import AngularMotion
from starsmear.sim.fitsio import read_frame, read_npz, write_fits, write_npz
from starsmear.sim.preview import write_png
from starsmear.sim.render import render
from starsmear.sim.scene import Scene
from starsmear.sim.sensor import Sensor


@pytest.fixture(scope="module")
def frame():
    # global shutter: the truth X, Y are the mid-exposure pixels the scene was built from
    sensor = Sensor(width_px=128, height_px=96, row_readout_us=0.0)
    motion = AngularMotion.constant(np.radians([1.0, -2.0, 0.5]))
    scene = Scene.from_pixels([20.3, 64.0, 100.7], [30.1, 50.5, 70.9], sensor=sensor,
                              exposure_s=0.05, flux_e_per_s=[2e5, 5e5, 1e6], motion=motion)
    return render(scene, sensor, rng=11)  # fixed seed: a reproducible noisy frame


def _same(a, b):
    assert np.array_equal(a.pixels, b.pixels) and a.pixels.dtype == b.pixels.dtype
    assert a.truth.dtype.names == b.truth.dtype.names
    for name in a.truth.dtype.names:
        assert np.array_equal(a.truth[name], b.truth[name]), name
    assert np.allclose(a.attitude_mid, b.attitude_mid, atol=1e-15)
    assert a.sensor == b.sensor and a.exposure_s == b.exposure_s and a.epoch == b.epoch
    assert np.allclose(a.motion.rate_rad_s, b.motion.rate_rad_s, rtol=1e-12)


def test_npz_round_trip(frame, tmp_path):
    p = tmp_path / "f.npz"
    write_npz(frame, p)
    _same(frame, read_npz(p))


def test_fits_round_trip_and_layout(frame, tmp_path):
    p = tmp_path / "f.fits"
    write_fits(frame, p)
    _same(frame, read_frame(p))
    with fits.open(p) as hdul:  # read back with astropy alone
        assert hdul[0].data.shape == (96, 128) and hdul[0].data.dtype.kind in "ui"
        h = hdul[0].header
        assert h["EXPTIME"] == pytest.approx(0.05) and h["RATE_Y"] == pytest.approx(-2.0)
        assert h["CRPIX1"] == pytest.approx(64.5) and h["CRPIX2"] == pytest.approx(48.5)
        t = hdul["TRUTH"].data
        assert len(t) == 3 and set(["HIP", "X", "Y", "FLUX_E", "GUIDE"]) <= set(t.columns.names)
        assert np.allclose(np.sort(t["X"]), [20.3, 64.0, 100.7], atol=1e-9)


def test_png_preview(frame, tmp_path):
    p = tmp_path / "f.png"
    write_png(frame, p)
    assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
