"""Trail geometry: eq (6) length, centroid = time-averaged position, roll arcs, model agreement."""

import dataclasses
import math

import numpy as np
import pytest

from starsmear.sim.attitude import AngularMotion, propagate
from starsmear.sim.camera import project
from starsmear.sim.psf import SampledTrail, StraightTrail
from starsmear.sim.render import render
from starsmear.sim.scene import Scene
from starsmear.sim.sensor import Sensor

# a global shutter: every row sees the same instants (the physics of these tests)
DARK = dataclasses.replace(Sensor(), background_e_per_px_per_s=0.0, dark_current_e_per_s=0.0,
                           row_readout_us=0.0)
T = 0.05


def frame(x, y, rate_deg, sensor=DARK, **kw):
    sc = Scene.from_pixels([x], [y], sensor=sensor, exposure_s=T, flux_e_per_s=[1e6],
                           motion=AngularMotion.constant(np.radians(rate_deg)))
    return sc, render(sc, sensor, ideal=True, **kw)


def centroid(img):
    yy, xx = np.indices(img.shape)
    return (img * xx).sum() / img.sum(), (img * yy).sum() / img.sum()


def test_length_eq6_and_sign_convention():
    sc, fr = frame(511.5, 511.5, [3.0, 0.0, 0.0])
    t = fr.truth[0]
    L = math.radians(3.0) * T * 51.957e3 / 18.0  # eq (6): omega T f / Dp
    assert L == pytest.approx(7.557, abs=1e-3)
    assert t["LENGTH_PX"] == pytest.approx(L, rel=1e-4)
    # omega_x > 0 moves stars towards +y (the paper's Ly = -omega_x T f / Dp has the other sign)
    assert t["Y_END"] - t["Y_START"] == pytest.approx(L, rel=1e-4)
    assert abs(t["X_END"] - t["X_START"]) < 1e-6
    assert t["ANGLE_DEG"] == pytest.approx(90.0, abs=1e-6)
    _, fr2 = frame(511.5, 511.5, [0.0, 3.0, 0.0])
    assert fr2.truth[0]["X_END"] - fr2.truth[0]["X_START"] == pytest.approx(-L, rel=1e-4)


@pytest.mark.parametrize("rate", [[3.0, 2.0, 0.0], [1.0, -2.0, 8.0]])
def test_centroid_is_time_averaged_position(rate):
    sc, fr = frame(300.0, 700.0, rate)
    t = np.linspace(-T / 2, T / 2, 20001)
    Cs = propagate(sc.attitude, sc.motion, t)
    x, y = project(DARK, np.einsum("kij,j->ki", Cs, sc.stars.u_icrs[0]))
    cx, cy = centroid(fr.pixels.astype(float))
    assert cx == pytest.approx(np.trapezoid(x, t) / T, abs=1e-3)
    assert cy == pytest.approx(np.trapezoid(y, t) / T, abs=1e-3)


def test_pure_roll_makes_an_arc_of_the_predicted_radius():
    # a star 300 px right of the principal point, 10 deg/s about the boresight for 50 ms
    cx0, cy0 = DARK.cx_px, DARK.cy_px
    r = 300.0
    sc, fr = frame(cx0 + r, cy0, [0.0, 0.0, 10.0])
    tr = fr.truth[0]
    for k in ("", "_START", "_END"):
        assert math.hypot(tr["X" + k] - cx0, tr["Y" + k] - cy0) == pytest.approx(r, abs=1e-9)
    half = math.radians(10.0) * T / 2
    # ds/dt = -omega x s: a +z rate turns image points clockwise on screen (towards -y here)
    assert tr["Y_END"] < tr["Y_START"]
    assert tr["LENGTH_PX"] == pytest.approx(r * 2 * half, rel=1e-4)
    # the mean of a uniform arc lies at r sin(h)/h from the centre
    cx, cy = centroid(fr.pixels.astype(float))
    assert math.hypot(cx - cx0, cy - cy0) == pytest.approx(r * math.sin(half) / half, abs=1e-3)


def test_three_models_agree_near_boresight_and_differ_with_roll_and_at_edge():
    s = DARK.psf_sigma_px
    box = (490, 490, 45, 45)
    sc, fr = frame(511.5, 511.5, [3.0, 2.0, 0.0])
    path = fr.pixels.astype(float)[490:535, 490:535]
    t = fr.truth[0]
    seg = dict(sigma_px=s, flux_e=1e6 * T)
    eq4 = StraightTrail(x_start_px=t["X_START"], y_start_px=t["Y_START"], x_end_px=t["X_END"],
                        y_end_px=t["Y_END"], **seg).draw(*box)
    eq5 = SampledTrail.from_segment(t["X_START"], t["Y_START"], t["X_END"], t["Y_END"], k=64,
                                    **seg).draw(*box)
    peak = path.max()
    assert np.abs(eq4 - path).max() < 1e-3 * peak  # 4x4 Gauss-Legendre pixel quadrature
    # eq (5)'s 64 midpoint-rule sub-steps differ at the trail ends by ~h^2/24 f''
    assert np.abs(eq5 - path).max() < 1e-3 * peak
    # with a boresight roll the true trail of an off-centre star is curved, sagitta
    # r (1 - cos h): 3e-3 px at 10 deg/s (r = 300 px, 50 ms; the chord model is within 0.5 %
    # of the peak), 0.5 px for a tumbling 90 deg/s at the corner (r = 690 px; it is not)
    for x, y, w, lo, hi in ((811.5, 511.5, 10.0, 0.0, 0.005), (999.5, 999.5, 90.0, 0.05, 1.0)):
        sc, fr = frame(x, y, [0.0, 0.0, w])
        t = fr.truth[0]
        bx = (int(t["X"]) - 20, int(t["Y"]) - 20, 41, 41)
        img = fr.pixels.astype(float)[bx[1]:bx[1] + 41, bx[0]:bx[0] + 41]
        chord = StraightTrail(x_start_px=t["X_START"], y_start_px=t["Y_START"],
                              x_end_px=t["X_END"], y_end_px=t["Y_END"], **seg).draw(*bx)
        assert lo <= np.abs(chord - img).max() / img.max() < hi
    # eq (6) assumes a trail length independent of position; at the field corner the
    # gnomonic projection stretches it
    _, corner = frame(5.0, 5.0, [3.0, 0.0, 0.0])
    L6 = math.radians(3.0) * T * DARK.focal_length_px
    assert corner.truth[0]["LENGTH_PX"] > 1.02 * L6
