"""Full-frame streak detection (extract.fullframe) on rendered frames.

Bounds measured on rendered Hipparcos fields (default sensor, 50 ms) with
margins: at 0 and 3 deg/s every isolated guide star to V 5.5 is found, at
least 90 % of the fainter ones (V 5.5-6.5), and of all guide stars, blended
or not, 97 % at 0 deg/s and 99 % at 3 deg/s (measured: 119/120 and 120/120;
before the deblending 117/120 at 3 deg/s), at most
3 false detections per frame, centroid rms below 0.4 px.  Close pairs (along
and across the streak, and a fainter star hidden in a bright one's response a
streak length away) and streaks cut by the frame edge are found on a
synthetic frame, and so are bright stars crowded within each other's wide
search grids (one whose grid's maximum is a brighter neighbour, one merged
into a brighter candidate, one with a much brighter star just beyond its
grid's border; at 10 deg/s the previous search found 6 of these 10 stars).
Known limit (not asserted): at 10 deg/s (25 px streaks) the along-track
centroid of the peak degrades (see the module docstring and the bench).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from starsmear.catalog.load import load_catalog
from starsmear.extract.context import FrameContext
from starsmear.extract.detections import FLAG_EDGE
from starsmear.extract.fullframe import detect_streaks
from starsmear.extract.matching import match_truth
from starsmear.sim.attitude import AngularMotion
from starsmear.sim.render import render
from starsmear.sim.scene import Scene
from starsmear.sim.sensor import Sensor


def _isolated(tr, radius_px=12.0, dmag=2.5):
    """Stars with no other star brighter than V + dmag within radius_px (no deblending)."""
    pts = np.c_[tr["X"], tr["Y"]]
    tree = cKDTree(pts)
    return np.array([all(j == i or tr["VMAG"][j] > tr["VMAG"][i] + dmag
                         for j in tree.query_ball_point(pts[i], radius_px))
                     for i in range(len(tr))], dtype=bool)


@pytest.mark.parametrize("rate_deg_s", [0.0, 3.0])
def test_recall_and_false_alarms_on_rendered_frames(rate_deg_s):
    sensor = Sensor()
    a = math.radians(30.0)
    w = math.radians(rate_deg_s) * np.array([math.cos(a), math.sin(a), 0.0])
    sc = Scene.from_pointing(2.0, -0.3, 0.5, sensor=sensor, exposure_s=0.05,
                             motion=AngularMotion.constant(w), catalog=load_catalog())
    ctx = FrameContext.from_rate(sensor, omega_rad_s=w, exposure_s=0.05)
    fr = render(sc, sensor, rng=7)  # fixed seed: one reproducible noise frame
    det = detect_streaks(fr.pixels, ctx)
    tr = fr.truth
    guide = (tr["GUIDE"] == 1) & _isolated(tr)
    bright = match_truth(det["x"], det["y"], tr[guide & (tr["VMAG"] <= 5.5)])
    faint = match_truth(det["x"], det["y"], tr[guide & (tr["VMAG"] > 5.5)])
    assert bright.n_guide >= 20 and faint.n_guide >= 20   # the field has enough stars
    assert bright.recall == 1.0
    assert faint.recall >= 0.90
    every = match_truth(det["x"], det["y"], tr[tr["GUIDE"] == 1])   # blends too
    assert every.recall >= (0.99 if rate_deg_s > 0 else 0.97)
    m = match_truth(det["x"], det["y"], tr)
    assert m.n_false <= 3
    assert np.sqrt(np.mean(m.error_px ** 2)) < 0.4


def test_single_streak_position_and_no_detection_on_noise():
    # one V = 4 star at a known sub-pixel position: found within 0.15 px
    # (its CRLB is ~0.02 px); a frame of noise alone gives no detection
    sensor = Sensor()
    w = np.radians([1.5, 2.6, 0.0])
    ctx = FrameContext.from_rate(sensor, omega_rad_s=w, exposure_s=0.05)
    sc = Scene.from_pixels([400.3], [600.7], sensor=sensor, exposure_s=0.05, vmag=[4.0],
                           motion=AngularMotion.constant(w))
    fr = render(sc, sensor, rng=11)  # fixed seed
    det = detect_streaks(fr.pixels, ctx)
    assert len(det) == 1
    assert math.hypot(det["x"][0] - fr.truth["X"][0], det["y"][0] - fr.truth["Y"][0]) < 0.15
    empty = Scene.from_pixels([400.3], [600.7], sensor=sensor, exposure_s=0.05,
                              flux_e_per_s=[0.0], motion=AngularMotion.constant(w))
    assert len(detect_streaks(render(empty, sensor, rng=12).pixels, ctx)) == 0


def test_close_pairs_and_streaks_cut_by_the_frame_edge():
    # 3 deg/s at 30 deg: 7.5 px streaks along u; a fainter star 5.5 px along
    # and 3 px across a brighter one, one 8.5 px along a much brighter one
    # (inside its matched-filter response, no maximum of its own), and stars
    # whose streaks leave the frame: each found within 1 px, none spurious
    sensor = Sensor()
    a = math.radians(30.0)
    w = math.radians(3.0) * np.array([math.cos(a), math.sin(a), 0.0])
    ctx = FrameContext.from_rate(sensor, omega_rad_s=w, exposure_s=0.05)
    b = np.asarray(ctx.blur_px)
    u = b / np.hypot(*b)
    v = np.array([-u[1], u[0]])
    xy = np.array([[300.3, 400.6], [300.3, 400.6] + 5.5 * u,
                   [600.2, 300.4], [600.2, 300.4] + 3.0 * v,
                   [700.5, 700.5], [700.5, 700.5] + 8.5 * u,
                   [1022.6, 500.3], [400.4, 0.8], [1.2, 800.7]])
    vmag = [4.0, 5.5, 4.0, 5.0, 3.5, 5.0, 5.0, 5.0, 5.0]
    sc = Scene.from_pixels(xy[:, 0], xy[:, 1], sensor=sensor, exposure_s=0.05, vmag=vmag,
                           motion=AngularMotion.constant(w))
    fr = render(sc, sensor, rng=5)  # fixed seed
    det = detect_streaks(fr.pixels, ctx)
    tr = fr.truth
    dist, j = cKDTree(np.c_[det["x"], det["y"]]).query(np.c_[tr["X"], tr["Y"]])
    assert np.all(dist < 1.0), dist
    assert len(det) == len(tr)                      # no spurious or duplicate detection
    edge = np.zeros(len(tr), dtype=bool)
    edge[-3:] = True
    assert np.all(det["flags"][j[edge]] & FLAG_EDGE)
    assert not np.any(det["flags"][j[~edge]] & FLAG_EDGE)


@pytest.mark.parametrize("rate_deg_s, tol_px", [(5.0, 1.0), (10.0, 1.5)])
def test_crowded_bright_stars(rate_deg_s, tol_px):
    # u along the streak, v across it; each case a bright star (B) whose own
    # wide grid's maximum, or whose merged candidate's, is another star; a global shutter,
    # so that every star has the one streak vector the layout is built on
    sensor = Sensor(row_readout_us=0.0)
    a = math.radians(30.0)
    w = math.radians(rate_deg_s) * np.array([math.cos(a), math.sin(a), 0.0])
    ctx = FrameContext.from_rate(sensor, omega_rad_s=w, exposure_s=0.05)
    b = np.asarray(ctx.blur_px)
    u = b / np.hypot(*b)
    v = np.array([-u[1], u[0]])
    B1, A2, B3 = np.array([300.3, 300.6]), np.array([700.4, 300.3]), np.array([400.7, 750.2])
    xy = np.array([B1, B1 + 17.0 * v, B1 - 18.0 * v, B1 + 16.0 * v + 12.0 * u,   # ringed
                   A2, A2 + 11.0 * v, A2 - 17.0 * v, A2 - 15.0 * v + 14.0 * u,   # merged
                   B3, B3 + (np.ceil(np.hypot(*b)) + 5.0) * v])                  # beyond
    vmag = [3.6, 2.4, 2.6, 2.8, 2.4, 3.8, 2.7, 2.9, 3.5, 1.5]
    sc = Scene.from_pixels(xy[:, 0], xy[:, 1], sensor=sensor, exposure_s=0.05, vmag=vmag,
                           motion=AngularMotion.constant(w))
    fr = render(sc, sensor, rng=0)  # fixed seed
    det = detect_streaks(fr.pixels, ctx)
    tr = fr.truth
    dist, _ = cKDTree(np.c_[det["x"], det["y"]]).query(np.c_[tr["X"], tr["Y"]])
    assert np.all(dist < tol_px), dist
    assert len(det) == len(tr)                      # no spurious or duplicate detection
