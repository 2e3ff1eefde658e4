"""A table of catalog stars and their propagation to an observation epoch."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from ..core.conventions import DEFAULT_EPOCH
from ..core.errors import StarsmearError
from ..core.units import radec_to_unit
from .photometry import teff_from_bv

if TYPE_CHECKING:
    from astropy.time import Time

log = logging.getLogger(__name__)

__all__ = ["StarTable", "julian_year_tt", "utc_time", "DEFAULT_EPOCH", "DEFAULT_EPOCH_JYEAR_TT", "JULIAN_YEAR_S",
           "MAS_TO_RAD"]

#: Its Julian year in TT (astropy ``Time(DEFAULT_EPOCH, scale="utc").tt.jyear``; a test
#: checks it): the sweeps' frames need no astropy import (0.2-0.4 s per process).
DEFAULT_EPOCH_JYEAR_TT = 2021.5801984049483
#: Seconds (TT) in a Julian year.
JULIAN_YEAR_S = 365.25 * 86400.0
MAS_TO_RAD = np.pi / (180.0 * 3600.0 * 1000.0)


def julian_year_tt(epoch: str | float | Time) -> float:
    """A Julian epoch (TT) from an ISO-8601 UTC string, a Time, or a number (Julian year)."""
    if isinstance(epoch, int | float):
        return float(epoch)
    from astropy.time import Time  # not at import: 0.2 s that a sweep's workers need not pay

    if isinstance(epoch, Time):
        return float(epoch.tt.jyear)
    return float(utc_time(epoch).tt.jyear)


def utc_time(epoch: str):
    """An astropy Time of an ISO-8601 UTC string.

    ERFA's "dubious year" warnings (an epoch past the leap-second table,
    whose UTC - TT offset is then extrapolated) become one log warning per
    epoch instead of raw warning lines.
    """
    import warnings

    from astropy.time import Time
    from erfa import ErfaWarning

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ErfaWarning)
        try:
            t = Time(epoch, format="isot", scale="utc")
            t.tt  # noqa: B018 - the UTC -> TT conversion is where ERFA warns
        except ValueError:
            raise StarsmearError(
                f"epoch {epoch!r} is not an ISO-8601 UTC time such as 2021-07-31T16:00:00"
            ) from None
    if any(issubclass(w.category, ErfaWarning) for w in caught) and epoch not in _WARNED:
        _WARNED.add(epoch)
        log.warning("epoch %s is outside the leap-second table: its UTC - TT offset is "
                    "extrapolated", epoch)
    return t


_WARNED: set = set()


@dataclass(frozen=True, eq=False)
class StarTable:
    """Catalog stars as equal-length arrays.

    Attributes
    ----------
    ids : (n,) int64
        Catalog identifiers (HIP numbers for Hipparcos).
    ra_rad, dec_rad : (n,) float64
        ICRS position at ``epoch_jyear``.
    pmra_mas_yr : (n,) float64
        Proper motion in RA, mu_alpha* = mu_alpha cos(dec).
    pmdec_mas_yr : (n,) float64
        Proper motion in Dec.
    vmag : (n,) float64
        Johnson V.
    b_v : (n,) float64
        Johnson B-V (0.65, a solar colour, where unknown).
    epoch_jyear : float
        Epoch of the positions (Julian year, TT); J1991.25 for Hipparcos.
    """

    ids: np.ndarray
    ra_rad: np.ndarray
    dec_rad: np.ndarray
    pmra_mas_yr: np.ndarray
    pmdec_mas_yr: np.ndarray
    vmag: np.ndarray
    b_v: np.ndarray
    epoch_jyear: float
    name: str = "catalog"

    def __post_init__(self) -> None:
        n = len(self.ids)
        for f in ("ra_rad", "dec_rad", "pmra_mas_yr", "pmdec_mas_yr", "vmag", "b_v"):
            if len(getattr(self, f)) != n:
                raise ValueError(f"StarTable.{f} has the wrong length")

    def __len__(self) -> int:
        return len(self.ids)

    @cached_property
    def teff_k(self) -> np.ndarray:
        """Effective temperature from B-V (Ballesteros 2012)."""
        return teff_from_bv(self.b_v)

    def subset(self, index) -> StarTable:
        return StarTable(ids=self.ids[index], ra_rad=self.ra_rad[index],
                         dec_rad=self.dec_rad[index], pmra_mas_yr=self.pmra_mas_yr[index],
                         pmdec_mas_yr=self.pmdec_mas_yr[index], vmag=self.vmag[index],
                         b_v=self.b_v[index], epoch_jyear=self.epoch_jyear, name=self.name)

    @cached_property
    def max_proper_motion_mas_yr(self) -> float:
        """The largest total proper motion of the table (computed once)."""
        return float(np.hypot(self.pmra_mas_yr, self.pmdec_mas_yr).max()) if len(self) else 0.0

    @cached_property
    def _id_order(self) -> np.ndarray:
        return np.argsort(self.ids, kind="stable")

    def rows_of(self, ids) -> np.ndarray:
        """Row indices of the catalog ids ``ids`` (each must be in the table; the sort
        behind the lookup is computed once)."""
        order = self._id_order
        return order[np.searchsorted(self.ids[order], np.asarray(ids, dtype=np.int64))]

    @cached_property
    def unit_vectors(self) -> np.ndarray:
        """(n, 3) ICRS unit vectors at the catalog epoch."""
        return radec_to_unit(self.ra_rad, self.dec_rad)

    def unit_vectors_at(self, epoch, index=None) -> np.ndarray:
        """(n, 3) ICRS unit vectors propagated to ``epoch`` with proper motion.

        The star moves on a straight line in space with zero radial velocity,
        u(t) = normalise(u0 + dt (mu_a* p + mu_d q)), with p, q the local east
        and north unit vectors: the rigorous model (ESA 1997, Vol. 1, 1.5.5)
        with the radial velocity set to zero, which makes it independent of
        the parallax.
        """
        sel = slice(None) if index is None else index
        dt = julian_year_tt(epoch) - self.epoch_jyear
        u = self.unit_vectors[sel] + dt * self.proper_motion_vectors[sel]
        return u / np.linalg.norm(u, axis=-1, keepdims=True)

    @cached_property
    def proper_motion_vectors(self) -> np.ndarray:
        """(n, 3) rad/yr: mu_a* p + mu_d q of :meth:`unit_vectors_at`, once per catalog."""
        ra, dec = self.ra_rad, self.dec_rad
        sa, ca, sd, cd = np.sin(ra), np.cos(ra), np.sin(dec), np.cos(dec)
        p = np.stack([-sa, ca, np.zeros_like(ra)], axis=-1)
        q = np.stack([-sd * ca, -sd * sa, cd], axis=-1)
        return (self.pmra_mas_yr[:, None] * p + self.pmdec_mas_yr[:, None] * q) * MAS_TO_RAD


def _kdtree(table: StarTable):
    from scipy.spatial import cKDTree

    tree = table.__dict__.get("_kdtree")
    if tree is None:
        tree = cKDTree(table.unit_vectors)
        object.__setattr__(table, "_kdtree", tree)
    return tree


def cone_search(table: StarTable, axis, radius_rad: float, *, epoch=None) -> np.ndarray:
    """Indices of the stars within ``radius_rad`` of ``axis`` (ICRS unit vector).

    With ``epoch``, the search radius is widened by the largest proper-motion
    displacement so that no star that moves into the cone is missed (the
    caller tests the propagated positions).
    """
    pad = 0.0
    if epoch is not None and len(table):
        dt = abs(julian_year_tt(epoch) - table.epoch_jyear)
        pad = table.max_proper_motion_mas_yr * MAS_TO_RAD * dt
    r = min(radius_rad + pad, np.pi)
    chord = 2.0 * np.sin(r / 2.0)
    idx = _kdtree(table).query_ball_point(np.asarray(axis, dtype=float), chord)
    return np.sort(np.asarray(idx, dtype=np.int64))
