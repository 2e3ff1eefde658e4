"""A rendered frame: pixels, the truth of every star on it, and the metadata to reproduce it."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .attitude import AngularMotion
from .sensor import Sensor

__all__ = ["Frame", "TRUTH_DTYPE", "TRUTH_COLUMNS", "empty_truth"]

#: Fixed truth schema (CONTRACT.md TRUTH columns, then additions).
#: X, Y: mid-exposure spot centre (px); X/Y_START/END: trajectory ends;
#: FLUX_E: expected photo-electrons of the whole exposure (before PRNU, also
#: the part that falls off the detector); GUIDE: guide-catalog star whose
#: mid-exposure position is on the detector; PEAK_SNR: brightest expected
#: pixel of the star over the per-pixel noise sqrt(peak + (B + D) T +
#: sigma_r^2 + g^2 / 12); LENGTH_PX: path length over the exposure;
#: ANGLE_DEG: direction start -> end, atan2(dy, dx) in degrees (x right, y down).
TRUTH_DTYPE = np.dtype([
    ("HIP", np.int64), ("RA_DEG", np.float64), ("DEC_DEG", np.float64), ("VMAG", np.float64),
    ("X", np.float64), ("Y", np.float64),
    ("X_START", np.float64), ("Y_START", np.float64), ("X_END", np.float64), ("Y_END", np.float64),
    ("FLUX_E", np.float64), ("GUIDE", np.int16),
    ("PEAK_SNR", np.float64), ("LENGTH_PX", np.float64), ("ANGLE_DEG", np.float64),
])
TRUTH_COLUMNS = TRUTH_DTYPE.names


def empty_truth(n: int = 0) -> np.ndarray:
    return np.zeros(n, dtype=TRUTH_DTYPE)


@dataclass(frozen=True, kw_only=True, eq=False)
class Frame:
    """One exposure.

    Attributes
    ----------
    pixels : (height, width) array, indexed [y, x]
        uint16 grey levels, or float32 expected electrons when ``ideal``.
    truth : structured array of :data:`TRUTH_DTYPE`
        One row per star whose spot touches the detector.
    attitude_start, attitude_mid, attitude_end : (3, 3) arrays
        ICRS -> sensor at t = -T/2, 0, +T/2.
    sensor : Sensor
    epoch : str
        Mid-exposure, ISO-8601 UTC.
    exposure_s : float
    motion : AngularMotion
        Referenced to this frame's mid-exposure.
    seed : int or None
        The integer seed the frame was rendered with, if any.
    ideal : bool
    """

    pixels: np.ndarray
    truth: np.ndarray
    attitude_start: np.ndarray
    attitude_mid: np.ndarray
    attitude_end: np.ndarray
    sensor: Sensor
    epoch: str
    exposure_s: float
    motion: AngularMotion = field(default_factory=AngularMotion)
    seed: int | None = None
    ideal: bool = False

    @property
    def attitudes(self) -> np.ndarray:
        """(3, 3, 3): start, mid, end."""
        return np.stack([self.attitude_start, self.attitude_mid, self.attitude_end])

    @property
    def guide(self) -> np.ndarray:
        """Truth rows of the guide stars."""
        return self.truth[self.truth["GUIDE"] == 1]
