"""The tabulated spot profiles and batched drawing against direct evaluation of the spot model."""

import dataclasses

import numpy as np
import pytest

from starsmear.sim.attitude import AngularMotion
from starsmear.sim.profiles import profiles
from starsmear.sim.psf import pixel_gaussian
from starsmear.sim.render import render
from starsmear.sim.scene import Scene
from starsmear.sim.sensor import Sensor
from starsmear.sim.smear import (
    NSIGMA,
    Paths,
    accumulate,
    boxes,
    draw_paths,
    positions,
    sample_paths,
    smear_paths,
)

SIGMA = Sensor().psf_sigma_px


def direct_profiles(d, npx, sigma, integrated):
    """The one spot model (sim.psf.pixel_gaussian, pinned to GalSim in test_physics_models)."""
    c = np.arange(npx, dtype=float)[None, None, :] - np.asarray(d, float)[..., None]
    return pixel_gaussian(c, sigma, integrated=integrated)


def direct_draw(paths, flux, sigma, exposure_s, integrated=True, row_time_s=0.0, cy=0.0):
    """The pre-table algorithm with the exact spot model: per star, per sub-step, in float64."""
    x, y = paths.x_px, paths.y_px
    n, K = x.shape
    pad = NSIGMA * sigma
    x0 = np.floor(x.min(1) - pad).astype(int)
    y0 = np.floor(y.min(1) - pad).astype(int)
    nx = int(np.max(np.ceil(x.max(1) + pad).astype(int) - x0)) + 1
    ny = int(np.max(np.ceil(y.max(1) + pad).astype(int) - y0)) + 1
    out = np.empty((n, ny, nx))
    for i in range(n):
        gx = direct_profiles(x[i] - x0[i], nx, sigma, integrated)[0]
        gy = direct_profiles(y[i] - y0[i], ny, sigma, integrated)[0]
        if row_time_s > 0:
            t_row = (y0[i] + np.arange(ny) - cy) * row_time_s
            lo = np.maximum(paths.t_s[:, None] - paths.dt_s / 2, t_row[None, :] - exposure_s / 2)
            hi = np.minimum(paths.t_s[:, None] + paths.dt_s / 2, t_row[None, :] + exposure_s / 2)
            gy = gy * np.clip(hi - lo, 0, None) / exposure_s
            w = flux[i]
        else:
            w = flux[i] * paths.dt_s / exposure_s
        out[i] = w * gy.T @ gx
    return out, x0, y0


def random_stars(rate_deg, row_us, *, seed, n, lo, hi, decades):
    """The sensor (its row time ``row_us``), a 50 ms scene of ``n`` stars at random pixels in
    [lo, hi) and fluxes over ``decades`` (e-/s), at a constant rate, and the fluxes."""
    s = dataclasses.replace(Sensor(), row_readout_us=row_us)
    rng = np.random.default_rng(seed)
    x, y = rng.uniform(lo, hi, n), rng.uniform(lo, hi, n)
    f = 10 ** rng.uniform(*decades, n)
    sc = Scene.from_pixels(x, y, sensor=s, exposure_s=0.05, flux_e_per_s=f,
                           motion=AngularMotion.constant(np.radians(rate_deg)))
    return s, sc, f


@pytest.mark.parametrize("integrated", [True, False])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_profiles_match_direct_evaluation(integrated, dtype):
    rng = np.random.default_rng(5)  # seed 5: arbitrary sub-pixel phases
    npx = 23
    d = rng.uniform(NSIGMA * SIGMA, npx - 1 - NSIGMA * SIGMA, (40, 50))
    d[0, :4] = [6.0, 6.5, 7.0 - 1e-12, 6.0 + 1e-9]  # phase 0, 1/2, just below 1
    got = profiles(d, npx, SIGMA, integrated=integrated, dtype=dtype)
    ref = direct_profiles(d, npx, SIGMA, integrated)
    assert got.dtype == dtype and got.shape == ref.shape
    peak = ref.max()
    tol = 2e-7 if dtype == np.float32 else 5e-8  # float32 rounding; phase interpolation
    assert np.abs(got - ref).max() < tol * peak
    if integrated:  # a box of +-6 sigma holds 1 - 2 Phi(-6) of each profile
        np.testing.assert_allclose(got.sum(-1, dtype=float), 1.0, atol=1e-6)


