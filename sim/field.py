"""Which catalog stars can touch the detector during an exposure."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from ..catalog.stars import StarTable, cone_search
from .attitude import AngularMotion, propagate
from .camera import project_rotated, unproject
from .sensor import Sensor

__all__ = ["FieldStars", "stars_in_field"]


@dataclass(frozen=True, eq=False)
class FieldStars:
    """Stars near the field of one exposure (equal-length arrays).

    ``u_icrs`` are the ICRS unit vectors at the observation epoch; ``index``
    points into the catalog the stars came from.
    """

    index: np.ndarray
    ids: np.ndarray
    vmag: np.ndarray
    b_v: np.ndarray
    teff_k: np.ndarray
    u_icrs: np.ndarray

    def __len__(self) -> int:
        return len(self.ids)

    def subset(self, sel) -> FieldStars:
        return FieldStars(index=self.index[sel], ids=self.ids[sel], vmag=self.vmag[sel],
                          b_v=self.b_v[sel], teff_k=self.teff_k[sel], u_icrs=self.u_icrs[sel])


@functools.lru_cache(maxsize=16)
def _field_radius(sensor: Sensor) -> float:
    """Largest angle between the boresight and a detector corner (distortion included);
    cached: a function of the sensor's values (equal sensors share it)."""
    xs = np.array([-0.5, sensor.width_px - 0.5])
    ys = np.array([-0.5, sensor.height_px - 0.5])
    gx, gy = np.meshgrid(np.linspace(xs[0], xs[1], 9), np.linspace(ys[0], ys[1], 9))
    s = unproject(sensor, gx.ravel(), gy.ravel())
    return float(np.arccos(np.clip(s[:, 2].min(), -1, 1)))


def stars_in_field(catalog: StarTable, C_mid: np.ndarray, sensor: Sensor, *, epoch,
                   motion: AngularMotion | None = None, exposure_s: float = 0.0,
                   margin_px: float | None = None, max_vmag: float | None = None) -> FieldStars:
    """Stars whose spot can fall (partly) on the detector during the exposure.

    A KD-tree cone search around the mid-exposure boresight, widened by the
    smear (|omega| T / 2 plus the acceleration and jitter terms), the spot
    (``margin_px``, default 5 sigma + 2 px) and the proper motion; then the
    trajectory is sampled (start, mid, end and 8 steps between) and a star is
    kept when a sample lies within ``margin_px`` of the detector.

    Parameters
    ----------
    catalog : StarTable
    C_mid : (3, 3) array
        Mid-exposure attitude (ICRS -> sensor).
    sensor : Sensor
    epoch : str or float
        Observation epoch (ISO-8601 UTC or Julian year).
    motion : AngularMotion, optional
        Body motion; None means static.
    exposure_s : float
    margin_px : float, optional
    max_vmag : float, optional
        Drop stars fainter than this.
    """
    motion = motion or AngularMotion()
    if margin_px is None:
        margin_px = 5.0 * sensor.psf_sigma_px + 2.0
    half_t = exposure_s / 2.0
    sweep = motion.sweep_rad(half_t)
    radius = _field_radius(sensor) + sweep + margin_px * sensor.pixel_angle_rad * 1.5
    idx = cone_search(catalog, C_mid[2], radius, epoch=epoch)
    if max_vmag is not None:
        idx = idx[catalog.vmag[idx] <= max_vmag]
    u = catalog.unit_vectors_at(epoch, idx)
    ts = np.linspace(-half_t, half_t, 11) if exposure_s > 0 else np.zeros(1)
    Cs = propagate(C_mid, motion, ts)
    lo_x, hi_x = -0.5 - margin_px, sensor.width_px - 0.5 + margin_px
    lo_y, hi_y = -0.5 - margin_px, sensor.height_px - 0.5 + margin_px
    x, y = project_rotated(sensor, u, Cs)  # (n, samples), NaN behind the camera
    with np.errstate(invalid="ignore"):
        keep = np.any((x >= lo_x) & (x <= hi_x) & (y >= lo_y) & (y <= hi_y), axis=1)
    idx, u = idx[keep], u[keep]
    return FieldStars(index=idx, ids=catalog.ids[idx], vmag=catalog.vmag[idx],
                      b_v=catalog.b_v[idx], teff_k=catalog.teff_k[idx], u_icrs=u)
