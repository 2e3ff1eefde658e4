"""Lost in space from one image: streak field, detection, identification, attitude.

:func:`solve_image` chains, with no prior but the camera model and the exposure:

1. the bright blobs and the streak field they imply (:mod:`extract.streakfield`:
   the body rate up to sign, and its covariance);
2. the full-frame matched-filter detector (:func:`extract.fullframe.detect_streaks`)
   with the estimated streak at the principal point (one template for the frame);
3. identification against the pattern database of the sensor's FOV
   (:mod:`extract.patterns`, :mod:`extract.identify`), verified with a false-match
   probability;
4. the weighted attitude of the identified stars and its covariance.

The centroid sigma of a detection (px), its weight in the attitude, is
sqrt(s^2 + L^2 / 12) / SNR (s the pixel-integrated spot sigma, L the streak
length, SNR the matched filter's) with a floor of ``sigma_floor_px``; the
attitude covariance is scaled by the residuals' reduced chi^2 when that
exceeds 1, so a biased centroid widens the stated error.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..sim.sensor import Sensor
from .context import FrameContext
from .detections import empty_detections
from .fullframe import FullFrameConfig, detect_streaks
from .identify import Identification, IdentifyConfig, identify
from .patterns import PatternDatabase, pattern_database
from .streakfield import StreakField, estimate_streak_field, find_blobs

__all__ = ["LisSolution", "solve_image", "sensor_fov_deg", "detection_sigma_px",
           "catalog_positions"]


@dataclass(frozen=True, kw_only=True, eq=False)
class LisSolution:
    """What :func:`solve_image` found.

    field : the streak field (rate up to sign, covariance)
    detections : the detector's structured array (all stars found)
    sigma_px : (n,) their centroid sigma
    ident : the identification (attitude, covariance, matched stars, p_false)
    t_solve_s : wall time of the whole solve, detection included
    t_detect_s : of steps 1-2
    """

    field: StreakField
    detections: np.ndarray
    sigma_px: np.ndarray
    ident: Identification
    t_solve_s: float
    t_detect_s: float = math.nan
    extra: dict = field(default_factory=dict)

    @property
    def solved(self) -> bool:
        return self.ident.solved


def sensor_fov_deg(sensor: Sensor) -> float:
    """The FOV of the detector's short side (deg) through the principal point's distance."""
    f = sensor.focal_length_px
    n = min(sensor.width_px, sensor.height_px)
    return math.degrees(2.0 * math.atan(n / 2.0 / f))


def detection_sigma_px(det: np.ndarray, sensor: Sensor, streak_px: float, *,
                       sigma_floor_px: float = 0.1) -> np.ndarray:
    """Centroid sigma (px) of detections: sqrt(s^2 + L^2 / 12) / SNR, floored."""
    s2 = sensor.psf_sigma_px ** 2 + 1.0 / 12.0
    snr = np.clip(np.asarray(det["snr"], float), 1.0, None)
    return np.maximum(np.sqrt(s2 + streak_px ** 2 / 12.0) / snr, sigma_floor_px)


def catalog_positions(epoch: str | None, catalog=None):
    """``ids -> (k, 3)`` ICRS unit vectors at ``epoch`` (None: the pattern database's own,
    at the default epoch), for :func:`solve_image`'s refinement."""
    if epoch is None:
        return None
    if catalog is None:
        from ..catalog.load import load_catalog
        catalog = load_catalog()
    from ..catalog.stars import julian_year_tt
    from ..core.errors import StarsmearError

    try:
        julian_year_tt(epoch)
    except StarsmearError:
        return None          # an epoch we cannot read: the database's positions
    pos = {int(h): i for i, h in enumerate(catalog.ids)}

    def u_of(ids) -> np.ndarray:
        return catalog.unit_vectors_at(epoch, np.array([pos[int(h)] for h in ids], np.int64))

    return u_of


def solve_image(image: np.ndarray, sensor: Sensor, *, exposure_s: float,
                db: PatternDatabase | None = None, config: IdentifyConfig | None = None,
                detector: FullFrameConfig | None = None, catalog_u=None) -> LisSolution:
    """Lost-in-space solution of one frame (see the module docstring).

    Parameters
    ----------
    image : (H, W) array
        Grey levels (uint16 or float), indexed [y, x]; the sensor's size.
    sensor : Sensor
        The camera model and PSF (its noise parameters are not used: the
        background and noise are measured on the image).
    exposure_s : float
        The exposure (s), for the rate; the streaks themselves need none.
    db : PatternDatabase, optional
        Default: :func:`extract.patterns.pattern_database` of the sensor's FOV.
    config, detector : the identification's and the detector's parameters
    catalog_u : callable, optional
        ``ids -> (k, 3)`` catalog unit vectors at the image's epoch.
    """
    t0 = time.perf_counter()
    if db is None:
        db = pattern_database(sensor_fov_deg(sensor))
    blobs, _, _ = find_blobs(image)
    sf = estimate_streak_field(image, sensor, exposure_s, blobs=blobs)
    blur = sf.boresight_px
    if sf.n_used == 0 and len(blobs):
        blur = np.zeros(2)
    ctx = FrameContext(sensor=sensor, exposure_s=exposure_s, blur_px=blur)
    img = np.asarray(image)
    det = detect_streaks(img, ctx, config=detector) if min(img.shape) >= 8 else empty_detections(0)
    t1 = time.perf_counter()
    L = float(math.hypot(*blur))
    sig = detection_sigma_px(det, sensor, L)
    ident = identify(det["x"], det["y"], det["flux"], sig, sensor, db, config=config,
                     catalog_u=catalog_u)
    t2 = time.perf_counter()
    return LisSolution(field=sf, detections=det, sigma_px=sig, ident=ident, t_solve_s=t2 - t0,
                       t_detect_s=t1 - t0)