@pytest.mark.parametrize("rate_deg,row_us", [([3.0, 0.0, 0.0], 0.0), ([2.0, -3.0, 6.0], 0.0),
                                             ([3.0, 1.0, 0.0], 20.0), ([0.0, 0.0, 0.0], 0.0)])
def test_draw_paths_within_1e6_of_each_peak_of_direct_evaluation(rate_deg, row_us):
    # seed 6: arbitrary star layout and fluxes
    s, sc, f = random_stars(rate_deg, row_us, seed=6, n=60, lo=20, hi=1000, decades=(1, 6))
    tr = row_us * 1e-6
    R = (s.height_px - 1) / 2 * tr
    p = sample_paths(sc.stars.u_icrs, sc.attitude, sc.motion, s, t_lo_s=-0.025 - R,
                     t_hi_s=0.025 + R)
    flux = f * 0.05
    for integrated in (True, False):
        got, gx0, gy0 = draw_paths(p, flux, s.psf_sigma_px, exposure_s=0.05, row_time_s=tr,
                                   cy_rows=s.cy_px, integrated=integrated)
        ref, rx0, ry0 = direct_draw(p, flux, s.psf_sigma_px, 0.05, integrated, tr, s.cy_px)
        np.testing.assert_array_equal(gx0, rx0)
        np.testing.assert_array_equal(gy0, ry0)
        peak = ref.max(axis=(1, 2))
        assert np.all(np.abs(got - ref).max(axis=(1, 2)) <= 1e-6 * peak)
        if integrated and row_us == 0:
            np.testing.assert_allclose(got.sum((1, 2)), flux, rtol=1e-6)


def exact_rows(sc, s, flux, x0, y0, nx, ny, nodes=400):
    """Each row's own integral over its read-out window [t_y - T/2, t_y + T/2], by 400
    Gauss-Legendre nodes per row (converged: ~1e-12) of the direct spot model; rows off
    the detector are left at 0."""
    T, tr = sc.exposure_s, s.row_readout_us * 1e-6
    xg, wg = np.polynomial.legendre.leggauss(nodes)
    out = np.zeros((len(flux), ny, nx))
    for i in range(len(flux)):
        for r in range(ny):
            row = y0[i] + r
            if not 0 <= row < s.height_px:
                continue
            t = (row - s.cy_px) * tr + xg * T / 2
            X, Y = positions(sc.stars.u_icrs[i:i + 1], sc.attitude, sc.motion, s, t)
            gx = direct_profiles(X - x0[i], nx, s.psf_sigma_px, True)[0]
            gy = direct_profiles(Y - row, 1, s.psf_sigma_px, True)[0][:, 0]
            out[i, r] = flux[i] * (wg / 2 * gy) @ gx
    return out


@pytest.mark.parametrize("rate_deg,row_us,tol", [([3.0, 0.0, 0.0], 2.0, 1e-6),
                                                 ([3.0, 0.0, 0.0], 0.0, 1e-6),
                                                 ([4.0, -7.0, 2.0], 2.0, 1e-4),
                                                 ([1.0, 0.5, 0.0], 20.0, 1e-5),
                                                 ([3.0, 1.0, 0.0], 20.0, 2e-3)])
def test_smear_quadrature_against_each_rows_own_integral(rate_deg, row_us, tol):
    # Gauss-Legendre nodes over each star's exposure with the rows' first-order correction
    # (sim.quadrature), and the midpoint fallback (20 us a row at 3 deg/s), against every
    # row integrated over its own window; tolerances from the measured errors of each
    # scheme (~0.03 (delta v / sigma)^2 of the peak, 1e-3 for the midpoint rule)
    # seed 8: arbitrary star layout and fluxes
    s, sc, f = random_stars(rate_deg, row_us, seed=8, n=6, lo=60, hi=960, decades=(3, 6))
    p = smear_paths(sc.stars.u_icrs, sc.attitude, sc.motion, s, exposure_s=0.05)
    assert (p.w is not None) == (tol < 1e-3)
    flux = f * 0.05
    x0, y0, nx, ny = boxes(p, s.psf_sigma_px)
    got, _, _ = draw_paths(p, flux, s.psf_sigma_px, exposure_s=0.05,
                           row_time_s=row_us * 1e-6, cy_rows=s.cy_px)
    ref = exact_rows(sc, s, flux, x0, y0, nx, ny)
    peak = ref.max(axis=(1, 2))
    assert np.all(np.abs(got - ref).max(axis=(1, 2)) <= tol * peak)
    if p.w is not None:  # fewer nodes than the midpoint rule's sub-steps; 2x from 3 deg/s
        R = (s.height_px - 1) / 2 * row_us * 1e-6
        mid = sample_paths(sc.stars.u_icrs, sc.attitude, sc.motion, s, t_lo_s=-0.025 - R,
                           t_hi_s=0.025 + R)
        fewer = 2.0 if np.linalg.norm(rate_deg) >= 3 else 1.0
        assert fewer * p.x_px.shape[1] <= mid.x_px.shape[1]


