"""Checks of user-supplied numbers, shared by the library and the CLI.

Every check raises :class:`core.errors.StarsmearError` with a message that
names the quantity as the caller calls it: the library passes its parameter
name (``"frames"``), the CLI its option (``"--frames"``).  The bounds below
are the one statement of what the simulator accepts: past them a number is
either meaningless (a negative seed, an infinite interval) or more work than
a machine can hold (ten billion frames), and is refused before any work or
file is started.
"""

from __future__ import annotations

import math
import numbers

from .errors import StarsmearError

__all__ = ["number", "whole", "seed", "numbers_list", "MAX_SEED", "MAX_FRAMES",
           "MAX_RATE_DEG_S", "MAX_EXPOSURE_MS", "MAX_INTERVAL_MS", "MAX_TASKS",
           "MAX_RECORDS", "MAX_SMEAR_PX"]

#: Largest seed (a FITS ``SEED`` card and numpy's SeedSequence both hold it).
MAX_SEED = 2 ** 63 - 1
#: Most frames of one sequence or one grid condition.
MAX_FRAMES = 1_000_000
#: Most tasks of one sweep (conditions x frame chunks); the task list lives in memory.
MAX_TASKS = 1_000_000
#: Most per-frame records of one sweep (conditions x frames x methods): they are summarised
#: in memory, about 3 kB each.
MAX_RECORDS = 1_000_000
#: Longest smear of a star in one exposure (px) that render and sweeps accept.  The
#: renderer's work and memory grow with the square of the streak length (each star's patch
#: is the streak's bounding box): on the default sensor at 3 deg/s, 150 px took 10 s, 300 px
#: 15 s, 510 px 135 s and 1.1 GB, 1500 px more than 5 minutes.  Past this a frame is refused
#: rather than left running.
MAX_SMEAR_PX = 320.0
#: Largest angular rate (per axis and composite), deg/s: 1000 turns a second is no star sensor.
MAX_RATE_DEG_S = 3600.0
#: Longest exposure, ms (one minute).
MAX_EXPOSURE_MS = 60_000.0
#: Longest time between frames, ms (one hour).
MAX_INTERVAL_MS = 3_600_000.0


def _fmt(value) -> str:
    return f"{value:g}" if isinstance(value, float) else repr(value)


def number(name: str, value, *, minimum: float | None = None, maximum: float | None = None,
           positive: bool = False, non_negative: bool = False) -> float:
    """``value`` as a finite float within the bounds; else a :class:`StarsmearError`."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise StarsmearError(f"{name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise StarsmearError(f"{name} must be a finite number, got {value!r}")
    if positive and v <= 0:
        raise StarsmearError(f"{name} must be positive, got {_fmt(value)}")
    if non_negative and v < 0:
        raise StarsmearError(f"{name} must not be negative, got {_fmt(value)}")
    if minimum is not None and v < minimum:
        raise StarsmearError(f"{name} must be at least {minimum:g}, got {_fmt(value)}")
    if maximum is not None and v > maximum:
        raise StarsmearError(f"{name} must be at most {maximum:g}, got {_fmt(value)}")
    return v


def whole(name: str, value, *, minimum: int | None = None, maximum: int | None = None) -> int:
    """``value`` as an int within the bounds (a float must be integral: 3.0 is 3)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise StarsmearError(f"{name} must be a whole number, got {value!r}")
    if not isinstance(value, numbers.Integral):
        if not math.isfinite(value) or value != math.floor(value):
            raise StarsmearError(f"{name} must be a whole number, got {value!r}")
        value = int(value)
    v = int(value)
    if minimum is not None and v < minimum:
        raise StarsmearError(f"{name} must be at least {minimum}, got {v}")
    if maximum is not None and v > maximum:
        raise StarsmearError(f"{name} must be at most {maximum}, got {v}")
    return v


def seed(name: str, value) -> int:
    """A seed: a whole number in [0, 2**63 - 1]."""
    v = whole(name, value)
    if v < 0:
        raise StarsmearError(f"{name} must not be negative, got {v}")
    if v > MAX_SEED:
        raise StarsmearError(f"{name} must be at most 2**63 - 1, got {v}")
    return v


def numbers_list(name: str, text: str, *, count: int | None = None) -> list[float]:
    """Comma-separated finite numbers (``"1,2.5,3"``); ``count`` fixes how many."""
    parts = [t.strip() for t in str(text).split(",")]
    if count is None:
        parts = [t for t in parts if t]
    if not parts:
        raise StarsmearError(f"{name} is empty")
    if count is not None and len(parts) != count:
        raise StarsmearError(f"{name} needs {count} comma-separated values, got {text!r}")
    try:
        vals = [float(t) for t in parts]
    except ValueError:
        raise StarsmearError(f"{name} takes comma-separated numbers, got {text!r}") from None
    if not all(math.isfinite(v) for v in vals):
        raise StarsmearError(f"{name} values must be finite, got {text!r}")
    return vals
