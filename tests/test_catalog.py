"""Catalog: parsing, photometry, proper motion vs astropy, field queries, user files."""

from __future__ import annotations

import numpy as np
import pytest
from astropy import units as u
from astropy.coordinates import SkyCoord
from astropy.time import Time

from starsmear.catalog.hipparcos import hipparcos_path, load_hipparcos, parse_hip2
from starsmear.catalog.photometry import teff_from_bv
from starsmear.catalog.user import read_user_catalog
from starsmear.core.errors import StarsmearError
from starsmear.core.units import unit_to_radec
from starsmear.sim.attitude import attitude_from_radec_roll
from starsmear.sim.camera import project
from starsmear.sim.field import stars_in_field
from starsmear.sim.sensor import Sensor

EPOCH = "2021-07-31T16:00:00"


def test_hipparcos_has_all_stars_and_cache_round_trips(hipparcos):
    assert len(hipparcos) == 117955
    again = load_hipparcos()  # second load comes from the .npz cache
    for f in ("ids", "ra_rad", "dec_rad", "pmra_mas_yr", "pmdec_mas_yr", "vmag", "b_v"):
        assert np.array_equal(getattr(again, f), getattr(hipparcos, f))
    nocache = load_hipparcos(use_cache=False)
    assert np.array_equal(nocache.vmag, hipparcos.vmag)


# Johnson V of bright, constant stars (Hoffleit & Warren, Bright Star Catalogue, 5th ed.)
BSC_V = {69673: -0.04, 21421: 0.85, 97649: 0.77, 37279: 0.38, 102098: 1.25, 25336: 1.64,
         11767: 2.02, 65474: 0.98, 80763: 0.96, 113368: 1.16}


def test_v_from_hp_matches_bright_star_catalogue(hipparcos):
    """Bessell (2000) V from Hp agrees with BSC V to 0.1 mag (variables, saturation aside)."""
    idx = np.searchsorted(hipparcos.ids, list(BSC_V))
    ours = hipparcos.vmag[idx]
    ref = np.array(list(BSC_V.values()))
    assert np.max(np.abs(ours - ref)) < 0.1
    assert abs(np.mean(ours - ref)) < 0.05


def test_teff_from_bv_ballesteros():
    # the Sun: B-V = 0.65 -> 5778 K within 1 %; hotter for bluer stars
    assert teff_from_bv(0.65) == pytest.approx(5778, rel=0.01)
    t = teff_from_bv(np.array([-0.3, 0.0, 0.65, 1.5]))
    assert np.all(np.diff(t) < 0) and t[1] == pytest.approx(10_000, rel=0.08)


def _hip2_row(hip: int) -> list[str]:
    with open(hipparcos_path()) as fh:
        for line in fh:
            if int(line[:6]) == hip:
                return line.split()
    raise KeyError(hip)


@pytest.mark.parametrize("hip", [87937, 57939, 54035, 439, 19849])
def test_proper_motion_matches_astropy_apply_space_motion(hipparcos, hip):
    """Barnard's star and other fast movers, J1991.25 -> 2021.58, within 1 mas."""
    row = _hip2_row(hip)
    plx = float(row[6])
    i = int(np.searchsorted(hipparcos.ids, hip))
    ours = hipparcos.unit_vectors_at(EPOCH, np.array([i]))[0]
    c = SkyCoord(ra=hipparcos.ra_rad[i] * u.rad, dec=hipparcos.dec_rad[i] * u.rad,
                 distance=(1000.0 / plx) * u.pc, pm_ra_cosdec=hipparcos.pmra_mas_yr[i] * u.mas / u.yr,
                 pm_dec=hipparcos.pmdec_mas_yr[i] * u.mas / u.yr, radial_velocity=0 * u.km / u.s,
                 obstime=Time(1991.25, format="jyear", scale="tt"), frame="icrs")
    moved = c.apply_space_motion(new_obstime=Time(EPOCH, scale="utc"))
    ra, dec = unit_to_radec(ours)
    sep = SkyCoord(ra, dec, unit="rad").separation(moved).to_value(u.mas)
    assert sep < 1.0
    # and it really moved: Barnard's star by ~5 arcmin
    if hip == 87937:
        assert c.separation(moved).arcsec > 250


def test_default_epoch_julian_year_is_astropys():
    from astropy.time import Time

    from starsmear.catalog.stars import DEFAULT_EPOCH_JYEAR_TT, julian_year_tt
    from starsmear.core.conventions import DEFAULT_EPOCH

    ref = Time(DEFAULT_EPOCH, format="isot", scale="utc").tt.jyear
    assert abs(DEFAULT_EPOCH_JYEAR_TT - ref) < 1e-12  # 30 us
    assert julian_year_tt(DEFAULT_EPOCH) == DEFAULT_EPOCH_JYEAR_TT
    # another epoch still goes through astropy: 2021-07-31T16:00:10 is 10 s later in TT too
    later = julian_year_tt("2021-07-31T16:00:10")
    assert abs((later - DEFAULT_EPOCH_JYEAR_TT) * 365.25 * 86400 - 10.0) < 1e-4


