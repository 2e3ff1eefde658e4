"""Scoring of extracted centroids against the truth: eq (15), extraction rates,
per-star errors and attitude errors.  One module for reproduce, sweep and bench.

Per frame (:func:`score_frame`):

* eq (15), the star-pair angular-distance error of the N extracted stars
  (N >= 2; frames with fewer are counted, not dropped):
  dtheta = (1/sqrt N) sqrt( 2/(N(N-1)) sum_{i<j} [ang(b_i, b_j) - ang(v_i, v_j)]^2 ),
  b the catalog unit vectors at the epoch, v the measured centroids through
  the camera model.  (The paper prints N-1 as the inner upper bound, a typo
  for N.)  Angles are computed as atan2(|a x b|, a . b), exact at all
  separations.
* extraction rate = extracted / guide stars in the field (the paper's
  definition, where any reported centroid counts), and beside it the
  rate of *correct* extractions (centroid within ``correct_px`` of the
  truth) and of false ones.
* per-star centroid errors (px and arcsec: median, 68th and 95th percentiles, maximum), and the attitude from the extracted stars
  (Wahba / SVD) with its cross-boresight and roll errors.

Over frames (:func:`summarise`): mean and 3 sigma of eq (15), mean / max /
min of the rates, pooled per-star error percentiles, attitude rms.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from starsmear.core.units import RAD_TO_ARCSEC
from starsmear.extract.attitude import attitude_error_arcsec, solve_wahba

__all__ = ["angular_distance_error", "FrameScore", "score_frame", "summarise", "SUMMARY_COLUMNS"]


def _pair_angles(u: np.ndarray) -> np.ndarray:
    i, j = np.triu_indices(len(u), 1)
    cross = np.linalg.norm(np.cross(u[i], u[j]), axis=1)
    return np.arctan2(cross, np.einsum("ij,ij->i", u[i], u[j]))


def angular_distance_error(b: np.ndarray, v: np.ndarray) -> float:
    """Eq (15) in radians for matched unit vectors ``b`` (catalog) and ``v`` (measured).

    Returns NaN when fewer than two stars are given.
    """
    b = np.asarray(b, dtype=float)
    v = np.asarray(v, dtype=float)
    n = len(b)
    if n < 2:
        return float("nan")
    d = _pair_angles(b) - _pair_angles(v)
    return float(np.sqrt(2.0 / (n * (n - 1)) * np.sum(d * d)) / np.sqrt(n))


@dataclass(frozen=True)
class FrameScore:
    """Scores of one frame for one method (angles in arcsec, positions in px)."""

    n_guide: int
    n_extracted: int
    n_correct: int
    err_arcsec: float  # eq (15); NaN when n_extracted < 2
    star_err_px: np.ndarray  # per extracted star, |centroid - truth|
    cross_boresight_arcsec: float
    roll_arcsec: float

    @property
    def rate(self) -> float:
        return self.n_extracted / self.n_guide if self.n_guide else float("nan")

    @property
    def correct_rate(self) -> float:
        return self.n_correct / self.n_guide if self.n_guide else float("nan")

    @property
    def false_rate(self) -> float:
        return (self.n_extracted - self.n_correct) / self.n_guide if self.n_guide else float("nan")


def score_frame(*, ok: np.ndarray, x: np.ndarray, y: np.ndarray, x_true: np.ndarray,
                y_true: np.ndarray, u_catalog: np.ndarray, C_true: np.ndarray, sensor,
                correct_px: float = 2.0, camera_sensor=None) -> FrameScore:
    """Score the detections of one frame's guide-star windows.

    Parameters
    ----------
    ok, x, y : (n,) arrays
        Detections, one per guide star in the field (``ok`` False: none found
        or window not opened).
    x_true, y_true : (n,) arrays
        True mid-exposure positions.
    u_catalog : (n, 3) array
        Catalog unit vectors (ICRS, at the epoch).
    C_true : (3, 3) array
        True mid-exposure attitude.
    sensor : Sensor
        The camera model used to turn centroids into vectors.
    camera_sensor : Sensor, optional
        A different camera model for the measured vectors (e.g. with a
        calibration error); default ``sensor``.
    """
    from starsmear.sim.camera import unproject

    ok = np.asarray(ok, dtype=bool)
    n_guide = len(ok)
    xs, ys = np.asarray(x, dtype=float)[ok], np.asarray(y, dtype=float)[ok]
    err_px = np.hypot(xs - np.asarray(x_true)[ok], ys - np.asarray(y_true)[ok])
    n_ext = int(ok.sum())
    v = unproject(camera_sensor or sensor, xs, ys)
    b = np.asarray(u_catalog)[ok]
    err = angular_distance_error(b, v) * RAD_TO_ARCSEC
    cb = roll = float("nan")
    if n_ext >= 2:
        cb, roll = attitude_error_arcsec(solve_wahba(v, b), C_true)
    return FrameScore(n_guide=n_guide, n_extracted=n_ext, n_correct=int(np.sum(err_px <= correct_px)),
                      err_arcsec=err, star_err_px=err_px, cross_boresight_arcsec=cb,
                      roll_arcsec=roll)


SUMMARY_COLUMNS = ("err_mean_arcsec", "err_3sigma_arcsec", "rate_mean", "rate_max", "rate_min",
                   "correct_rate_mean", "false_rate_mean", "frames", "frames_below_2_stars",
                   "guide_stars_mean", "star_err_median_px", "star_err_p68_px", "star_err_p95_px",
                   "star_err_max_px", "star_err_median_arcsec", "star_err_p68_arcsec",
                   "star_err_p95_arcsec", "cross_boresight_rms_arcsec", "roll_rms_arcsec")


def summarise(scores: list[FrameScore], *, pixel_arcsec: float) -> dict[str, float]:
    """Aggregate frame scores (the columns of :data:`SUMMARY_COLUMNS`)."""
    err = np.array([s.err_arcsec for s in scores], dtype=float)
    good = np.isfinite(err)
    rates = np.array([s.rate for s in scores], dtype=float)
    star = np.concatenate([s.star_err_px for s in scores]) if scores else np.zeros(0)
    cb = np.array([s.cross_boresight_arcsec for s in scores], dtype=float)
    ro = np.array([s.roll_arcsec for s in scores], dtype=float)

    def stat(fn, a):
        return float(fn(a)) if a.size else float("nan")

    return {
        "err_mean_arcsec": stat(np.mean, err[good]),
        "err_3sigma_arcsec": 3.0 * stat(np.std, err[good]),
        "rate_mean": stat(np.mean, rates),
        "rate_max": stat(np.max, rates),
        "rate_min": stat(np.min, rates),
        "correct_rate_mean": stat(np.mean, np.array([s.correct_rate for s in scores])),
        "false_rate_mean": stat(np.mean, np.array([s.false_rate for s in scores])),
        "frames": len(scores),
        "frames_below_2_stars": int(np.sum(~good)),
        "guide_stars_mean": stat(np.mean, np.array([s.n_guide for s in scores], dtype=float)),
        "star_err_median_px": stat(np.median, star),
        "star_err_p68_px": stat(lambda a: np.percentile(a, 68.27), star),
        "star_err_p95_px": stat(lambda a: np.percentile(a, 95), star),
        "star_err_max_px": stat(np.max, star),
        "star_err_median_arcsec": stat(np.median, star) * pixel_arcsec,
        "star_err_p68_arcsec": stat(lambda a: np.percentile(a, 68.27), star) * pixel_arcsec,
        "star_err_p95_arcsec": stat(lambda a: np.percentile(a, 95), star) * pixel_arcsec,
        "cross_boresight_rms_arcsec": stat(lambda a: np.sqrt(np.mean(a * a)), cb[np.isfinite(cb)]),
        "roll_rms_arcsec": stat(lambda a: np.sqrt(np.mean(a * a)), ro[np.isfinite(ro)]),
    }
