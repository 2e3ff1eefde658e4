"""The tracking loop over a sequence: with a gyro, without one, and with a gyro that fails.

A star sensor's job from the first frame on: lost in space on the first
frame (an ``acquire`` function: the solver of :mod:`starsmear.extract.lis`,
or any callable with its signature), then tracking: the windows of frame k
are predicted from the previous attitude estimate and a rate -- the gyro's
(``mode="gyro"``), the sensor's own estimate (``"gyro_free"``), or the gyro's
until it fails at ``gyro_fail_frame`` and the own estimate after
(``"gyro_fail"``) -- the extractor's templates take the streak of that rate,
the attitude is solved from the identified window stars (weighted SVD) and
checked (enough stars, a residual test); the rate is the line through the
last attitudes (:func:`extract.rate.rate_from_attitudes`).  When tracking
fails the frame is solved lost in space again (a re-acquisition).  A rate
known only up to its sign (the streaks of one global-shutter frame) cannot
predict a window, so the frame after a first acquisition is acquired again
and the two attitudes give the signed rate.

Per-frame stages, like every other stage (:mod:`pipeline.stages`):
``predict`` (prior -> guide, plan), ``cut_windows``, ``extract``,
``attitude`` (windows, extractions, prior -> estimate).  :class:`Tracker`
carries the estimate of frame k into frame k + 1 as its ``prior``.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..catalog.stars import julian_year_tt
from ..core.errors import StarsmearError
from ..core.units import RAD_TO_ARCSEC
from ..extract.attitude import attitude_error_arcsec, solve_wahba
from ..extract.rate import RateEstimate, fuse_rates, rate_from_attitudes
from ..extract.tracking import TrackingConfig, TrackingWindows, streak_vectors_px
from ..sim.attitude import AngularMotion, propagate, radec_roll_from_attitude
from ..sim.camera import project, unproject
from ..sim.field import stars_in_field
from .frame import FrameData, GuideStars
from .stages import CutWindows, Extract, Pipeline, _need, register_stage

__all__ = ["TrackState", "Acquisition", "LoopConfig", "Predict", "SolveAttitude", "Tracker",
           "LoopRecord", "LOOP_MODES", "loop_summary", "wahba_covariance"]

LOOP_MODES = ("gyro", "gyro_free", "gyro_fail")


@dataclass(frozen=True, kw_only=True, eq=False)
class TrackState:
    """What the tracker knows after a frame.

    t_s : mid-exposure time (s from the sequence's first frame)
    attitude : (3, 3) ICRS -> sensor estimate; attitude_cov (3, 3) rad^2, sensor axes
    rate : the body-rate estimate (None: unknown)
    history : the last ((t_s, attitude, attitude_cov), ...) for the rate
    mode : "lost-in-space" or "tracking"
    stars_matched : stars used in the attitude
    """

    t_s: float
    attitude: np.ndarray
    attitude_cov: np.ndarray
    rate: RateEstimate | None
    history: tuple = ()
    mode: str = "tracking"
    stars_matched: int = 0


@dataclass(frozen=True, kw_only=True, eq=False)
class Acquisition:
    """A lost-in-space solution, as :class:`Tracker` needs it."""

    attitude: np.ndarray
    attitude_cov: np.ndarray
    rate: RateEstimate | None
    stars_matched: int


@dataclass(frozen=True, kw_only=True)
class LoopConfig:
    """Parameters of the loop.

    max_windows : windows per frame (the tracker's budget), brightest guide stars first
    min_stars : fewer identified stars than this fails the frame
    max_residual_arcsec : an rms star residual above this fails the frame
    outlier_arcsec : stars farther than this from the solution are dropped (once)
    rate_frames : attitudes in the rate's line fit
    gyro_fail_frame : first frame without the gyro (``gyro_fail`` mode)
    guide_mag_max : faintest guide star (V)
    """

    max_windows: int = 16
    min_stars: int = 4
    max_residual_arcsec: float = 120.0
    outlier_arcsec: float = 150.0
    rate_frames: int = 4
    gyro_fail_frame: int = 50
    guide_mag_max: float = 6.38
    window_min_px: int = 15

    def __post_init__(self) -> None:
        if self.max_windows < 1 or self.min_stars < 3 or self.rate_frames < 2:
            raise StarsmearError("max_windows >= 1, min_stars >= 3 and rate_frames >= 2 needed")


def _frame_epoch_jyear(data: FrameData) -> float:
    return julian_year_tt(data.scene.epoch if data.scene is not None else data.frame.epoch)


class Predict:
    """Open the windows of a frame from the prior estimate and a rate.

    The rate is ``data.prior.rate`` unless a gyro rate is given (``gyro_rate``
    callable: data -> (3,) rad/s).  Guide stars: the catalog's stars with V <=
    ``guide_mag_max`` whose predicted position is on the detector, the
    ``max_windows`` brightest.  Window size: the streak, 6 PSF sigmas and 6
    predicted sigmas of the position (attitude and rate covariances over the
    frame interval).
    """

    name = "predict"
    needs = ("prior",)
    gives = ("guide", "plan")

    def __init__(self, catalog, config: LoopConfig | None = None, *, gyro_rate=None):
        self.catalog = catalog
        self.config = config or LoopConfig()
        self.gyro_rate = gyro_rate

    def run(self, data: FrameData) -> FrameData:
        prior: TrackState = _need(data, "prior")
        sensor, cfg, T = data.sensor, self.config, data.exposure_s
        dt = data.frame_interval_s
        if self.gyro_rate is not None:
            w = np.asarray(self.gyro_rate(data), dtype=float)
            w_cov = np.eye(3) * (0.01 * math.pi / 180) ** 2
        else:
            if prior.rate is None or not prior.rate.sign_resolved:
                raise StarsmearError("predict: the prior has no signed rate")
            w, w_cov = prior.rate.omega_rad_s, prior.rate.cov
        alpha = None if self.gyro_rate is not None or prior.rate is None else prior.rate.accel_rad_s2
        motion = (AngularMotion.constant(w) if alpha is None
                  else AngularMotion(rate_rad_s=w, accel_rad_s2=alpha))
        C_pred = propagate(prior.attitude, motion, dt)
        if alpha is not None:  # the rate at this frame's mid-exposure
            w = w + alpha * dt
        stars = stars_in_field(self.catalog, C_pred, sensor, epoch=_frame_epoch_jyear(data),
                               motion=AngularMotion.constant(w), exposure_s=T,
                               max_vmag=cfg.guide_mag_max)
        x, y = project(sensor, stars.u_icrs @ C_pred.T)
        f = sensor.focal_length_px
        pos_var = np.trace(prior.attitude_cov[:2, :2]) + np.trace(w_cov[:2, :2]) * dt * dt
        pred_px = f * math.sqrt(max(pos_var, 0.0))
        L = math.hypot(w[0], w[1]) * T * f + abs(w[2]) * T * math.hypot(sensor.width_px,
                                                                        sensor.height_px) / 2
        N = max(cfg.window_min_px, int(math.ceil(L + 6 * sensor.psf_sigma_px + 6 * pred_px)) + 1)
        with np.errstate(invalid="ignore"):
            origins = np.floor(np.stack([x, y], 1) - (N - 1) / 2 + 0.5)
        inside = (np.all(np.isfinite(origins), axis=1) & (origins[:, 0] >= 0)
                  & (origins[:, 1] >= 0) & (origins[:, 0] + N <= sensor.width_px)
                  & (origins[:, 1] + N <= sensor.height_px))
        sel = np.flatnonzero(inside)
        sel = sel[np.argsort(stars.vmag[sel], kind="stable")][:cfg.max_windows]
        guide = GuideStars(ids=np.asarray(stars.ids[sel], dtype=np.int64),
                           u_icrs=stars.u_icrs[sel], vmag=stars.vmag[sel])
        n = len(sel)
        centre = np.stack([x[sel], y[sel]], 1)
        plan = TrackingWindows(window_px=N, origins=origins[sel].astype(np.int64),
                               star_index=np.arange(n), centre_px=centre,
                               true_px=np.full((n, 2), np.nan),
                               blur_px=streak_vectors_px(sensor, C_pred, guide.u_icrs, w, T),
                               omega_gyro_rad_s=w)
        return dataclasses.replace(data, guide=guide, plan=plan)


def _residuals_rad(body: np.ndarray, ref: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Angle (rad) between each measured direction and its catalog star through ``C``."""
    return np.arccos(np.clip(np.einsum("ij,ij->i", body, ref @ C.T), -1, 1))


def _history_rate(history: tuple) -> RateEstimate:
    """The rate through a history of (t, attitude, covariance) (:func:`rate_from_attitudes`)."""
    ts, Cs, covs = zip(*history, strict=True)
    return rate_from_attitudes(ts, np.stack(Cs), np.stack(covs))


def wahba_covariance(body: np.ndarray, sigma_rad: float) -> np.ndarray:
    """Attitude error covariance (3, 3), sensor axes, of n unit vectors with isotropic
    errors ``sigma_rad`` (Shuster's QUEST covariance, sigma^2 (sum I - b b^T)^-1)."""
    M = len(body) * np.eye(3) - body.T @ body
    return sigma_rad ** 2 * np.linalg.pinv(M)


class SolveAttitude:
    """The attitude of a tracked frame from its identified window stars, checked.

    Weighted SVD of the detected stars' directions against the windows' catalog
    stars; stars farther than ``outlier_arcsec`` from the solution are dropped
    and the rest solved again; the frame fails (``estimate`` None) with fewer
    than ``min_stars`` or an rms residual over ``max_residual_arcsec``.  The
    covariance is the QUEST one with the residuals' rms; the rate is the line
    through the last ``rate_frames`` attitudes.
    """

    name = "attitude"
    needs = ("windows", "guide", "extractions", "prior")
    gives = ("estimate",)

    def __init__(self, config: LoopConfig | None = None):
        self.config = config or LoopConfig()

    def run(self, data: FrameData) -> FrameData:
        cfg = self.config
        w, guide, prior = _need(data, "windows"), _need(data, "guide"), _need(data, "prior")
        det = data.extractions[0].detections
        ok = np.flatnonzero(det["ok"])
        if len(ok) < cfg.min_stars:
            return dataclasses.replace(data, estimate=None)
        body = unproject(data.sensor, det["x"][ok], det["y"][ok])
        tau = data.sensor.row_readout_us * 1e-6
        if tau > 0 and data.plan is not None:
            # a rolling shutter sees star i at t_i = (y_i - c_y) tau: carry its direction
            # back to the centre row's mid-exposure with the rate the windows were planned with
            t_i = (det["y"][ok] - data.sensor.cy_px) * tau
            body = Rotation.from_rotvec(np.outer(t_i, data.plan.omega_gyro_rad_s)).apply(body)
        ref = guide.u_icrs[w.star_index[ok]]
        C = solve_wahba(body, ref)
        res = _residuals_rad(body, ref, C) * RAD_TO_ARCSEC
        keep = res <= cfg.outlier_arcsec
        if keep.sum() < cfg.min_stars:
            return dataclasses.replace(data, estimate=None)
        if not keep.all():
            body, ref = body[keep], ref[keep]
            C = solve_wahba(body, ref)
            res = _residuals_rad(body, ref, C) * RAD_TO_ARCSEC
        n = len(body)
        rms = float(np.sqrt(np.mean(res ** 2) * n / max(n - 1.5, 1.0)))
        if rms > cfg.max_residual_arcsec:
            return dataclasses.replace(data, estimate=None)
        cov = wahba_covariance(body, max(rms, 0.5) / RAD_TO_ARCSEC)
        t = prior.t_s + data.frame_interval_s
        history = (prior.history + ((t, C, cov),))[-cfg.rate_frames:]
        rate = _history_rate(history) if len(history) >= 2 else prior.rate
        est = TrackState(t_s=t, attitude=C, attitude_cov=cov, rate=rate, history=history,
                         mode="tracking", stars_matched=n)
        return dataclasses.replace(data, estimate=est)


register_stage(Predict)
register_stage(SolveAttitude)


@dataclass(frozen=True, kw_only=True)
class LoopRecord:
    """One frame of a loop: the estimate and, where the frame has a truth, its errors.

    Angles in degrees, errors in arcsec, rates in deg/s.  ``correct``: the
    cross-boresight error within 3 times the stated 1-sigma (and at most
    ``correct_floor_arcsec`` for a sigma below it).
    """

    frame: int
    t_s: float
    mode: str
    solved: bool
    reacquired: bool
    stars_matched: int
    ra_deg: float
    dec_deg: float
    roll_deg: float
    sigma_arcsec: float
    rate_deg_s: tuple[float, float, float]
    rate_sigma_deg_s: tuple[float, float, float]
    cross_err_arcsec: float = math.nan
    roll_err_arcsec: float = math.nan
    rate_err_deg_s: tuple[float, float, float] = (math.nan,) * 3
    correct: bool | None = None
    time_ms: float = math.nan


_DEG = 180.0 / math.pi


def _record(k, data: FrameData, est: TrackState | None, reacq: bool, t_ms: float,
            floor_arcsec: float) -> LoopRecord:
    nan3 = (math.nan,) * 3
    if est is None:
        return LoopRecord(frame=k, t_s=math.nan, mode="lost", solved=False, reacquired=reacq,
                          stars_matched=0, ra_deg=math.nan, dec_deg=math.nan, roll_deg=math.nan,
                          sigma_arcsec=math.nan, rate_deg_s=nan3, rate_sigma_deg_s=nan3,
                          correct=False if _has_truth(data) else None, time_ms=t_ms)
    ra, dec, roll = (math.degrees(v) for v in radec_roll_from_attitude(est.attitude))
    sig = float(math.sqrt(max(np.trace(est.attitude_cov[:2, :2]), 0.0)) * RAD_TO_ARCSEC)
    rate = tuple(float(v) for v in (est.rate.omega_rad_s * _DEG if est.rate is not None
                                    and est.rate.sign_resolved else np.full(3, np.nan)))
    rsig = tuple(float(v) for v in (est.rate.sigma_rad_s * _DEG if est.rate is not None
                                    else np.full(3, np.nan)))
    rec = dict(frame=k, t_s=est.t_s, mode=est.mode, solved=True, reacquired=reacq,
               stars_matched=est.stars_matched, ra_deg=ra % 360.0, dec_deg=dec,
               roll_deg=roll % 360.0, sigma_arcsec=sig, rate_deg_s=rate, rate_sigma_deg_s=rsig,
               time_ms=t_ms)
    if _has_truth(data):
        cross, rl = attitude_error_arcsec(est.attitude, data.attitude)
        rec.update(cross_err_arcsec=cross, roll_err_arcsec=rl,
                   correct=bool(cross <= max(3 * sig, floor_arcsec)))
        if est.rate is not None and est.rate.sign_resolved:
            rec["rate_err_deg_s"] = tuple(float(v) for v in
                                          (est.rate.omega_rad_s - data.rate_rad_s) * _DEG)
    return LoopRecord(**rec)


def _has_truth(data: FrameData) -> bool:
    if data.scene is not None:
        return True
    return data.frame is not None and len(data.frame.truth) > 0


class Tracker:
    """Run the loop over a sequence of frames (module docstring).

    Parameters
    ----------
    acquire : callable FrameData -> Acquisition or None
        The lost-in-space solver of a full frame.
    catalog : StarTable
        The catalog the windows are predicted from.
    method : str
        The extractor of the tracking windows.
    mode : "gyro", "gyro_free" or "gyro_fail"
    gyro : TrackingConfig, optional
        The gyro's errors (bias, noise) for the modes that use it.
    correct_floor_arcsec : float
        A solution within this of the truth counts as correct whatever its sigma.
    """

    def __init__(self, *, acquire: Callable[[FrameData], Acquisition | None], catalog,
                 method: str = "simple", mode: str = "gyro_free",
                 config: LoopConfig | None = None, gyro: TrackingConfig | None = None,
                 correct_floor_arcsec: float = 10.0):
        if mode not in LOOP_MODES:
            raise StarsmearError(f"loop mode must be one of {', '.join(LOOP_MODES)}, got {mode!r}")
        self.acquire = acquire
        self.config = config or LoopConfig()
        self.mode = mode
        self.gyro = gyro or TrackingConfig()
        self.floor = float(correct_floor_arcsec)
        self._tail = (CutWindows(), Extract([method]), SolveAttitude(self.config))
        self._free = Pipeline((Predict(catalog, self.config),) + self._tail,
                              given=("sensor", "rng", "index", "frame_interval_s", "scene",
                                     "frame", "prior"))
        self._gyro = Pipeline((Predict(catalog, self.config, gyro_rate=self._gyro_rate),)
                              + self._tail, given=("sensor", "rng", "index", "frame_interval_s",
                                                   "scene", "frame", "prior"))

    def _gyro_rate(self, data: FrameData) -> np.ndarray:
        g = self.gyro
        return data.rate_rad_s + g._bias + data.rng.normal(0.0, g.gyro_noise_rad_s, size=3)

    def _uses_gyro(self, k: int) -> bool:
        return self.mode == "gyro" or (self.mode == "gyro_fail" and k < self.config.gyro_fail_frame)

    def _acquire(self, data: FrameData, prior: TrackState | None, t: float) -> TrackState | None:
        a = self.acquire(data)
        if a is None:
            return None
        history = (prior.history if prior is not None else ()) + ((t, a.attitude, a.attitude_cov),)
        history = history[-self.config.rate_frames:]
        rate = a.rate
        if len(history) >= 2:
            line = _history_rate(history)
            # this frame's own streaks measure the rate too (best about the boresight, where
            # the attitudes' roll is weak): the line gives their sign
            rate = line if a.rate is None else fuse_rates(line, a.rate)
        return TrackState(t_s=t, attitude=a.attitude, attitude_cov=a.attitude_cov, rate=rate,
                          history=history, mode="lost-in-space", stars_matched=a.stars_matched)

    def run(self, frames: Iterable[FrameData]) -> list[LoopRecord]:
        """One :class:`LoopRecord` per frame, in order."""
        out: list[LoopRecord] = []
        state: TrackState | None = None
        t = 0.0
        for k, data in enumerate(frames):
            if k:
                t += data.frame_interval_s
            t0 = time.perf_counter()
            est, reacq = None, False
            can_track = state is not None and (
                self._uses_gyro(k) or (state.rate is not None and state.rate.sign_resolved))
            if can_track:
                pipe = self._gyro if self._uses_gyro(k) else self._free
                try:
                    # the prediction spans the time since the last solved frame
                    est = pipe.run(dataclasses.replace(data, prior=state,
                                                       frame_interval_s=t - state.t_s)).estimate
                except StarsmearError:
                    est = None
                reacq = est is None
            if est is None:
                est = self._acquire(data, state if k else None, t)
                if est is not None and est.history and abs(est.history[-1][0] - t) > 1e-12:
                    raise RuntimeError("loop time bookkeeping")
            if est is None and state is not None:
                # keep the rate's history across a frame that nobody could solve
                state = dataclasses.replace(state, history=())
            else:
                state = est
            out.append(_record(k, data, est, reacq, (time.perf_counter() - t0) * 1e3, self.floor))
        return out


def loop_summary(records: Sequence[LoopRecord]) -> dict:
    """Fractions and medians over a loop's records (frames with a truth)."""
    scored = [r for r in records if r.correct is not None]
    n = len(scored)
    err = np.array([r.rate_err_deg_s for r in scored if r.solved], dtype=float).reshape(-1, 3)
    return {
        "frames": len(records),
        "correct_frac": sum(bool(r.correct) for r in scored) / n if n else math.nan,
        "solved_frac": sum(r.solved for r in records) / len(records) if records else math.nan,
        "reacquisitions": sum(r.reacquired for r in records),
        "acquisitions": sum(r.mode == "lost-in-space" for r in records),
        "cross_err_median_arcsec": float(np.nanmedian([r.cross_err_arcsec for r in scored]))
        if n else math.nan,
        "rate_err_rms_deg_s": tuple(float(v) for v in np.sqrt(np.nanmean(err ** 2, axis=0)))
        if len(err) else (math.nan,) * 3,
        "time_ms_median_tracking": float(np.median([r.time_ms for r in records
                                                    if r.mode == "tracking"]))
        if any(r.mode == "tracking" for r in records) else math.nan,
    }


def truth_acquisition(method: str = "simple", *, max_windows: int = 16):
    """An ``acquire`` that knows the identities: the frame's guide stars from its truth,
    windows at their true positions, the attitude from the extracted ones.

    The start of a sequence whose first attitude is given (a test double for the
    lost-in-space solver, and the "known start" of experiments); it gives no rate.
    """
    from .stages import GuideFromTruth, GuideSelection, Track

    cfg = LoopConfig(max_windows=max_windows)

    def acquire(data: FrameData) -> Acquisition | None:
        guide = (GuideSelection(max_tracked=max_windows) if data.scene is not None
                 else GuideFromTruth())
        pipe = Pipeline([guide, Track(mode="truth"), CutWindows(), Extract([method])])
        out = pipe.run(data)
        det = out.extractions[0].detections
        ok = np.flatnonzero(det["ok"])
        if len(ok) < cfg.min_stars:
            return None
        body = unproject(data.sensor, det["x"][ok], det["y"][ok])
        ref = out.guide.u_icrs[out.windows.star_index[ok]]
        C = solve_wahba(body, ref)
        res = _residuals_rad(body, ref, C)
        cov = wahba_covariance(body, max(float(np.sqrt(np.mean(res ** 2))), 1e-7))
        return Acquisition(attitude=C, attitude_cov=cov, rate=None, stars_matched=len(ok))

    return acquire


def lis_acquisition(*, catalog, db=None, refine_rate: bool = True, max_rate_stars: int = 30):
    """An ``acquire`` that solves the full frame lost in space
    (:func:`extract.lis.solve_image`), refines the blind rate from the streaks
    around the detections (:func:`extract.rate.rate_from_image`) and, under a
    rolling shutter, takes its sign and the skew-corrected attitude from the
    identified stars (:func:`extract.rate.rolling_shutter_sign`).  The loop needs the
    acquisition's rate only to open the next windows, so it fits the 30 brightest
    streaks (``max_rate_stars``; ``starsmear solve`` fits 100)."""
    from ..extract.lis import sensor_fov_deg, solve_image
    from ..extract.patterns import pattern_database
    from ..extract.rate import rate_from_solution

    def acquire(data: FrameData) -> Acquisition | None:
        frame = _need(data, "frame")
        # pattern_database is memoised per FOV: loaded once per process
        use = db if db is not None else pattern_database(sensor_fov_deg(data.sensor))
        sol = solve_image(frame.pixels, data.sensor, exposure_s=data.exposure_s, db=use)
        if not sol.solved:
            return None
        ident = sol.ident
        u = (catalog.unit_vectors_at(_frame_epoch_jyear(data), catalog.rows_of(ident.ids))
             if len(ident.ids) else None)
        rate, C_rs = rate_from_solution(frame.pixels, sol, data.sensor, data.exposure_s,
                                        u_matched=u, max_stars=max_rate_stars if refine_rate else 0)
        C = ident.attitude if C_rs is None else C_rs
        cov = ident.cov_rad2
        return Acquisition(attitude=C, attitude_cov=cov, rate=rate,
                           stars_matched=len(ident.ids))

    return acquire
