"""The compiled small fits of lost in space against numpy references written here.

The references are the numpy formulations the kernels replaced (inverse 2 x 2
covariances, einsum sums, scipy's rotation vector; the IRLS with np.median), so
a kernel that drifts from the algorithm fails; tolerances are a few ulps of the
quantities (sums in another order).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from starsmear.extract._fit_kernels import gauss_newton_attitude, pair_consensus, streak_irls
from starsmear.extract.fullframe import _background
from starsmear.extract.lis import _dithered_if_quantised, dither_if_quantised
from starsmear.extract.streakfield import (
    Blobs,
    _label_max,
    estimate_streak_field,
    streak_jacobian,
)
from starsmear.sim.camera import camera_constants, project, unproject
from starsmear.sim.sensor import Sensor


def _gn_reference(ref, C, xy, R0, J, along, sensor, iters):
    R = R0.copy()
    use = np.ones(len(ref), bool)
    for it in range(iters):
        Rinv = np.linalg.inv(R) * use[:, None, None]
        px, py = project(sensor, ref @ C.T)
        r = xy - np.stack([px, py], axis=1)
        JR = np.einsum("nki,nkl->nil", J, Rinv)
        F = np.einsum("nil,nlj->ij", JR, J)
        g = np.einsum("nil,nl->i", JR, r)
        C = Rotation.from_rotvec(-np.linalg.solve(F, g)).as_matrix() @ C
        if along is not None and it >= 1 and len(ref) >= 6:
            px, py = project(sensor, ref @ C.T)
            r = xy - np.stack([px, py], axis=1)
            u = along
            v = np.stack([-u[:, 1], u[:, 0]], axis=1)
            ra, rc = np.sum(r * u, axis=1), np.sum(r * v, axis=1)
            va = np.einsum("ni,nij,nj->n", u, R0, u)
            vc = np.einsum("ni,nij,nj->n", v, R0, v)
            k = max(1.5, float(use.sum()) - 1.5)
            ka = max(1.0, float(np.sum((ra * ra / va)[use])) / k)
            kc = max(1.0, float(np.sum((rc * rc / vc)[use])) / k)
            R = R0 + (ka - 1) * va[:, None, None] * np.einsum("ni,nj->nij", u, u) \
                + (kc - 1) * vc[:, None, None] * np.einsum("ni,nj->nij", v, v)
            d2 = ra * ra / (ka * va) + rc * rc / (kc * vc)
            if it == 1:
                use = d2 <= 16.0
                if use.sum() < max(6, len(ref) // 2):
                    use = np.ones(len(ref), bool)
    return C, R, use


def _stars(sensor, rng, n, *, streak_px=12.0, outlier=True):
    """Catalog vectors, a true attitude, measured pixels (anisotropic noise, one star
    20 px off), their covariances and the streaks' directions."""
    C_true = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    xy_true = np.stack([rng.uniform(20, sensor.width_px - 20, n),
                        rng.uniform(20, sensor.height_px - 20, n)], axis=1)
    ref = unproject(sensor, xy_true[:, 0], xy_true[:, 1]) @ C_true    # C ref = s
    ang = 0.3 + 0.2 * rng.normal(size=n)
    u = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    v = np.stack([-u[:, 1], u[:, 0]], axis=1)
    sa, sc = 0.2 + streak_px / 40.0, 0.15
    cov = (sa ** 2 * np.einsum("ni,nj->nij", u, u) + sc ** 2 * np.einsum("ni,nj->nij", v, v))
    # the errors along the streaks 3x what the covariances say: the along rescaling acts
    xy = xy_true + 3 * sa * rng.normal(size=(n, 1)) * u + sc * rng.normal(size=(n, 1)) * v
    if outlier:
        xy[0] += 20.0 * v[0]
    return ref, C_true, xy, cov, u


@pytest.mark.parametrize("with_along", [True, False])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gauss_newton_matches_numpy_reference(seed, with_along):
    sensor = Sensor()
    rng = np.random.default_rng(seed)
    ref, C_true, xy, cov, u = _stars(sensor, rng, 25)
    # a start 30 arcsec off the truth, as the weighted SVD gives
    C0 = Rotation.from_rotvec(rng.normal(size=3) * 1.5e-4).as_matrix() @ C_true
    J = streak_jacobian(sensor, xy[:, 0], xy[:, 1], 1.0)
    iters = 4 if with_along else 2
    Ck, Rk, usek = gauss_newton_attitude(ref, C0, xy, cov, J, u if with_along else np.zeros((0, 2)),
                                         camera_constants(sensor), iters)
    Cr, Rr, user = _gn_reference(ref, C0, xy, cov, J, u if with_along else None, sensor, iters)
    np.testing.assert_allclose(Ck, Cr, rtol=0, atol=1e-13)
    np.testing.assert_allclose(Rk, Rr, rtol=1e-10, atol=0)
    np.testing.assert_array_equal(usek, user)
    if with_along:
        assert not usek[0] and usek[1:].all()        # the 20 px star left out, no other
        assert np.all(Rk[1:, 0, 0] > cov[1:, 0, 0] * 0.999)   # rescaled along, never shrunk


