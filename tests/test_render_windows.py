"""The window-only renderer against crops of the full frame (sim.windows)."""

import dataclasses

import numpy as np
import pytest
from numba import njit
from scipy.special import ndtr

from starsmear.sim._window_kernels import _profiles
from starsmear.sim.attitude import AngularMotion
from starsmear.sim.noise import DetectorEffects
from starsmear.sim.profiles import profile_table, profiles, table_reach_px
from starsmear.sim.render import render
from starsmear.sim.scene import Scene
from starsmear.sim.sensor import Sensor
from starsmear.sim.smear import NSIGMA
from starsmear.sim.windows import NEGLIGIBLE_E, render_windows

OFF = DetectorEffects.none()  # ideal + no background: the expected star electrons only


def _scene(sensor, *, rate_deg, n=40, seed=3, motion=None, flux=2e5, T=0.05):
    rng = np.random.default_rng(seed)  # fixed star layout, fluxes over 3 decades
    x, y = rng.uniform(40, 980, n), rng.uniform(40, 980, n)
    f = flux * 10 ** rng.uniform(-2, 1, n)
    motion = motion or AngularMotion.constant(np.radians(rate_deg))
    return Scene.from_pixels(x, y, sensor=sensor, exposure_s=T, flux_e_per_s=f, motion=motion), x, y


def _assert_crops(sc, s, centres, N, integrated=True):
    full = render(sc, s, ideal=True, effects=OFF, integrated=integrated).pixels.astype(float)
    w = render_windows(sc, s, centres, N, ideal=True, effects=OFF, integrated=integrated)
    assert len(w.index) > 0
    peak = full.max()
    for k, (ox, oy) in enumerate(w.origins_xy):
        crop = full[oy:oy + N, ox:ox + N]
        # 1e-6 of the frame's peak, and of each window's own peak (plus the skipped tails)
        assert np.abs(w.pixels[k] - crop).max() <= 1e-6 * peak
        assert np.abs(w.pixels[k] - crop).max() <= 1e-6 * crop.max() + NEGLIGIBLE_E
    return w, full


@pytest.mark.parametrize("rate_deg,row_us,N", [
    ([3.0, 0.0, 0.0], 0.0, 20),     # the bench case
    ([2.6, 1.5, 0.0], 0.0, 21),     # the sweeps' case: 30 deg axis
    ([2.0, -3.0, 6.0], 0.0, 31),    # roll about the boresight; N > 24: profiles in two runs
    ([3.0, 1.0, 0.0], 20.0, 21),    # a slow rolling shutter: midpoint sub-steps
    ([3.0, 1.0, 0.0], 2.0, 21),     # the default one: Gauss-Legendre nodes about each row
    ([0.0, 0.0, 0.0], 0.0, 9),      # static: K = 1, direct float64 profiles
])
def test_windows_are_crops_of_the_full_frame(rate_deg, row_us, N):
    s = dataclasses.replace(Sensor(), row_readout_us=row_us)
    sc, x, y = _scene(s, rate_deg=rate_deg)
    # windows on the stars, and off-centre ones that catch neighbours' edges and tails
    centres = np.r_[np.c_[x, y], np.c_[x + 9.0, y - 7.0], [[500.0, 500.0]]]
    _assert_crops(sc, s, centres, N)


def test_windows_take_the_frames_scheme_at_the_fallback_threshold():
    # a fast boresight roll curves the path of a corner star: its 3-point polyline is
    # 0.0016 px shorter than the 33-point one, so at this rate (66.026 deg/s, found by
    # bisecting sim.quadrature.use_gauss) the two lengths fall on either side of
    # MAX_SKEW; both renderers must measure the same one (else 1.2e-5 of the peak apart)
    s = Sensor()
    m = AngularMotion.constant(np.radians([0.0, 0.0, 66.026]))
    sc = Scene.from_pixels([1010.0], [1010.0], sensor=s, exposure_s=0.05,
                           flux_e_per_s=[1e6], motion=m)
    full = render(sc, s, ideal=True, effects=OFF).pixels.astype(float)
    cx, cy = np.unravel_index(np.argmax(full), full.shape)[::-1]
    _assert_crops(sc, s, [[min(cx, 1010.0), min(cy, 1010.0)]], 25)


def test_point_sampled_and_jittered_windows_are_crops():
    s = Sensor()
    jit = AngularMotion(rate_rad_s=np.radians([1.0, 2.0, 0.0]),
                        jitter_amp_rad=np.radians([0.01, 0.01, 0.0]),
                        jitter_freq_hz=np.array([40.0, 25.0, 0.0]))
    sc, x, y = _scene(s, rate_deg=None, motion=jit)
    _assert_crops(sc, s, np.c_[x, y], 21)
    sc, x, y = _scene(s, rate_deg=[3.0, 0.0, 0.0])
    _assert_crops(sc, s, np.c_[x + 3.0, y], 20, integrated=False)


