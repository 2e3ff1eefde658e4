"""Per-star fit of the streak itself: centre, streak vector, flux and background.

The model of window k is the one pixelated smeared Gaussian of
:mod:`extract.model` (grey levels, pixel centres at integers):

    mu(x, y) = B + F * P(x - cx, y - cy; (bx, by), s),

with six free parameters per window, theta = (cx, cy, bx, by, F, B): the
``mlfit`` extractor's four plus the streak vector (bx, by) = end - start,
which ``mlfit`` takes from the gyro.  The fit is the same Gaussian
approximation of maximum likelihood (iteratively reweighted least squares
with the variance of :func:`sim.noise.pixel_variance` evaluated from the
model), solved for all windows at once by damped Gauss-Newton with the
analytic Jacobian (d mu / d b = F sum_j t_j d P_j / dc / K).

A streak is symmetric: (bx, by) and (-bx, -by) give the same image, so the
sign of the fitted vector is arbitrary (the rate estimate of
:mod:`extract.rate` handles it).  The returned covariance is the inverse of
the Fisher information at the solution, (J^T W J)^-1; for a static spot
(b = 0) the streak vector is unconstrained to first order and its variance
is large.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.errors import StarsmearError
from ..sim.noise import pixel_variance
from ..sim.sensor import Sensor
from .model import smeared_model

__all__ = ["STREAK_FIT_DTYPE", "StreakFitConfig", "fit_streaks", "streak_fisher_information"]

#: One row per window: frame-pixel centre, streak vector (px), flux (DN),
#: background (DN), the 6 x 6 covariance of (cx, cy, bx, by, F, B) and ``ok``.
STREAK_FIT_DTYPE = np.dtype([
    ("x", "f8"), ("y", "f8"), ("bx", "f8"), ("by", "f8"), ("flux", "f8"), ("bkg", "f8"),
    ("cov", "f8", (6, 6)), ("ok", "?"),
])


@dataclass(frozen=True, kw_only=True)
class StreakFitConfig:
    """Parameters of :func:`fit_streaks`.

    iterations : Gauss-Newton iterations.
    substep_px : spacing of the midpoint rule along the streak (px).
    max_shift_px : a fit whose centre moves farther than this has failed.
    max_blur_change : a fit whose streak length changes by more than this
        fraction of the start (plus 3 px) has failed.
    """

    iterations: int = 5
    substep_px: float = 0.5
    max_shift_px: float = 4.0
    max_blur_change: float = 0.5

    def __post_init__(self) -> None:
        if self.iterations < 1 or not self.substep_px > 0 or not self.max_shift_px > 0:
            raise StarsmearError("iterations, substep_px and max_shift_px must be positive")


def _jacobian(cx, cy, b, F, shape, sigma_px, substep_px):
    P, Px, Py, Pbx, Pby = smeared_model(cx, cy, b, shape=shape, sigma_px=sigma_px,
                                        substep_px=substep_px, blur_derivatives=True)
    Fc = F[:, None, None]
    J = np.stack([Fc * Px, Fc * Py, Fc * Pbx, Fc * Pby, P, np.ones_like(P)], axis=1)
    return P, J.reshape(len(cx), 6, -1)


def fit_streaks(windows: np.ndarray, origins: np.ndarray, start_xy: np.ndarray,
                start_blur_px: np.ndarray, sensor: Sensor, *,
                config: StreakFitConfig | None = None) -> np.ndarray:
    """Fit centre, streak vector, flux and background of every window.

    Parameters
    ----------
    windows : (n, N, N) array
        Window grey levels.
    origins : (n, 2) int array
        Frame coordinates (x, y) of each window's pixel [0, 0].
    start_xy : (n, 2) array
        Starting mid-exposure centres, frame pixels.
    start_blur_px : (2,) or (n, 2) array
        Starting streak vectors (px).
    sensor : Sensor
        ADC gain, bias, read noise, PSF, saturation.

    Returns
    -------
    structured array (n,) of :data:`STREAK_FIT_DTYPE`
    """
    cfg = StreakFitConfig() if config is None else config
    f = np.asarray(windows, dtype=np.float64)
    if f.ndim != 3:
        raise StarsmearError("fit_streaks needs (n, N, N) windows")
    n, Ny, Nx = f.shape
    origins = np.asarray(origins, dtype=float).reshape(n, 2)
    xy = np.asarray(start_xy, dtype=float).reshape(n, 2)
    b = np.array(np.broadcast_to(np.asarray(start_blur_px, dtype=float).reshape(-1, 2), (n, 2)))
    out = np.zeros(n, STREAK_FIT_DTYPE)
    if n == 0:
        return out
    gain = sensor.adc_gain_e_per_dn
    bias = sensor.adc_bias_dn
    usable = (f < sensor.max_dn).astype(float)
    cx = xy[:, 0] - origins[:, 0]
    cy = xy[:, 1] - origins[:, 1]
    c0 = np.stack([cx, cy], axis=1)
    L0 = np.hypot(b[:, 0], b[:, 1])
    s = float(np.sqrt(sensor.psf_sigma_px ** 2))
    B = np.median(f.reshape(n, -1), axis=1)
    F = np.maximum((f - B[:, None, None]).reshape(n, -1).sum(axis=1), 1.0)
    lam = 1e-3
    A = np.zeros((n, 6, 6))
    for _ in range(cfg.iterations):
        P, J = _jacobian(cx, cy, b, F, (Ny, Nx), s, cfg.substep_px)
        mu = B[:, None, None] + F[:, None, None] * P
        var = pixel_variance(np.maximum(mu - bias, 0.0) * gain, read_noise_e=sensor.read_noise_e,
                             adc_gain_e_per_dn=gain) / (gain * gain)
        wt = (usable / var).reshape(n, -1)
        r = (f - mu).reshape(n, -1)
        A = (J * wt[:, None, :]) @ np.swapaxes(J, 1, 2)
        g = np.einsum("nkp,np->nk", J, wt * r)
        Ad = A + lam * np.eye(6)[None] * np.diagonal(A, axis1=1, axis2=2)[:, :, None]
        Ad = Ad + 1e-9 * np.eye(6)[None]
        step = np.nan_to_num(np.linalg.solve(Ad, g[..., None])[..., 0])
        step[:, :4] = np.clip(step[:, :4], -1.5, 1.5)
        cx, cy = cx + step[:, 0], cy + step[:, 1]
        b = b + step[:, 2:4]
        F = np.maximum(F + step[:, 4], 1e-3)
        B = B + step[:, 5]
    with np.errstate(invalid="ignore"):
        cov = np.linalg.pinv(A)
    L = np.hypot(b[:, 0], b[:, 1])
    good = (np.all(np.isfinite(np.stack([cx, cy, b[:, 0], b[:, 1], F, B])), axis=0)
            & (np.hypot(cx - c0[:, 0], cy - c0[:, 1]) <= cfg.max_shift_px)
            & (np.abs(L - L0) <= cfg.max_blur_change * L0 + 3.0) & (F > 1e-3))
    out["x"] = origins[:, 0] + cx
    out["y"] = origins[:, 1] + cy
    out["bx"], out["by"] = b[:, 0], b[:, 1]
    out["flux"], out["bkg"] = F, B
    out["cov"] = cov
    out["ok"] = good
    return out


def streak_fisher_information(flux_e, background_e, cx, cy, blur_px, *, shape: tuple[int, int],
                              sensor: Sensor, substep_px: float = 0.05) -> np.ndarray:
    """Fisher information (n, 6, 6) of (cx, cy, bx, by, F, B) in electrons.

    The Cramer-Rao counterpart of :func:`fit_streaks`: the same model and the
    same variance as :func:`extract.crlb.fisher_information` (whose four
    parameters are these without the streak vector); pixels at the full well
    carry no information.
    """
    cx = np.atleast_1d(np.asarray(cx, dtype=float))
    n = len(cx)
    F = np.broadcast_to(np.asarray(flux_e, dtype=float), (n,)).copy()
    Bk = np.broadcast_to(np.asarray(background_e, dtype=float), (n,))
    if np.any(F <= 0) or np.any(Bk < 0):
        raise StarsmearError("flux must be positive and background not negative")
    b = np.broadcast_to(np.asarray(blur_px, dtype=float).reshape(-1, 2), (n, 2))
    P, J = _jacobian(cx, np.atleast_1d(np.asarray(cy, dtype=float)), b, F, shape,
                     sensor.psf_sigma_px, substep_px)
    S = F[:, None, None] * P
    var = pixel_variance(S, Bk[:, None, None], read_noise_e=sensor.read_noise_e,
                         adc_gain_e_per_dn=sensor.adc_gain_e_per_dn)
    mu = S + Bk[:, None, None]
    w = np.where(mu < sensor.full_well_e, 1.0 / var, 0.0).reshape(n, -1)
    return (J * w[:, None, :]) @ np.swapaxes(J, 1, 2)
