"""User star catalogs: CSV or ECSV.

Columns (case-insensitive):

========  ========  ====================================================
column    required  meaning
========  ========  ====================================================
ra        yes       right ascension, degrees, ICRS
dec       yes       declination, degrees, ICRS
vmag      yes       Johnson V magnitude
b_v       no        Johnson B-V (default 0.65, a solar colour)
pmra      no        proper motion mu_alpha* = mu_alpha cos(dec), mas/yr (default 0)
pmdec     no        proper motion in declination, mas/yr (default 0)
id        no        integer identifier (``hip`` is accepted too; default row number)
========  ========  ====================================================

The positions are at epoch J2000.0 unless the file's metadata (ECSV) has an
``epoch`` key (a Julian year, e.g. ``epoch: 2016.0``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.errors import StarsmearError
from .stars import StarTable

__all__ = ["read_user_catalog"]

_REQUIRED = ("ra", "dec", "vmag")


def _epoch(meta, path: Path) -> float:
    """The catalog epoch (a Julian year) from ECSV metadata; J2000.0 without one."""
    import math

    value = (meta or {}).get("epoch", 2000.0)
    try:
        epoch = float(value)
    except (TypeError, ValueError):
        epoch = math.nan
    if isinstance(value, bool) or not math.isfinite(epoch) or not 0.0 < epoch < 10000.0:
        raise StarsmearError(f"catalog {path}: metadata epoch {value!r} is not a Julian year "
                             "such as 2016.0")
    return epoch


def read_user_catalog(path: str | Path) -> StarTable:
    """Read a CSV / ECSV user catalog; errors name the file, column and row."""
    from astropy.table import Table

    path = Path(path)
    if not path.exists():
        raise StarsmearError(f"catalog file not found: {path}")
    fmt = "ascii.ecsv" if path.suffix.lower() == ".ecsv" else "ascii.csv"
    try:
        table = Table.read(path, format=fmt)
    except Exception as exc:  # astropy raises many types for malformed text
        raise StarsmearError(f"cannot read catalog {path}: {str(exc).splitlines()[0]}") from None
    cols = {c.lower(): c for c in table.colnames}
    missing = [c for c in _REQUIRED if c not in cols]
    if missing:
        raise StarsmearError(f"catalog {path}: missing column(s) {', '.join(missing)} "
                             f"(need ra, dec, vmag; found {', '.join(table.colnames) or 'none'})")
    n = len(table)
    if n == 0:
        raise StarsmearError(f"catalog {path} holds no stars")

    def column(name: str, default: float | None) -> np.ndarray:
        if name not in cols:
            return np.full(n, default, dtype=float)
        col = table[cols[name]]
        out = np.empty(n)
        for i, v in enumerate(col):
            try:
                if np.ma.is_masked(v):
                    raise ValueError
                out[i] = float(v)
            except (TypeError, ValueError):
                out[i] = np.nan
            if not np.isfinite(out[i]):
                if default is not None and np.ma.is_masked(v):
                    out[i] = default
                    continue
                raise StarsmearError(f"catalog {path}, data row {i + 1}: column {name} "
                                     f"is not a number ({v!r})")
        return out

    ra, dec, vmag = column("ra", None), column("dec", None), column("vmag", None)
    bad = np.flatnonzero(np.abs(dec) > 90)
    if bad.size:
        raise StarsmearError(f"catalog {path}, data row {bad[0] + 1}: dec {dec[bad[0]]:g} "
                             "is outside [-90, 90]")
    idcol = "id" if "id" in cols else ("hip" if "hip" in cols else None)
    if idcol:
        ids_f = column(idcol, None)
        if np.any(ids_f != np.round(ids_f)):
            raise StarsmearError(f"catalog {path}: column {idcol} must hold integers")
        big = np.flatnonzero(np.abs(ids_f) >= 2.0 ** 63)
        if big.size:
            raise StarsmearError(f"catalog {path}, data row {big[0] + 1}: {idcol} "
                                 f"{ids_f[big[0]]:g} does not fit a 64-bit integer")
        ids = ids_f.astype(np.int64)
        uniq, first, counts = np.unique(ids, return_index=True, return_counts=True)
        if np.any(counts > 1):
            dup = uniq[counts > 1][0]
            rows = np.flatnonzero(ids == dup)[:2] + 1
            raise StarsmearError(f"catalog {path}: {idcol} {dup} is repeated (data rows "
                                 f"{rows[0]} and {rows[1]}); ids must be unique")
    else:
        ids = np.arange(1, n + 1, dtype=np.int64)
    epoch = _epoch(table.meta, path)
    return StarTable(ids=ids, ra_rad=np.radians(ra), dec_rad=np.radians(dec),
                     pmra_mas_yr=column("pmra", 0.0), pmdec_mas_yr=column("pmdec", 0.0),
                     vmag=vmag, b_v=column("b_v", 0.65), epoch_jyear=epoch,
                     name=path.name)
