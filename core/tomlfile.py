"""Reading TOML files with errors a user understands (one place for every config file)."""

from __future__ import annotations

import tomllib
from pathlib import Path

from .errors import StarsmearError

__all__ = ["read_toml"]


def read_toml(path: str | Path, *, kind: str) -> dict:
    """The table of a TOML file; ``kind`` ("sensor", "grid", ...) names it in errors."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise StarsmearError(f"{kind} file not found: {path}") from None
    except OSError as exc:
        raise StarsmearError(f"cannot read {kind} file {path}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise StarsmearError(f"{kind} file {path} is not valid TOML: {exc}") from None
