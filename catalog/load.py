"""One entry point for catalogs: Hipparcos-2 by default, or a user file."""

from __future__ import annotations

import functools
from pathlib import Path

from .stars import StarTable

__all__ = ["load_catalog"]


def load_catalog(path: str | Path | None = None) -> StarTable:
    """Hipparcos-2 when ``path`` is None; a ``hip2.dat`` by that name; else a user CSV/ECSV.

    The default catalog is read once per process and shared (a :class:`StarTable` is
    frozen; its KD-tree is built once on it): every default user -- scenes, sweeps, the
    pattern database's cache key, the solver's positions -- gets the same table.
    """
    if path is None:
        return _default_catalog()
    path = Path(path)
    if path.name.startswith("hip2") and path.suffix == ".dat":
        from .hipparcos import load_hipparcos

        return load_hipparcos(path)
    from .user import read_user_catalog

    return read_user_catalog(path)


@functools.lru_cache(maxsize=1)
def _default_catalog() -> StarTable:
    from .hipparcos import load_hipparcos

    return load_hipparcos()