def test_float32_tables_only_with_many_substeps():
    # static and slow paths are evaluated directly: a static spot is exact to rounding
    p = Paths(t_s=np.zeros(1), dt_s=1.0, x_px=np.array([[512.3]]), y_px=np.array([[40.77]]))
    got, x0, y0 = draw_paths(p, np.array([1e4]), SIGMA, exposure_s=1.0)
    ref, _, _ = direct_draw(p, np.array([1e4]), SIGMA, 1.0)
    assert np.abs(got - ref).max() < 1e-12 * ref.max()


def test_accumulate_matches_add_at_with_edge_boxes():
    rng = np.random.default_rng(7)  # seed 7: arbitrary boxes, some off every edge
    n, ny, nx, W, H = 300, 9, 7, 64, 48
    patches = rng.random((n, ny, nx))
    x0 = rng.integers(-nx - 2, W + 2, n)
    y0 = rng.integers(-ny - 2, H + 2, n)
    ref = np.zeros((H, W))
    for i in range(n):
        for j in range(ny):
            for k in range(nx):
                r, c = y0[i] + j, x0[i] + k
                if 0 <= r < H and 0 <= c < W:
                    ref[r, c] += patches[i, j, k]
    got = accumulate(patches, x0, y0, width=W, height=H)
    assert got.shape == (H, W)
    inside = (x0 >= 0) & (x0 + nx <= W) & (y0 >= 0) & (y0 + ny <= H)
    assert 50 < inside.sum() < n  # both paths: boxes on the detector and across its edges
    np.testing.assert_array_equal(got, ref)  # the same additions in the same order


def test_path_lengths_against_hypot_and_a_circle():
    from starsmear.sim.smear import path_lengths

    rng = np.random.default_rng(4)
    x, y = rng.normal(0, 5, (50, 65)).cumsum(1), rng.normal(0, 5, (50, 65)).cumsum(1)
    ref = np.hypot(np.diff(x, axis=1), np.diff(y, axis=1)).sum(axis=1)
    np.testing.assert_allclose(path_lengths(x, y), ref, rtol=1e-14, atol=0)
    t = np.linspace(0, np.pi, 4097)[None, :]  # half circle of radius 30: 30 pi to 1e-6
    assert path_lengths(30 * np.cos(t), 30 * np.sin(t))[0] == pytest.approx(30 * np.pi, rel=1e-6)
    assert path_lengths(np.zeros((2, 1)), np.zeros((2, 1))).tolist() == [0.0, 0.0]


def test_same_seed_same_bytes():
    s = Sensor()
    sc = Scene.from_pointing(np.radians(80.0), np.radians(30.0), sensor=s, exposure_s=0.05,
                             motion=AngularMotion.constant(np.radians([3.0, 0.0, 0.0])))
    a, b = render(sc, s, rng=42).pixels, render(sc, s, rng=42).pixels
    assert a.tobytes() == b.tobytes()
    assert render(sc, s, rng=43).pixels.tobytes() != a.tobytes()


