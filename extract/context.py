"""What an extractor may know about a frame: :class:`FrameContext`.

The context carries the sensor, the exposure and the expected streak on the
detector (from the gyro).  The streak vector ``blur_px`` is the displacement
end - start of the spot over the exposure, in pixels (x, y).  In our sign
convention (CONTRACT: ds/dt = -omega x s) a star near the boresight moves by

    (Lx, Ly) = (-omega_y, +omega_x) * T * f_px,

the opposite sign of the paper's eq (6) (Lx = omega_y T f / Dp,
Ly = -omega_x T f / Dp); the magnitudes agree.  A symmetric template depends
only on the line, not on its direction, so the sign never changes a result.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.errors import StarsmearError
from ..sim.sensor import Sensor

__all__ = ["FrameContext", "boresight_blur_px"]


def boresight_blur_px(sensor: Sensor, omega_rad_s, exposure_s: float) -> np.ndarray:
    """Streak vector (2,) in px of a star at the boresight (first order in omega T).

    Parameters
    ----------
    sensor : Sensor
    omega_rad_s : (3,) array
        Body rate about the sensor axes (rad/s).
    exposure_s : float
        Exposure time T (s).
    """
    w = np.asarray(omega_rad_s, dtype=float).reshape(3)
    f = sensor.focal_length_px
    return np.array([-w[1], w[0]]) * exposure_s * f


@dataclass(frozen=True, kw_only=True)
class FrameContext:
    """Frame-level knowledge shared by all windows of one frame.

    Parameters
    ----------
    sensor : Sensor
        The sensor (ADC gain, noise, PSF, saturation level).
    exposure_s : float
        Exposure time (s).
    blur_px : (2,) or (n, 2) array
        Expected streak vector end - start (px), one for the frame or one per
        window.
    omega_rad_s : (3,) array or None
        Gyro-measured body rate (rad/s), for information.
    psf_sigma_px : float or None
        Gaussian sigma of the static spot (px); ``None`` takes the sensor's.
    """

    sensor: Sensor
    exposure_s: float
    blur_px: np.ndarray
    omega_rad_s: np.ndarray | None = None
    psf_sigma_px: float | None = None

    def __post_init__(self) -> None:
        if not np.isfinite(self.exposure_s) or self.exposure_s <= 0:
            raise StarsmearError(f"exposure must be positive, got {self.exposure_s!r}")
        b = np.array(self.blur_px, dtype=float)
        if b.ndim not in (1, 2) or b.shape[-1] != 2 or not np.all(np.isfinite(b)):
            raise StarsmearError("blur_px must be a finite (2,) or (n, 2) array")
        b.setflags(write=False)
        object.__setattr__(self, "blur_px", b)
        if self.omega_rad_s is not None:
            w = np.array(self.omega_rad_s, dtype=float).reshape(3)
            w.setflags(write=False)
            object.__setattr__(self, "omega_rad_s", w)
        if self.psf_sigma_px is not None and not self.psf_sigma_px > 0:
            raise StarsmearError("psf_sigma_px must be positive")

    @classmethod
    def from_rate(cls, sensor: Sensor, *, omega_rad_s, exposure_s: float,
                  psf_sigma_px: float | None = None) -> FrameContext:
        """A context whose streak is the boresight streak of a gyro rate."""
        return cls(sensor=sensor, exposure_s=exposure_s,
                   blur_px=boresight_blur_px(sensor, omega_rad_s, exposure_s),
                   omega_rad_s=omega_rad_s, psf_sigma_px=psf_sigma_px)

    @property
    def sigma_px(self) -> float:
        """PSF sigma in px (the override, else the sensor's)."""
        return self.sensor.psf_sigma_px if self.psf_sigma_px is None else float(self.psf_sigma_px)

    @property
    def adc_gain_e_per_dn(self) -> float:
        return self.sensor.adc_gain_e_per_dn

    def blur_for(self, n: int) -> np.ndarray:
        """Streak vectors (n, 2) px, one per window."""
        b = self.blur_px
        if b.ndim == 1:
            return np.broadcast_to(b, (n, 2))
        if b.shape[0] != n:
            raise StarsmearError(f"context has {b.shape[0]} streak vectors for {n} windows")
        return b
