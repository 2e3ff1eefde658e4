"""Options and parsing shared by several sub-commands.

The checks themselves live in :mod:`core.validate` (numbers) and
:mod:`core.files` (output paths), shared with the library; this module only
names the options.
"""

from __future__ import annotations

import numpy as np

from ..core import validate
from ..core.errors import StarsmearError
from ..core.files import check_output

__all__ = ["parse_rate", "finite_float", "check_seed", "check_pointing", "load_sensor",
           "add_pointing_arguments", "check_outputs_distinct"]


def parse_rate(text: str, name: str = "--rate") -> np.ndarray:
    """``WX,WY,WZ`` in deg/s -> rad/s array (each axis at most ``MAX_RATE_DEG_S``)."""
    vals = validate.numbers_list(name, text, count=3)
    if max(abs(v) for v in vals) > validate.MAX_RATE_DEG_S or \
            float(np.linalg.norm(vals)) > validate.MAX_RATE_DEG_S:
        raise StarsmearError(f"{name} {text} is faster than {validate.MAX_RATE_DEG_S:g} deg/s")
    return np.radians(vals)


def finite_float(name: str, value: float, *, positive: bool = False,
                 non_negative: bool = False, maximum: float | None = None) -> float:
    return validate.number(name, value, positive=positive, non_negative=non_negative,
                           maximum=maximum)


def check_seed(value, name: str = "--seed") -> int | None:
    return None if value is None else validate.seed(name, value)


def check_pointing(args) -> None:
    """--ra and --roll within [-360, 360], --dec within [-90, 90] (degrees)."""
    validate.number("--ra", args.ra, minimum=-360.0, maximum=360.0)
    validate.number("--dec", args.dec, minimum=-90.0, maximum=90.0)
    validate.number("--roll", args.roll, minimum=-360.0, maximum=360.0)


def check_outputs_distinct(*pairs: tuple[str, object]) -> None:
    """Refuse two options that name the same file (the second would overwrite the first)."""
    from pathlib import Path

    seen: dict = {}
    for opt, path in pairs:
        if path is None:
            continue
        key = Path(path).resolve()
        if key in seen:
            raise StarsmearError(f"{seen[key]} and {opt} name the same file {path}")
        seen[key] = opt


def load_sensor(path: str | None):
    from ..sim.sensor import Sensor

    return Sensor.load(path)


def add_pointing_arguments(p, *, required: bool = True) -> None:
    p.add_argument("--ra", type=float, required=required, metavar="DEG",
                   help="boresight right ascension (deg, ICRS)")
    p.add_argument("--dec", type=float, required=required, metavar="DEG",
                   help="boresight declination (deg, ICRS)")
    p.add_argument("--roll", type=float, default=0.0, metavar="DEG",
                   help="right-handed roll of the sensor about its boresight (deg; default 0)")
    p.add_argument("--epoch", default=None, metavar="ISO",
                   help="mid-exposure instant, ISO-8601 UTC (default 2021-07-31T16:00:00)")
    p.add_argument("--sensor", default=None, metavar="NAME|SENSOR.toml",
                   help="a shipped sensor (paper, global-shutter, has2-100ke) or a TOML file; "
                        "default: the paper's sensor")


# re-exported for the command modules: one checker of output paths
check_output = check_output
