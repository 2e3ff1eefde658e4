"""`starsmear render`: determinism, the FITS layout, bad input."""

import subprocess
import sys

import numpy as np
import pytest
from astropy.io import fits

from starsmear.cli.main import main
from starsmear.sim.fitsio import read_frame

BASE = ["render", "--ra", "80", "--dec", "30", "--rate", "3,0,1", "--exposure-ms", "50"]


def test_same_seed_same_bytes_and_layout(tmp_path):
    a, b, c = tmp_path / "a.fits", tmp_path / "b.fits", tmp_path / "c.fits"
    assert main(BASE + ["--seed", "5", "-o", str(a), "--png", str(tmp_path / "a.png")]) == 0
    assert main(BASE + ["--seed", "5", "-o", str(b)]) == 0
    assert main(BASE + ["--seed", "6", "-o", str(c)]) == 0
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes()
    assert (tmp_path / "a.png").stat().st_size > 0
    with fits.open(a) as h:
        hdr = h[0].header
        assert h[0].data.dtype.kind == "u" and h[0].data.shape == (1024, 1024)
        assert hdr["CTYPE1"] == "RA---TAN" and hdr["RADESYS"] == "ICRS"
        assert hdr["EXPTIME"] == pytest.approx(0.05)
        assert (hdr["RATE_X"], hdr["RATE_Y"], hdr["RATE_Z"]) == (3.0, 0.0, 1.0)
        assert hdr["SEED"] == 5 and hdr["DATE-OBS"].startswith("2021-07-31T16:00:00")
        cols = h["TRUTH"].columns.names
        for name in ("HIP", "RA_DEG", "DEC_DEG", "VMAG", "X", "Y", "X_START", "Y_START",
                     "X_END", "Y_END", "FLUX_E", "GUIDE"):
            assert name in cols
    fr = read_frame(a)
    assert fr.seed == 5 and fr.exposure_s == pytest.approx(0.05)
    assert np.degrees(fr.motion.rate_rad_s) == pytest.approx([3.0, 0.0, 1.0])
    assert fr.truth["GUIDE"].sum() > 10


def test_ideal_and_sequence(tmp_path):
    out = tmp_path / "seq.fits"
    assert main(BASE + ["--ideal", "--frames", "2", "--frame-interval-ms", "100", "--seed", "1",
                        "-o", str(out)]) == 0
    f0, f1 = read_frame(tmp_path / "seq_0000.fits"), read_frame(tmp_path / "seq_0001.fits")
    assert f0.pixels.dtype == np.float32 and f0.ideal
    # frame 1 is 100 ms later: the boresight has turned by |omega| * 0.1 s
    ang = np.arccos(np.clip(f0.attitude_mid[2] @ f1.attitude_mid[2], -1, 1))
    assert ang == pytest.approx(np.radians(3.0) * 0.1, rel=1e-6)


@pytest.mark.parametrize("extra", [["--exposure-ms", "-5"], ["--exposure-ms", "nan"],
                                   ["--rate", "1,nan,0"], ["--rate", "1,2"], ["--bogus"],
                                   ["--frames", "0"], ["--frames", "3", "--frame-interval-ms", "1"]])
def test_bad_input_exit_2_no_file(tmp_path, extra):
    out = tmp_path / "bad.fits"
    args = BASE + ["-o", str(out)] + extra
    r = subprocess.run([sys.executable, "-m", "starsmear"] + args, capture_output=True,
                       text=True)
    assert r.returncode == 2
    assert r.stderr.startswith("starsmear: error:") and r.stderr.count("\n") == 1
    assert list(tmp_path.iterdir()) == []


def test_sequence_too_big_for_the_disk(tmp_path):
    out = tmp_path / "big.fits"
    assert main(BASE + ["--frames", "100000", "-o", str(out)]) == 2
    assert list(tmp_path.iterdir()) == []
