"""The attitude covariance of lost in space: the HC3 sandwich and its Loewner cover
(:func:`extract.identify.sandwich_hc3`, :func:`extract.identify.loewner_cover`), against a
brute-force computation and by Monte Carlo with heavy-tailed centroid errors."""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import sqrtm

from starsmear.extract.attitude import attitude_error_arcsec
from starsmear.extract.identify import loewner_cover, sandwich_hc3, weighted_attitude
from starsmear.sim.attitude import attitude_from_radec_roll
from starsmear.sim.camera import unproject
from starsmear.sim.sensor import Sensor

SENSOR = Sensor.load(None)


def _random_system(rng, n):
    J = rng.normal(size=(n, 2, 3)) * 500.0
    L = rng.normal(size=(n, 2, 2))
    R = np.einsum("nij,nkj->nik", L, L) + 0.1 * np.eye(2)[None]
    use = rng.random(n) > 0.2
    Rinv = np.linalg.inv(R) * use[:, None, None]
    r = rng.normal(size=(n, 2))
    A = np.linalg.inv(np.einsum("nki,nkl,nlj->ij", J, Rinv, J))
    return J, Rinv, r, A, use


def test_sandwich_hc3_is_the_stacked_computation():
    """Whitened by scipy's matrix square root, the 2n x 2n hat matrix of the stacked
    system, its 2 x 2 diagonal blocks: the same covariance to 1e-9 of its size."""
    rng = np.random.default_rng(3)
    for n in (6, 25):
        J, Rinv, r, A, use = _random_system(rng, n)
        idx = np.flatnonzero(use)
        W = [np.real(sqrtm(Rinv[i])) for i in idx]
        X = np.concatenate([W[k] @ J[i] for k, i in enumerate(idx)])          # (2m, 3)
        z = np.concatenate([W[k] @ r[i] for k, i in enumerate(idx)])
        H = X @ A @ X.T
        m = len(idx)
        zt = np.concatenate([np.linalg.solve(np.eye(2) - H[2 * k:2 * k + 2, 2 * k:2 * k + 2],
                                             z[2 * k:2 * k + 2]) for k in range(m)])
        G = sum(np.outer(X[2 * k:2 * k + 2].T @ zt[2 * k:2 * k + 2],
                         X[2 * k:2 * k + 2].T @ zt[2 * k:2 * k + 2]) for k in range(m))
        want = A @ G @ A
        got = sandwich_hc3(J, Rinv, r, A)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9 * np.abs(want).max())


def test_loewner_cover_bounds_both():
    """The cover is at least P and at least Q (no negative eigenvalue of the differences,
    to rounding); it is P where Q is smaller, Q where Q is larger."""
    rng = np.random.default_rng(5)
    for _ in range(50):
        a, b = rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
        P, Q = a @ a.T + 0.1 * np.eye(3), b @ b.T * rng.uniform(0.1, 10)
        Cv = loewner_cover(P, Q)
        scale = np.abs(Cv).max()
        assert np.linalg.eigvalsh(Cv - P).min() >= -1e-10 * scale
        assert np.linalg.eigvalsh(Cv - Q).min() >= -1e-10 * scale
    P = np.diag([1.0, 2.0, 3.0])
    np.testing.assert_allclose(loewner_cover(P, 0.5 * P), P, rtol=1e-12)
    np.testing.assert_allclose(loewner_cover(P, 2.0 * P), 2.0 * P, rtol=1e-12)


def _roll_z(seed: int, cover: bool, trials: int, n: int, frac_bad: float, k_bad: float):
    """Roll errors over their stated sigma_z of ``trials`` synthetic attitudes: ``n`` stars
    with streaks along x, stated sigmas 1 px along and 0.2 px across, the errors along
    ``k_bad`` times the stated for a fraction ``frac_bad`` of the stars."""
    import starsmear.extract.identify as ident

    rng = np.random.default_rng(seed)
    keep = ident.loewner_cover
    if not cover:
        ident.loewner_cover = lambda P, Q: P
    try:
        C = attitude_from_radec_roll(1.0, 0.3, 0.2)
        z = []
        for _ in range(trials):
            x = rng.uniform(20, 1000, n)
            y = rng.uniform(20, 1000, n)
            ref = unproject(SENSOR, x, y) @ C        # the ICRS vectors C puts at (x, y)
            cov = np.zeros((n, 2, 2))
            cov[:, 0, 0], cov[:, 1, 1] = 1.0, 0.04
            bad = rng.random(n) < frac_bad
            xm = x + rng.normal(size=n) * np.where(bad, k_bad, 1.0)
            ym = y + rng.normal(size=n) * 0.2
            Ch, P, _ = weighted_attitude(unproject(SENSOR, xm, ym), ref,
                                         np.full(n, 1.0 / SENSOR.focal_length_px),
                                         xy=np.stack([xm, ym], 1), cov_px=cov, sensor=SENSOR,
                                         along=np.tile([1.0, 0.0], (n, 1)))
            _, roll = attitude_error_arcsec(Ch, C)
            z.append(roll / (math.degrees(math.sqrt(P[2, 2])) * 3600))
    finally:
        ident.loewner_cover = keep
    return np.array(z)


def test_heavy_tailed_centroids_stay_within_three_sigma():
    """15 stars, one in 14 with 5x its stated error along its streak: on the same 2000
    attitudes the covered covariance lets fewer roll errors beyond 3 sigma_z than the model
    covariance alone (one chi^2 scale for all the stars), at most 0.5 % (a Gaussian:
    0.27 %), and never states a smaller sigma."""
    zc = _roll_z(11, True, 2000, 15, 0.07, 5.0)
    zm = _roll_z(11, False, 2000, 15, 0.07, 5.0)
    out_c, out_m = np.mean(zc > 3), np.mean(zm > 3)
    assert out_c <= 0.005 and out_c < out_m, (out_c, out_m)
    assert np.all(zc <= zm * (1 + 1e-9))


def test_cover_is_not_inflation_on_gaussian_centroids():
    """Gaussian errors that follow the stated covariances (60 stars): the cover raises the
    median roll sigma by less than 10 % (the sandwich's own scatter), and the roll errors
    stay within 3 sigma_z but for at most 1 %."""
    zc = _roll_z(12, True, 600, 60, 0.0, 1.0)
    zm = _roll_z(12, False, 600, 60, 0.0, 1.0)
    assert np.median(zc) >= 0.9 * np.median(zm), (np.median(zc), np.median(zm))
    assert np.mean(zc > 3) <= 0.01
