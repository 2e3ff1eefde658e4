"""The FITS WCS against astropy over the whole dec range, the poles exactly included.

At dec = +90 exactly WCSLIB's default LONPOLE flips from 180 to 0 deg: a header without an
explicit LONPOLE put every star up to 1,400 px from its truth (issue 15, item 1).  Here the
header that :func:`sim.wcs.wcs_header` writes is read back by astropy and must map the sky
directions of a grid of detector points (camera model, the reference) to those points.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from astropy.io import fits
from astropy.wcs import WCS

from starsmear.core.units import unit_to_radec
from starsmear.sim.attitude import attitude_from_radec_roll
from starsmear.sim.camera import unproject
from starsmear.sim.sensor import Sensor
from starsmear.sim.wcs import wcs_header

SENSOR = Sensor()
DISTORTED = dataclasses.replace(SENSOR, k1=-0.05, k2=0.01, k3=-0.002, p1=1e-4, p2=-2e-4)
DECS = sorted({*range(-90, 91, 10), 89.9999, -89.9999})


def _max_error_px(sensor: Sensor, ra: float, dec: float, roll: float) -> float:
    C = attitude_from_radec_roll(np.radians(ra), np.radians(dec), np.radians(roll))
    hdr = fits.Header(wcs_header(C, sensor))
    w = WCS(fits.Header.fromstring(hdr.tostring()))  # what a FITS reader gets
    gx, gy = np.meshgrid(np.linspace(0, sensor.width_px - 1, 9),
                         np.linspace(0, sensor.height_px - 1, 9))
    u = unproject(sensor, gx.ravel(), gy.ravel()) @ C  # sensor -> ICRS
    a, d = unit_to_radec(u)
    x, y = w.all_world2pix(np.degrees(a), np.degrees(d), 0, tolerance=1e-10, maxiter=50)
    return float(np.hypot(x - gx.ravel(), y - gy.ravel()).max())


@pytest.mark.parametrize("dec", DECS)
def test_wcs_every_10_deg_of_dec(dec):
    for ra, roll in ((0.0, 0.0), (45.0, 30.0), (250.0, -120.0)):
        assert _max_error_px(SENSOR, ra, dec, roll) < 1e-6, (ra, dec, roll)


@pytest.mark.parametrize("dec", [90.0, -90.0, 0.0])
def test_wcs_with_distortion_at_the_poles(dec):
    # the SIP fit's own residual (reported as SIPRESF/SIPRESI) bounds the error
    assert _max_error_px(DISTORTED, 45.0, dec, 30.0) < 0.05


def test_rendered_frame_at_the_north_pole(run_cli, tmp_path):
    """End to end, the issue's command: TRUTH X/Y against astropy's all_world2pix."""
    out = tmp_path / "f.fits"
    code, _, err = run_cli("render", "--ra", 45, "--dec", 90, "--roll", 30, "-o", out)
    assert code == 0, err
    with fits.open(out) as h:
        assert h[0].header["LONPOLE"] == 180.0
        t = h["TRUTH"].data
        x, y = WCS(h[0].header).all_world2pix(t["RA_DEG"], t["DEC_DEG"], 0)
    assert len(t) > 100
    assert np.hypot(x - t["X"], y - t["Y"]).max() < 1e-6