def test_gauss_newton_converges_to_the_truth_without_noise():
    sensor = Sensor()
    rng = np.random.default_rng(5)
    ref, C_true, _, cov, u = _stars(sensor, rng, 12, outlier=False)
    px, py = project(sensor, ref @ C_true.T)
    xy = np.stack([px, py], axis=1)
    C0 = Rotation.from_rotvec([2e-4, -1e-4, 3e-4]).as_matrix() @ C_true
    J = streak_jacobian(sensor, xy[:, 0], xy[:, 1], 1.0)
    C, _, use = gauss_newton_attitude(ref, C0, xy, cov, J, u, camera_constants(sensor), 4)
    assert use.all()
    angle = np.linalg.norm(Rotation.from_matrix(C @ C_true.T).as_rotvec())
    assert angle < 1e-12


def _irls_reference(J, m, wt, w0, outlier_px, iters=6, keep0=None):
    w = w0.copy()
    keep = np.ones(len(m), bool) if keep0 is None else keep0.copy()
    JtJ = np.einsum("n,nki,nkj->nij", wt, J, J)
    Jt = J.transpose(0, 2, 1) * wt[:, None, None]
    for _ in range(iters):
        pred = J @ w
        sgn = np.where(np.sum(pred * m, axis=1) >= 0, 1.0, -1.0)
        y = m * sgn[:, None]
        r = np.linalg.norm(y - pred, axis=1)
        rk = r[keep]
        scale = max(1.0, 2.5 * np.median(rk)) if len(rk) else 1.0
        keep = r <= max(outlier_px, scale)
        if keep.sum() < 3:
            keep = np.ones(len(m), bool)
        w_new = np.linalg.solve(JtJ[keep].sum(axis=0), np.einsum("nij,nj->i", Jt[keep], y[keep]))
        done = float(np.max(np.abs(w_new - w))) < 1e-7
        w = w_new
        if done:
            break
    pred = J @ w
    r = np.minimum(np.linalg.norm(m - pred, axis=1), np.linalg.norm(m + pred, axis=1))
    return w, keep, float(np.sum(wt * np.minimum(r, outlier_px) ** 2) / np.sum(wt))


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_streak_irls_matches_numpy_reference(seed):
    sensor = Sensor()
    rng = np.random.default_rng(seed)
    n = 40
    x, y = rng.uniform(0, sensor.width_px, n), rng.uniform(0, sensor.height_px, n)
    T = 0.05
    J = streak_jacobian(sensor, x, y, T)
    omega = np.radians(rng.normal(size=3) * 4.0)
    m = np.einsum("nij,j->ni", J, omega) + 0.3 * rng.normal(size=(n, 2))
    m *= np.where(rng.uniform(size=n) < 0.5, -1.0, 1.0)[:, None]    # moments give no sign
    m[:4] = rng.normal(size=(4, 2)) * 15.0                          # cosmic rays, blends
    wt = np.clip(rng.uniform(5, 30, n), 0, 15) ** 2
    every, some = np.ones(n, bool), rng.uniform(size=n) < 0.3
    for w0, keep0 in ((np.zeros(3) + 1e-3, every), (omega * 0.7, every), (-omega, every),
                      (omega * 0.7, some)):
        wk, kk, ck = streak_irls(J, m, wt, w0, keep0, 3.0, 6)
        wr, kr, cr = _irls_reference(J, m, wt, w0, 3.0, keep0=keep0)
        np.testing.assert_allclose(wk, wr, rtol=1e-10, atol=1e-14)
        np.testing.assert_array_equal(kk, kr)
        assert ck == pytest.approx(cr, rel=1e-10)


