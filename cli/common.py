"""Options and parsing shared by several sub-commands."""

from __future__ import annotations

import math
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from starsmear.core.errors import StarsmearError


def parse_rate(text: str) -> np.ndarray:
    """``WX,WY,WZ`` in deg/s -> rad/s array."""
    parts = text.split(",")
    if len(parts) != 3:
        raise StarsmearError(f"--rate needs three comma-separated values WX,WY,WZ, got {text!r}")
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise StarsmearError(f"--rate values must be numbers, got {text!r}") from None
    if not all(math.isfinite(v) for v in vals):
        raise StarsmearError(f"--rate values must be finite, got {text!r}")
    return np.radians(vals)


def finite_float(name: str, value: float, *, positive: bool = False,
                 non_negative: bool = False) -> float:
    if not math.isfinite(value):
        raise StarsmearError(f"{name} must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise StarsmearError(f"{name} must be positive, got {value:g}")
    if non_negative and value < 0:
        raise StarsmearError(f"{name} must not be negative, got {value:g}")
    return value


def load_sensor(path: str | None):
    from starsmear.sim.sensor import Sensor

    return Sensor() if path is None else Sensor.from_toml(path)


def add_pointing_arguments(p, *, required: bool = True) -> None:
    p.add_argument("--ra", type=float, required=required, metavar="DEG",
                   help="boresight right ascension (deg, ICRS)")
    p.add_argument("--dec", type=float, required=required, metavar="DEG",
                   help="boresight declination (deg, ICRS)")
    p.add_argument("--roll", type=float, default=0.0, metavar="DEG",
                   help="right-handed roll of the sensor about its boresight (deg; default 0)")
    p.add_argument("--epoch", default=None, metavar="ISO",
                   help="mid-exposure instant, ISO-8601 UTC (default 2021-07-31T16:00:00)")
    p.add_argument("--sensor", default=None, metavar="SENSOR.toml",
                   help="sensor parameters (TOML); default: the paper's Table 1 sensor")


@contextmanager
def atomic_output(path: str | os.PathLike, suffix: str = ""):
    """Yield a temporary path beside ``path``; move it into place only on success.

    A failure or interrupt leaves no partial file behind.
    """
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise StarsmearError(f"output folder does not exist: {parent}")
    fd, tmp = tempfile.mkstemp(dir=parent, prefix=f".{path.name}.", suffix=suffix or ".tmp")
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
