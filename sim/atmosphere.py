"""A ground test's atmosphere: refraction, extinction and scintillation of every star.

A star sensor tested on the ground (the paper's data: a field test on the night of
2021-07-31, Shanghai) sees the sky through the air; in space (the default of
``render``) there is none.  Three effects, per star and frame:

* **Refraction** lifts every star towards the zenith by

      R(z) = (P / 1010 hPa) (283 K / T) (58.276" tan z - 0.0824" tan^3 z)

  (the two-term formula of Smart / the Astronomical Almanac, z the true zenith
  distance; within 1 % of astropy/ERFA down to 15 deg elevation, tested in
  tests/test_atmosphere.py).  R depends on the elevation, so the field is compressed
  anisotropically: along the vertical by dR/dz = A sec^2 z (1131 ppm at z = 60 deg)
  and across it by R / tan z (283 ppm).  The tracker's catalog does not know it.
* **Extinction**: flux x 10^(-0.4 k X), ``k`` in mag per airmass, X the airmass of
  Kasten & Young (1989).
* **Scintillation**: flux x a log-normal factor of relative rms (Young 1967)

      sigma_I = 0.09 D^(-2/3) X^1.75 exp(-h / 8000 m) / sqrt(2 T)

  with D the aperture in cm and T the exposure in s; independent per star (stars
  more than a few arcmin apart scintillate independently) and per frame.

The topocentric frame: east, north, up at the site.  ICRS -> ENU is taken from
astropy (AltAz without refraction) once per :class:`Atmosphere` at ``epoch``;
later instants rotate it about the celestial pole at the Earth's sidereal rate
(precise to far better than the refraction needs).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from ..core.conventions import DEFAULT_EPOCH
from ..core.errors import StarsmearError

__all__ = ["Site", "Atmosphere", "SHANGHAI", "refraction_rad", "airmass", "icrs_to_enu_matrix",
           "scintillation_rms", "EARTH_RATE_RAD_S"]

#: Earth's sidereal rotation rate (rad/s).
EARTH_RATE_RAD_S = 7.2921150e-5
_ARCSEC = math.pi / 180.0 / 3600.0


@dataclass(frozen=True, kw_only=True)
class Site:
    """Where the ground test is: geodetic position and the air at the sensor."""

    name: str
    lat_deg: float
    lon_deg: float
    height_m: float
    pressure_hpa: float
    temperature_c: float
    humidity: float = 0.8

    def __post_init__(self) -> None:
        if not -90 <= self.lat_deg <= 90:
            raise StarsmearError(f"site: latitude must lie in [-90, 90], got {self.lat_deg!r}")
        if not self.pressure_hpa >= 0 or not self.temperature_c > -100:
            raise StarsmearError("site: pressure must not be negative and temperature above -100 C")


#: The paper's institute (Shanghai Aerospace Control Technology Institute, Minhang,
#: Shanghai), a sea-level site: a July night's mean air of ~1004 hPa, 28 C, 80 % humidity.
SHANGHAI = Site(name="Shanghai (Minhang)", lat_deg=31.02, lon_deg=121.44, height_m=10.0,
                pressure_hpa=1004.0, temperature_c=28.0, humidity=0.8)


def refraction_rad(elevation_rad, pressure_hpa: float, temperature_c: float) -> np.ndarray:
    """Refraction R (rad) at true elevation ``elevation_rad`` (the formula of the module
    docstring; below 5 deg it is held at its 5 deg value: the formula is not meant there)."""
    z = np.pi / 2 - np.maximum(np.asarray(elevation_rad, dtype=float), math.radians(5.0))
    t = np.tan(z)
    scale = pressure_hpa / 1010.0 * 283.0 / (273.15 + temperature_c)
    return scale * (58.276 * t - 0.0824 * t ** 3) * _ARCSEC


def airmass(elevation_rad) -> np.ndarray:
    """Relative air mass of Kasten & Young (1989) at true elevation (rad)."""
    h = np.degrees(np.maximum(np.asarray(elevation_rad, dtype=float), 0.0))
    return 1.0 / (np.sin(np.radians(h)) + 0.50572 * (h + 6.07995) ** -1.6364)


def scintillation_rms(aperture_mm: float, exposure_s: float, x_airmass, height_m: float
                      ) -> np.ndarray:
    """Relative flux rms sigma_I of Young (1967) (see the module docstring)."""
    d_cm = aperture_mm / 10.0
    return (0.09 * d_cm ** (-2.0 / 3.0) * np.asarray(x_airmass, dtype=float) ** 1.75
            * math.exp(-height_m / 8000.0) / math.sqrt(2.0 * exposure_s))


@lru_cache(maxsize=16)
def icrs_to_enu_matrix(lat_deg: float, lon_deg: float, height_m: float, epoch: str) -> np.ndarray:
    """ICRS -> (east, north, up) rotation at ``epoch`` from astropy (no refraction)."""
    import warnings

    import astropy.units as u
    from astropy.coordinates import AltAz, EarthLocation, SkyCoord
    from astropy.time import Time
    from astropy.utils.exceptions import AstropyWarning
    from erfa import ErfaWarning

    loc = EarthLocation.from_geodetic(lon_deg * u.deg, lat_deg * u.deg, height_m * u.m)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ErfaWarning)
        warnings.simplefilter("ignore", AstropyWarning)
        c = SkyCoord(ra=[0.0, 90.0, 0.0] * u.deg, dec=[0.0, 0.0, 90.0] * u.deg, frame="icrs")
        aa = c.transform_to(AltAz(obstime=Time(epoch, scale="utc"), location=loc,
                                  pressure=0 * u.hPa))
    alt, az = aa.alt.rad, aa.az.rad  # az from north through east
    enu = np.stack([np.cos(alt) * np.sin(az), np.cos(alt) * np.cos(az), np.sin(alt)], axis=0)
    # columns are the images of the ICRS axes; the nearest rotation (aberration is ~20")
    U, _, Vt = np.linalg.svd(enu)
    return U @ Vt


@dataclass(frozen=True, kw_only=True)
class Atmosphere:
    """The air of a ground test (see the module docstring).

    Parameters
    ----------
    site : Site
    epoch : str
        ISO-8601 UTC instant of t = 0 (default: the paper's field-test night).
    refraction, scintillation : bool
        Switch each effect.
    extinction_mag_per_airmass : float
        V-band extinction coefficient k (0: none).  0.25 for a humid sea-level site.
    """

    site: Site = SHANGHAI
    epoch: str = DEFAULT_EPOCH
    refraction: bool = True
    scintillation: bool = True
    extinction_mag_per_airmass: float = 0.25
    _enu: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.extinction_mag_per_airmass >= 0:
            raise StarsmearError("atmosphere: extinction must not be negative")
        s = self.site
        object.__setattr__(self, "_enu", icrs_to_enu_matrix(s.lat_deg, s.lon_deg, s.height_m,
                                                      self.epoch))

    def icrs_to_enu(self, t_s: float = 0.0) -> np.ndarray:
        """ICRS -> ENU rotation ``t_s`` seconds after the epoch."""
        if not t_s:
            return self._enu
        lat = math.radians(self.site.lat_deg)
        pole = np.array([0.0, math.cos(lat), math.sin(lat)])  # celestial pole in ENU
        a = -EARTH_RATE_RAD_S * t_s  # the sky turns westwards: a rotation of -w t about the pole
        K = np.array([[0, -pole[2], pole[1]], [pole[2], 0, -pole[0]], [-pole[1], pole[0], 0]])
        R = np.eye(3) + math.sin(a) * K + (1 - math.cos(a)) * K @ K
        return R @ self._enu

    def elevation_rad(self, u_icrs: np.ndarray, t_s: float = 0.0) -> np.ndarray:
        """True elevation of ICRS unit vectors (n, 3)."""
        e = np.asarray(u_icrs, dtype=float).reshape(-1, 3) @ self.icrs_to_enu(t_s).T
        return np.arcsin(np.clip(e[:, 2], -1.0, 1.0))

    def apparent(self, u_icrs: np.ndarray, t_s: float = 0.0) -> np.ndarray:
        """The apparent (refracted) directions, in ICRS axes, of the unit vectors (n, 3)."""
        u = np.asarray(u_icrs, dtype=float).reshape(-1, 3)
        if not self.refraction or not len(u):
            return u
        M = self.icrs_to_enu(t_s)
        e = u @ M.T
        el = np.arcsin(np.clip(e[:, 2], -1.0, 1.0))
        R = refraction_rad(el, self.site.pressure_hpa, self.site.temperature_c)
        up = np.array([0.0, 0.0, 1.0])
        perp = up - e[:, 2:3] * e
        norm = np.linalg.norm(perp, axis=1, keepdims=True)
        perp = np.divide(perp, norm, out=np.zeros_like(perp), where=norm > 1e-12)
        moved = e * np.cos(R)[:, None] + perp * np.sin(R)[:, None]
        return moved @ M  # ENU -> ICRS

    def flux_factor(self, u_icrs: np.ndarray, *, aperture_mm: float, exposure_s: float,
                    rng: np.random.Generator | None, t_s: float = 0.0) -> np.ndarray:
        """Extinction x scintillation factor of each star's flux (a fresh draw per call)."""
        el = self.elevation_rad(u_icrs, t_s)
        X = airmass(el)
        f = 10.0 ** (-0.4 * self.extinction_mag_per_airmass * X)
        if self.scintillation and rng is not None and len(el):
            s = scintillation_rms(aperture_mm, exposure_s, X, self.site.height_m)
            s_ln = np.sqrt(np.log1p(s * s))
            f = f * np.exp(s_ln * rng.standard_normal(len(el)) - s_ln * s_ln / 2)
        return np.where(el > 0, f, 0.0)