def _pair_reference(J, m, wt, outlier_px, top):
    """Every pair's least-squares rate (numpy's solver) and its truncated cost; the best."""
    n = min(len(m), top)
    i, j = np.triu_indices(n, 1)
    i, j, sgn = np.repeat(i, 2), np.repeat(j, 2), np.tile([1.0, -1.0], len(i))
    A = np.concatenate([J[i], J[j] * 1.0], axis=1)                     # (h, 4, 3)
    y = np.concatenate([m[i], m[j] * sgn[:, None]], axis=1)            # (h, 4)
    w = np.stack([np.linalg.lstsq(a, b, rcond=None)[0] for a, b in zip(A, y)])
    p = np.einsum("nij,hj->hni", J, w)
    e = np.minimum(np.linalg.norm(m - p, axis=2), np.linalg.norm(m + p, axis=2))
    cost = np.minimum(e, outlier_px) ** 2 @ wt / wt.sum()
    k = int(np.argmin(cost))
    return w[k], cost[k]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pair_consensus_matches_numpy_reference(seed):
    sensor = Sensor()
    rng = np.random.default_rng(seed)
    n = 30
    x, y = rng.uniform(0, sensor.width_px, n), rng.uniform(0, sensor.height_px, n)
    J = streak_jacobian(sensor, x, y, 0.05)
    omega = np.radians(rng.normal(size=3) * 4.0)
    m = np.einsum("nij,j->ni", J, omega) + 0.3 * rng.normal(size=(n, 2))
    m *= np.where(rng.uniform(size=n) < 0.5, -1.0, 1.0)[:, None]
    m[::2] = rng.normal(size=(15, 2)) * 6.0                         # half of them false
    wt = rng.uniform(20, 225, n)
    w, cost, found = pair_consensus(J, m, wt, 3.0, 12)
    w_ref, cost_ref = _pair_reference(J, m, wt, 3.0, 12)
    assert found
    np.testing.assert_allclose(w, w_ref, rtol=1e-9, atol=1e-12)
    assert cost == pytest.approx(cost_ref, rel=1e-9)
    assert not pair_consensus(J[:1], m[:1], wt[:1], 3.0, 12)[2]     # no pair: none found


