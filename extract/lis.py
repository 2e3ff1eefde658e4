"""Lost in space from one image: streak field, detection, identification, attitude.

:func:`solve_image` chains, with no prior but the camera model and the exposure:

0. the single-pixel spikes (hot pixels) set to their brightest neighbour (:func:`despiked`);
1. the bright blobs and the streak field they imply (:mod:`extract.streakfield`:
   the body rate up to sign, and its covariance);
2. the full-frame matched-filter detector (:func:`extract.fullframe.detect_streaks`)
   with the estimated streak at the principal point (one template for the frame);
3. identification against the pattern database of the sensor's FOV
   (:mod:`extract.patterns`, :mod:`extract.identify`), verified with a false-match
   probability;
4. the weighted attitude of the identified stars and its covariance (with a rolling
   shutter, each star moved to the principal point's row instant first).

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
from scipy.spatial.transform import Rotation

from ..sim.camera import project, unproject
from ..sim.sensor import Sensor
from .context import FrameContext
from .fullframe import FullFrameConfig, detect_streaks
from .identify import Identification, IdentifyConfig, identify
from .patterns import PatternDatabase, pattern_database
from .streakfield import StreakField, estimate_streak_field, find_blobs, refine_along

__all__ = ["LisSolution", "solve_image", "sensor_fov_deg", "detection_sigma_px", "despiked",
           "catalog_positions", "detection_cov_px", "dither_if_quantised"]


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
    def u_of(ids) -> np.ndarray:
        return catalog.unit_vectors_at(epoch, catalog.rows_of(ids))

    return u_of


def detection_cov_px(det: np.ndarray, sensor: Sensor, sf: StreakField, blur: np.ndarray,
                     sigma_px: np.ndarray, *, refined: np.ndarray | None = None,
                     streaks: np.ndarray | None = None) -> np.ndarray:
    """Centroid covariances (n, 2, 2) px^2: ``sigma_px`` across the local streak, and along
    it that plus the template mismatch.

    The detector matches every star with the one streak of the principal point; where
    the field's own streak b(p) differs from it (a boresight rate), the correlation of
    two segments of different length has a flat top |b(p) - b_0| long, and the peak
    lies anywhere on it: a uniform error of that width, variance |b(p) - b_0|^2 / 12,
    along the streak; a star ``refined`` along its own streak has no such term.
    ``streaks``: the field's b(p) (n, 2) at the detections, if already computed.
    """
    n = len(det)
    s2 = np.square(sigma_px)
    if n == 0 or sf.n_used == 0:
        return s2[:, None, None] * np.eye(2)[None]
    b = sf.streak_at(sensor, det["x"], det["y"]) if streaks is None else streaks
    Lb = np.linalg.norm(b, axis=1)
    u = np.where(Lb[:, None] > 1e-9, b / np.maximum(Lb, 1e-9)[:, None], np.array([1.0, 0.0]))
    mis2 = np.sum(np.square(b - blur[None]), axis=1) / 12.0
    if refined is not None:
        mis2 = np.where(refined, 0.0, mis2)
    return (s2[:, None, None] * np.eye(2)[None]
            + mis2[:, None, None] * np.einsum("ni,nj->nij", u, u))


def dither_if_quantised(image: np.ndarray) -> np.ndarray:
    """The image as uint16 or float32 (what the compiled kernels read); an integer image
    whose sky noise is below one grey level (most of its sky on one level, a MAD of 0,
    e.g. an 8-bit PNG of a faint sky) gets a uniform dither of +-0.5 level (fixed seed,
    variance + 1/12), so that the robust noise estimates see the noise it has."""
    img = np.asarray(image)
    sub = img[::8, ::8].astype(np.float64)
    integer = img.dtype.kind in "iu" or bool(np.all(sub == np.round(sub)))
    if integer and sub.size:
        med = np.median(sub)
        if np.median(np.abs(sub - med)) == 0:
            rng = np.random.default_rng(0)
            return (img.astype(np.float32)
                    + rng.uniform(-0.5, 0.5, img.shape).astype(np.float32))
    return img if img.dtype == np.uint16 else img.astype(np.float32)


#: a spike (hot pixel) stands more than SPIKE_SIGMA background sigmas above its brightest
#: neighbour, and by more than SPIKE_FRAC of its height: a star's peak pixel, the optics'
#: spot integrated over the pixel (sigma 0.98 px, the default sensor), exceeds its
#: brightest neighbour by 38 % of its height centred in the pixel and by less elsewhere;
#: along a streak by less still
SPIKE_SIGMA, SPIKE_FRAC = 6.0, 0.6


def despiked(image: np.ndarray, level: float, sigma: float) -> np.ndarray:
    """``image`` with its single-pixel spikes (hot pixels; see :data:`SPIKE_SIGMA`) set to
    their brightest neighbour; the same object when there are none.

    A hot pixel on a streak is many times the streak's own pixels (20,000 e-/s over 50 ms
    is ~1000 e-, a faint 10 deg/s streak has ~50 e- a pixel), so it pulls the matched
    filter, and the centroid along the streak, by up to half the streak."""
    from ._fit_kernels import find_spikes

    cap = max(1024, image.size // 256)
    ys, xs = np.empty(cap, np.int64), np.empty(cap, np.int64)
    vals = np.empty(cap, np.float64)
    excess = SPIKE_SIGMA * float(sigma)
    t = float(level) + excess
    # the rows' screen: a value of the image's type at or below the height examined
    if image.dtype.kind in "iu":
        info = np.iinfo(image.dtype)
        screen = image.dtype.type(min(max(math.floor(t), info.min), info.max))
    else:
        screen = np.nextafter(image.dtype.type(t), image.dtype.type(-np.inf))
    n = find_spikes(image, float(level), excess, SPIKE_FRAC, screen, ys, xs, vals)
    if n == 0 or n > cap:      # none, or so many that they are not defects but the scene
        return image
    out = image.copy()
    out[ys[:n], xs[:n]] = vals[:n].astype(image.dtype)
    return out


def _dithered_if_quantised(image: np.ndarray) -> tuple[np.ndarray, tuple[float, float]]:
    """:func:`dither_if_quantised` and the result's untiled background (level, sigma) DN.

    The same test without its own medians: the background's robust sigma of an integer
    frame is 0 exactly when the MAD of its 8x subsample is (the sigma is the rms of the
    residuals within 4 MAD + 1 level of the median: with a MAD of 0, only those equal to
    it), so the background is measured first and again only on a dithered frame.
    """
    from .fullframe import _background

    img = image if image.dtype == np.uint16 else np.asarray(image, np.float32)
    img = np.ascontiguousarray(img)
    _, sigma, level = _background(img, 0)
    if sigma <= 1e-3 and img.size:          # _background's floor: a MAD of 0
        img = dither_if_quantised(image)
        if img is not image:
            _, sigma, level = _background(np.ascontiguousarray(img), 0)
    return img, (level, sigma)


def _rolling_shutter(ident, det, sig, cov, along, sensor: Sensor, sf: StreakField,
                     db: PatternDatabase, catalog_u):
    """The final attitude fit with each star moved to the centre row's instant.

    With a rolling shutter row y is exposed (y - cy) t_row later than the principal
    point's row (the renderer's convention), so a star there is displaced by
    J(p) omega (y - cy) t_row (:func:`extract.streakfield.streak_jacobian`, unit time):
    along its own streak.  The image gives omega only up to sign, and the two signs'
    de-skews differ by a shear along the streaks, where the centroids are least certain.
    Both are fitted in full (:func:`extract.identify.weighted_attitude` with the
    centroids' covariances) and compared by their chi^2 under the same covariances (those
    of the fit whose weighted SVD fits better, rescaled along and across the streaks by
    its residuals, over the stars both fits use): the smaller is reported, with the
    covariance of the two-hypothesis posterior about it (:func:`_sign_posterior`).
    """
    import dataclasses

    from .identify import weighted_attitude
    from .streakfield import streak_jacobian

    k = ident.det_index
    x, y = det["x"][k], det["y"][k]
    J = streak_jacobian(sensor, x, y, 1.0)
    dt = (y - sensor.cy_px) * sensor.row_readout_us * 1e-6
    shift = np.einsum("nij,j->ni", J, sf.omega_rad_s) * dt[:, None]
    if catalog_u is not None:
        ref = catalog_u(ident.ids)
    else:
        ref = db.unit_vectors(ident.ids)
    pix = 1.0 / sensor.focal_length_px
    fits = []
    for sgn in (1.0, -1.0):
        xy = np.stack([x, y], axis=1) - sgn * shift
        b = unproject(sensor, xy[:, 0], xy[:, 1])
        fit: dict = {}
        C, P, rms = weighted_attitude(b, ref, sig[k] * pix, xy=xy, cov_px=cov[k], sensor=sensor,
                                      along=None if along is None else along[k], details=fit)
        fits.append((fit["rms_svd"], C, P, rms, xy, fit.get("R", cov[k]),
                     fit.get("use", np.ones(len(k), bool))))
    R = min(fits, key=lambda f: f[0])[5]
    use = fits[0][6] & fits[1][6]
    chi = [_chi2_px(f[1], ref, f[4], R, use, sensor) for f in fits]
    best = int(chi[1] < chi[0])
    _, C, P, rms, *_ = fits[best]
    P = _sign_posterior(chi[best], chi[1 - best], 2 * int(use.sum()) - 3, C, P,
                        fits[1 - best][1], fits[1 - best][2])
    return dataclasses.replace(ident, attitude=C, cov_rad2=P,
                               residual_arcsec=math.degrees(rms) * 3600.0)


def _chi2_px(C, ref, xy, cov, use, sensor: Sensor) -> float:
    """sum of r^T cov^-1 r over the stars ``use``, r the pixel residuals of attitude C."""
    px, py = project(sensor, ref[use] @ C.T)
    r = xy[use] - np.stack([px, py], axis=1)
    return float(np.einsum("ni,nij,nj->", r, np.linalg.inv(cov[use]), r))


def _sign_posterior(chi_best: float, chi_other: float, dof: int, C, P, C_o, P_o) -> np.ndarray:
    """The covariance about the better hypothesis C of the two-hypothesis posterior.

    Equal priors; the likelihood ratio exp(-(chi_other - chi_best) / 2 s), s the better
    fit's reduced chi^2 when above 1 (covariances too small by s make the differences s
    times too large).  The other hypothesis, with probability p, is off by the rotation d
    (C_o C^T as a rotation vector, sensor axes): (1 - p) P + p (P_o + d d^T).
    """
    s = max(1.0, chi_best / max(1, dof))
    p = 1.0 / (1.0 + math.exp(min(700.0, 0.5 * (chi_other - chi_best) / s)))
    d = Rotation.from_matrix(C_o @ C.T).as_rotvec()
    return (1.0 - p) * P + p * (P_o + np.outer(d, d))


def solve_image(image: np.ndarray, sensor: Sensor, *, exposure_s: float,
                db: PatternDatabase | None = None, config: IdentifyConfig | None = None,
                detector: FullFrameConfig | None = None, catalog_u=None,
                refine: bool = True) -> LisSolution:
    """Lost-in-space solution of one frame (see the module docstring).

    Parameters
    ----------
    image : (H, W) array
        Grey levels (uint16 or float), indexed [y, x]; the sensor's size, at least 8 x 8 px
        (smaller: StarsmearError).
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
    refine : bool
        Move each centroid along its own streak to its matched filter's peak
        (:func:`extract.streakfield.refine_along`).
    """
    t0 = time.perf_counter()
    shape = np.shape(image)
    if len(shape) != 2 or min(shape) < 8:
        from ..core.errors import StarsmearError

        raise StarsmearError(f"solve_image needs a 2-D image of at least 8 x 8 px, got shape "
                             f"{shape}")
    if db is None:
        db = pattern_database(sensor_fov_deg(sensor))
    image, bg = _dithered_if_quantised(np.asarray(image))
    image = despiked(image, *bg)
    blobs, _, _ = find_blobs(image, background=bg)
    sf = estimate_streak_field(image, sensor, exposure_s, blobs=blobs)
    blur = sf.boresight_px
    if sf.n_used == 0 and len(blobs):
        blur = np.zeros(2)
    ctx = FrameContext(sensor=sensor, exposure_s=exposure_s, blur_px=blur)
    img = np.asarray(image)
    det = detect_streaks(img, ctx, config=detector)
    t1 = time.perf_counter()
    L = float(math.hypot(*blur))
    sig = detection_sigma_px(det, sensor, L)
    if refine and len(det):
        det = det.copy()
        det["x"], det["y"], moved = refine_along(img, det["x"], det["y"], det["bkg"], sensor, sf)
    else:
        moved = np.zeros(len(det), bool)
    b = sf.streak_at(sensor, det["x"], det["y"]) if sf.n_used and len(det) else None
    cov = detection_cov_px(det, sensor, sf, blur, sig, refined=moved, streaks=b)
    along = None
    if b is not None:
        Lb = np.linalg.norm(b, axis=1)
        if np.median(Lb) >= 2.0:          # streaks, not round spots: a direction per star
            along = b / np.maximum(Lb, 1e-9)[:, None]
    # with a rolling shutter the final weighted fit is the de-skewed one (_rolling_shutter):
    # identify's own ends with the weighted SVD
    skewed = sensor.row_readout_us > 0 and sf.n_used > 0
    ident = identify(det["x"], det["y"], det["flux"], sig, sensor, db, config=config,
                     catalog_u=catalog_u, cov_px=None if skewed else cov, along=along)
    if ident.solved and skewed:
        ident = _rolling_shutter(ident, det, sig, cov, along, sensor, sf, db, catalog_u)
    t2 = time.perf_counter()
    return LisSolution(field=sf, detections=det, sigma_px=sig, ident=ident, t_solve_s=t2 - t0,
                       t_detect_s=t1 - t0)
