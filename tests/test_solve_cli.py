"""``starsmear solve`` on a starsmear frame and on other images, and on bad input.

The reference for the solved attitude is astropy's reading of the rendered frame's own
WCS (written by ``render``), compared at the truth stars' pixels with astropy's reading
of the solved WCS (``--wcs``).  Seeds fixed: the same frames every run.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from astropy.io import fits
from astropy.wcs import WCS

KEYS = {"solved", "ra_deg", "dec_deg", "roll_deg", "fov_deg", "quaternion_icrs_to_sensor",
        "attitude_sigma_arcsec", "rate_deg_s", "rate_sigma_deg_s", "streak_px",
        "stars_detected", "stars_matched", "residual_arcsec", "p_false", "t_solve_ms", "stars"}
FOV = "20.116724"   # the default sensor's horizontal FOV (deg)


@pytest.fixture(scope="module")
def frame(tmp_path_factory):
    from starsmear.cli.main import main

    d = tmp_path_factory.mktemp("solve")
    path = d / "f.fits"
    assert main(["render", "--ra", "83.8", "--dec", "-5.4", "--roll", "30", "--rate", "2,1.5,1",
                 "--exposure-ms", "50", "--seed", "4", "-o", str(path)]) == 0
    return path


def _sep_arcsec(w1, w2, x, y) -> np.ndarray:
    a = w1.pixel_to_world(x, y)
    b = w2.pixel_to_world(x, y)
    return a.separation(b).arcsec


def test_solve_starsmear_frame(run_cli, frame, tmp_path):
    out, wcs = tmp_path / "s.json", tmp_path / "w.fits"
    code, text, err = run_cli("solve", frame, "-o", out, "--wcs", wcs)
    assert code == 0, err
    rec = json.loads(text)
    assert KEYS <= set(rec) and rec["solved"] and json.loads(out.read_text()) == rec
    truth = fits.getdata(frame, "TRUTH")
    g = truth[truth["GUIDE"] == 1]
    w_true = WCS(fits.getheader(frame))
    w_sol = WCS(fits.getheader(wcs))
    # astropy's 0-based pixel_to_world on both WCS at the guide stars' positions
    assert np.max(_sep_arcsec(w_true, w_sol, g["X"], g["Y"])) < 30.0
    np.testing.assert_array_equal(fits.getdata(wcs), fits.getdata(frame))
    # the rate, up to sign, against the header's
    r = np.array(rec["rate_deg_s"])
    true = np.array([2.0, 1.5, 1.0])
    assert min(np.linalg.norm(r - true), np.linalg.norm(r + true)) < 0.3
    # the matched stars are catalog stars of the frame, near their truth positions
    pos = {int(h): k for k, h in enumerate(truth["HIP"])}
    for s in rec["stars"]:
        t = truth[pos[s["hip"]]]
        assert np.hypot(s["x"] - t["X"], s["y"] - t["Y"]) < 6.0
    assert rec["stars_matched"] == len(rec["stars"]) >= 30


@pytest.mark.slow
def test_solve_other_images(run_cli, frame, tmp_path):
    """The frame's pixels as a plain FITS, a 16-bit PNG, an 8-bit PNG (the levels above
    the black level over 2: the sky's noise stays above one grey level) and a colour
    TIFF, with only --fov-deg: the same attitude."""
    px = fits.getdata(frame)
    g8 = np.clip((px.astype(float) - 90) / 2, 0, 255).astype(np.uint8)
    files = {"plain.fits": None, "g16.png": px, "g8.png": g8,
             "rgb.tif": np.stack([px, px, px], axis=-1)}
    fits.writeto(tmp_path / "plain.fits", px.astype(np.float32))
    for name, a in files.items():
        if a is not None:
            cv2.imwrite(str(tmp_path / name), a)
    w_true = WCS(fits.getheader(frame))
    c = w_true.pixel_to_world(511.5, 511.5)
    for name in files:
        code, text, err = run_cli("solve", tmp_path / name, "--fov-deg", FOV)
        assert code == 0, (name, err)
        rec = json.loads(text)
        from astropy.coordinates import SkyCoord

        s = SkyCoord(rec["ra_deg"], rec["dec_deg"], unit="deg")
        assert s.separation(c).arcsec < 30.0, name
        assert rec["rate_deg_s"] is None or name == "plain.fits"   # no exposure in a PNG


def test_noise_is_no_solution(run_cli, tmp_path):
    rng = np.random.default_rng(2)
    cv2.imwrite(str(tmp_path / "noise.png"),
                rng.normal(3000, 200, (512, 512)).clip(0, 65535).astype(np.uint16))
    code, text, err = run_cli("solve", tmp_path / "noise.png", "--fov-deg", FOV)
    assert code == 1
    assert err.startswith("starsmear: no solution: ") and err.count("\n") == 1
    assert json.loads(text)["solved"] is False


def test_wrong_fov_is_no_solution(run_cli, frame):
    code, _, err = run_cli("solve", frame, "--fov-deg", "21.5")
    assert code == 1 and err.startswith("starsmear: no solution: ")


def test_bad_images(run_cli, tmp_path):
    (tmp_path / "empty.png").write_bytes(b"")
    cv2.imwrite(str(tmp_path / "one.png"), np.zeros((1, 1), np.uint8))
    fits.writeto(tmp_path / "nan.fits", np.full((64, 64), np.nan, np.float32))
    cv2.imwrite(str(tmp_path / "full.tif"), np.arange(256 * 256, dtype=np.uint16).reshape(256, 256))
    raw = (tmp_path / "full.tif").read_bytes()
    (tmp_path / "trunc.tif").write_bytes(raw[:len(raw) // 3])
    (tmp_path / "text.png").write_text("not an image\n")
    for name in ("empty.png", "one.png", "nan.fits", "trunc.tif", "text.png", "missing.png"):
        code, out, err = run_cli("solve", tmp_path / name, "--fov-deg", "10", "-o",
                                 tmp_path / "o.json")
        assert code == 2, (name, err)
        assert err.startswith("starsmear: error: ") and err.count("\n") == 1, (name, err)
        assert not (tmp_path / "o.json").exists()
    code, _, err = run_cli("solve", tmp_path / "one.png", "--fov-deg", "10", "--sensor", "x.toml")
    assert code == 2 and err.startswith("starsmear: error: ")
    code, _, err = run_cli("solve", tmp_path / "text.png")
    assert code == 2 and err.startswith("starsmear: error: ")
