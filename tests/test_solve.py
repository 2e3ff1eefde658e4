"""Lost in space: streak field, pattern database, identification and attitude.

Frames are rendered by the project's renderer on the default sensor at 50 ms; their
truth (attitude, rate) is the renderer's own, independent of the solver.  Seeds are
fixed so that the frames, and so the results, are the same on every run.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from starsmear.core.errors import StarsmearError
from starsmear.extract.attitude import attitude_error_arcsec
from starsmear.extract.lis import sensor_fov_deg, solve_image
from starsmear.extract.patterns import (
    build_pattern_database,
    load_pattern_database,
    pattern_database,
    save_pattern_database,
)
from starsmear.extract.streakfield import streak_jacobian
from starsmear.extract.tracking import streak_vectors_px
from starsmear.pipeline.frame import FrameData
from starsmear.pipeline.stages import RenderFrame
from starsmear.sim.attitude import AngularMotion
from starsmear.sim.camera import unproject
from starsmear.sim.scene import Scene
from starsmear.sim.sensor import Sensor

SENSOR = Sensor()
T = 0.05


@pytest.fixture(scope="module")
def db(hipparcos):
    return pattern_database(sensor_fov_deg(SENSOR), catalog=hipparcos)


def _frame(hipparcos, ra_deg, dec_deg, roll_deg, rate_deg_s, seed):
    sc = Scene.from_pointing(math.radians(ra_deg), math.radians(dec_deg), math.radians(roll_deg),
                             sensor=SENSOR, exposure_s=T, catalog=hipparcos,
                             motion=AngularMotion.constant(np.radians(rate_deg_s)))
    return RenderFrame().run(FrameData(sensor=SENSOR, rng=seed, scene=sc)).frame


# (pointing, three-axis rate in deg/s): 0, 3 and 10 deg/s with a boresight component
CASES = [((83.8, -5.4, 0.0), (0.0, 0.0, 0.0)),
         ((201.3, 38.2, 40.0), (2.0, -1.8, 1.2)),
         ((310.4, -62.0, 250.0), (6.0, 6.5, -4.5))]


@pytest.mark.parametrize("pointing,rate", CASES, ids=["0dps", "3dps", "10dps"])
def test_identifies_rendered_frames(hipparcos, db, pointing, rate):
    fr = _frame(hipparcos, *pointing, rate, seed=7)
    sol = solve_image(fr.pixels, SENSOR, exposure_s=T, db=db)
    idt = sol.ident
    assert idt.solved, idt.reason
    assert idt.p_false < 1e-6
    cb, roll = attitude_error_arcsec(idt.attitude, fr.attitude_mid)
    sig = np.degrees(np.sqrt(np.diag(idt.cov_rad2))) * 3600
    # within 3x its own stated error, and that error is a star tracker's (< 10", < 60")
    assert cb <= 3 * math.hypot(sig[0], sig[1]) and roll <= 3 * sig[2]
    assert math.hypot(sig[0], sig[1]) < 10 and sig[2] < 60
    # every matched id is a truth star near its detection (not a neighbour)
    pos = {int(h): k for k, h in enumerate(fr.truth["HIP"])}
    assert all(int(h) in pos for h in idt.ids)
    t = fr.truth[[pos[int(h)] for h in idt.ids]]
    d = sol.detections[idt.det_index]
    err_px = np.hypot(d["x"] - t["X"], d["y"] - t["Y"])
    assert np.all(err_px < 6.0), np.sort(err_px)[-5:]   # 6 px: a quarter of a 10 deg/s streak
    assert len(idt.ids) >= 30
    # the rate, up to sign, from the image alone
    w = np.radians(rate)
    est = sol.field.omega_rad_s
    err = min(np.linalg.norm(est - w), np.linalg.norm(est + w))
    if np.linalg.norm(w) > 0:
        assert math.degrees(err) < 0.1 * math.degrees(np.linalg.norm(w)) + 0.05


def test_mirrored_image_refused(hipparcos, db):
    fr = _frame(hipparcos, *CASES[1][0], CASES[1][1], seed=3)
    for img in (fr.pixels[:, ::-1], fr.pixels[::-1, :]):
        sol = solve_image(np.ascontiguousarray(img), SENSOR, exposure_s=T, db=db)
        assert not sol.solved


def test_wrong_fov_refused(hipparcos, db):
    """A focal length 3 % off (a 20.7 deg FOV for 20.1): the database is the true FOV's,
    the camera model the wrong one; and a database for the wrong FOV: no solution."""
    fr = _frame(hipparcos, *CASES[0][0], CASES[0][1], seed=5)
    wrong = dataclasses.replace(SENSOR, focal_length_mm=SENSOR.focal_length_mm * 0.97)
    assert not solve_image(fr.pixels, wrong, exposure_s=T, db=db).solved
    assert solve_image(fr.pixels, SENSOR, exposure_s=T, db=db).solved


def test_noise_and_blank_give_no_solution(db):
    rng = np.random.default_rng(1)
    noise = rng.normal(1000, 30, (1024, 1024)).clip(0, 4095).astype(np.uint16)
    blank = np.full((1024, 1024), 100, np.uint16)
    for img in (noise, blank):
        assert not solve_image(img, SENSOR, exposure_s=T, db=db).solved


def test_pattern_database_round_trip(hipparcos, tmp_path):
    """A 12 deg FOV database: saved, loaded, the same patterns and the same lookups; and
    every stored separation is the catalog's (an independent arccos of the unit vectors)."""
    built = build_pattern_database(hipparcos, 12.0, pattern_stars=6, verify_stars=20)
    path = tmp_path / "db.npz"
    save_pattern_database(built, path)
    back = load_pattern_database(path)
    assert back.fov_deg == built.fov_deg and back.params == built.params
    np.testing.assert_array_equal(back.quads, built.quads)
    np.testing.assert_array_equal(back.ids, built.ids)
    np.testing.assert_array_equal(back.verify_ids, built.verify_ids)
    np.testing.assert_allclose(back.seps, built.seps, rtol=0, atol=1e-15)
    assert np.all(back.seps[:, 5] <= math.radians(12.0) + 1e-12)
    pos = {int(h): i for i, h in enumerate(hipparcos.ids)}
    q = back.quads[::max(1, len(back.quads) // 50)]
    for row, seps in zip(q, back.seps[::max(1, len(back.quads) // 50)]):
        u = hipparcos.unit_vectors_at(back.epoch, np.array([pos[int(back.ids[i])] for i in row]))
        ref = sorted(math.acos(min(1.0, float(u[i] @ u[j])))
                     for i in range(4) for j in range(i + 1, 4))
        np.testing.assert_allclose(seps, ref, atol=1e-12)
        c = back.candidates(seps + 1e-5, 2e-5)
        assert len(c) >= 1 and any(np.array_equal(back.quads[k], row) for k in c)
    # unit_vectors: any pattern or verification star's, from the catalog; others refused
    some = np.concatenate([back.ids[::97], back.verify_ids[::89]])
    np.testing.assert_allclose(
        back.unit_vectors(some),
        hipparcos.unit_vectors_at(back.epoch, np.array([pos[int(h)] for h in some])),
        rtol=0, atol=1e-15)
    stranger = next(int(h) for h in hipparcos.ids
                    if h not in set(back.ids.tolist()) | set(back.verify_ids.tolist()))
    with pytest.raises(Exception, match="not in the database"):
        back.unit_vectors([int(back.ids[0]), stranger])
    (tmp_path / "bad.npz").write_bytes(b"not a database")
    with pytest.raises(Exception, match="unreadable"):
        load_pattern_database(tmp_path / "bad.npz")


def test_streak_jacobian_is_the_streak_model():
    """The first-order streak J(p) omega against the propagated model
    (extract.tracking.streak_vectors_px) at 2 deg/s three-axis, over the field."""
    x = np.array([0.0, 511.5, 1023.0, 100.0, 900.0])
    y = np.array([0.0, 511.5, 1023.0, 800.0, 150.0])
    w = np.radians([1.2, -1.0, 1.1])
    J = streak_jacobian(SENSOR, x, y, T)
    ref = streak_vectors_px(SENSOR, np.eye(3), unproject(SENSOR, x, y), w, T)
    np.testing.assert_allclose(J @ w, ref, atol=2e-3)


def test_false_sources_and_pipeline_stages(hipparcos, db):
    """Hot pixels (2e-4 of the pixels) and cosmic rays (~8 tracks a frame) at 10 deg/s,
    through the pipeline's stages render -> lost_in_space -> score_lis: correct."""
    from starsmear.pipeline.lis import LostInSpace, ScoreLis
    from starsmear.pipeline.stages import Pipeline

    hostile = dataclasses.replace(SENSOR, hot_pixel_fraction=2e-4, cosmic_rate_per_cm2_s=50.0)
    sc = Scene.from_pointing(math.radians(120.0), math.radians(15.0), 0.3, sensor=hostile,
                             exposure_s=T, catalog=hipparcos,
                             motion=AngularMotion.constant(np.radians([5.0, -7.0, 4.0])))
    pipe = Pipeline([RenderFrame(), LostInSpace(db=db), ScoreLis()])
    out = pipe.run(FrameData(sensor=hostile, rng=2, scene=sc))
    s = out.scores[0]
    assert s.solved and s.correct, s
    assert out.solution.field.n_used >= 10
    # more detections than stars: the false sources were there
    assert s.stars_detected > s.stars_matched


def test_pattern_candidates_are_every_pattern_within_tolerance(db):
    """The grid's candidates against a brute-force scan of all the database's patterns:
    the same set (the grid only narrows the search; tolerances up to its cell)."""
    rng = np.random.default_rng(11)
    for tol in (db._cell * 0.25, db._cell):
        for i in rng.integers(0, len(db), 40):
            q = np.sort(db.seps[i] + rng.uniform(-tol, tol, 6) * 0.9)
            brute = np.flatnonzero(np.all(np.abs(db.seps - q) <= tol, axis=1))
            got = db.candidates(q, tol)
            np.testing.assert_array_equal(np.sort(got), brute)
            assert len(np.unique(got)) == len(got)


def test_calibrated_expectations_of_the_lis_score():
    """CALIBRATED (what an honest Gaussian covariance gives in score_lis's terms) against a
    Monte Carlo of errors drawn from their stated sigmas (sigma_x = sigma_y), 2e6 draws:
    the medians to 0.3 %, the fraction outside the 3-sigma test to 5 %."""
    from starsmear.pipeline.lis import CALIBRATED

    rng = np.random.default_rng(0)
    n = 2_000_000
    sx = sz = 1.0
    ex, ey, ez = rng.normal(0, sx, n), rng.normal(0, sx, n), rng.normal(0, sz, n)
    cb, s_cb = np.hypot(ex, ey), np.hypot(sx, sx)
    z_cross, z_roll = np.median(cb / s_cb), np.median(np.abs(ez) / sz)
    wrong = np.mean(~((cb <= 3 * s_cb) & (np.abs(ez) <= 3 * sz)))
    assert z_cross == pytest.approx(CALIBRATED["z_cross"], rel=3e-3)
    assert z_roll == pytest.approx(CALIBRATED["z_roll"], rel=3e-3)
    assert wrong == pytest.approx(CALIBRATED["wrong"], rel=0.05)
    assert 0.0027 < CALIBRATED["wrong"] < 0.0029


@pytest.mark.parametrize("shape", [(0, 0), (1, 1), (7, 40), (64,), (8, 8, 3)])
def test_solve_image_refuses_what_is_not_an_image(db, shape):
    """From Python, an empty, tiny or non-2-D array is one clear error (it was an OpenCV
    assertion for < 2 x 2); the CLI's loader refuses them before (tests/test_solve_cli.py)."""
    with pytest.raises(StarsmearError, match="at least 8 x 8 px"):
        solve_image(np.zeros(shape, np.uint16), SENSOR, exposure_s=0.05, db=db)


def test_sign_posterior_is_the_two_hypothesis_mixture():
    """The rolling shutter's sign: a clear chi^2 difference leaves the better fit's
    covariance; equal chi^2 give the mixture's second moment about it, (P + P_o + d d^T) / 2
    with d the rotation between the two; the variance factor s divides the difference."""
    from scipy.spatial.transform import Rotation

    from starsmear.extract.lis import _sign_posterior

    C = Rotation.from_rotvec([0.1, -0.2, 0.3]).as_matrix()
    d = np.array([1e-5, -2e-5, 4e-4])
    C_o = Rotation.from_rotvec(d).as_matrix() @ C
    P, P_o = np.diag([1e-10, 1e-10, 4e-8]), np.diag([2e-10, 1e-10, 5e-8])
    np.testing.assert_allclose(_sign_posterior(100.0, 400.0, 100, C, P, C_o, P_o), P,
                               rtol=1e-12, atol=1e-60)   # p = exp(-150)
    mix = _sign_posterior(100.0, 100.0, 100, C, P, C_o, P_o)
    np.testing.assert_allclose(mix, (P + P_o + np.outer(d, d)) / 2, rtol=1e-9)
    # chi^2 differences of 2 ln 3 give p = 1/4; with a variance factor of 2, twice that
    p = 0.25
    want = (1 - p) * P + p * (P_o + np.outer(d, d))
    np.testing.assert_allclose(_sign_posterior(100.0, 100.0 + 2 * math.log(3), 100, C, P, C_o,
                                               P_o), want, rtol=1e-9)
    np.testing.assert_allclose(_sign_posterior(200.0, 200.0 + 4 * math.log(3), 100, C, P, C_o,
                                               P_o), want, rtol=1e-9)


def _bench_frame(hipparcos, seed, sensor, index, rate):
    """Frame ``index`` of the LIS bench's stream ``seed`` ([seed, part, i]) at ``rate``
    deg/s, rendered."""
    from starsmear.experiments.bench._common import frame_data
    from starsmear.experiments.bench.lis import random_pointing

    rng = np.random.default_rng(list(seed) + [index])
    (ra, dec, roll), w = random_pointing(rng, rate)
    sc = Scene.from_pointing(ra, dec, roll, sensor=sensor, exposure_s=T,
                             motion=AngularMotion.constant(w), catalog=hipparcos)
    return RenderFrame().run(frame_data(sensor, sc, rng)).frame


def _bench_frame_solved(hipparcos, db, seed, sensor, index, rate):
    """:func:`_bench_frame` solved: (identification, cross-boresight and roll errors
    (arcsec), their stated 3-sigma bounds)."""
    fr = _bench_frame(hipparcos, seed, sensor, index, rate)
    idt = solve_image(fr.pixels, sensor, exposure_s=T, db=db).ident
    assert idt.solved
    cb, rl = attitude_error_arcsec(idt.attitude, fr.attitude_mid)
    sig = np.degrees(np.sqrt(np.diag(idt.cov_rad2))) * 3600
    return idt, cb, rl, 3 * math.hypot(sig[0], sig[1]), 3 * sig[2]


@pytest.mark.parametrize("index", [309, 575])
def test_rolling_shutter_sign_of_a_hard_frame(hipparcos, db, index):
    """Two of the bench's 10 deg/s frames (seed 0) where the weighted SVD's residual chose
    the wrong sign for the rolling shutter's de-skew (rms 1.9 % apart; roll errors of 97"
    and 189", 4 and 10 sigma): compared under the same covariances, the true sign wins and
    the attitude is within 3 sigma (its roll below 60", well short of the wrong sign's;
    with the centroids refined across their streaks 4.6" and 47.2", sigma_z 19-24")."""
    _, cb, rl, cb3, rl3 = _bench_frame_solved(hipparcos, db, (0, 4), SENSOR, index, 10.0)
    assert cb <= cb3 and rl <= rl3
    assert rl < 60.0, rl


def test_attitude_right_only_about_a_compact_pattern_is_refused(hipparcos, db):
    """A bench frame with false sources (seed 2, part 99, frame 400, 10 deg/s) whose first
    verified pattern is compact: its attitude is right about the pattern and 1.5 deg off in
    roll, its five verified neighbours are true stars (which the binomial test takes for
    chance matches, p_false 2.4e-7) and one far chance match pins the roll.  Refined, that
    attitude matched 10 of the 68 verification stars it put on the detector (a correct one
    matches 0.58-1.0 of them): it is refused and the search goes on to a correct solution
    (cross-boresight and roll within 3 sigma)."""
    from starsmear.experiments.bench.lis import HOSTILE

    hs = dataclasses.replace(SENSOR, **HOSTILE)
    idt, cb, rl, cb3, rl3 = _bench_frame_solved(hipparcos, db, (2, 99), hs, 400, 10.0)
    assert cb <= cb3 and rl <= rl3, (cb, rl, cb3, rl3)
    assert len(idt.ids) >= 0.3 * 68


def test_a_shallow_image_is_still_solved(hipparcos, db):
    """The completeness rule counts what an image could match: with only its 15 brightest
    detections kept (a shallow camera; 30 % of the ~70 verification stars on the detector
    would be 21), a 3 deg/s bench frame is identified, its attitude within 0.01 deg."""
    from starsmear.extract.identify import identify

    fr = _bench_frame(hipparcos, (0, 2), SENSOR, 7, 3.0)
    sol = solve_image(fr.pixels, SENSOR, exposure_s=T, db=db)
    det = sol.detections
    top = np.argsort(-det["flux"])[:15]
    shallow = identify(det["x"][top], det["y"][top], det["flux"][top], sol.sigma_px[top], SENSOR,
                       db)
    assert shallow.solved, shallow.reason
    assert len(shallow.ids) < 0.3 * 60
    assert max(attitude_error_arcsec(shallow.attitude, fr.attitude_mid)) < 36.0


def _spikes_reference(img, level, excess_min, frac):
    """Spikes by scipy's maximum filter over the 8 neighbours (only those inside the frame)."""
    from scipy.ndimage import maximum_filter

    f = img.astype(np.float64)
    ring = np.ones((3, 3), bool)
    ring[1, 1] = False
    m = maximum_filter(f, footprint=ring, mode="constant", cval=-np.inf)
    e = f - m
    return (e > excess_min) & (e > frac * (f - level)), m


@pytest.mark.parametrize("dtype", [np.uint16, np.float32])
def test_despiked_removes_hot_pixels_not_stars(dtype):
    """Single-pixel spikes (in the interior, on the border, in a corner, on a star) are set
    to their brightest neighbour, as scipy's maximum filter finds them; the pixels of 400
    stars (the sensor's pixel-integrated spot at random sub-pixel phases, 8 to 3000 DN at
    the peak, with and without a 6 px streak) are never touched."""
    from scipy.special import erf

    from starsmear.extract.lis import SPIKE_FRAC, SPIKE_SIGMA, despiked

    def pixel_integrated_gaussian(dx, dy, s):
        def one(d):
            return 0.5 * (erf((d + 0.5) / (math.sqrt(2) * s)) - erf((d - 0.5) / (math.sqrt(2) * s)))
        return one(dx) * one(dy)

    rng = np.random.default_rng(4)
    H = W = 256
    level, sigma = 100.0, 3.0
    img = level + sigma * rng.normal(size=(H, W))
    s = SENSOR.psf_sigma_px
    for k in range(400):
        x0, y0 = rng.uniform(3, W - 10), rng.uniform(3, H - 4)
        amp = math.exp(rng.uniform(math.log(8.0 * sigma), math.log(3000.0)))
        n = 1 if k % 2 else 13                     # a spot, or a 6 px streak of 13 steps
        bx, by = int(x0) - 6, int(y0) - 6          # the star's box (its spot within 6 sigma)
        yy, xx = np.mgrid[max(0, by):min(H, by + 20), max(0, bx):min(W, bx + 20)]
        spot = sum(pixel_integrated_gaussian(xx - (x0 + 0.5 * j), yy - y0, s)
                   for j in range(n)) / n
        img[yy, xx] += amp * spot / spot.max()
    stars = img.copy()
    spikes = [(50, 60), (0, 17), (255, 255), (128, 0)]
    for y, x in spikes:
        img[y, x] += 900.0
    img = np.clip(np.rint(img), 0, 65535).astype(dtype)
    ref, m = _spikes_reference(img, level, SPIKE_SIGMA * sigma, SPIKE_FRAC)
    assert {(int(y), int(x)) for y, x in zip(*np.nonzero(ref))} == set(spikes)
    out = despiked(img, level, sigma)
    changed = out != img
    np.testing.assert_array_equal(changed, ref)
    np.testing.assert_array_equal(out[changed], m[changed].astype(dtype))
    # without the spikes nothing is touched, and the same object is returned
    clean = np.clip(np.rint(stars), 0, 65535).astype(dtype)
    assert despiked(clean, level, sigma) is clean


def test_despiked_finds_the_sensors_hot_pixels(hipparcos):
    """On a rendered 10 deg/s frame with hot pixels (the sensor's fixed pattern: the
    renderer's own map), every pixel despiked is a hot pixel, and nearly all are found."""
    from starsmear.extract.lis import _dithered_if_quantised, despiked
    from starsmear.sim.noise import fixed_patterns

    hot_sensor = dataclasses.replace(SENSOR, hot_pixel_fraction=2e-4)
    sc = Scene.from_pointing(math.radians(120.0), math.radians(15.0), 0.3, sensor=hot_sensor,
                             exposure_s=T, catalog=hipparcos,
                             motion=AngularMotion.constant(np.radians([5.0, -7.0, 4.0])))
    fr = RenderFrame().run(FrameData(sensor=hot_sensor, rng=2, scene=sc)).frame
    img, (level, sigma) = _dithered_if_quantised(np.asarray(fr.pixels))
    changed = despiked(img, level, sigma) != img
    hot = fixed_patterns(hot_sensor).hot
    assert hot.sum() > 150
    assert not (changed & ~hot).any()
    assert (changed & hot).sum() >= 0.95 * hot.sum()


def test_refinement_across_the_streaks_against_the_truth(hipparcos, db):
    """10 deg/s (mostly cross-boresight): the matched streaks' centroids against the
    renderer's truth (mid-exposure positions; the rolling shutter moves them along their
    streaks only).  Refined across, the brighter half of them lie within 0.05 px of the
    truth across their streaks (median), at least 1.5x closer than without that step."""
    from starsmear.extract.lis import _dithered_if_quantised
    from starsmear.extract.streakfield import refine_along

    fr = _frame(hipparcos, 310.4, -62.0, 250.0, (8.0, -5.8, 1.0), seed=11)
    sol = solve_image(fr.pixels, SENSOR, exposure_s=T, db=db, refine=False)
    assert sol.ident.solved
    k = sol.ident.det_index
    det = sol.detections[k]
    row = {int(h): j for j, h in enumerate(fr.truth["HIP"])}
    j = np.array([row[int(h)] for h in sol.ident.ids])
    bright = det["flux"] >= np.median(det["flux"])
    img, _ = _dithered_if_quantised(np.asarray(fr.pixels))
    med = []
    for across in (False, True):
        x, y, _ = refine_along(img, det["x"], det["y"], det["bkg"], SENSOR, sol.field,
                               across=across)
        b = sol.field.streak_at(SENSOR, x, y)
        u = b / np.linalg.norm(b, axis=1)[:, None]
        dx, dy = x - fr.truth["X"][j], y - fr.truth["Y"][j]
        med.append(float(np.median(np.abs(-u[:, 1] * dx + u[:, 0] * dy)[bright])))
    assert med[1] < 0.05, med
    assert med[1] * 1.5 < med[0], med
