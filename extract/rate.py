"""The body rate from the image: from one frame's streaks, and from consecutive attitudes.

**One frame.**  A star at mid-exposure direction s (sensor frame) moves as
ds/dt = -omega x s (CONTRACT conventions), so its streak vector b (end -
start, px) is a function of its pixel position and of omega alone:
:func:`streak_model_px` projects s rotated by -/+ omega T / 2 with the one
camera model (:func:`extract.tracking.streak_vectors_px`; exact for the
pinhole + distortion camera).  Across the boresight b ~ f T (-omega_y,
omega_x); about the boresight b is tangential and grows with the distance
from the centre, so the variation of the streaks over the field gives
omega_z.  A rolling shutter (row time tau) stretches a streak whose image
moves down the rows at v_y px/s by 1 / (1 - v_y tau) (row y integrates over
[t_y - T/2, t_y + T/2], t_y = (y - c_y) tau, :mod:`sim.smear`), which is
included.  :func:`rate_from_streaks` fits omega to the measured streaks
(:func:`extract.streakfit.fit_streaks`) by weighted Gauss-Newton, each
streak weighted by the inverse of its fitted covariance, with the covariance
(J^T W J)^-1 of the estimate.  :func:`rate_crlb` is the Cramer-Rao bound:
the same J with W the Fisher information of each streak vector
(:func:`extract.streakfit.streak_fisher_information`, the other four
parameters marginalised).

A streak has no arrow: b and -b give the same image, so one global-shutter
frame gives omega up to its sign (``sign_resolved`` False).  The start of
the fit needs no prior: b b^T = A M A^T with M = omega omega^T is linear in
the six entries of M, whose leading eigenvector is omega up to sign.  The
sign comes from the rolling shutter's stretch (weak), from identified stars
under a rolling shutter (:func:`attitude_and_rate`), or from two attitudes.

**Consecutive frames.**  For a constant rate C(t) = R(-omega t) C(0), so the
rotation vector of C_k C_0^T is -omega (t_k - t_0): :func:`rate_from_attitudes`
fits that line through the solved attitudes, weighted by their covariances.
:func:`fuse_rates` takes the sign of an unsigned estimate from a signed one
and combines them by their information.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..core.errors import StarsmearError
from ..sim.camera import unproject
from ..sim.sensor import Sensor
from .tracking import streak_vectors_px

__all__ = ["RateEstimate", "streak_model_px", "rate_jacobian", "rate_from_streaks",
           "rate_crlb", "marginal_blur_information", "rate_from_attitudes", "fuse_rates",
           "rate_from_image", "rolling_shutter_sign", "rate_from_solution"]


@dataclass(frozen=True, kw_only=True, eq=False)
class RateEstimate:
    """A body-rate estimate (sensor axes, rad/s) with its covariance.

    omega_rad_s : (3,)
    cov : (3, 3) covariance (rad/s)^2
    n_stars : stars (or attitudes) used
    chi2_dof : reduced chi^2 of the fit (nan when not defined)
    sign_resolved : False when omega is known only up to its sign
    source : "streaks", "attitudes" or "fused"
    accel_rad_s2 : (3,) angular acceleration, when the estimate has one
    """

    omega_rad_s: np.ndarray
    cov: np.ndarray
    n_stars: int
    chi2_dof: float = math.nan
    sign_resolved: bool = True
    source: str = "streaks"
    accel_rad_s2: np.ndarray | None = None

    @property
    def sigma_rad_s(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diagonal(self.cov), 0.0, None))

    def flipped(self) -> RateEstimate:
        a = None if self.accel_rad_s2 is None else -self.accel_rad_s2
        return RateEstimate(omega_rad_s=-self.omega_rad_s, cov=self.cov, n_stars=self.n_stars,
                            chi2_dof=self.chi2_dof, sign_resolved=self.sign_resolved,
                            source=self.source, accel_rad_s2=a)


def _row_time_s(sensor: Sensor) -> float:
    return float(sensor.row_readout_us) * 1e-6


def streak_model_px(sensor: Sensor, xy: np.ndarray, omega_rad_s, exposure_s: float) -> np.ndarray:
    """Streak vectors (n, 2) px of stars whose mid-exposure spots are at ``xy`` (n, 2).

    A constant rate ``omega_rad_s`` during ``exposure_s``; the rolling
    shutter's stretch 1 / (1 - b_y tau / T) of the sensor's row time tau.
    """
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    s = unproject(sensor, xy[:, 0], xy[:, 1])
    b = streak_vectors_px(sensor, np.eye(3), s, omega_rad_s, exposure_s)
    tau = _row_time_s(sensor)
    if tau > 0:
        b = b / (1.0 - b[:, 1:2] * tau / exposure_s)
    return b


def rate_jacobian(sensor: Sensor, xy: np.ndarray, omega_rad_s, exposure_s: float,
                  step_rad_s: float = 1e-4) -> np.ndarray:
    """d b_i / d omega (n, 2, 3) by central differences (b is nearly linear in omega)."""
    w = np.asarray(omega_rad_s, dtype=float).reshape(3)
    J = np.empty((len(np.reshape(xy, (-1, 2))), 2, 3))
    for k in range(3):
        d = np.zeros(3)
        d[k] = step_rad_s
        J[:, :, k] = (streak_model_px(sensor, xy, w + d, exposure_s)
                      - streak_model_px(sensor, xy, w - d, exposure_s)) / (2 * step_rad_s)
    return J


def _initial_axis(b: np.ndarray, A: np.ndarray, wts: np.ndarray) -> np.ndarray:
    """omega up to sign from b b^T = A M A^T, M = omega omega^T (linear in M's 6 entries)."""
    # M's free entries: m00, m11, m22, m01, m02, m12
    pairs = [(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)]
    rows, rhs, rw = [], [], []
    for (p, q) in [(0, 0), (0, 1), (1, 1)]:
        coef = []
        for (i, j) in pairs:
            c = A[:, p, i] * A[:, q, j]
            if i != j:
                c = c + A[:, p, j] * A[:, q, i]
            coef.append(c)
        rows.append(np.stack(coef, axis=1))
        rhs.append(b[:, p] * b[:, q])
        rw.append(wts)
    X = np.concatenate(rows)
    y = np.concatenate(rhs)
    sw = np.sqrt(np.concatenate(rw))
    m = np.linalg.lstsq(X * sw[:, None], y * sw, rcond=None)[0]
    M = np.zeros((3, 3))
    for k, (i, j) in enumerate(pairs):
        M[i, j] = M[j, i] = m[k]
    lam, vec = np.linalg.eigh(M)
    return vec[:, -1] * math.sqrt(max(lam[-1], 0.0))


def _whitened(cov: np.ndarray) -> np.ndarray:
    """W = cov^-1 (n, 2, 2), finite even for a degenerate covariance."""
    c = np.asarray(cov, dtype=float) + 1e-12 * np.eye(2)[None]
    return np.linalg.inv(c)


def rate_from_streaks(sensor: Sensor, xy: np.ndarray, blur_px: np.ndarray, blur_cov: np.ndarray,
                      exposure_s: float, *, omega_hint=None, sign_reference=None,
                      iterations: int = 6, clip_chi2: float = 25.0) -> RateEstimate:
    """Body rate from the streak vectors of one frame (module docstring).

    Parameters
    ----------
    sensor : Sensor
    xy : (n, 2) mid-exposure centres (frame px)
    blur_px : (n, 2) measured streak vectors (sign arbitrary)
    blur_cov : (n, 2, 2) their covariances (px^2)
    exposure_s : float
    omega_hint : (3,) optional starting rate (e.g. the previous frame's); without
        it the start is the closed-form axis of M = omega omega^T
    sign_reference : (3,) optional signed rate (a gyro, the attitudes of two
        frames): the estimate takes the sign nearest it and is fitted with that
        sign (a rolling shutter's stretch differs between omega and -omega)
    clip_chi2 : streaks whose chi^2 (2 dof) exceeds it are dropped, once

    Returns
    -------
    RateEstimate (``sign_resolved`` False unless a rolling shutter's stretch
    separates omega from -omega by chi^2 > 9)
    """
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    b = np.asarray(blur_px, dtype=float).reshape(-1, 2)
    W = _whitened(np.asarray(blur_cov, dtype=float).reshape(-1, 2, 2))
    n = len(xy)
    if n < 2:
        raise StarsmearError("the rate from streaks needs at least two stars")
    if not (np.all(np.isfinite(xy)) and np.all(np.isfinite(b))):
        raise StarsmearError("streak centres and vectors must be finite")
    A0 = rate_jacobian(sensor, xy, np.zeros(3), exposure_s)
    if omega_hint is None:
        w = _initial_axis(b, A0, 1.0 / (1.0 + np.trace(np.linalg.inv(W), axis1=1, axis2=2)))
    else:
        w = np.asarray(omega_hint, dtype=float).reshape(3).copy()
    if sign_reference is not None and np.dot(w, np.asarray(sign_reference, float).reshape(3)) < 0:
        w = -w
    use = np.ones(n, bool)

    def solve(w, use):
        for _ in range(iterations):
            m = streak_model_px(sensor, xy, w, exposure_s)
            sgn = np.where(np.einsum("ni,ni->n", b, m) >= 0, 1.0, -1.0)
            r = sgn[:, None] * b - m
            J = rate_jacobian(sensor, xy, w, exposure_s)
            JW = np.einsum("nik,nij->nkj", J[use], W[use])
            H = np.einsum("nkj,njl->kl", JW, J[use])
            g = np.einsum("nkj,nj->k", JW, r[use])
            dw = np.linalg.lstsq(H, g, rcond=None)[0]
            w = w + dw
            if np.max(np.abs(dw)) < 1e-9:
                break
        m = streak_model_px(sensor, xy, w, exposure_s)
        sgn = np.where(np.einsum("ni,ni->n", b, m) >= 0, 1.0, -1.0)
        r = sgn[:, None] * b - m
        chi = np.einsum("ni,nij,nj->n", r, W, r)
        return w, H, chi

    w, H, chi = solve(w, use)
    bad = chi > clip_chi2
    if bad.any() and (~bad).sum() >= 2:
        use = ~bad
        w, H, chi = solve(w, use)
    chi2 = float(chi[use].sum())
    resolved = sign_reference is not None
    if not resolved and _row_time_s(sensor) > 0:
        # the other sign, fitted with its own stretch
        w_neg, H_neg, chi_neg = solve(-w, use)
        chi2_neg = float(chi_neg[use].sum())
        resolved = abs(chi2_neg - chi2) > 9.0
        if chi2_neg < chi2:
            w, H, chi2 = w_neg, H_neg, chi2_neg
    cov = np.linalg.pinv(H)
    dof = max(2 * int(use.sum()) - 3, 1)
    return RateEstimate(omega_rad_s=w, cov=cov, n_stars=int(use.sum()), chi2_dof=chi2 / dof,
                        sign_resolved=resolved, source="streaks")


def marginal_blur_information(fisher6: np.ndarray) -> np.ndarray:
    """Information (n, 2, 2) on the streak vector with the other four parameters unknown.

    ``fisher6`` (n, 6, 6) over (cx, cy, bx, by, F, B): the inverse of the
    (bx, by) block of its inverse (the Schur complement).
    """
    cov = np.linalg.pinv(np.asarray(fisher6, dtype=float))
    return np.linalg.pinv(cov[:, 2:4, 2:4])


def rate_crlb(sensor: Sensor, xy: np.ndarray, omega_rad_s, exposure_s: float,
              blur_information: np.ndarray) -> np.ndarray:
    """Cramer-Rao bound (3, 3) on omega from the streaks of one frame.

    ``blur_information`` (n, 2, 2): each streak's Fisher information in px^-2
    (:func:`marginal_blur_information` of
    :func:`extract.streakfit.streak_fisher_information`).
    """
    J = rate_jacobian(sensor, xy, omega_rad_s, exposure_s)
    H = np.einsum("nik,nij,njl->kl", J, np.asarray(blur_information, dtype=float), J)
    return np.linalg.pinv(H)


def rate_from_attitudes(times_s, attitudes, covs=None, *, accel: bool | None = None,
                        accel_sigmas: float = 4.0) -> RateEstimate:
    """Body rate at the last of K >= 2 attitudes (ICRS -> sensor) at ``times_s``.

    ``covs`` (K, 3, 3): each attitude's error covariance (rad^2, sensor axes);
    default equal weights of 1 arcsec^2.  Fits phi_k = a - omega dt_k -
    alpha dt_k^2 / 2, phi_k the rotation vector of C_k C_K^T and dt_k = t_k -
    t_K (omega is the rate at the last attitude): with ``accel`` True the
    angular acceleration alpha is fitted (K >= 4), False it is zero, None
    (default) it is kept when K >= 4 and it is significant (alpha^T
    cov_alpha^-1 alpha > ``accel_sigmas``^2), so that a slew that speeds up is
    followed without the lag of a constant-rate line.
    """
    t = np.asarray(times_s, dtype=float).reshape(-1)
    C = np.asarray(attitudes, dtype=float).reshape(-1, 3, 3)
    K = len(t)
    if K != len(C) or K < 2:
        raise StarsmearError("the rate from attitudes needs two or more attitudes with times")
    if np.any(np.diff(t) <= 0):
        raise StarsmearError("attitude times must increase")
    if accel and K < 4:
        raise StarsmearError("an angular acceleration needs four or more attitudes")
    if covs is None:
        covs = np.broadcast_to(np.eye(3) * (math.radians(1 / 3600)) ** 2, (K, 3, 3))
    covs = np.asarray(covs, dtype=float).reshape(-1, 3, 3)
    phi = Rotation.from_matrix(C @ C[-1].T).as_rotvec()
    dt = t - t[-1]
    Wk = np.linalg.inv(covs + 1e-30 * np.eye(3)[None])

    def fit(with_accel: bool):
        m = 9 if with_accel else 6
        G = np.zeros((K, 3, m))
        G[:, :, :3] = np.eye(3)
        G[:, :, 3:6] = -dt[:, None, None] * np.eye(3)
        if with_accel:
            G[:, :, 6:9] = -0.5 * (dt * dt)[:, None, None] * np.eye(3)
        H = np.einsum("kia,kij,kjb->ab", G, Wk, G)
        g = np.einsum("kia,kij,kj->a", G, Wk, phi)
        cov = np.linalg.pinv(H)
        x = cov @ g
        r = phi - np.einsum("kia,a->ki", G, x)
        return x, cov, float(np.einsum("ki,kij,kj->", r, Wk, r)), 3 * K - m

    x, cov, chi2, dof = fit(False)
    alpha = None
    if accel or (accel is None and K >= 4):
        xa, cova, chi2a, dofa = fit(True)
        a = xa[6:9]
        significant = float(a @ np.linalg.solve(cova[6:9, 6:9], a)) > accel_sigmas ** 2
        if accel or significant:
            x, cov, chi2, dof, alpha = xa, cova, chi2a, dofa, a
    return RateEstimate(omega_rad_s=x[3:6], cov=cov[3:6, 3:6], n_stars=K,
                        chi2_dof=chi2 / dof if dof > 0 else math.nan, sign_resolved=True,
                        source="attitudes", accel_rad_s2=alpha)


def fuse_rates(*estimates: RateEstimate) -> RateEstimate:
    """Information-weighted combination; unsigned estimates take the sign nearest a signed one."""
    if not estimates:
        raise StarsmearError("nothing to fuse")
    signed = [e for e in estimates if e.sign_resolved]
    ref = signed[0].omega_rad_s if signed else estimates[0].omega_rad_s
    H = np.zeros((3, 3))
    g = np.zeros(3)
    for e in estimates:
        w = e.omega_rad_s
        if not e.sign_resolved and np.dot(w, ref) < 0:
            w = -w
        I = np.linalg.pinv(e.cov)
        H += I
        g += I @ w
    cov = np.linalg.pinv(H)
    accel = next((e.accel_rad_s2 for e in signed if e.accel_rad_s2 is not None), None)
    return RateEstimate(omega_rad_s=cov @ g, cov=cov, n_stars=sum(e.n_stars for e in estimates),
                        sign_resolved=bool(signed), source="fused", accel_rad_s2=accel)


def rate_from_image(image: np.ndarray, xy: np.ndarray, sensor: Sensor, exposure_s: float, *,
                    omega_hint, max_stars: int = 100, sign_reference=None,
                    config=None) -> RateEstimate | None:
    """The rate from the streaks of one frame around detected stars.

    Windows around the ``max_stars`` first centres ``xy`` (brightest first; the
    brightest saturate under the paper sensor's 45 ke- ADC range, so the fainter
    ones carry much of the information: 30 stars gave 1.6x the bound across the
    boresight at 3 deg/s, 100 stars 1.05x, in 30 frames),
    sized for the streak of ``omega_hint`` (e.g. the blind streak field of
    :mod:`extract.streakfield`); each streak is fitted
    (:func:`extract.streakfit.fit_streaks`) and the rate fitted to them
    (:func:`rate_from_streaks`).  None when fewer than three streaks fit.
    """
    from .streakfit import fit_streaks
    from .tracking import cut_windows

    xy = np.asarray(xy, dtype=float).reshape(-1, 2)[:max_stars]
    if len(xy) < 3:
        return None
    b0 = streak_model_px(sensor, xy, omega_hint, exposure_s)
    L = float(np.max(np.hypot(b0[:, 0], b0[:, 1]), initial=0.0))
    N = int(math.ceil(L + 6.0 * sensor.psf_sigma_px + 6.0))
    N += 1 - N % 2
    origins = np.floor(xy - (N - 1) / 2 + 0.5)
    inside = ((origins[:, 0] >= 0) & (origins[:, 1] >= 0) & (origins[:, 0] + N <= sensor.width_px)
              & (origins[:, 1] + N <= sensor.height_px))
    if inside.sum() < 3:
        return None
    origins = origins[inside].astype(np.int64)
    pixels = cut_windows(np.asarray(image), origins, N)
    fit = fit_streaks(pixels, origins, xy[inside], b0[inside], sensor, config=config)
    g = fit["ok"]
    if g.sum() < 3:
        return None
    return rate_from_streaks(sensor, np.stack([fit["x"], fit["y"]], 1)[g],
                             np.stack([fit["bx"], fit["by"]], 1)[g], fit["cov"][g][:, 2:4, 2:4],
                             exposure_s, omega_hint=omega_hint, sign_reference=sign_reference)


def rolling_shutter_sign(sensor: Sensor, xy: np.ndarray, u_icrs: np.ndarray, sigma_px,
                         rate: RateEstimate) -> tuple[RateEstimate, np.ndarray, float]:
    """The sign of a rate from identified stars under a rolling shutter, and the attitude.

    Row y is exposed (y - c_y) tau after the centre row, so star i is seen at
    t_i = (y_i - c_y) tau, along s_i = R(-omega t_i) C u_i with C the attitude
    at the centre row's mid-exposure.  For each sign of omega the measured
    directions are carried back to t = 0 and C solved (weighted SVD); the sign
    whose residual chi^2 is smaller wins, resolved when the two differ by more
    than 9.  Returns (the signed rate, C, chi^2 difference).  Without a
    rolling shutter the rate is returned as it is, with the plain solution.
    """
    from .attitude import solve_wahba

    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    u = np.asarray(u_icrs, dtype=float).reshape(-1, 3)
    sig = np.broadcast_to(np.asarray(sigma_px, dtype=float), (len(xy),)) / sensor.focal_length_px
    wts = 1.0 / sig ** 2
    s = unproject(sensor, xy[:, 0], xy[:, 1])
    tau = _row_time_s(sensor)
    t = (xy[:, 1] - sensor.cy_px) * tau

    def solve(w):
        # s_i = R(-w t_i) C u_i  =>  C u_i = R(w t_i) s_i
        back = Rotation.from_rotvec(np.outer(t, w)).apply(s)
        C = solve_wahba(back, u, wts)
        r = np.linalg.norm(back - u @ C.T, axis=1)
        return C, float(np.sum(wts * r * r))

    w = rate.omega_rad_s
    C_pos, chi_pos = solve(w)
    if tau <= 0 or rate.sign_resolved:
        return rate, C_pos, 0.0
    C_neg, chi_neg = solve(-w)
    d = chi_neg - chi_pos
    if d < 0:
        rate, C_pos = rate.flipped(), C_neg
    signed = RateEstimate(omega_rad_s=rate.omega_rad_s, cov=rate.cov, n_stars=rate.n_stars,
                          chi2_dof=rate.chi2_dof, sign_resolved=abs(d) > 9.0, source=rate.source)
    return signed, C_pos, abs(d)


def rate_from_solution(image: np.ndarray, sol, sensor: Sensor, exposure_s: float, *,
                       u_matched: np.ndarray | None = None, max_stars: int = 100):
    """The rate of a lost-in-space solution (:class:`extract.lis.LisSolution`), refined.

    Starts from the blind streak field's rate, fits the streaks around the
    brightest detections (:func:`rate_from_image`) and, under a rolling shutter
    with the matched stars' catalog directions ``u_matched``, takes its sign and
    the skew-corrected attitude (:func:`rolling_shutter_sign`).  Returns
    (RateEstimate or None, attitude or None): the attitude only when the
    rolling shutter corrected it.
    """
    sf, det = sol.field, sol.detections
    rate = RateEstimate(omega_rad_s=np.asarray(sf.omega_rad_s, float),
                        cov=np.asarray(sf.cov_rad2_s2, float), n_stars=int(sf.n_used),
                        sign_resolved=False, source="streak field") if sf.n_used else None
    if rate is None or len(det) < 3:
        return rate, None
    bright = np.argsort(-np.asarray(det["flux"], float), kind="stable")
    better = rate_from_image(image, np.stack([det["x"], det["y"]], 1)[bright], sensor, exposure_s,
                             omega_hint=rate.omega_rad_s, max_stars=max_stars)
    rate = better if better is not None else rate
    C = None
    ident = sol.ident
    if (sensor.row_readout_us > 0 and ident.solved and u_matched is not None
            and len(ident.ids) >= 3):
        k = ident.det_index
        rate, C, _ = rolling_shutter_sign(sensor, np.stack([det["x"][k], det["y"][k]], 1),
                                          u_matched, sol.sigma_px[k], rate)
    return rate, C
