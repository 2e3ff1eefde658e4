"""Angle units and sky directions: the conversions every layer shares.

Unit vectors are ICRS (or sensor-frame) directions as ``(..., 3)`` arrays;
angles are radians unless a name says otherwise (house convention: the unit is
in the name of every quantity that is not in radians).
"""

from __future__ import annotations

import numpy as np

__all__ = ["RAD_TO_ARCSEC", "ARCSEC_TO_RAD", "radec_to_unit", "unit_to_radec"]

#: Radians to arcseconds.
RAD_TO_ARCSEC = 180.0 / np.pi * 3600.0
#: Arcseconds to radians.
ARCSEC_TO_RAD = 1.0 / RAD_TO_ARCSEC


def radec_to_unit(ra_rad, dec_rad) -> np.ndarray:
    """Unit vectors (..., 3) of ICRS directions given in radians."""
    ra = np.asarray(ra_rad, dtype=float)
    dec = np.asarray(dec_rad, dtype=float)
    cd = np.cos(dec)
    return np.stack([cd * np.cos(ra), cd * np.sin(ra), np.sin(dec)], axis=-1)


def unit_to_radec(v) -> tuple[np.ndarray, np.ndarray]:
    """RA in [0, 2 pi) and Dec (radians) of vectors (..., 3)."""
    v = np.asarray(v, dtype=float)
    ra = np.mod(np.arctan2(v[..., 1], v[..., 0]), 2 * np.pi)
    dec = np.arctan2(v[..., 2], np.hypot(v[..., 0], v[..., 1]))
    return ra, dec
