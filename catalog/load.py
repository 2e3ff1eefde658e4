"""One entry point for catalogs: Hipparcos-2 by default, or a user file."""

from __future__ import annotations

from pathlib import Path

from .stars import StarTable

__all__ = ["load_catalog"]


def load_catalog(path: str | Path | None = None) -> StarTable:
    """Hipparcos-2 when ``path`` is None; a ``hip2.dat`` by that name; else a user CSV/ECSV."""
    if path is None:
        from .hipparcos import load_hipparcos

        return load_hipparcos()
    path = Path(path)
    if path.name.startswith("hip2") and path.suffix == ".dat":
        from .hipparcos import load_hipparcos

        return load_hipparcos(path)
    from .user import read_user_catalog

    return read_user_catalog(path)