@pytest.mark.parametrize("motion", [
    AngularMotion.constant(np.radians([3.0, -2.0, 4.0])),
    AngularMotion.constant(np.zeros(3)),
    AngularMotion(rate_rad_s=np.radians([2.0, 0.0, 1.0]), accel_rad_s2=np.radians([5.0, 1.0, 0.0])),
])
def test_positions_at_each_stars_instants(motion):
    """positions_each / positions_about (each star at its own instants, the rolling shutter's
    truth) against the attitude of each instant (sim.attitude.propagate) and the camera
    (sim.camera.project), one star and instant at a time; astropy-free, independent path."""
    from starsmear.sim.attitude import attitude_from_radec_roll, propagate
    from starsmear.sim.camera import project, unproject
    from starsmear.sim.smear import positions_about, positions_each

    sensor = Sensor()
    rng = np.random.default_rng(3)
    C = attitude_from_radec_roll(1.1, 0.4, 0.3)
    u = unproject(sensor, rng.uniform(0, 1023, 40), rng.uniform(0, 1023, 40)) @ C  # ICRS
    t = rng.uniform(-2e-3, 2e-3, 40)
    q = np.linspace(-0.025, 0.025, 9)
    x1, y1 = positions_each(u, C, motion, sensor, t)
    x2, y2 = positions_about(u, C, motion, sensor, t, q)
    assert x2.shape == (40, 9)
    for i in range(40):
        xr, yr = project(sensor, propagate(C, motion, np.array([t[i]]))[0] @ u[i])
        assert abs(x1[i] - xr) < 1e-9 and abs(y1[i] - yr) < 1e-9
        for j in (0, 4, 8):
            xr, yr = project(sensor, propagate(C, motion, np.array([t[i] + q[j]]))[0] @ u[i])
            assert abs(x2[i, j] - xr) < 1e-9 and abs(y2[i, j] - yr) < 1e-9


def test_on_detector_max_against_numpy_with_edge_boxes():
    from starsmear.sim.smear import on_detector_max

    rng = np.random.default_rng(6)  # boxes inside, across every edge and fully off
    n, ny, nx, W, H = 400, 9, 7, 64, 48
    p = rng.random((n, ny, nx))
    p[7, 4, 3] = np.nan  # NaN propagates as in numpy's max (where it is on the detector)
    x0, y0 = rng.integers(-nx - 3, W + 3, n), rng.integers(-ny - 3, H + 3, n)
    x0[7], y0[7] = 10, 10
    rows = y0[:, None] + np.arange(ny)[None, :]
    cols = x0[:, None] + np.arange(nx)[None, :]
    ok = ((rows >= 0) & (rows < H))[:, :, None] & ((cols >= 0) & (cols < W))[:, None, :]
    want = np.where(ok, p, 0.0).max(axis=(1, 2))  # edges: on-detector pixels and 0
    inside = ok.all(axis=(1, 2))
    want[inside] = p[inside].max(axis=(1, 2))
    assert 0 < inside.sum() < n and (~ok.any(axis=(1, 2))).sum() > 0
    np.testing.assert_array_equal(on_detector_max(p, x0, y0, width=W, height=H), want)
    assert on_detector_max(np.zeros((0, 3, 3)), [], [], width=W, height=H).shape == (0,)


def test_boxes_against_numpy():
    from starsmear.sim.smear import boxes

    rng = np.random.default_rng(8)
    x, y = rng.normal(50, 20, (30, 17)), rng.normal(40, 9, (30, 17))
    x[3, 5] = np.nan
    p = Paths(t_s=np.zeros(17), dt_s=1.0, x_px=x.T.copy().T, y_px=y)  # a strided view too
    with np.errstate(invalid="ignore"):  # the NaN path's box is undefined, as before
        x0, y0, nx, ny = boxes(p, 0.9, nsigma=6.0)
    ok = np.isfinite(x).all(axis=1)
    want_x0 = np.floor(np.min(x, axis=1) - 5.4)
    np.testing.assert_array_equal(x0[ok], want_x0[ok].astype(np.int64))
    np.testing.assert_array_equal(y0, np.floor(np.min(y, axis=1) - 5.4).astype(np.int64))
    assert ny == int(np.max(np.ceil(np.max(y, axis=1) + 5.4).astype(np.int64) - y0)) + 1
    q = Paths(t_s=np.zeros(17), dt_s=1.0, x_px=x[ok], y_px=y[ok])
    assert boxes(q, 0.9)[2] == int(np.max(np.ceil(np.max(x[ok], axis=1) + 5.4).astype(np.int64)
                                          - want_x0[ok].astype(np.int64))) + 1