def test_field_query_is_complete_against_brute_force(hipparcos):
    sensor = Sensor()
    rng = np.random.default_rng(7)  # fixed seed: a handful of random pointings
    for _ in range(4):
        ra, dec, roll = rng.uniform(0, 360), np.degrees(np.arcsin(rng.uniform(-1, 1))), rng.uniform(0, 360)
        C = attitude_from_radec_roll(np.radians(ra), np.radians(dec), np.radians(roll))
        f = stars_in_field(hipparcos, C, sensor, epoch=EPOCH, margin_px=0.0)
        allu = hipparcos.unit_vectors_at(EPOCH)
        x, y = project(sensor, allu @ C.T)
        with np.errstate(invalid="ignore"):
            on = (x >= -0.5) & (x <= 1023.5) & (y >= -0.5) & (y <= 1023.5)
        assert set(np.flatnonzero(on)) == set(f.index)


def test_guide_star_counts_are_plausible(hipparcos):
    """A 20 x 20 deg field holds tens of V <= 6.38 stars (the BSC has ~9,100 to V 6.5)."""
    sensor = Sensor()
    rng = np.random.default_rng(11)  # fixed seed: 40 random pointings
    counts = []
    for _ in range(40):
        ra, dec = rng.uniform(0, 2 * np.pi), np.arcsin(rng.uniform(-1, 1))
        C = attitude_from_radec_roll(ra, dec, 0.0)
        f = stars_in_field(hipparcos, C, sensor, epoch=EPOCH, margin_px=0.0, max_vmag=6.38)
        counts.append(len(f))
    total = int(np.sum((hipparcos.vmag <= 6.38) & (hipparcos.vmag >= -0.62)))
    assert 7000 < total < 9000
    # expected count per field = total x solid angle of the square field / 4 pi (~76)
    omega = 4 * np.arcsin(np.sin(sensor.half_fov_x_rad) ** 2)
    expected = total * omega / (4 * np.pi)
    assert 0.7 * expected < np.mean(counts) < 1.3 * expected
    assert min(counts) >= 5 and max(counts) < 300


def test_user_catalog_csv_and_ecsv(tmp_path):
    p = tmp_path / "stars.csv"
    p.write_text("id,ra,dec,vmag,b_v,pmra\n1,83.8,-5.4,3.0,0.1,100\n2,84.0,-5.0,5.5,,\n")
    t = read_user_catalog(p)
    assert list(t.ids) == [1, 2] and t.b_v[1] == pytest.approx(0.65) and t.pmra_mas_yr[1] == 0
    assert t.epoch_jyear == 2000.0
    e = tmp_path / "stars.ecsv"
    from astropy.table import Table

    tab = Table({"ra": [10.0], "dec": [20.0], "vmag": [4.0]}, meta={"epoch": 2016.0})
    tab.write(e, format="ascii.ecsv")
    t2 = read_user_catalog(e)
    assert t2.epoch_jyear == 2016.0 and t2.ra_rad[0] == pytest.approx(np.radians(10.0))


@pytest.mark.parametrize("text,match", [
    ("ra,dec\n1,2\n", "missing column"),
    ("ra,dec,vmag\n1,2,x\n", "row 1: column vmag"),
    ("ra,dec,vmag\n1,95,3\n", "outside"),
])
def test_user_catalog_bad_input(tmp_path, text, match):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(StarsmearError, match=match):
        read_user_catalog(p)


def test_malformed_hip2_row_names_the_line(tmp_path):
    src = open(hipparcos_path()).readlines()[:3]
    src[1] = src[1].replace("0.0000662767", "0.00006x2767")
    p = tmp_path / "hip2.dat"
    p.write_text("".join(src))
    with pytest.raises(StarsmearError, match="line 2"):
        parse_hip2(p)


def test_default_catalog_is_read_once_and_shared(hipparcos):
    """load_catalog() of the default is one shared table per process (scenes, sweeps, the
    pattern database's key, the solver), with Hipparcos-2's content."""
    from starsmear.catalog.load import load_catalog

    a = load_catalog()
    assert load_catalog() is a
    np.testing.assert_array_equal(a.ids, hipparcos.ids)
    np.testing.assert_array_equal(a.ra_rad, hipparcos.ra_rad)
