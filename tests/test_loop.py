"""The tracking loop: gyro-free tracking from a first acquisition, a dropped frame, a failed gyro."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from starsmear.catalog.load import load_catalog
from starsmear.core.errors import StarsmearError
from starsmear.pipeline.frame import FrameData
from starsmear.pipeline.loop import LoopConfig, Tracker, loop_summary, truth_acquisition
from starsmear.sim.attitude import AngularMotion
from starsmear.sim.render import render
from starsmear.sim.scene import scene_sequence
from starsmear.sim.sensor import Sensor

W = np.radians([2.6, 1.5, 0.4])  # 3 deg/s across the boresight and 0.4 deg/s of roll


def _frames(sensor, cat, motion, n, seed, pointing=(1.0, 0.5, 0.2)):
    """n full rendered frames of one rotation at 10 Hz, 50 ms."""
    scenes = scene_sequence(*pointing, sensor=sensor, exposure_s=0.05, frames=n, interval_s=0.1,
                            motion=motion, catalog=cat)
    rng = np.random.default_rng(seed)
    return [FrameData(sensor=sensor, rng=rng, index=k, scene=sc,
                      frame=render(sc, sensor, rng=rng), frame_interval_s=0.1)
            for k, sc in enumerate(scenes)]


@pytest.fixture(scope="module")
def sequence():
    cat = load_catalog()
    return cat, _frames(Sensor(), cat, AngularMotion.constant(W), 9, 5)


def _tracker(cat, **kw):
    return Tracker(acquire=truth_acquisition("mlfit"), catalog=cat, method="mlfit", **kw)


def test_gyro_free_loop_tracks_with_its_own_rate(sequence):
    cat, frames = sequence
    recs = _tracker(cat, mode="gyro_free").run(frames)
    # frame 0 is acquired, frame 1 too (one frame's streaks give the rate only up to its
    # sign); from frame 2 on the windows come from the attitudes' own rate
    assert [r.mode for r in recs[:3]] == ["lost-in-space", "lost-in-space", "tracking"]
    assert all(r.mode == "tracking" for r in recs[2:])
    assert all(r.correct for r in recs)
    # 16 stars at ~0.1 px (7") each: the attitude is good to a few arcsec
    assert np.median([r.cross_err_arcsec for r in recs]) < 10.0
    # the rate from three attitudes 0.1 s apart, each ~3": ~3" * sqrt(2) / 0.2 s ~ 0.006 deg/s
    err = np.array([r.rate_err_deg_s for r in recs[3:]])
    assert np.all(np.abs(err[:, :2]) < 0.05)
    s = loop_summary(recs)
    assert s["correct_frac"] == 1.0 and s["reacquisitions"] == 0 and s["acquisitions"] == 2


def test_loop_recovers_after_a_dropped_frame(sequence):
    cat, frames = sequence
    blank = frames[4].frame
    blank = dataclasses.replace(blank, pixels=np.full_like(blank.pixels,
                                                           int(blank.sensor.adc_bias_dn)))
    seq = list(frames)
    seq[4] = dataclasses.replace(frames[4], frame=blank)
    recs = _tracker(cat, mode="gyro_free").run(seq)
    assert not recs[4].solved and recs[4].correct is False
    assert recs[4].reacquired  # tracking failed there, and the solver found nothing either
    # frame 5 is predicted over the 0.2 s since frame 3 and tracked
    assert all(r.correct for k, r in enumerate(recs) if k != 4)
    assert recs[5].mode == "tracking"


def test_failed_gyro_hands_over_without_reacquisition(sequence):
    cat, frames = sequence
    recs = _tracker(cat, mode="gyro_fail", config=LoopConfig(gyro_fail_frame=4)).run(frames)
    assert recs[0].mode == "lost-in-space"
    assert all(r.mode == "tracking" for r in recs[1:])  # the gyro gives the sign at once
    assert all(r.correct for r in recs)


def test_bad_mode_is_refused(sequence):
    cat, _ = sequence
    with pytest.raises(StarsmearError, match="loop mode"):
        _tracker(cat, mode="psychic")
    assert math.isfinite(LoopConfig().max_residual_arcsec)


def test_gyro_free_loop_tracks_a_slew_that_speeds_up():
    # 0 -> 10 deg/s in 2 s: the rate from the last four attitudes with a fitted
    # acceleration predicts the windows without a re-acquisition
    cat = load_catalog()
    alpha = np.radians([4.33, 2.5, 0.0])
    frames = _frames(Sensor(), cat, AngularMotion(accel_rad_s2=alpha), 21, 3,
                     pointing=(4.0, -0.7, 0.5))
    recs = _tracker(cat, mode="gyro_free").run(frames)
    assert all(r.correct for r in recs)
    assert sum(r.mode == "lost-in-space" for r in recs) == 2 and not any(r.reacquired for r in recs)
    # once the acceleration is in the fit (four attitudes), the rate follows the slew
    err = np.array([r.rate_err_deg_s for r in recs[6:]])
    assert np.all(np.abs(err[:, :2]) < 0.1)


def test_rolling_shutter_loop_reports_the_centre_rows_attitude():
    # 20 us/row: the rows span 20 ms, 0.06 deg at 3 deg/s; without carrying each star back
    # to the centre row's time the roll error is ~100" (the skew); with it, a few arcsec
    cat = load_catalog()
    frames = _frames(dataclasses.replace(Sensor(), row_readout_us=20.0), cat,
                     AngularMotion.constant(W), 6, 2)
    recs = _tracker(cat, mode="gyro").run(frames)
    tracked = [r for r in recs if r.mode == "tracking"]
    assert len(tracked) == 5 and all(r.correct for r in tracked)
    assert max(r.cross_err_arcsec for r in tracked) < 10.0
    assert max(r.roll_err_arcsec for r in tracked) < 40.0


@pytest.mark.slow
def test_loop_sweep_runs_whole_sequences(tmp_path):
    # a loop grid: each task is one whole sequence (a loop cannot start mid-way), the
    # results have the loop's columns, and the frames are those of its own pointing
    from starsmear.experiments.grid import Grid
    from starsmear.experiments.loop_runner import LOOP_SUMMARY
    from starsmear.experiments.results_io import read_rows
    from starsmear.experiments.sweep import run_sweep, tasks_of

    grid = Grid(rates_deg_s=(3.0,), exposures_ms=(50.0,), methods=("mlfit",), frames=8,
                loop="gyro_free", sequence_frames=4)
    assert tasks_of(grid, chunk_frames=10) == [(0, 0, 4), (0, 4, 8)]
    out = run_sweep(grid, tmp_path / "loop.csv", progress=False)
    rows = read_rows(out)
    assert len(rows) == 1 and set(LOOP_SUMMARY) <= set(rows[0])
    r = rows[0]
    assert r["loop"] == "gyro_free" and int(r["frames"]) == 8
    assert float(r["correct_frac"]) == 1.0 and int(r["reacquisitions"]) == 0
    # two sequences, each acquired on its first frame (and its second without a signed rate)
    assert 2 <= int(r["acquisitions"]) <= 4
    with pytest.raises(StarsmearError, match="loop must be one of"):
        Grid(rates_deg_s=(3.0,), exposures_ms=(50.0,), methods=("mlfit",), loop="sometimes")
