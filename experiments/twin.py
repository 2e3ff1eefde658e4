"""The field test's set-up: where the sensor looks from the ground, and the air it looks through.

A grid's ``[atmosphere]`` table (empty: a sensor in space, pointing drawn from the seed):

.. code-block:: toml

    [atmosphere]
    air = true                   # false: the same pointing, no atmosphere (ablation)
    elevation_deg = 30           # boresight at REFERENCE_FRAME, true elevation ...
    azimuth_deg = 180            # ... and azimuth (from north through east)
    refraction = true
    scintillation = true
    extinction_mag_per_airmass = 0.25

The pointing holds at :data:`REFERENCE_FRAME` (the middle of the paper's 100-frame
sequences), whatever the number of frames, so that frame k is the same in a short run and
a long one.  The site is :data:`sim.atmosphere.SHANGHAI` and t = 0 the paper's field-test night
(:data:`core.conventions.DEFAULT_EPOCH`).  The turntable's rate axis lies in the
sensor's x-y plane (as every grid's); the roll is chosen so that at the reference frame
the boresight moves along the horizon (towards increasing azimuth), as a turntable turning
about the local vertical moves it: the elevation then falls by at most a few degrees
at the ends of the sweep.
"""

from __future__ import annotations

import math

import numpy as np

from ..core.conventions import DEFAULT_EPOCH
from ..core.errors import StarsmearError

__all__ = ["REFERENCE_FRAME", "ATMOSPHERE_KEYS", "check_atmosphere", "make_atmosphere", "twin_attitude"]

#: the frame (counted from 0, fractional) at which the boresight is at the table's elevation
#: and azimuth: the middle of the paper's 100 frames
REFERENCE_FRAME = 49.5

#: keys of a grid's [atmosphere] table, with their defaults
ATMOSPHERE_KEYS = {"air": True, "elevation_deg": 30.0, "azimuth_deg": 180.0,
                   "refraction": True, "scintillation": True,
                   "extinction_mag_per_airmass": 0.25}


def check_atmosphere(table: dict) -> dict:
    """The table with its defaults filled in; unknown keys and bad values are errors."""
    if not isinstance(table, dict):
        raise StarsmearError(f"grid: atmosphere must be a table, got {table!r}")
    if not table:
        return {}
    unknown = sorted(set(table) - set(ATMOSPHERE_KEYS))
    if unknown:
        raise StarsmearError(f"grid [atmosphere]: unknown key(s) {unknown}; known: "
                             f"{sorted(ATMOSPHERE_KEYS)}")
    out = {**ATMOSPHERE_KEYS, **table}
    for k in ("air", "refraction", "scintillation"):
        if not isinstance(out[k], bool):
            raise StarsmearError(f"grid [atmosphere]: {k} must be true or false")
    for k in ("elevation_deg", "azimuth_deg", "extinction_mag_per_airmass"):
        v = out[k]
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise StarsmearError(f"grid [atmosphere]: {k} must be a finite number")
    if not 15.0 <= out["elevation_deg"] <= 90.0:
        raise StarsmearError("grid [atmosphere]: elevation_deg must lie in [15, 90] (the sky "
                             "of a ground test)")
    if out["extinction_mag_per_airmass"] < 0:
        raise StarsmearError("grid [atmosphere]: extinction_mag_per_airmass must not be negative")
    return out


def make_atmosphere(table: dict):
    """The :class:`sim.atmosphere.Atmosphere` of a checked table, or None (no air)."""
    if not table or not table["air"]:
        return None
    from ..sim.atmosphere import Atmosphere

    return Atmosphere(epoch=DEFAULT_EPOCH, refraction=table["refraction"],
                      scintillation=table["scintillation"],
                      extinction_mag_per_airmass=float(table["extinction_mag_per_airmass"]))


def twin_attitude(table: dict, omega_rad_s: np.ndarray, t_mid_s: float) -> np.ndarray:
    """Frame 0's attitude (ICRS -> sensor) of the field test (see the module docstring)."""
    from ..sim.atmosphere import SHANGHAI, icrs_to_enu_matrix
    from ..sim.attitude import AngularMotion, attitude_from_radec_roll, propagate

    s = SHANGHAI
    M = icrs_to_enu_matrix(s.lat_deg, s.lon_deg, s.height_m, DEFAULT_EPOCH)
    el, az = math.radians(table["elevation_deg"]), math.radians(table["azimuth_deg"])
    b_enu = np.array([math.cos(el) * math.sin(az), math.cos(el) * math.cos(az), math.sin(el)])
    b = b_enu @ M  # ICRS
    ra, dec = math.atan2(b[1], b[0]), math.asin(max(-1.0, min(1.0, b[2])))
    east = np.array([math.cos(az), -math.sin(az), 0.0]) @ M  # increasing azimuth, ICRS
    up = np.array([0.0, 0.0, 1.0]) @ M
    motion = AngularMotion.constant(np.asarray(omega_rad_s, dtype=float))
    if not np.any(motion.rate_rad_s):
        return attitude_from_radec_roll(ra, dec, 0.0)

    def heading(roll: float) -> float:
        C = attitude_from_radec_roll(ra, dec, roll)
        b1 = propagate(C, motion, 1e-3)[2]  # boresight 1 ms later (ICRS)
        d = b1 - b
        return math.atan2(float(d @ up), float(d @ east))  # 0: along increasing azimuth

    roll = -heading(0.0)
    for _ in range(3):  # the sign convention of roll does not matter: iterate to zero
        h = heading(roll)
        if abs(h) < 1e-9:
            break
        roll = roll - h if abs(heading(roll - h)) < abs(h) else roll + h
    C_mid = attitude_from_radec_roll(ra, dec, roll)
    return propagate(C_mid, motion, -t_mid_s)
