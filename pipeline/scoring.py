"""Scoring of extracted centroids against the truth, and the metrics, declared once.

Per frame (:func:`score_frame` -> :class:`FrameScore`):

* eq (15), the star-pair angular-distance error of the N extracted stars
  (N >= 2; frames with fewer are counted, not dropped):
  dtheta = (1/sqrt N) sqrt( 2/(N(N-1)) sum_{i<j} [ang(b_i, b_j) - ang(v_i, v_j)]^2 ),
  b the catalog unit vectors at the epoch, v the measured centroids through
  the camera model.  (The paper prints N-1 as the inner upper bound, a typo
  for N.)  Angles are computed as atan2(|a x b|, a . b), exact at all
  separations.
* extraction rate = extracted / guide stars in the field (the paper's
  definition, where any reported centroid counts; with a window budget, the
  min(budget, guide stars in the field) the tracker is responsible for: a
  guide star whose window would leave the detector counts as not extracted),
  and beside it the rate over the windows opened, the rate of *correct*
  extractions (centroid within ``correct_px`` of the rendered truth) and of
  false ones.
* per-star centroid errors against the rendered frame's truth, and the
  attitude from the extracted stars (Wahba / SVD) with its cross-boresight
  and roll errors.

Over frames: :data:`METRICS` says, once, for every per-frame field of
:class:`FrameScore`, its unit, meaning and the summary columns it reduces to;
:func:`summarise`, :data:`SUMMARY_COLUMNS`, the per-frame records of the
sweeps (:meth:`FrameScore.to_record` / :meth:`FrameScore.from_record`) and the
report's table are all derived from it.  A new metric is one field of
:class:`FrameScore`, its value in :func:`score_frame`, and one entry here.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..core.units import RAD_TO_ARCSEC
from ..extract.attitude import attitude_error_arcsec, solve_wahba
from ..sim.camera import unproject

__all__ = ["angular_distance_error", "FrameScore", "score_frame", "Metric", "Column", "Cell", "METRICS",
           "SUMMARY_COLUMNS", "summarise"]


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


@dataclass(frozen=True, kw_only=True)
class FrameScore:
    """Scores of one frame for one method (angles in arcsec, positions in px).

    The fields' units and reductions over frames are in :data:`METRICS`.
    """

    method: str = ""
    n_guide: int  # guide stars in the field (the tracker's share of them with a budget)
    n_extracted: int
    n_correct: int
    err_arcsec: float  # eq (15); NaN when n_extracted < 2
    err_clean_arcsec: float  # eq (15) through the exact camera model
    star_err_px: np.ndarray  # per extracted star, |centroid - truth| (NaN: no truth)
    cross_boresight_arcsec: float
    roll_arcsec: float
    time_s: float = float("nan")  # extraction wall time
    window_px: int = 0
    n_windows: int = -1  # windows opened (-1: as many as n_guide)

    def __post_init__(self) -> None:
        if self.n_windows < 0:
            object.__setattr__(self, "n_windows", self.n_guide)

    @property
    def rate(self) -> float:
        return self.n_extracted / self.n_guide if self.n_guide else float("nan")

    @property
    def window_rate(self) -> float:
        return self.n_extracted / self.n_windows if self.n_windows else float("nan")

    @property
    def correct_rate(self) -> float:
        return self.n_correct / self.n_guide if self.n_guide else float("nan")

    @property
    def false_rate(self) -> float:
        return (self.n_extracted - self.n_correct) / self.n_guide if self.n_guide else float("nan")

    @property
    def no_error(self) -> bool:
        """Eq (15) undefined in this frame (fewer than two stars extracted)."""
        return not math.isfinite(self.err_arcsec)

    def to_record(self) -> dict:
        """A JSON-ready record of the fields (NaN -> None, floats rounded for stable files)."""
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, np.ndarray):
                out[f.name] = [round(float(e), 6) if math.isfinite(e) else None for e in v]
            elif isinstance(v, float):
                out[f.name] = None if not math.isfinite(v) else round(v, 9)
            else:
                out[f.name] = v
        return out

    @classmethod
    def from_record(cls, record: dict) -> FrameScore:
        """The inverse of :meth:`to_record` (extra keys such as the condition are ignored)."""
        kw = {}
        for f in dataclasses.fields(cls):
            if f.name not in record:
                continue
            v = record[f.name]
            if f.name == "star_err_px":
                v = np.array([np.nan if e is None else e for e in v], dtype=float)
            elif f.type == "float":
                v = float("nan") if v is None else float(v)
            kw[f.name] = v
        return cls(**kw)


def score_frame(detections: np.ndarray, *, truth: np.ndarray, u_catalog: np.ndarray,
                C_true: np.ndarray, sensor, camera_sensor=None, correct_px: float = 2.0,
                method: str = "", time_s: float = float("nan"),
                window_px: int = 0, n_guide: int | None = None) -> FrameScore:
    """Score the detections of one frame's guide-star windows.

    Parameters
    ----------
    detections : (n,) structured array with ``ok``, ``x``, ``y``
        One row per guide star (``ok`` False: none found).
    truth : (n,) rows of sim.frame.TRUTH_DTYPE
        The rendered truth of each window's star (``X``, ``Y``: mid-exposure
        position; with a rolling shutter, at the star's own row time).
    u_catalog : (n, 3) array
        Catalog unit vectors (ICRS, at the epoch).
    C_true : (3, 3) array
        True mid-exposure attitude.
    sensor : Sensor
        The exact camera model.
    camera_sensor : Sensor, optional
        The camera model used to turn centroids into vectors (e.g. with a
        calibration error); default ``sensor``.
    n_guide : int, optional
        The extraction rate's denominator, the guide stars in the field (at least
        the n windows); default n.
    """
    ok = np.asarray(detections["ok"], dtype=bool)
    n_windows = len(ok)
    n_guide = n_windows if n_guide is None else int(n_guide)
    if n_guide < n_windows:
        raise ValueError(f"n_guide {n_guide} is below the {n_windows} windows scored")
    xs = np.asarray(detections["x"], dtype=float)[ok]
    ys = np.asarray(detections["y"], dtype=float)[ok]
    err_px = np.hypot(xs - np.asarray(truth["X"], dtype=float)[ok],
                      ys - np.asarray(truth["Y"], dtype=float)[ok])
    n_ext = int(ok.sum())
    b = np.asarray(u_catalog)[ok]
    camera = camera_sensor or sensor
    v = unproject(camera, xs, ys)
    err = angular_distance_error(b, v) * RAD_TO_ARCSEC
    clean = err if camera is sensor else angular_distance_error(
        b, unproject(sensor, xs, ys)) * RAD_TO_ARCSEC
    cb = roll = float("nan")
    if n_ext >= 2:
        cb, roll = attitude_error_arcsec(solve_wahba(v, b), C_true)
    return FrameScore(method=method, n_guide=n_guide, n_extracted=n_ext,
                      n_correct=int(np.sum(err_px <= correct_px)), err_arcsec=err,
                      err_clean_arcsec=clean, star_err_px=err_px,
                      cross_boresight_arcsec=float(cb), roll_arcsec=float(roll),
                      time_s=float(time_s), window_px=int(window_px), n_windows=n_windows)


# ---------------------------------------------------------------- reductions over frames

def _finite(a: np.ndarray) -> np.ndarray:
    return a[np.isfinite(a)]


def _stat(fn: Callable) -> Callable[[np.ndarray], float]:
    return lambda a: float(fn(a)) if a.size else float("nan")


_mean = _stat(np.mean)


def _rms(a):
    return float(np.sqrt(np.mean(a * a))) if a.size else float("nan")


def _pct(q):
    return _stat(lambda a: np.percentile(a, q))


@dataclass(frozen=True)
class Column:
    """One summary column: its name (with the unit), the reduction of the
    per-frame values, and whether non-finite values are left out first."""

    name: str
    reduce: Callable[[np.ndarray], float]
    finite_only: bool = True


@dataclass(frozen=True)
class Cell:
    """A column of the report's table: heading (with the unit), the summary
    columns shown in it (joined by " / "), decimals."""

    heading: str
    columns: tuple[str, ...]
    digits: int = 2


@dataclass(frozen=True)
class Metric:
    """A per-frame quantity of :class:`FrameScore` (a field or property).

    ``pooled``: per-star arrays are concatenated over frames before reducing.
    ``report``: its cells in the report's table of every method.
    """

    attr: str
    unit: str
    doc: str
    columns: tuple[Column, ...]
    pooled: bool = False
    report: tuple[Cell, ...] = ()


#: Every metric once: what it is, its unit, and its summary columns.  The order
#: of the columns is the order of the result files.
METRICS: tuple[Metric, ...] = (
    Metric("err_arcsec", "arcsec", "eq (15), the star-pair angular-distance error",
           (Column("err_mean_arcsec", _mean), Column("err_3sigma_arcsec",
                                                    _stat(lambda a: 3.0 * np.std(a)))),
           report=(Cell("Δθ mean (″)", ("err_mean_arcsec",)),
                   Cell("Δθ 3σ (″)", ("err_3sigma_arcsec",)))),
    Metric("rate", "", "extraction rate: extracted / guide stars in the field (the paper's gamma)",
           (Column("rate_mean", _mean, False), Column("rate_max", _stat(np.max), False),
            Column("rate_min", _stat(np.min), False)), report=(Cell("γ mean", ("rate_mean",), 3), Cell("γ min", ("rate_min",), 3))),
    Metric("time_s", "s", "wall time of the extraction alone",
           (Column("time_100_frames_s", _stat(lambda a: 100.0 * np.sum(a) / len(a)),
                   finite_only=False),), report=(Cell("t/100 frames (s)", ("time_100_frames_s",), 3),)),
    Metric("window_rate", "", "extracted / windows opened",
           (Column("window_rate_mean", _mean, False), Column("window_rate_min", _stat(np.min), False)),
           report=(Cell("γ windows mean / min", ("window_rate_mean", "window_rate_min"), 3),)),
    Metric("correct_rate", "", "centroid within correct_px of the truth / guide stars",
           (Column("correct_rate_mean", _mean, False),), report=(Cell("correct γ", ("correct_rate_mean",), 3),)),
    Metric("false_rate", "", "reported but farther than correct_px / guide stars",
           (Column("false_rate_mean", _mean, False),), report=(Cell("false γ", ("false_rate_mean",), 3),)),
    Metric("n_extracted", "", "stars extracted",
           (Column("frames", lambda a: len(a), finite_only=False),)),
    Metric("no_error", "", "frames whose eq (15) is undefined (fewer than two stars)",
           (Column("frames_below_2_stars", np.sum, finite_only=False),)),
    Metric("n_guide", "", "guide stars in the field (the tracker's share with a window budget)",
           (Column("guide_stars_mean", _mean, False),), report=(Cell("guide stars", ("guide_stars_mean",), 1),)),
    Metric("n_windows", "", "windows opened",
           (Column("windows_mean", _mean, False),), report=(Cell("windows", ("windows_mean",), 1),)),
    Metric("star_err_px", "px", "per-star centroid error against the rendered truth",
           (Column("star_err_median_px", _stat(np.median)), Column("star_err_p68_px", _pct(68.27)),
            Column("star_err_p95_px", _pct(95)), Column("star_err_max_px", _stat(np.max)),
            Column("star_err_median_arcsec", _stat(np.median)),
            Column("star_err_p68_arcsec", _pct(68.27)), Column("star_err_p95_arcsec", _pct(95))),
           pooled=True, report=(Cell("star error median / p68 / p95 (″)", (
               "star_err_median_arcsec", "star_err_p68_arcsec", "star_err_p95_arcsec"), 1),)),
    Metric("cross_boresight_arcsec", "arcsec", "attitude error across the boresight (Wahba)",
           (Column("cross_boresight_rms_arcsec", _rms),),
           report=(Cell("attitude cross-boresight rms (″)", ("cross_boresight_rms_arcsec",)),)),
    Metric("roll_arcsec", "arcsec", "attitude error about the boresight (Wahba)",
           (Column("roll_rms_arcsec", _rms),), report=(Cell("roll rms (″)", ("roll_rms_arcsec",)),)),
    Metric("err_clean_arcsec", "arcsec", "eq (15) through the exact camera model",
           (Column("err_clean_mean_arcsec", _mean),),
           report=(Cell("Δθ perfect calibration (″)", ("err_clean_mean_arcsec",)),)),
)

#: The summary columns, in file order.
SUMMARY_COLUMNS: tuple[str, ...] = tuple(c.name for m in METRICS for c in m.columns)


def summarise(scores: list[FrameScore], *, pixel_arcsec: float) -> dict[str, float]:
    """Reduce frame scores to the :data:`SUMMARY_COLUMNS` (pixel columns named
    ``*_arcsec`` are converted with ``pixel_arcsec``)."""
    out: dict[str, float] = {}
    for m in METRICS:
        if m.pooled:
            parts = [np.asarray(getattr(s, m.attr), dtype=float) for s in scores]
            values = np.concatenate(parts) if parts else np.zeros(0)
        else:
            values = np.array([getattr(s, m.attr) for s in scores], dtype=float)
        for c in m.columns:
            v = c.reduce(_finite(values) if c.finite_only else values)
            if m.unit == "px" and c.name.endswith("_arcsec"):
                v *= pixel_arcsec
            out[c.name] = int(v) if c.name.startswith("frames") else v
    return out
