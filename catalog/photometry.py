"""Photometric conversions of catalog stars.

* Johnson V from the Hipparcos Hp magnitude and B-V: Bessell (2000), PASP
  112:961, Table 2 ("relation between BT-VT and Hipparcos/Tycho data for B-G
  main-sequence stars and K-M giants").  The table is tabulated against
  BT-VT; its del(B-V) column gives the Johnson B-V = (BT-VT) + del(B-V) of
  each row, so V - Hp is interpolated (linearly, between the 0.05 mag rows)
  against Johnson B-V.  Outside the table (-0.22 < B-V < 1.66) the end values
  are held.
* Effective temperature from B-V: Ballesteros (2012), EPL 97:34008, eq (14):
  T = 4600 K [1 / (0.92 (B-V) + 1.7) + 1 / (0.92 (B-V) + 0.62)].
"""

from __future__ import annotations

import numpy as np

__all__ = ["v_from_hp", "teff_from_bv"]

# Bessell (2000) Table 2, in millimag: BT-VT, del(B-V), V-Hp
_BESSELL_T2 = np.array([
    (-250, 31, 66), (-200, 21, 51), (-150, 11, 36), (-100, 5, 21), (-50, 2, 6),
    (0, -5, -11), (50, -10, -25), (100, -17, -38), (150, -20, -48), (200, -21, -58),
    (250, -23, -69), (300, -25, -79), (350, -25, -87), (400, -26, -94), (450, -30, -101),
    (500, -35, -108), (550, -45, -114), (600, -51, -120), (650, -60, -127), (700, -68, -131),
    (750, -76, -134), (800, -85, -137), (850, -94, -142), (900, -104, -147), (950, -113, -151),
    (1000, -122, -155), (1050, -131, -158), (1100, -142, -157), (1150, -154, -160),
    (1200, -166, -162), (1250, -178, -164), (1300, -189, -166), (1350, -199, -166),
    (1400, -210, -165), (1450, -222, -164), (1500, -234, -161), (1550, -245, -157),
    (1600, -256, -153), (1650, -266, -148), (1700, -277, -143), (1750, -288, -137),
    (1800, -299, -131), (1850, -309, -125), (1900, -320, -119), (1950, -331, -112),
    (2000, -342, -106),
], dtype=float) * 1e-3

_BV_JOHNSON = _BESSELL_T2[:, 0] + _BESSELL_T2[:, 1]
_V_MINUS_HP = _BESSELL_T2[:, 2]


def v_from_hp(hp, b_v) -> np.ndarray:
    """Johnson V from Hipparcos Hp and Johnson B-V (Bessell 2000, Table 2)."""
    return np.asarray(hp, dtype=float) + np.interp(np.asarray(b_v, dtype=float),
                                                   _BV_JOHNSON, _V_MINUS_HP)


def teff_from_bv(b_v) -> np.ndarray:
    """Effective temperature (K) from B-V (Ballesteros 2012).

    B-V is clipped to [-0.4, 2.5], where the formula stays physical.
    """
    bv = np.clip(np.asarray(b_v, dtype=float), -0.4, 2.5)
    return 4600.0 * (1.0 / (0.92 * bv + 1.7) + 1.0 / (0.92 * bv + 0.62))
