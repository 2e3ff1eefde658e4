"""The frame's streak field from the image alone: the body rate that smeared it.

For a rigid rotation at a constant body rate omega over the exposure T, the
streak (end - start, px) of a star at pixel p is a function of omega and the
camera only: :func:`extract.tracking.streak_vectors_px` (the pinhole +
distortion camera, the attitude propagated over the exposure) is that one
model, evaluated here with the identity attitude on the directions of the
pixels (:func:`sim.camera.unproject`).  To first order in omega T it is
linear, b(p) = J(p) omega, with J(p) (2 x 3) its derivative: near the
boresight (-omega_y, +omega_x) T f, plus omega_z T times the pixel's offset
from the principal point turned by 90 deg (a boresight rotation turns the
stars about the principal point).

:func:`estimate_streak_field` measures the bright blobs of a frame
(threshold of a 3 x 3 box-smoothed copy of the 2 x 2-binned frame at ``k_mask``
sigma over the background, 8-connected components with a peak above ``k_peak`` sigma, grey
second moments of the background-subtracted pixels: for a straight streak
of length L over a spot of variance s^2 the variance along it is
L^2 / 12 + s^2 and across it s^2, so L = sqrt(12 (lambda_1 - lambda_2)) and
its axis the major eigenvector), then fits omega by iteratively reweighted
least squares: a streak's sign is not seen in a symmetric spot, so each
blob's measured axis m_i = L_i n_i is given the sign of J_i omega of the
current estimate, and the fit is started from a cross-boresight estimate
(the mean axis tensor of the blobs) and from pure boresight rotations of
either sense, the best kept; then from the rate of the pair of bright blobs
that the most blobs agree with (RANSAC over every pair of the 12 first),
which replaces it when its cost is clearly lower (false blobs can outnumber
the stars and pull the other starts off).  Blobs that disagree by more than
``outlier_px`` (blends, cosmic rays, frame edges) are dropped.  The image
fixes omega only up to its sign (omega and -omega draw the same lines): the
returned rate has its largest component positive.

The covariance of omega is the least-squares covariance,
sigma^2 (J^T W J)^-1, with sigma^2 the weighted residual variance of the
kept blobs (px^2) and the blob weights their SNR-derived ones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numba import njit

from ..sim.camera import unproject
from ..sim.sensor import Sensor
from . import _coarse_kernels as _coarse
from .fullframe import _background
from .tracking import streak_vectors_px

__all__ = ["StreakField", "Blobs", "find_blobs", "estimate_streak_field", "streak_jacobian",
           "refine_along"]


@dataclass(frozen=True, kw_only=True, eq=False)
class Blobs:
    """The bright blobs of a frame: equal-length arrays (n,).

    x, y : grey-weighted centroid (px); flux : sum of grey levels over the
    background (DN); peak_snr : the smoothed peak over the smoothed noise;
    axis : (n, 2) unit major axis; length_px : streak length from the
    moments; var_minor : minor-axis variance (px^2); area : pixels.
    """

    x: np.ndarray
    y: np.ndarray
    flux: np.ndarray
    peak_snr: np.ndarray
    axis: np.ndarray
    length_px: np.ndarray
    var_minor: np.ndarray
    area: np.ndarray

    def __len__(self) -> int:
        return len(self.x)


@dataclass(frozen=True, kw_only=True, eq=False)
class StreakField:
    """A frame's streak field: the body rate up to sign, and its covariance.

    omega_rad_s : (3,) body rate about the sensor axes (rad/s), up to sign
        (the largest component positive); meaningful with ``exposure_s``.
    cov_rad2_s2 : (3, 3) its covariance.
    exposure_s : the exposure the rate was computed with.
    boresight_px : (2,) the streak vector at the principal point (px).
    n_blobs, n_used : blobs measured / kept by the fit.
    rms_px : rms residual of the kept blobs' streak vectors (px).
    """

    omega_rad_s: np.ndarray
    cov_rad2_s2: np.ndarray
    exposure_s: float
    boresight_px: np.ndarray
    n_blobs: int
    n_used: int
    rms_px: float

    def streak_at(self, sensor: Sensor, x, y) -> np.ndarray:
        """Streak vectors (n, 2) px at pixels (x, y) (the one model, exact in omega)."""
        s = unproject(sensor, np.atleast_1d(x), np.atleast_1d(y))
        return streak_vectors_px(sensor, np.eye(3), s, self.omega_rad_s, self.exposure_s)

    @property
    def sigma_rad_s(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.cov_rad2_s2), 0.0, None))


def find_blobs(image: np.ndarray, *, k_mask: float = 2.5, k_peak: float = 8.0,
               min_area_px: int = 3, max_blobs: int = 400,
               background: tuple[float, float] | None = None) -> tuple[Blobs, float, float]:
    """The bright blobs of a frame and its background level and noise (DN).

    Parameters
    ----------
    image : (H, W) array
    k_mask, k_peak : float
        Mask and peak thresholds in sigmas of the 3 x 3-smoothed frame.
    min_area_px : int
        Smallest component (binned px of the mask).
    max_blobs : int
        The brightest (by flux) kept.
    background : (level, sigma), optional
        The frame's untiled background (:func:`extract.fullframe._background` with no
        tiles), if already measured.
    """
    img = np.asarray(image)
    f = np.ascontiguousarray(img, dtype=np.uint16 if img.dtype == np.uint16 else np.float32)
    if background is None:
        _, sigma, level = _background(f, 0)
    else:
        level, sigma = background
    # on the 2 x 2-binned frame (its mean): a quarter of the pixels to label and sum;
    # the binned pixel's own 1/12 px^2 adds to both axes' variance alike, so the length
    # sqrt(12 (lambda_1 - lambda_2)) is unbiased by it
    # (extract._coarse_kernels.bin2: cv2.resize INTER_AREA by 2, read from the frame as it is)
    g = _coarse.bin2(f, False) - np.float32(level)
    sm = cv2.blur(g, (3, 3))
    s_sm = sigma / 6.0
    mask = (sm > k_mask * s_sm).astype(np.uint8)
    # (OpenCV's statistics pass costs 8x its labelling here: the sums below are ours)
    n, lab = cv2.connectedComponents(mask, connectivity=8)
    empty = Blobs(x=np.zeros(0), y=np.zeros(0), flux=np.zeros(0), peak_snr=np.zeros(0),
                  axis=np.zeros((0, 2)), length_px=np.zeros(0), var_minor=np.zeros(0),
                  area=np.zeros(0, np.int64))
    if n <= 1:
        return empty, level, sigma
    nz = cv2.findNonZero(mask)
    nz = nz.reshape(-1, 2)
    xx, yy = nz[:, 0], nz[:, 1]
    li = lab[yy, xx]
    area = np.bincount(li, minlength=n)
    w = np.clip(g[yy, xx].astype(np.float64), 0.0, None)
    peak = _label_max(li, sm[yy, xx].astype(np.float64), n)
    S = np.bincount(li, w, n)
    ok = (area >= min_area_px) & (peak > k_peak * s_sm) & (S > 0)
    ok[0] = False
    if not ok.any():
        return empty, level, sigma
    xx, yy = xx.astype(np.float64), yy.astype(np.float64)
    Sx = np.bincount(li, w * xx, n)
    Sy = np.bincount(li, w * yy, n)
    Sxx = np.bincount(li, w * xx * xx, n)
    Sxy = np.bincount(li, w * xx * yy, n)
    Syy = np.bincount(li, w * yy * yy, n)
    idx = np.flatnonzero(ok)
    idx = idx[np.argsort(-S[idx], kind="stable")][:max_blobs]
    s = S[idx]
    mx, my = Sx[idx] / s, Sy[idx] / s
    cxx = (Sxx[idx] / s - mx * mx) * 4.0          # binned px^2 -> px^2
    cxy = (Sxy[idx] / s - mx * my) * 4.0
    cyy = (Syy[idx] / s - my * my) * 4.0
    mx, my = 2.0 * mx + 0.5, 2.0 * my + 0.5       # binned pixel I spans pixels 2I, 2I + 1
    tr, det = cxx + cyy, cxx * cyy - cxy * cxy
    disc = np.sqrt(np.clip(tr * tr / 4 - det, 0.0, None))
    l1, l2 = tr / 2 + disc, np.clip(tr / 2 - disc, 0.0, None)
    ang = 0.5 * np.arctan2(2 * cxy, cxx - cyy)
    axis = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    length = np.sqrt(np.clip(12.0 * (l1 - l2), 0.0, None))
    return Blobs(x=mx, y=my, flux=4.0 * s, peak_snr=peak[idx] / s_sm, axis=axis, length_px=length,
                 var_minor=l2, area=area[idx].astype(np.int64)), level, sigma


@njit(cache=True)
def _label_max(labels, values, n):
    """max(0, values of each label) (n,): ``np.maximum.at`` on zeros, compiled."""
    out = np.zeros(n)
    for i in range(labels.shape[0]):
        if values[i] > out[labels[i]]:
            out[labels[i]] = values[i]
    return out


def streak_jacobian(sensor: Sensor, x, y, exposure_s: float) -> np.ndarray:
    """d(streak vector)/d(omega) (n, 2, 3) px per rad/s at pixels (x, y).

    The first-order term of :func:`extract.tracking.streak_vectors_px`: over the
    exposure T a rate omega turns a direction s by ds = -(omega T) x s (the CONTRACT's
    kinematics), and the camera model (:func:`sim.camera.project`, with its
    distortion) maps that to pixels; the derivative is taken by central differences of
    the projection at +-1e-6 rad per axis (tests/test_solve.py checks it against
    ``streak_vectors_px``).
    """
    from ..sim.camera import camera_constants
    from ._fit_kernels import rotation_jacobian

    s = unproject(sensor, np.atleast_1d(x), np.atleast_1d(y))
    J = np.empty((len(s), 2, 3))
    # ds_k = -(d e_k) x s for the three axes, d = 1e-6 rad, and the six displaced
    # directions of each star projected (compiled: extract._fit_kernels.rotation_jacobian)
    rotation_jacobian(np.ascontiguousarray(s.reshape(-1, 3), dtype=float), 1e-6,
                      camera_constants(sensor), float(exposure_s), J)
    return J


def _fit(J: np.ndarray, m: np.ndarray, wt: np.ndarray, w0: np.ndarray, outlier_px: float,
         iters: int = 6, keep0: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """IRLS of m_i = +-J_i omega from ``w0``; returns omega, kept mask, weighted cost.

    Each step solves the weighted normal equations (3 x 3) of the kept blobs (compiled:
    :func:`extract._fit_kernels.streak_irls`); the first step's outlier scale is that of
    the blobs ``keep0`` (default: all)."""
    from ._fit_kernels import streak_irls

    keep0 = np.ones(len(m), np.bool_) if keep0 is None else np.asarray(keep0, np.bool_)
    w, keep, cost = streak_irls(np.ascontiguousarray(J, dtype=float),
                                np.ascontiguousarray(m, dtype=float),
                                np.ascontiguousarray(wt, dtype=float),
                                np.asarray(w0, dtype=float), keep0, float(outlier_px), iters)
    return w, keep, float(cost)


#: the pair start's cost must be below this fraction of the other starts' best to replace it
#: (on the bench's hostile frames, 200 per rate: at 0 deg/s it was 0.93-1.0 of theirs where
#: it was lower, none of those fields better for it; at 10 deg/s, where their fit had
#: collapsed onto the false blobs, 0.49-0.59)
PAIR_MARGIN = 0.8


def _pair_start(J: np.ndarray, m: np.ndarray, wt: np.ndarray, outlier_px: float,
                top: int = 12) -> tuple[np.ndarray, np.ndarray] | None:
    """The rate, of those that fit two of the ``top`` first blobs in the least-squares sense
    (4 equations, 3 unknowns, both relative signs), that the blobs agree with best (the
    lowest truncated cost of the IRLS), and the blobs within ``outlier_px`` of it: a
    consensus start (RANSAC over every pair; compiled:
    :func:`extract._fit_kernels.pair_consensus`); None if there is none."""
    from ._fit_kernels import pair_consensus

    J = np.ascontiguousarray(J, dtype=float)
    m = np.ascontiguousarray(m, dtype=float)
    w, _, found = pair_consensus(J, m, np.ascontiguousarray(wt, dtype=float),
                                 float(outlier_px), int(top))
    if not found:
        return None
    p = J @ w
    e = np.minimum(np.linalg.norm(m - p, axis=1), np.linalg.norm(m + p, axis=1))
    return w, e <= outlier_px


def estimate_streak_field(image: np.ndarray, sensor: Sensor, exposure_s: float, *,
                          blobs: Blobs | None = None, outlier_px: float = 3.0,
                          max_fit_blobs: int = 60, min_width_frac: float = 0.4) -> StreakField:
    """Estimate the body rate (up to sign) that smeared ``image`` (see the module docstring).

    Parameters
    ----------
    image : (H, W) array
    sensor : Sensor
        The camera model (focal length, principal point, distortion, PSF).
    exposure_s : float
        Exposure time (s): the rate is the streak field divided by it.
    blobs : Blobs, optional
        :func:`find_blobs` of the image, if already measured.
    outlier_px : float
        Blobs whose streak vector disagrees with the fit by more are dropped.
    max_fit_blobs : int
        The brightest blobs that enter the fit.
    min_width_frac : float
        Blobs whose minor-axis variance is below this fraction of the spot's
        (sigma^2 + 1/12) are not stars (hot pixels, cosmic-ray tracks) and do not enter.
    """
    if blobs is None:
        blobs, _, _ = find_blobs(image)
    T = float(exposure_s)
    nb = len(blobs)
    zero = StreakField(omega_rad_s=np.zeros(3), cov_rad2_s2=np.full((3, 3), np.nan),
                       exposure_s=T, boresight_px=np.zeros(2), n_blobs=nb, n_used=0,
                       rms_px=math.nan)
    if nb < 3:
        return zero
    # a star is at least as wide as the optics' spot: narrower blobs are hot pixels and
    # cosmic-ray tracks (a single pixel, a one-pixel line), whatever their length
    s2 = sensor.psf_sigma_px ** 2 + 1.0 / 12.0
    wide = np.flatnonzero(blobs.var_minor >= min_width_frac * s2)[:max_fit_blobs]
    b = Blobs(**{k: getattr(blobs, k)[wide] for k in blobs.__dataclass_fields__})
    if len(b) < 3:
        return zero
    m = b.axis * b.length_px[:, None]
    # weights: a blob's moments are noisier the fainter it is; saturating the weight at
    # a peak SNR of 15 (above it the moments' error is the model's, not the noise's) keeps
    # a few very bright blobs -- saturated or blended stars, cosmic-ray tracks -- from
    # ruling the fit and the choice between its starts
    wt = np.clip(b.peak_snr, 0.0, 15.0) ** 2
    J = streak_jacobian(sensor, b.x, b.y, T)
    # starts: the mean axis tensor (a cross-boresight rate), and pure boresight
    # rotations of either sense at the median ratio of length to radius
    Tm = np.einsum("n,ni,nj->ij", wt, m, m) / wt.sum()
    ev, evec = np.linalg.eigh(Tm)
    bc = evec[:, 1] * math.sqrt(max(ev[1], 0.0))
    f = sensor.focal_length_px
    starts = [np.array([bc[1], -bc[0], 0.0]) / (T * f)]
    r = np.hypot(b.x - sensor.cx_px, b.y - sensor.cy_px)
    far = r > 0.2 * min(sensor.width_px, sensor.height_px)
    if far.sum() >= 3:
        wz = float(np.median(b.length_px[far] / r[far])) / T
        starts += [np.array([0.0, 0.0, wz]), starts[0] + [0.0, 0.0, wz],
                   starts[0] - [0.0, 0.0, wz]]
    best = None
    for w0 in starts:
        w, keep, cost = _fit(J, m, wt, w0, outlier_px)
        if best is None or cost < best[2]:
            best = (w, keep, cost)
    # false blobs (cosmic-ray tracks, hot pixels) can outnumber the stars, and then the
    # starts above, and an IRLS scaled by all the blobs, are pulled off: the best rate of a
    # pair of bright blobs, its IRLS scaled by the blobs that agree with it, replaces
    # theirs when its cost is clearly lower (by PAIR_MARGIN; where the two are close, as
    # for the random moments of round spots, the answer stays that of the starts above)
    start = _pair_start(J, m, wt, outlier_px)
    if start is not None:
        w, keep, cost = _fit(J, m, wt, start[0], outlier_px, keep0=start[1])
        if cost < PAIR_MARGIN * best[2]:
            best = (w, keep, cost)
    w, keep, _ = best
    pred = np.einsum("nij,j->ni", J, w)
    sgn = np.where(np.einsum("ni,ni->n", pred, m) >= 0, 1.0, -1.0)
    res = m * sgn[:, None] - pred
    k = keep
    A = (J[k] * np.sqrt(wt[k])[:, None, None]).reshape(-1, 3)
    dof = max(1, 2 * int(k.sum()) - 3)
    s2 = float(np.sum(wt[k, None] * res[k] ** 2)) / dof
    try:
        cov = s2 * np.linalg.inv(A.T @ A)
    except np.linalg.LinAlgError:
        cov = np.full((3, 3), np.nan)
    i = int(np.argmax(np.abs(w)))
    if w[i] < 0:
        w = -w
    bore = streak_vectors_px(sensor, np.eye(3), np.array([[0.0, 0.0, 1.0]]), w, T)[0]
    rms = float(np.sqrt(np.mean(np.sum(res[k] ** 2, axis=1))))
    return StreakField(omega_rad_s=w, cov_rad2_s2=cov, exposure_s=T, boresight_px=bore,
                       n_blobs=nb, n_used=int(k.sum()), rms_px=rms)


def refine_along(image: np.ndarray, x: np.ndarray, y: np.ndarray, bkg: np.ndarray,
                 sensor: Sensor, field: StreakField, *, min_length_px: float = 3.0,
                 search_px: float = 3.0, step_px: float = 0.5, across: bool = True,
                 across_step_px: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """Centroids moved along their own streak to the peak of its matched filter.

    The full-frame detector matches every star with one streak (the principal
    point's); where the field's streak b(p) is longer or shorter, its response has a
    flat top and the peak may lie anywhere on it.  Here each star's profile along its
    own b(p) (bilinear samples every ``step_px``, summed across with the spot's
    Gaussian weights, less the background ``bkg``) is correlated with the along-track
    factor of the same streak (:func:`sim.psf.trail_density` on the line) over shifts
    of +-``search_px``; the peak, refined by a parabola, moves the centroid.  Stars
    with a streak shorter than ``min_length_px``, or whose peak is at the end of the
    search, are left as they were.  Then (``across``) each of those stars' profile across
    its streak (bilinear samples every ``across_step_px``, summed over the streak's length
    every 1 px) is correlated with the spot's Gaussian over shifts of +-1 px, and its
    peak, refined by a parabola, moves the centroid across: the detector's centroids of
    long streaks are off across them by up to ~0.3 px, far above their photon noise
    (against the frames' truth at 10 deg/s, the matched streaks brighter than 2500 DN:
    p90 of the across error 0.14 px before this step, 0.02 px after).

    Returns the new x, y and a mask of the stars moved along.
    """
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    n = len(x)
    moved = np.zeros(n, bool)
    if n == 0 or field.n_used == 0:
        return x.copy(), y.copy(), moved
    b = field.streak_at(sensor, x, y)
    L = np.hypot(b[:, 0], b[:, 1])
    use = np.flatnonzero(L >= min_length_px)
    if not len(use):
        return x.copy(), y.copy(), moved
    b, L = b[use], L[use]
    u = b / L[:, None]
    s = math.sqrt(sensor.psf_sigma_px ** 2 + 1.0 / 12.0)
    half = float(L.max()) / 2 + 3 * s + search_px
    t = np.arange(-half, half + 1e-9, step_px)
    c = np.arange(-2.0, 2.5, 1.0)
    wc = np.exp(-c * c / (2 * s * s))
    taus = np.arange(-search_px, search_px + 1e-9, step_px)
    img = np.asarray(image)
    if img.dtype != np.uint16:
        img = np.asarray(img, np.float32)
    # compiled: bilinear samples every step_px along the streak (5 across, Gaussian
    # weights), less the background, correlated with the along-track factor of eq (4)
    from ._fit_kernels import along_correlation

    Cr = along_correlation(np.ascontiguousarray(img), x[use], y[use],
                           np.ascontiguousarray(u), np.asarray(bkg, float)[use], L / 2.0, s, t,
                           c, wc, taus)
    tau, ok = _parabola_peak(Cr, taus, step_px)
    xn, yn = x.copy(), y.copy()
    xn[use[ok]] += tau[ok] * u[ok, 0]
    yn[use[ok]] += tau[ok] * u[ok, 1]
    moved[use[ok]] = True
    if across:
        # then across: the profile across the streak (samples every across_step_px, summed
        # over the streak's length every 1 px) correlated with the spot's Gaussian (a
        # template of zero length) over shifts of +-1 px
        from ._fit_kernels import across_correlation

        v = np.stack([-u[:, 1], u[:, 0]], axis=1)
        st = across_step_px
        ta = np.arange(-(3 * s + 1.0), 3 * s + 1.0 + 1e-9, st)
        ka = np.arange(-1.0, 1.0 + 1e-9, st)
        Ca = across_correlation(np.ascontiguousarray(img), xn[use], yn[use],
                                np.ascontiguousarray(u), np.asarray(bkg, float)[use], L / 2.0,
                                s, ta, ka)
        dc, oka = _parabola_peak(Ca, ka, st)
        xn[use[oka]] += dc[oka] * v[oka, 0]
        yn[use[oka]] += dc[oka] * v[oka, 1]
    return xn, yn, moved


def _parabola_peak(C: np.ndarray, grid: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Each row's peak of the correlations ``C`` (n, len(grid)) on the evenly spaced
    ``grid``: the largest sample moved by the parabola through it and its neighbours (at
    most half a step); and whether that peak is inside the grid and positive."""
    k = np.argmax(C, axis=1)
    r = np.arange(len(C))
    km = np.clip(k, 1, len(grid) - 2)
    c0, c1, c2 = C[r, km - 1], C[r, km], C[r, km + 1]
    den = c0 - 2 * c1 + c2
    frac = np.where(den < 0, 0.5 * (c0 - c2) / np.where(den < 0, den, -1.0), 0.0)
    peak = grid[km] + np.clip(frac, -0.5, 0.5) * step
    return peak, (k > 0) & (k < len(grid) - 1) & (c1 > 0)
