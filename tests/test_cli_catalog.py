"""`starsmear catalog` and the CLI's error contract."""

from __future__ import annotations

import csv
import io
import os
import subprocess
import sys

import numpy as np
import pytest
from astropy import units as u
from astropy.coordinates import SkyCoord
from astropy.wcs import WCS

ORION = {24436: "Rigel", 26311: "Alnilam", 26727: "Alnitak", 25930: "Mintaka", 27366: "Saiph",
         26241: "Hatysa (iota Ori)"}
# Betelgeuse (Dec +7.4) and Bellatrix (+6.3) lie 12.8 and 11.8 deg north of the centre:
# outside the +-10.06 deg field
OUTSIDE = {27989: "Betelgeuse", 25336: "Bellatrix"}


def test_orion_stars_at_independent_wcs_positions(run_cli, hipparcos):
    code, out, err = run_cli("catalog", "--ra", 83.8, "--dec", -5.4)
    assert code == 0, err
    rows = list(csv.DictReader(io.StringIO(out)))
    assert list(rows[0]) == ["hip", "ra_deg", "dec_deg", "vmag", "x", "y"]
    byhip = {int(r["hip"]): r for r in rows}
    assert set(ORION) <= set(byhip)
    assert not set(OUTSIDE) & set(byhip)
    assert 40 < len(rows) < 300
    # an independent hand-built TAN WCS: north up, east left, 71.46"/px, tangent at the centre
    w = WCS(naxis=2)
    w.wcs.ctype = ["RA---TAN", "DEC--TAN"]
    w.wcs.crval = [83.8, -5.4]
    w.wcs.crpix = [512.5, 512.5]
    scale = np.degrees(18e-3 / 51.957)
    w.wcs.cd = [[-scale, 0.0], [0.0, -scale]]  # +x west, +y south
    for hip in ORION:
        r = byhip[hip]
        x, y = w.all_world2pix(float(r["ra_deg"]), float(r["dec_deg"]), 0)
        assert float(r["x"]) == pytest.approx(float(x), abs=1e-3)
        assert float(r["y"]) == pytest.approx(float(y), abs=1e-3)
    # RA/Dec are the catalog positions moved to the epoch (~arcsec for these distant stars)
    i = int(np.searchsorted(hipparcos.ids, 24436))
    cat = SkyCoord(hipparcos.ra_rad[i], hipparcos.dec_rad[i], unit="rad")
    out_c = SkyCoord(float(byhip[24436]["ra_deg"]), float(byhip[24436]["dec_deg"]), unit="deg")
    assert cat.separation(out_c).to_value(u.arcsec) < 1.0
    # Rigel (west and south of the centre) lands right of and below the centre
    assert float(byhip[24436]["x"]) > 511.5 and float(byhip[24436]["y"]) > 511.5


def test_mag_limit_filters(run_cli):
    code, out, _ = run_cli("catalog", "--ra", 83.8, "--dec", -5.4, "--mag-limit", 2.5)
    rows = list(csv.DictReader(io.StringIO(out)))
    assert code == 0 and rows and all(float(r["vmag"]) <= 2.5 for r in rows)


def _bad_sensor(tmp_path, text):
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("toml,match", [
    ("pixel_pitch_um = -18\n", "pixel_pitch_um must be positive"),
    ("focal_length_mm = 0\n", "focal_length_mm must be positive"),
    ("focal_lenght_mm = 50\n", "unknown key 'focal_lenght_mm'"),
    ("adc_bits = 20\n", "adc_bits"),
    ("this is not toml", "not valid TOML"),
])
def test_invalid_sensor_toml(run_cli, tmp_path, toml, match):
    code, out, err = run_cli("catalog", "--ra", 10, "--dec", 10, "--sensor", _bad_sensor(tmp_path, toml))
    assert code == 2 and out == ""
    assert err.startswith("starsmear: error: ") and match in err and len(err.splitlines()) == 1


def test_missing_and_malformed_catalog(run_cli, tmp_path):
    code, _, err = run_cli("catalog", "--ra", 10, "--dec", 10, "--catalog", tmp_path / "none.csv")
    assert code == 2 and "catalog file not found" in err
    bad = tmp_path / "hip2.dat"
    bad.write_text("     1   5 0 1  0.0000159148\n")
    code, _, err = run_cli("catalog", "--ra", 10, "--dec", 10, "--catalog", bad)
    assert code == 2 and "line 1" in err and err.count("\n") == 1


def test_bad_options_exit_2_without_traceback(tmp_path):
    """A real subprocess: the user sees one line and no traceback."""
    env = dict(os.environ)
    for argv in (["catalog", "--ra", "x", "--dec", "1"], ["catalog", "--dec", "1"],
                 ["catalog", "--ra", "1", "--dec", "1", "--epoch", "yesterday"],
                 ["catalog", "--ra", "nan", "--dec", "1"], ["nosuchcommand"]):
        p = subprocess.run([sys.executable, "-m", "starsmear", *argv], capture_output=True,
                           text=True, env=env, cwd=tmp_path, timeout=120)
        assert p.returncode == 2, argv
        assert p.stderr.startswith("starsmear: error: "), p.stderr
        assert "Traceback" not in p.stderr and p.stderr.count("\n") == 1


def test_output_file_written_atomically(run_cli, tmp_path):
    out = tmp_path / "stars.csv"
    code, _, _ = run_cli("catalog", "--ra", 83.8, "--dec", -5.4, "-o", out)
    assert code == 0 and out.read_text().startswith("hip,ra_deg")
    assert [p.name for p in tmp_path.iterdir()] == ["stars.csv"]  # no temporary left over
    code, _, err = run_cli("catalog", "--ra", 83.8, "--dec", -5.4, "-o", tmp_path / "no" / "x.csv")
    assert code == 2 and "does not exist" in err
