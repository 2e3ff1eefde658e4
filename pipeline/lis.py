"""Lost-in-space stages: solve a frame from its pixels alone, and score the solution.

``lost_in_space`` (:class:`LostInSpace`) runs :func:`extract.lis.solve_image` on the
frame's pixels with the frame's sensor and exposure (its truth is not looked at) and
fills ``data.solution``; ``score_lis`` (:class:`ScoreLis`) compares the solution with
the frame's true mid-exposure attitude and rate (:func:`score_lis`).

Scoring of one frame (:class:`LisScore`):

- **correct**: solved, and the attitude error within 3 x its own stated error: the
  cross-boresight error <= 3 sqrt(sigma_x^2 + sigma_y^2) and the roll error <= 3
  sigma_z (the covariance's sigmas about the sensor axes);
- **wrong**: solved and not correct (a reported attitude that its own error does not
  cover); ``gross`` marks the wrong ones off by more than 0.1 deg (a misidentification);
- otherwise **no solution**.

The rate error compares the estimated rate (up to sign: the sign nearer the truth is
taken) with the true one.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from scipy.special import erfinv

from ..core.errors import StarsmearError
from ..extract.attitude import attitude_error_arcsec
from ..extract.identify import IdentifyConfig
from ..extract.lis import LisSolution, sensor_fov_deg, solve_image
from ..extract.patterns import pattern_database
from .frame import FrameData
from .stages import register_stage

__all__ = ["LostInSpace", "ScoreLis", "LisScore", "score_lis", "summarise_lis", "CALIBRATED"]

#: a wrong attitude off by more than this (deg) is a misidentification
GROSS_DEG = 0.1


@dataclass(frozen=True, kw_only=True)
class LisScore:
    """The score of one lost-in-space solution (angles in arcsec, times in s)."""

    solved: bool
    correct: bool
    wrong: bool
    gross: bool
    cross_boresight_arcsec: float
    roll_arcsec: float
    sigma_cross_arcsec: float
    sigma_roll_arcsec: float
    stars_detected: int
    stars_matched: int
    p_false: float
    t_solve_s: float
    rate_err_deg_s: float
    reason: str = ""


def score_lis(sol: LisSolution, C_true: np.ndarray, rate_true_rad_s: np.ndarray) -> LisScore:
    """Score a solution against the true attitude and rate (see the module docstring)."""
    idt = sol.ident
    w = sol.field.omega_rad_s
    wt = np.asarray(rate_true_rad_s, float)
    rate_err = float(np.degrees(min(np.linalg.norm(w - wt), np.linalg.norm(w + wt))))
    nan = math.nan
    if not idt.solved:
        return LisScore(solved=False, correct=False, wrong=False, gross=False,
                        cross_boresight_arcsec=nan, roll_arcsec=nan, sigma_cross_arcsec=nan,
                        sigma_roll_arcsec=nan, stars_detected=len(sol.detections),
                        stars_matched=0, p_false=idt.p_false, t_solve_s=sol.t_solve_s,
                        rate_err_deg_s=rate_err, reason=idt.reason)
    cb, roll = attitude_error_arcsec(idt.attitude, C_true)
    sig = np.sqrt(np.clip(np.diag(idt.cov_rad2), 0.0, None)) * math.degrees(1) * 3600
    s_cb, s_roll = float(math.hypot(sig[0], sig[1])), float(sig[2])
    ok = bool(cb <= 3 * s_cb and roll <= 3 * s_roll)
    gross = bool(max(cb, roll) > GROSS_DEG * 3600)
    return LisScore(solved=True, correct=ok, wrong=not ok, gross=gross and not ok,
                    cross_boresight_arcsec=cb, roll_arcsec=roll, sigma_cross_arcsec=s_cb,
                    sigma_roll_arcsec=s_roll, stars_detected=len(sol.detections),
                    stars_matched=len(idt.ids), p_false=idt.p_false, t_solve_s=sol.t_solve_s,
                    rate_err_deg_s=rate_err)


def summarise_lis(scores) -> dict:
    """Rates and medians over frames: n, correct/wrong/gross/no-solution fractions,
    median solve time (s), median cross-boresight and roll errors of the solved (arcsec),
    and the median errors over their stated sigmas (``z_cross``, ``z_roll``; what
    calibrated errors give: :data:`CALIBRATED`)."""
    n = len(scores)
    solved = [s for s in scores if s.solved]

    def med(v):
        return float(np.median(v)) if len(v) else math.nan

    return {"n": n,
            "correct": sum(s.correct for s in scores) / n if n else math.nan,
            "wrong": sum(s.wrong for s in scores) / n if n else math.nan,
            "gross": sum(s.gross for s in scores) / n if n else math.nan,
            "unsolved": sum(not s.solved for s in scores) / n if n else math.nan,
            "t_solve_s": med([s.t_solve_s for s in scores]),
            "cross_boresight_arcsec": med([s.cross_boresight_arcsec for s in solved]),
            "roll_arcsec": med([s.roll_arcsec for s in solved]),
            "stars_matched": med([s.stars_matched for s in solved]),
            "rate_err_deg_s": med([s.rate_err_deg_s for s in scores]),
            # the errors in units of their own stated sigmas (CALIBRATED: honest ones)
            "z_cross": med([s.cross_boresight_arcsec / s.sigma_cross_arcsec for s in solved]),
            "z_roll": med([s.roll_arcsec / s.sigma_roll_arcsec for s in solved])}


#: What errors that follow their stated covariance (Gaussian) give, for the figures of
#: :func:`summarise_lis`: the median roll error over sigma_z (|N(0, 1)|: 0.674), the
#: median cross-boresight error over sqrt(sigma_x^2 + sigma_y^2) (sigma_x = sigma_y: a
#: Rayleigh variable over sqrt 2 sigma, sqrt(ln 2) = 0.833) and the fraction outside the
#: 3-sigma test of ``correct`` (2 Phi(-3) + exp(-9) = 0.28 %): an honest covariance is
#: "wrong" that often by chance, with no misidentification.
CALIBRATED = {"z_roll": math.sqrt(2.0) * float(erfinv(0.5)),
              "z_cross": math.sqrt(math.log(2.0)),
              "wrong": 2 * 0.5 * math.erfc(3 / math.sqrt(2)) + math.exp(-9.0)}


class LostInSpace:
    """Solve the frame from its pixels alone (:func:`extract.lis.solve_image`)."""

    name = "lost_in_space"
    needs = ("frame",)
    gives = ("solution",)

    def __init__(self, *, config: IdentifyConfig | None = None, db=None):
        self.config = config
        self.db = db

    def run(self, data: FrameData) -> FrameData:
        fr = data.frame
        if fr is None:
            raise StarsmearError("pipeline: this frame has no frame")
        if fr.ideal:
            raise StarsmearError("lost_in_space works on quantised frames, not --ideal ones")
        db = self.db if self.db is not None else pattern_database(sensor_fov_deg(data.sensor))
        sol = solve_image(fr.pixels, data.sensor, exposure_s=fr.exposure_s, db=db,
                          config=self.config)
        return dataclasses.replace(data, solution=sol)


class ScoreLis:
    """Score the lost-in-space solution against the frame's truth (:func:`score_lis`)."""

    name = "score_lis"
    needs = ("frame", "solution")
    gives = ("scores",)

    def run(self, data: FrameData) -> FrameData:
        fr = data.frame
        s = score_lis(data.solution, fr.attitude_mid, fr.motion.rate_rad_s)
        return dataclasses.replace(data, scores=(s,))


for _cls in (LostInSpace, ScoreLis):
    register_stage(_cls)
