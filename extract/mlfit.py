"""``mlfit``: weighted least-squares fit of the pixel-integrated smeared Gaussian.

Model of window k, in grey levels (DN), pixel (x, y) with centres at integers:

    mu(x, y) = B + F * (1/K) sum_j gx_j(x) gy_j(y),
    gx_j(x) = Phi((x + 1/2 - cx - bx t_j) / s) - Phi((x - 1/2 - cx - bx t_j) / s),

t_j = (j + 1/2) / K - 1/2 (midpoint rule along the streak, spacing
``substep_px``), (bx, by) the known streak vector (from the gyro), s the PSF
sigma.  Free parameters per window: centre (cx, cy) = mid-exposure position,
flux F (DN) and background B (DN).  The fit minimises
sum (f - mu)^2 / var with the Gaussian approximation of the Poisson + read +
quantisation variance var = (mu - bias) / g + (read / g)^2 + 1/12 (DN^2)
(:func:`sim.noise.pixel_variance` of the charge (mu - bias) g, over g^2),
re-evaluated from the model each iteration (iteratively reweighted), which is
the Gaussian approximation of the maximum-likelihood fit.  Solved for all
windows at once by damped Gauss-Newton with the analytic Jacobian (4 x 4
normal equations per window).  Saturated pixels get zero weight.

Initialisation and detection come from ``streak`` (its matched filter decides
whether a star is present; mlfit only refines).  A fit that fails (non-finite,
F <= 0, or the centre moves more than ``max_shift_px`` from the start) keeps
the streak values and sets ``FLAG_FIT_FAILED``.  The streak vector is not
refined (known gap).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.errors import StarsmearError
from ..sim.noise import pixel_variance
from .context import FrameContext
from .detections import FLAG_FIT_FAILED, empty_detections
from .model import smeared_model
from .streak import StreakConfig, StreakExtractor

__all__ = ["MLFitConfig", "MLFitExtractor"]



@dataclass(frozen=True, kw_only=True)
class MLFitConfig:
    """Parameters of ``mlfit``.

    Parameters
    ----------
    iterations : int
        Gauss-Newton iterations.
    substep_px : float
        Spacing of the midpoint rule along the streak (px).
    max_shift_px : float
        A fit whose centre moves farther than this from the start has failed.
    snr_min : float
        Detection threshold passed to the ``streak`` initialiser.
    """

    iterations: int = 6
    substep_px: float = 1.0
    max_shift_px: float = 3.0
    snr_min: float = 5.0

    def __post_init__(self) -> None:
        if self.iterations < 1:
            raise StarsmearError("iterations must be at least 1")
        if not self.substep_px > 0:
            raise StarsmearError("substep_px must be positive")
        if not self.max_shift_px > 0:
            raise StarsmearError("max_shift_px must be positive")


class MLFitExtractor:
    """Weighted least-squares (Gaussian ML) fit of the smeared-spot model."""

    Config = MLFitConfig
    name = "mlfit"

    def __init__(self, config: MLFitConfig | None = None):
        self.config = MLFitConfig() if config is None else config
        self._init = StreakExtractor(StreakConfig(snr_min=self.config.snr_min, iterations=0))

    def extract(self, windows: np.ndarray, origins: np.ndarray, ctx: FrameContext) -> np.ndarray:
        """Centroids of the windows (see :mod:`extract.registry` for the arguments)."""
        windows = np.asarray(windows)
        origins = np.asarray(origins).reshape(-1, 2)
        start = self._init.extract(windows, origins, ctx)
        n = windows.shape[0]
        out = empty_detections(n)
        out[:] = start
        idx = np.flatnonzero(start["ok"])
        if idx.size == 0:
            return out
        cfg = self.config
        sensor = ctx.sensor
        gain = sensor.adc_gain_e_per_dn
        g2 = gain * gain
        f = windows[idx].astype(np.float64)
        N, Nx = f.shape[1:]
        usable = (f < sensor.max_dn).astype(float)
        blur = np.ascontiguousarray(ctx.blur_for(n)[idx])
        cx = start["x"][idx] - origins[idx, 0]
        cy = start["y"][idx] - origins[idx, 1]
        cx_start, cy_start = cx.copy(), cy.copy()
        B = start["bkg"][idx].astype(float)
        F = np.maximum(start["flux"][idx], 1.0)
        s = ctx.sigma_px
        bias = sensor.adc_bias_dn
        lam = 1e-3
        for _ in range(cfg.iterations):
            P, Px, Py = smeared_model(cx, cy, blur, shape=(N, Nx), sigma_px=s,
                                      substep_px=cfg.substep_px)
            mu = B[:, None, None] + F[:, None, None] * P
            # variance in DN^2: that of the expected charge (mu - bias) g, over g^2
            var = pixel_variance(np.maximum(mu - bias, 0.0) * gain, read_noise_e=sensor.read_noise_e,
                                 adc_gain_e_per_dn=gain) / g2
            wt = usable / var
            r = f - mu
            J = np.stack([F[:, None, None] * Px, F[:, None, None] * Py, P,
                          np.ones_like(P)], axis=1).reshape(len(idx), 4, -1)
            wr = (wt * r).reshape(len(idx), -1)
            JW = J * wt.reshape(len(idx), 1, -1)
            A = JW @ np.swapaxes(J, 1, 2)
            g = np.einsum("nkp,np->nk", J, wr)
            A = A + lam * np.eye(4)[None] * np.diagonal(A, axis1=1, axis2=2)[:, :, None]
            try:
                step = np.linalg.solve(A, g[..., None])[..., 0]
            except np.linalg.LinAlgError:
                step = np.zeros_like(g)
            step = np.nan_to_num(step)
            step[:, :2] = np.clip(step[:, :2], -1.0, 1.0)
            cx = cx + step[:, 0]
            cy = cy + step[:, 1]
            F = np.maximum(F + step[:, 2], 1e-3)
            B = B + step[:, 3]
        # flux significance from the Fisher information (last iteration)
        with np.errstate(invalid="ignore", divide="ignore"):
            cov_ff = np.linalg.inv(A)[:, 2, 2]
            snr = F / np.sqrt(cov_ff)
        shift = np.hypot(cx - cx_start, cy - cy_start)
        good = (np.isfinite(cx) & np.isfinite(cy) & (F > 1e-3) & (shift <= cfg.max_shift_px)
                & (cx > -1) & (cx < Nx) & (cy > -1) & (cy < N))
        rec = out[idx]
        rec["x"] = np.where(good, origins[idx, 0] + cx, rec["x"])
        rec["y"] = np.where(good, origins[idx, 1] + cy, rec["y"])
        rec["flux"] = np.where(good, F, rec["flux"])
        rec["bkg"] = np.where(good, B, rec["bkg"])
        rec["snr"] = np.where(good, snr, rec["snr"])
        rec["flags"] = rec["flags"] | np.where(good, 0, FLAG_FIT_FAILED).astype(np.uint32)
        out[idx] = rec
        return out