def test_streak_field_when_false_blobs_outnumber_the_stars():
    """7 streaks of a 10 deg/s rate among 10 wide, short false blobs (cosmic-ray tracks,
    brighter): the rate comes back within its stated error; from the other starts alone
    (the pair start disabled by an impossible margin) the fit collapses onto the false
    blobs, as it did on a frame of the bench's hostile set."""
    import starsmear.extract.streakfield as sf_mod

    sensor = Sensor()
    rng = np.random.default_rng(6)
    T = 0.05
    omega = np.radians([1.0, -9.9, -1.1])
    nt, nf = 7, 10
    x, y = rng.uniform(60, 964, nt + nf), rng.uniform(60, 964, nt + nf)
    J = streak_jacobian(sensor, x, y, T)
    m = np.einsum("nij,j->ni", J, omega)
    m[:nt] += 0.4 * rng.normal(size=(nt, 2))
    ang = rng.uniform(0, np.pi, nf)
    m[nt:] = np.stack([np.cos(ang), np.sin(ang)], 1) * rng.uniform(1.5, 8.0, nf)[:, None]
    order = np.r_[nt + np.arange(nf // 2), np.arange(nt), nt + np.arange(nf // 2, nf)]
    L = np.linalg.norm(m, axis=1)
    blobs = Blobs(x=x[order], y=y[order], flux=np.full(nt + nf, 1e4),
                  peak_snr=np.r_[np.full(nf // 2, 40.0), np.full(nt, 20.0),
                                 np.full(nf - nf // 2, 40.0)],
                  axis=(m / L[:, None])[order], length_px=L[order],
                  var_minor=np.full(nt + nf, 1.5), area=np.full(nt + nf, 30))
    img = np.zeros((sensor.height_px, sensor.width_px))
    field = estimate_streak_field(img, sensor, T, blobs=blobs)
    d = min(field.omega_rad_s - omega, field.omega_rad_s + omega, key=np.linalg.norm)
    assert field.n_used == nt
    assert np.linalg.norm(d) < 3 * np.sqrt(np.trace(field.cov_rad2_s2))
    assert np.linalg.norm(d[:2]) < np.radians(0.2)       # the streaks' cross-boresight part
    margin = sf_mod.PAIR_MARGIN
    try:
        sf_mod.PAIR_MARGIN = 0.0
        off = estimate_streak_field(img, sensor, T, blobs=blobs)
    finally:
        sf_mod.PAIR_MARGIN = margin
    err_off = min(np.linalg.norm(off.omega_rad_s - omega), np.linalg.norm(off.omega_rad_s + omega))
    assert err_off > np.radians(2.0)


def test_label_max_is_maximum_at():
    rng = np.random.default_rng(0)
    lab = rng.integers(0, 50, 3000)
    val = rng.normal(size=3000)
    ref = np.zeros(60)
    np.maximum.at(ref, lab, val)
    np.testing.assert_array_equal(_label_max(lab, val, 60), ref)


def test_background_first_dither_is_dither_if_quantised():
    rng = np.random.default_rng(3)
    # a faint 8-bit sky: most of it on one grey level (MAD 0) -> dithered, as before
    faint = np.clip(np.rint(rng.normal(20.0, 0.3, (256, 256))), 0, 255).astype(np.uint8)
    img, (level, sigma) = _dithered_if_quantised(faint)
    np.testing.assert_array_equal(img, dither_if_quantised(faint))
    _, s_ref, l_ref = _background(np.ascontiguousarray(img), 0)
    assert (level, sigma) == (l_ref, s_ref) and sigma > 0.2
    # a uint16 frame with real noise: untouched (the same object), the same background
    frame = rng.poisson(300.0, (256, 256)).astype(np.uint16)
    img, (level, sigma) = _dithered_if_quantised(frame)
    assert img is frame
    _, s_ref, l_ref = _background(frame, 0)
    assert (level, sigma) == (l_ref, s_ref)
    # a float frame: float32, as dither_if_quantised gives
    fl = rng.normal(100.0, 2.0, (64, 64))
    img, _ = _dithered_if_quantised(fl)
    np.testing.assert_array_equal(img, dither_if_quantised(fl))


@pytest.mark.parametrize("dtype", [np.uint16, np.float32])
def test_along_correlation_against_scipy_and_trail_density(dtype):
    """Profiles sampled with scipy.ndimage.map_coordinates (bilinear, edges nearest) and
    correlated with sim.psf.trail_density on the line: the same up to the template's
    positive factor per star (the kernel leaves out the across Gaussian and 1 / 2L)."""
    from scipy.ndimage import map_coordinates

    from starsmear.extract._fit_kernels import along_correlation
    from starsmear.sim.psf import trail_density

    rng = np.random.default_rng(4)
    img = rng.uniform(100, 4000, (64, 80)).astype(dtype)
    n = 6
    x, y = rng.uniform(-3, 83, n), rng.uniform(-3, 67, n)       # some near or off the edge
    ang = rng.uniform(0, np.pi, n)
    u = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    Ls = rng.uniform(4, 20, n)
    bkg = rng.uniform(90, 110, n)
    s, step = 1.02, 0.5
    t = np.arange(-14.0, 14.0 + 1e-9, step)
    taus = np.arange(-3.0, 3.0 + 1e-9, step)
    c = np.arange(-2.0, 2.5, 1.0)
    wc = np.exp(-c * c / (2 * s * s))
    got = along_correlation(img, x, y, u, bkg, Ls / 2, s, t, c, wc, taus)
    for i in range(n):
        X = x[i] + t[:, None] * u[i, 0] - c[None] * u[i, 1]
        Y = y[i] + t[:, None] * u[i, 1] + c[None] * u[i, 0]
        S = map_coordinates(img.astype(float), [Y.ravel(), X.ravel()], order=1,
                            mode="nearest").reshape(X.shape)
        P = (S - bkg[i]) @ wc
        b = Ls[i] * u[i]
        d = t[None, :] - taus[:, None]
        K = trail_density(d * u[i, 0], d * u[i, 1], b, s)
        ref = K @ P
        factor = 2 * Ls[i] * np.sqrt(2 * np.pi) * s          # the left-out positive factor
        np.testing.assert_allclose(got[i], ref * factor, rtol=1e-9,
                                   atol=1e-9 * np.abs(ref * factor).max())


@pytest.mark.parametrize("distorted", [False, True])
def test_streak_jacobian_is_the_numpy_central_difference(distorted):
    """The compiled Jacobian (extract._fit_kernels.rotation_jacobian) against the numpy
    form it replaced, written here: ds_k = -(d e_k) x s (np.cross), the twelve displaced
    directions projected by sim.camera.project; the same operations, so the same bits."""
    import dataclasses

    sensor = Sensor()
    if distorted:
        sensor = dataclasses.replace(sensor, k1=-0.05, k2=0.01, p1=1e-4, p2=-2e-4)
    rng = np.random.default_rng(3)
    x, y = rng.uniform(-10, 1034, 300), rng.uniform(-10, 1034, 300)
    s = unproject(sensor, x, y)
    d = 1e-6
    ds = np.stack([-np.cross(d * np.eye(3)[k], s) for k in range(3)])   # (3, n, 3)
    xp, yp = project(sensor, np.concatenate([s[None] + ds, s[None] - ds]))
    ref = np.stack([((xp[:3] - xp[3:]) / (2 * d) * 0.05).T,
                    ((yp[:3] - yp[3:]) / (2 * d) * 0.05).T], axis=1)
    got = streak_jacobian(sensor, x, y, 0.05)
    np.testing.assert_array_equal(got, ref)