def test_window_truth_equals_the_full_frame_truth_of_its_stars():
    s = Sensor()
    sc, x, y = _scene(s, rate_deg=[2.6, 1.5, 0.0])
    fr = render(sc, s, ideal=True)
    w = render_windows(sc, s, np.c_[x, y][:10], 21, ideal=True)
    assert callable(w._truth)  # computed on first access only
    tw = w.truth
    assert tw is w.truth and len(tw) >= 10
    by_id = {int(h): i for i, h in enumerate(fr.truth["HIP"])}
    tf = fr.truth[[by_id[int(h)] for h in tw["HIP"]]]
    for name in tw.dtype.names:
        np.testing.assert_allclose(tw[name], tf[name], rtol=1e-6, err_msg=name)
    pixels, origins, truth = w  # unpacking still gives the truth
    assert truth is tw


def test_negligible_pairs_are_skipped_below_the_bound():
    # a bright star whose box just meets a window: its spot there is below 1e-3 e- in total
    s = Sensor()
    N, sig = 15, s.psf_sigma_px
    gap = 5.7 * sig  # box edge within the window; the spot centre 5.7 sigma beyond its edge
    xs = np.array([500.0, 500.0 + (N - 1) / 2 + 0.5 + gap])
    sc = Scene.from_pixels(xs, [500.0, 500.0], sensor=s, exposure_s=0.05,
                           flux_e_per_s=np.array([1e4, 1e4]))
    assert 1e4 * 0.05 * ndtr(-(gap - 0.5) / sig) < NEGLIGIBLE_E  # the documented bound
    assert gap < NSIGMA * sig  # the star's box does meet the window: it is in the truth
    w = render_windows(sc, s, [[500.0, 500.0]], N, ideal=True, effects=OFF)
    full = render(sc, s, ideal=True, effects=OFF).pixels.astype(float)
    ox, oy = w.origins_xy[0]
    crop = full[oy:oy + N, ox:ox + N]
    assert len(w.truth) == 2
    assert abs(w.pixels[0].sum(dtype=float) - crop.sum()) <= NEGLIGIBLE_E
    # brighter, the same star is drawn, in its own box as in the full frame: the window is the
    # crop (the far tail beyond the box, < 3e-9 of its flux per pixel, is 0 in both)
    faint = w.pixels[0].sum(dtype=float)
    sc = dataclasses.replace(sc, flux_e_per_s=np.array([1e4, 1e9]))
    w = render_windows(sc, s, [[500.0, 500.0]], N, ideal=True, effects=OFF)
    full = render(sc, s, ideal=True, effects=OFF).pixels.astype(float)
    crop = full[oy:oy + N, ox:ox + N]
    assert w.pixels[0].sum(dtype=float) > faint + 0.1  # the edge of the bright star is drawn
    assert np.abs(w.pixels[0] - crop).max() <= 1e-6 * crop.max()


def test_windows_same_seed_same_bytes():
    s = Sensor()
    sc = Scene.from_pointing(np.radians(80.0), np.radians(30.0), sensor=s, exposure_s=0.05,
                             motion=AngularMotion.constant(np.radians([3.0, 0.0, 0.0])))
    g = render(sc, s, ideal=True).guide
    c = np.c_[g["X"], g["Y"]]
    a = render_windows(sc, s, c, 20, rng=7).pixels
    assert a.tobytes() == render_windows(sc, s, c, 20, rng=7).pixels.tobytes()
    assert a.tobytes() != render_windows(sc, s, c, 20, rng=8).pixels.tobytes()


@njit
def _kernel_profiles(d, npx, val, slope, J, out):
    n = d.shape[0]
    _profiles(out, d, n, npx, val.reshape(-1), slope.reshape(-1), val.shape[1], J, 1.0,
              np.empty(n, np.uint64), np.empty(n, np.float32))


def _span_profiles(d, npx, sigma, integrated=True):
    """The window kernel's profiles over pixels 0 .. npx - 1 of spots at ``d`` (float32).

    From the tables of a wider span (as for a star's box inside a window).
    """
    J = table_reach_px(sigma)
    val, slope = profile_table(sigma, J + npx + 4, integrated=integrated)
    out = np.empty(d.size * npx, np.float32)
    _kernel_profiles(d.reshape(-1), npx, val, slope, J, out)
    return out.reshape(d.shape + (npx,))


def test_window_profiles_anywhere_and_bitwise_the_box_profiles():
    from starsmear.sim.smear import _direct_profiles

    sig = Sensor().psf_sigma_px
    rng = np.random.default_rng(11)  # arbitrary spot positions, far inside and outside
    for npx in (1, 7, 20, 24, 25, 61):
        d = rng.uniform(-30, npx + 30, (20, 30))
        for integrated in (True, False):
            ref = _direct_profiles(d, npx, sig, integrated)
            got = _span_profiles(d, npx, sig, integrated=integrated)
            assert got.shape == ref.shape
            assert np.abs(got - ref).max() < 2e-7 * ref.max(initial=0.1)
    d = rng.uniform(NSIGMA * sig, 23 - 1 - NSIGMA * sig, (20, 30))
    assert np.array_equal(_span_profiles(d, 23, sig), profiles(d, 23, sig))
