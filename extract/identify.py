"""Lost-in-space star identification: four-star patterns, verified, with a false-match
probability; and the weighted attitude with its covariance.

:func:`identify` takes the detections of one image (pixels, brightness, centroid
sigma) and a :class:`extract.patterns.PatternDatabase`:

1. Patterns of the image: sets of four of the ``n_pattern`` brightest detections,
   brightest first (all sets within the brightest four, then those with the fifth,
   ...), their six separations through the camera model (:func:`sim.camera.unproject`).
2. Lookup: the database's patterns whose six sorted separations each agree within
   ``2 tol_px`` pixels' angle (a separation's error is at most the sum of its two
   stars' position errors).  The correspondence of the four stars is the permutation
   (of 24) with the smallest largest separation error.
3. Attitude of the four (:func:`extract.attitude.solve_wahba`, a proper rotation):
   every star must then lie within ``1.5 tol_px`` of its catalog star; a mirrored
   image, whose separations match, fails here.
4. Verification: the database's verification stars that the attitude puts on the
   detector, each matched to the nearest detection within ``match_px``.  The
   false-match probability is the binomial chance that a wrong attitude matches as
   many: with n catalog stars (the four of the pattern left out), each finding a
   detection within ``match_px`` by chance with probability
   q = n_det pi match_px^2 / (W H), P(>= m) = binom.sf(m - 1, n, q), times the number
   of candidate patterns verified so far (the trials).  The first candidate with
   ``p_false <= p_max`` is the solution; else there is none.
5. Refinement: all detections matched to the verification stars again with the
   attitude, weighted Wahba, twice (:func:`weighted_attitude`).  The refined attitude
   must match at least ``min_complete`` of the verification stars it puts on the
   detector (of the detections, if there are fewer), else the search goes on: an
   attitude right about a compact pattern and wrong in roll matches the pattern's
   neighbours (which the binomial test counts as chance matches) and little else.

The attitude covariance (rad^2, about the sensor axes) is Shuster's
P = (sum_i w_i (I - b_i b_i^T))^-1 with w_i = 1 / sigma_i^2 (the centroid
sigma in rad), scaled by the reduced chi^2 of the residuals when that exceeds 1.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree
from scipy.special import bdtrc

from ..sim.camera import project, unproject
from ..sim.sensor import Sensor
from .attitude import solve_wahba
from .patterns import PatternDatabase

__all__ = ["Identification", "IdentifyConfig", "identify", "weighted_attitude"]

_PERMS = np.array(list(itertools.permutations(range(4))), dtype=np.int64)
_PAIRS = ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))


@dataclass(frozen=True, kw_only=True)
class IdentifyConfig:
    """Parameters of :func:`identify`.

    n_pattern : brightest detections that form patterns
    tol_px : position error (px) a pattern star may have
    match_px : verification match radius (px)
    p_max : largest false-match probability accepted
    min_matched : fewest verified stars (the pattern's four included)
    min_complete : fewest matches of the refined attitude, as a fraction of what it could
        match: the verification stars it puts on the detector, or the detections if fewer
    max_candidates : candidate patterns verified at most (then: no solution)
    max_scale_error : a solution whose stars' plate scale differs from the camera's by more
        (and by more than 5 sigma) is refused: the image is not of this FOV
    """

    n_pattern: int = 12
    tol_px: float = 3.0
    match_px: float = 4.0
    p_max: float = 1e-6
    min_matched: int = 8
    min_complete: float = 0.3
    max_candidates: int = 2000
    max_scale_error: float = 0.002


@dataclass(frozen=True, kw_only=True, eq=False)
class Identification:
    """The result of :func:`identify`.

    solved : a verified match
    attitude : (3, 3) ICRS -> sensor, or None
    cov_rad2 : (3, 3) attitude covariance about the sensor axes (rad^2), or NaN
    det_index, ids : (k,) matched detections and their catalog ids
    p_false : false-match probability of the accepted candidate (or of the best one)
    residual_arcsec : rms angular residual of the matched stars
    n_candidates : candidate patterns verified
    reason : why there is no solution ("" when solved)
    """

    solved: bool
    attitude: np.ndarray | None = None
    cov_rad2: np.ndarray = field(default_factory=lambda: np.full((3, 3), np.nan))
    det_index: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    p_false: float = 1.0
    residual_arcsec: float = math.nan
    n_candidates: int = 0
    reason: str = ""


def weighted_attitude(body: np.ndarray, ref: np.ndarray, sigma_rad: np.ndarray, *,
                      xy: np.ndarray | None = None, cov_px: np.ndarray | None = None,
                      sensor: Sensor | None = None, along: np.ndarray | None = None,
                      details: dict | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """Weighted attitude and its covariance from matched star vectors.

    Weighted Wahba (SVD) with w_i = 1 / sigma_i^2 and Shuster's covariance; with the
    pixel positions ``xy`` (n, 2), their covariances ``cov_px`` (n, 2, 2) and the camera
    ``sensor``, then two Gauss-Newton steps on the pixel residuals weighted by those
    covariances (a streak's centroid is less certain along it than across), the
    covariance the inverse of their Fisher matrix (the rotation's pixel Jacobian is
    :func:`extract.streakfield.streak_jacobian` with a unit time).  With the streaks'
    unit directions ``along`` (n, 2), the residuals along and across them are scaled
    separately: each component's covariance by its own reduced chi^2 when that exceeds
    1 (a streak's position is less certain along it than any model of ours says), the
    stars then more than 4 sigma off left out, and the fit repeated with those weights.
    The covariance is scaled by the reduced chi^2 of the residuals when that exceeds 1;
    after the pixel fit of 6 stars or more it is then raised to the residuals' own
    (:func:`sandwich_hc3`) in the directions where that is larger (:func:`loewner_cover`):
    the centroids' errors along their streaks are heavy-tailed (at 5-10 deg/s 2-5 % of the
    stars beyond 3 of their stated sigmas, 0.6-2.7 % beyond 4), and one scale for all the
    stars misses a few bad ones that move the attitude.

    Returns the attitude (3, 3), its covariance (3, 3) rad^2 about the sensor axes, and
    the rms angular residual (rad).  A ``details`` dict given with the pixel fit receives
    the covariances in use (``R``, (n, 2, 2) px^2, rescaled) and the stars used (``use``);
    any ``details`` dict receives the rms residual (rad) of the weighted SVD (``rms_svd``:
    what the call without the pixel fit returns).
    """
    w = 1.0 / np.square(sigma_rad)
    C = solve_wahba(body, ref, w)
    dof = max(1, 2 * len(body) - 3)
    if details is not None:
        r0 = _cross_norm(body, ref @ C.T)
        details["rms_svd"] = float(np.sqrt(np.mean(r0 * r0)))
    if cov_px is not None and xy is not None and sensor is not None and len(body) >= 3:
        from ..sim.camera import camera_constants
        from ._fit_kernels import gauss_newton_attitude
        from .streakfield import streak_jacobian

        xy = np.ascontiguousarray(xy, dtype=float)
        # px per rad of rotation, at the measured positions for the steps (it changes by
        # ~1e-4 of itself per px: the steps' direction, not their fixed point), at the
        # fitted ones for the covariance below; the steps compiled (extract._fit_kernels)
        J = streak_jacobian(sensor, xy[:, 0], xy[:, 1], 1.0)
        u = np.zeros((0, 2)) if along is None else np.ascontiguousarray(along, dtype=float)
        C, R, use = gauss_newton_attitude(
            np.ascontiguousarray(ref, dtype=float), C, xy,
            np.ascontiguousarray(cov_px, dtype=float), J, u, camera_constants(sensor),
            4 if along is not None else 2)
        px, py = project(sensor, ref @ C.T)
        r = xy - np.stack([px, py], axis=1)
        J = streak_jacobian(sensor, px, py, 1.0)
        Rinv = np.linalg.inv(R) * use[:, None, None]
        F = np.einsum("nki,nkl,nlj->ij", J, Rinv, J)
        chi2 = float(np.einsum("ni,nij,nj->", r, Rinv, r)) / max(1, 2 * int(use.sum()) - 3)
        A = np.linalg.inv(F)
        res = _cross_norm(body, ref @ C.T)
        if details is not None:
            details.update(R=R, use=use)
        P = A * max(1.0, chi2)
        if int(use.sum()) >= 6:
            P = loewner_cover(P, sandwich_hc3(J, Rinv, r, A))
        return C, P, float(np.sqrt(np.mean(res * res)))
    else:
        F = np.eye(3) * w.sum() - (w[:, None] * body).T @ body     # sum w (I - b b^T)
        try:
            P = np.linalg.inv(F)
        except np.linalg.LinAlgError:
            P = np.full((3, 3), np.nan)
        res = _cross_norm(body, ref @ C.T)
        chi2 = float(np.sum(w * res * res)) / dof
    return C, P * max(1.0, chi2), float(np.sqrt(np.mean(res * res)))


def sandwich_hc3(J: np.ndarray, Rinv: np.ndarray, r: np.ndarray, A: np.ndarray) -> np.ndarray:
    """The residuals' own covariance of a weighted least-squares attitude (HC3 sandwich).

    J (n, 2, 3) the pixel Jacobians, Rinv (n, 2, 2) the weights (0 for a star not used), r
    (n, 2) the residuals, A = (sum J^T Rinv J)^-1.  In whitened coordinates (W = Rinv^1/2,
    the symmetric root, closed form for 2 x 2), each star's residual is divided by one
    less its own leverage block H_i = W J_i A J_i^T W (a star that pins the fit leaves a
    small residual), and A (sum g_i g_i^T) A is returned, g_i = (W J_i)^T (I - H_i)^-1 W r_i.
    Right when the weights are wrong star by star (heavy-tailed centroids along their
    streaks): a model covariance is right only up to one scale."""
    from ._fit_kernels import hc3_meat

    A = np.ascontiguousarray(A, dtype=float)
    B = hc3_meat(np.ascontiguousarray(J, dtype=float), np.ascontiguousarray(Rinv, dtype=float),
                 np.ascontiguousarray(r, dtype=float), A)
    return A @ B @ A


def loewner_cover(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """L max(I, M) L^T with P = L L^T (Cholesky) and M = L^-1 Q L^-T: P, raised in the
    directions where Q is larger (to Q there), P itself where Q is not (any root of P gives
    the same matrix).  P must be positive definite (else P is returned)."""
    if not np.all(np.isfinite(Q)):
        return P
    try:
        L = np.linalg.cholesky(0.5 * (P + P.T))
    except np.linalg.LinAlgError:
        return P
    Li = np.linalg.inv(L)
    M = Li @ Q @ Li.T
    mu, U = np.linalg.eigh(0.5 * (M + M.T))
    return L @ ((U * np.maximum(mu, 1.0)) @ U.T) @ L.T


def _cross_norm(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|a_i x b_i| of (n, 3) arrays (np.cross written out: its overhead was the cost)."""
    cx = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    cy = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    cz = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return np.sqrt(cx * cx + cy * cy + cz * cz)


def _image_patterns(n: int):
    """Sets of four of range(n), brightest first: all within the first k, k = 4, 5, ..."""
    for k in range(3, n):
        for c in itertools.combinations(range(k), 3):
            yield (*c, k)


def _verify(C: np.ndarray, db: PatternDatabase, sensor: Sensor, tree: cKDTree, n_det: int,
            match_px: float, radius: float, skip_ids: np.ndarray):
    """Matched (detection, verification star) pairs of attitude C and the binomial tail."""
    vi = db.verification_stars(C[2], radius)
    if not len(vi):
        return np.zeros(0, np.int64), vi, 1.0, 0
    vi = vi[~np.isin(db.verify_ids[vi], skip_ids)]
    x, y = project(sensor, db.verify_u[vi] @ C.T)
    on = (x >= -0.5) & (x < sensor.width_px - 0.5) & (y >= -0.5) & (y < sensor.height_px - 0.5)
    vi, x, y = vi[on], x[on], y[on]
    d, j = tree.query(np.stack([x, y], axis=1), distance_upper_bound=match_px)
    hit = np.isfinite(d)
    # one detection per catalog star: the nearer wins
    jj, first = np.unique(j[hit], return_index=True)
    m = len(jj)
    q = min(1.0, n_det * math.pi * match_px ** 2 / (sensor.width_px * sensor.height_px))
    tail = float(bdtrc(m - 1, len(vi), q)) if m > 0 else 1.0    # P(X >= m), X ~ B(n, q)
    return j[hit][first], vi[hit][first], tail, len(vi)


def identify(x: np.ndarray, y: np.ndarray, brightness: np.ndarray, sigma_px: np.ndarray,
             sensor: Sensor, db: PatternDatabase, *, config: IdentifyConfig | None = None,
             catalog_u=None, cov_px: np.ndarray | None = None,
             along: np.ndarray | None = None) -> Identification:
    """Identify the stars of one image (see the module docstring).

    Parameters
    ----------
    x, y : (n,) arrays
        Detections (px).
    brightness : (n,) array
        Any measure that orders them by brightness (flux).
    sigma_px : (n,) array
        Their centroid sigma (px): the weights of the attitude.
    cov_px : (n, 2, 2) array, optional
        Their centroid covariance (px^2), for the attitude's final weighted fit and its
        covariance (:func:`weighted_attitude`).
    along : (n, 2) array, optional
        Their streaks' unit directions (:func:`weighted_attitude`).
    sensor : Sensor
        The camera model.
    db : PatternDatabase
        Built for this sensor's FOV.
    config : IdentifyConfig, optional
    catalog_u : callable, optional
        ``ids -> (k, 3)`` unit vectors at the image's epoch for the refinement
        (default: the database's, at its epoch).
    """
    cfg = IdentifyConfig() if config is None else config
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    n = len(x)
    if n < 4:
        return Identification(solved=False, reason=f"{n} star(s) detected, 4 needed")
    order = np.argsort(-np.asarray(brightness, float), kind="stable")
    b_all = unproject(sensor, x, y)
    pix = 1.0 / sensor.focal_length_px
    tol = 2.0 * cfg.tol_px * pix
    star_tol = 1.5 * cfg.tol_px * pix
    tree = cKDTree(np.stack([x, y], axis=1))
    radius = math.hypot(sensor.width_px, sensor.height_px) / 2 * pix * 1.05
    top = order[:cfg.n_pattern]
    bt = b_all[top]
    G = np.clip(bt @ bt.T, -1.0, 1.0)
    Dimg = np.arccos(G)
    trials = 0
    best_p = 1.0
    incomplete = ""
    t_lim = 1e9
    t0 = time.perf_counter()
    for quad in _image_patterns(len(top)):
        q = np.array(quad)
        Di = Dimg[np.ix_(q, q)]
        seps = np.sort([Di[i, j] for i, j in _PAIRS])
        if seps[5] > db.max_sep_rad + tol or seps[0] < 3 * pix:
            continue
        cand = db.candidates(seps, tol)
        if not len(cand):
            continue
        cu = db.u[db.quads[cand]]                                   # (c, 4, 3)
        Dc = np.arccos(np.clip(np.einsum("cik,cjk->cij", cu, cu), -1.0, 1.0))
        Dp = Dc[:, _PERMS[:, :, None], _PERMS[:, None, :]]           # (c, 24, 4, 4)
        err = np.abs(Dp - Di[None, None]).max(axis=(2, 3))
        pbest = np.argmin(err, axis=1)
        good = err[np.arange(len(cand)), pbest] <= tol
        for ci in np.flatnonzero(good):
            trials += 1
            perm = _PERMS[pbest[ci]]
            ref = cu[ci][perm]
            body = bt[q]
            C = solve_wahba(body, ref)
            res = _cross_norm(body, ref @ C.T)
            if res.max() > star_tol:
                continue                                            # a reflection, or noise
            pat_ids = db.ids[db.quads[cand[ci]][perm]]
            dj, vi, tail, nv = _verify(C, db, sensor, tree, n, cfg.match_px, radius, pat_ids)
            p = min(1.0, tail * trials)
            best_p = min(best_p, p)
            if p <= cfg.p_max and len(dj) + 4 >= cfg.min_matched:
                det = np.concatenate([top[q], dj])
                ids = np.concatenate([pat_ids, db.verify_ids[vi]])
                found = _refine(C, det, ids, b_all, sigma_px, db, sensor, tree, n, cfg, radius,
                                p, trials, catalog_u, np.stack([x, y], axis=1), cov_px, along)
                if isinstance(found, Identification):
                    return found
                incomplete = found           # locally right, globally wrong: search on
            if trials >= cfg.max_candidates or time.perf_counter() - t0 > t_lim:
                return Identification(solved=False, p_false=best_p, n_candidates=trials,
                                      reason=f"no verified match in {trials} candidates")
    if incomplete:
        return Identification(solved=False, p_false=best_p, n_candidates=trials,
                              reason=incomplete)
    return Identification(solved=False, p_false=best_p, n_candidates=trials,
                          reason=("no catalog pattern matches the image's stars" if not trials
                                  else f"no verified match in {trials} candidate patterns "
                                  f"(best false-match probability {best_p:.2g})"))


def _plate_scale(C, body, ref, sensor) -> tuple[float, float]:
    """The image's scale relative to the camera model's: the least-squares factor s of
    (x - c) = s (x_cat - c) over the matched stars (pixel offsets from the principal
    point), and its sigma for a 1 px centroid error."""
    f = sensor.focal_length_px
    s_img = body
    s_cat = ref @ C.T
    ri = s_img[:, :2] / s_img[:, 2:3] * f
    rc = s_cat[:, :2] / s_cat[:, 2:3] * f
    den = float(np.sum(rc * rc))
    if den <= 0:
        return 1.0, math.inf
    return float(np.sum(ri * rc)) / den, 1.0 / math.sqrt(den)


def _refine(C, det, ids, b_all, sigma_px, db, sensor, tree, n, cfg, radius, p, trials,
            catalog_u, xy, cov_px, along) -> Identification | str:
    """Weighted attitude of the matched stars; all detections matched again, twice.  A
    refined attitude that matches too few of its stars (``min_complete``) is not an answer:
    the reason (a str) is returned instead, and the search goes on."""
    pix = 1.0 / sensor.focal_length_px
    sig = np.asarray(sigma_px, float) * pix

    def ref_of(idlist):
        if catalog_u is not None:
            return catalog_u(np.asarray(idlist))
        return db.unit_vectors(idlist)

    P = np.full((3, 3), np.nan)
    rms = math.nan
    for _ in range(2):
        C, P, rms = weighted_attitude(b_all[det], ref_of(ids), sig[det])
        dj, vi, _, nv = _verify(C, db, sensor, tree, n, cfg.match_px, radius,
                                np.zeros(0, np.int64))
        if len(dj) < 4:
            break
        det, ids = dj, db.verify_ids[vi]
    if len(dj) < cfg.min_complete * min(nv, n):
        # the pattern's neighbours match, the rest of the field does not: an attitude right
        # about the pattern and wrong in roll (a compact pattern, pinned by one far chance
        # match); a correct one matches 0.58-1.0 of the stars it puts on the detector (bench
        # frames, 0-10 deg/s); of an image with fewer detections, at most all of those
        return (f"the best attitude matches only {len(dj)} of the {nv} catalog stars it "
                f"puts on the detector ({n} detections)")
    C, P, rms = weighted_attitude(b_all[det], ref_of(ids), sig[det], xy=xy[det],
                                  cov_px=None if cov_px is None else cov_px[det], sensor=sensor,
                                  along=None if along is None else along[det])
    scale, s_sig = _plate_scale(C, b_all[det], ref_of(ids), sensor)
    if abs(scale - 1.0) > max(5.0 * s_sig, cfg.max_scale_error):
        return Identification(solved=False, p_false=p, n_candidates=trials,
                              reason=f"the stars' plate scale differs from the camera's by "
                              f"{(scale - 1) * 100:+.2f} % (a wrong FOV or focal length)")
    return Identification(solved=True, attitude=C, cov_rad2=P, det_index=np.asarray(det),
                          ids=np.asarray(ids), p_false=p, residual_arcsec=math.degrees(rms) * 3600,
                          n_candidates=trials)
