"""The ground test's atmosphere against independent references: astropy/ERFA for the
elevation and the refraction, Young's (1967) published example for scintillation,
Kasten & Young's table for the air mass; and the twin's stage and pointing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from starsmear.core.units import radec_to_unit
from starsmear.sim.atmosphere import (
    SHANGHAI,
    Atmosphere,
    airmass,
    refraction_rad,
    scintillation_rms,
)

ARCSEC = math.pi / 180 / 3600


@pytest.fixture(scope="module")
def sky():
    """200 stars of the paper's night in astropy's AltAz, without and with refraction."""
    import astropy.units as u
    from astropy.coordinates import AltAz, EarthLocation, SkyCoord
    from astropy.time import Time

    rng = np.random.default_rng(1)
    ra, dec = rng.uniform(0, 360, 200), np.degrees(np.arcsin(rng.uniform(-0.5, 1, 200)))
    loc = EarthLocation.from_geodetic(SHANGHAI.lon_deg * u.deg, SHANGHAI.lat_deg * u.deg,
                                      SHANGHAI.height_m * u.m)
    frame = dict(obstime=Time("2021-07-31T16:00:00", scale="utc"), location=loc,
                 obswl=0.55 * u.micron)
    c = SkyCoord(ra=ra * u.deg, dec=dec * u.deg)
    dry = c.transform_to(AltAz(pressure=0 * u.hPa, **frame))
    wet = c.transform_to(AltAz(pressure=SHANGHAI.pressure_hpa * u.hPa,
                               temperature=SHANGHAI.temperature_c * u.deg_C,
                               relative_humidity=SHANGHAI.humidity, **frame))
    return radec_to_unit(np.radians(ra), np.radians(dec)), dry.alt.deg, wet.alt.deg


def test_elevation_matches_astropy(sky):
    u, alt, _ = sky
    el = np.degrees(Atmosphere().elevation_rad(u))
    assert np.max(np.abs(el - alt)) * 3600 < 30.0  # arcsec (the rotation drops aberration)


def test_refraction_matches_astropy_erfa(sky):
    """Our two-term formula and the apparent directions vs astropy's AltAz with the site's
    air (ERFA's refco model, an independent implementation): within 1.5 % above 15 deg."""
    u, alt, alt_wet = sky
    m = alt > 15
    r_astropy = (alt_wet - alt)[m] * 3600
    r_ours = refraction_rad(np.radians(alt[m]), SHANGHAI.pressure_hpa,
                            SHANGHAI.temperature_c) / ARCSEC
    assert np.max(np.abs(r_ours / r_astropy - 1)) < 0.015
    atm = Atmosphere()
    lift = np.degrees(atm.elevation_rad(atm.apparent(u)) - atm.elevation_rad(u))[m] * 3600
    assert np.max(np.abs(lift / r_astropy - 1)) < 0.015


def test_refraction_is_anisotropic_at_60_deg():
    """At z = 60 deg the field is compressed by dR/dz along the vertical and by R / tan z
    across it (the issue's 1131 / 283 ppm at standard air)."""
    z, h = math.radians(60), 1e-4
    R = lambda zz: refraction_rad(math.pi / 2 - zz, 1010.0, 10.0)  # noqa: E731
    vertical = (R(z + h) - R(z - h)) / (2 * h)
    across = R(z) / math.tan(z)
    assert vertical * 1e6 == pytest.approx(1131, rel=0.02)
    assert across * 1e6 == pytest.approx(283, rel=0.02)


def test_airmass_kasten_young_table():
    # Kasten & Young (1989): 1.000 at the zenith, 1.995 at 60 deg, 5.60 at 80 deg, ~38 at 90
    assert airmass(math.radians(90)) == pytest.approx(1.0, abs=1e-3)
    assert airmass(math.radians(30)) == pytest.approx(1.995, abs=0.01)
    assert airmass(math.radians(10)) == pytest.approx(5.60, abs=0.05)
    assert airmass(0.0) == pytest.approx(38.1, rel=0.01)


def test_scintillation_young_formula():
    """sigma = 0.09 D^-2/3 X^1.75 exp(-h/8000) (2T)^-1/2: a 10 cm telescope at the zenith,
    sea level, 1/2 s: 0.09 / 10^(2/3) = 0.0194; the paper's 37 mm at the zenith in 86 ms:
    0.0906 (by hand: 0.09 x 0.4174 / 0.4147), x 2^1.75 = 3.36 at X = 2."""
    assert scintillation_rms(100.0, 0.5, 1.0, 0.0) == pytest.approx(0.01939, rel=1e-3)
    assert scintillation_rms(37.1, 0.086, 1.0, 0.0) == pytest.approx(0.0906, rel=2e-3)
    assert scintillation_rms(37.1, 0.086, 2.0, 0.0) == pytest.approx(0.0906 * 3.3636, rel=2e-3)


def test_flux_factor_mean_and_rms():
    """Extinction 10^(-0.4 k X) times a log-normal of mean 1 and rms sigma_I."""
    atm = Atmosphere(extinction_mag_per_airmass=0.25)
    u = atm.apparent(np.array([[0.0, 0.0, 1.0]]))  # any direction above the horizon will do
    M = atm.icrs_to_enu()
    up = np.array([0.0, 0.5, math.sqrt(0.75)]) @ M  # elevation 60 deg
    u = np.repeat(up[None], 20000, axis=0)
    f = atm.flux_factor(u, aperture_mm=37.1, exposure_s=0.05, rng=np.random.default_rng(0))
    X = float(airmass(math.radians(60)))
    ext = 10 ** (-0.4 * 0.25 * X)
    s = float(scintillation_rms(37.1, 0.05, X, SHANGHAI.height_m))
    assert np.mean(f) == pytest.approx(ext, rel=0.01)
    assert np.std(f) / ext == pytest.approx(s, rel=0.03)
    still = Atmosphere(scintillation=False).flux_factor(u[:3], aperture_mm=37.1, exposure_s=0.05,
                                                        rng=np.random.default_rng(0))
    assert np.allclose(still, ext)


def test_twin_pointing_and_sweep_along_the_horizon():
    from starsmear.experiments.twin import check_atmosphere, twin_attitude
    from starsmear.sim.attitude import AngularMotion, propagate

    table = check_atmosphere({"elevation_deg": 30.0, "azimuth_deg": 180.0})
    w = math.radians(3.1) * np.array([math.cos(math.radians(30)), math.sin(math.radians(30)), 0])
    t_mid = 4.95
    C0 = twin_attitude(table, w, t_mid)
    atm = Atmosphere()
    motion = AngularMotion.constant(w)
    b = lambda t: propagate(C0, motion, t)[2]  # noqa: E731  (boresight in ICRS)
    el = lambda t: math.degrees(float(atm.elevation_rad(b(t)[None], t)[0]))  # noqa: E731
    assert el(t_mid) == pytest.approx(30.0, abs=0.01)
    # moving along the horizon at mid-sequence: the elevation is stationary there
    assert abs(el(t_mid + 0.5) - el(t_mid - 0.5)) < 0.02
    assert el(0.0) < 30.0 and el(2 * t_mid) < 30.0


def test_atmosphere_stage_moves_stars_up_and_keeps_other_draws():
    """The stage refracts the scene's stars towards the zenith by R(z), leaves the guide
    stars' catalog directions alone, and draws from a child stream."""
    import dataclasses

    from starsmear.experiments.grid import Grid
    from starsmear.experiments.runner import frame_input
    from starsmear.pipeline import stages as st
    from starsmear.pipeline.ground import AtmosphereStage

    g = Grid(rates_deg_s=(1.0,), exposures_ms=(50.0,), methods=("simple",), frames=3,
             atmosphere={"elevation_deg": 40.0})
    cond = g.conditions()[0]
    data = frame_input(g, cond, 1)
    atm = Atmosphere()
    out = st.Pipeline([st.GuideSelection(), AtmosphereStage(atm)]).run(data)
    u0, u1 = data.scene.stars.u_icrs, out.scene.stars.u_icrs
    t = 1 * data.frame_interval_s
    lift = atm.elevation_rad(u1, t) - atm.elevation_rad(u0, t)
    expect = refraction_rad(atm.elevation_rad(u0, t), SHANGHAI.pressure_hpa,
                            SHANGHAI.temperature_c)
    above = atm.elevation_rad(u0, t) > math.radians(15)
    assert np.allclose(lift[above], expect[above], rtol=1e-6, atol=1e-9)
    assert np.array_equal(out.guide.u_icrs, u0[out.guide.rows])  # the catalog's directions
    a = dataclasses.replace(data, rng=np.random.default_rng(5))
    b = dataclasses.replace(data, rng=np.random.default_rng(5))
    AtmosphereStage(atm).run(a)
    assert a.rng.random() == b.rng.random()  # the frame's own stream is untouched
