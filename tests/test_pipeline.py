"""The pipeline layer: stage composition, truth from the rendered frame, metrics declared once."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from starsmear.core.errors import StarsmearError
from starsmear.experiments.grid import Grid
from starsmear.experiments.runner import RESULT_COLUMNS, frame_input, grid_pipeline
from starsmear.pipeline import stages as st
from starsmear.pipeline.frame import FrameData
from starsmear.pipeline.scoring import METRICS, SUMMARY_COLUMNS, FrameScore, summarise


def _grid(**kw) -> Grid:
    base = dict(rates_deg_s=(3.0,), exposures_ms=(50.0,), methods=("mlfit",), frames=2,
                windows="truth", max_tracked=20)
    base.update(kw)
    return Grid(**base)


def test_rolling_shutter_is_scored_against_the_rendered_truth():
    # 20 us/row, 3 deg/s, 50 ms: a star on row y is exposed (y - cy) * 20 us after the
    # centre row, so it has moved by up to ~0.5 * 1024 * 20e-6 s * 3 deg/s = 0.03 deg ~ 1.5 px
    # by its own mid-exposure.  The tracker's model (its positions at t = 0) is not what
    # the detector recorded; the renderer's truth is.
    grid = _grid(sensor={"row_readout_us": 20.0})
    cond = grid.conditions()[0]
    out = grid_pipeline(grid).run(frame_input(grid, cond, 0))
    w, plan = out.windows, out.plan
    model_vs_render = np.hypot(*(plan.true_px - np.stack([w.truth["X"], w.truth["Y"]], 1)).T)
    assert np.median(model_vs_render) > 0.3  # the two truths really differ here
    s = out.scores[0]
    # mlfit centroids the recorded streak: against the rendered truth its errors are
    # a fraction of a pixel (V <= ~5 stars at SNR >> 10), against the model they would not be
    assert np.median(s.star_err_px) < 0.15
    det = out.extractions[0].detections
    ok = det["ok"]
    vs_model = np.hypot(det["x"][ok] - plan.true_px[ok, 0], det["y"][ok] - plan.true_px[ok, 1])
    assert np.median(vs_model) > 2 * np.median(s.star_err_px)


def test_global_shutter_truths_agree():
    grid = _grid(sensor={"row_readout_us": 0.0})
    out = grid_pipeline(grid).run(frame_input(grid, grid.conditions()[0], 0))
    d = out.plan.true_px - np.stack([out.windows.truth["X"], out.windows.truth["Y"]], 1)
    assert np.max(np.abs(d)) < 1e-6


def test_same_seed_same_scores_and_draw_order():
    grid = _grid(windows="predicted", methods=("simple", "traditional"))
    cond = grid.conditions()[0]
    a = grid_pipeline(grid).run(frame_input(grid, cond, 1))
    b = grid_pipeline(grid).run(frame_input(grid, cond, 1))
    assert np.array_equal(a.windows.pixels, b.windows.pixels)
    def rec(s):  # everything but the wall time
        return {k: v for k, v in s.to_record().items() if k != "time_s"}

    assert [rec(s) for s in a.scores] == [rec(s) for s in b.scores]
    assert [s.method for s in a.scores] == ["simple", "traditional"]


def test_pipeline_checks_needs_when_built():
    with pytest.raises(StarsmearError, match="needs plan"):
        st.Pipeline([st.GuideSelection(), st.RenderWindows()])
    with pytest.raises(StarsmearError, match="needs extractions"):
        st.Pipeline([st.GuideSelection(), st.Track(), st.RenderWindows(), st.Score()])
    pipe = st.Pipeline([st.GuideSelection(), st.Track(), st.RenderWindows(), st.Extract(["simple"])])
    assert pipe.names == ("guide", "track", "render_windows", "extract")


def test_a_new_stage_is_one_registration():
    class CountWindows:
        name = "count_windows_test"
        needs = ("windows",)
        gives = ("extractions",)

        def run(self, data):
            return dataclasses.replace(data, extractions=())

    st.register_stage(CountWindows)
    try:
        assert st.STAGES["count_windows_test"] is CountWindows
        assert isinstance(CountWindows(), st.Stage)
        with pytest.raises(StarsmearError, match="already registered"):
            st.register_stage(CountWindows)
    finally:
        del st.STAGES["count_windows_test"]


def test_truth_rows_by_id_with_missing_ids():
    from starsmear.sim.frame import empty_truth

    t = empty_truth(3)
    t["HIP"] = [30, 10, 20]
    t["X"] = [3.0, 1.0, 2.0]
    rows = st.truth_rows(t, np.array([20, 99, 30]))
    assert list(rows["HIP"]) == [20, 99, 30]
    assert rows["X"][0] == 2.0 and rows["X"][2] == 3.0 and math.isnan(rows["X"][1])


def test_full_frame_and_window_paths_compose_the_same_stages():
    # render the full frame, cut its windows on the truth: the same guide stars and windows as
    # the window renderer, and the same centroids within the noise
    grid = _grid(methods=("streak",))
    fd = frame_input(grid, grid.conditions()[0], 0)
    full = st.Pipeline([st.GuideSelection(max_tracked=20), st.Track(mode="truth"),
                        st.RenderFrame(), st.CutWindows(), st.Extract(["streak"]), st.Score()])
    a = full.run(fd)
    b = grid_pipeline(grid).run(frame_input(grid, grid.conditions()[0], 0))
    assert np.array_equal(a.windows.origins, b.windows.origins)
    assert a.scores[0].n_extracted == b.scores[0].n_extracted == len(b.windows)
    assert np.median(a.scores[0].star_err_px) < 0.2 and np.median(b.scores[0].star_err_px) < 0.2


def test_frame_data_needs_its_inputs():
    from starsmear.sim.sensor import Sensor

    fd = FrameData(sensor=Sensor(), rng=np.random.default_rng(0))
    with pytest.raises(StarsmearError, match="no scene"):
        st.GuideSelection().run(fd)


# ---------------------------------------------------------------- metrics declared once

def test_every_summary_column_comes_from_one_metric_and_reaches_the_results():
    names = [c.name for m in METRICS for c in m.columns]
    assert len(names) == len(set(names)) and tuple(names) == SUMMARY_COLUMNS
    assert RESULT_COLUMNS[4:] == list(SUMMARY_COLUMNS)
    fields = {f.name for f in dataclasses.fields(FrameScore)}
    for m in METRICS:
        assert m.attr in fields or isinstance(getattr(FrameScore, m.attr, None), property), m.attr


def _score(err, n_ext, n_guide, star, t):
    return FrameScore(method="m", n_guide=n_guide, n_extracted=n_ext, n_correct=n_ext,
                      err_arcsec=err, err_clean_arcsec=err, star_err_px=np.array(star, float),
                      cross_boresight_arcsec=3.0, roll_arcsec=4.0, time_s=t, window_px=11)


def test_summary_by_hand_and_records_round_trip():
    scores = [_score(2.0, 4, 4, [0.1, 0.3], 0.01), _score(4.0, 2, 4, [0.2, float("nan")], 0.03),
              _score(float("nan"), 1, 2, [0.5], 0.02)]
    s = summarise(scores, pixel_arcsec=70.0)
    assert s["err_mean_arcsec"] == pytest.approx(3.0)
    assert s["err_3sigma_arcsec"] == pytest.approx(3.0)  # std of (2, 4) is 1
    assert (s["rate_mean"], s["rate_max"], s["rate_min"]) == pytest.approx((2 / 3, 1.0, 0.5))
    assert s["frames"] == 3 and s["frames_below_2_stars"] == 1
    assert s["time_100_frames_s"] == pytest.approx(2.0)
    assert s["star_err_max_px"] == pytest.approx(0.5)  # NaN (no truth) is left out
    assert s["star_err_median_arcsec"] == pytest.approx(70.0 * 0.25)
    assert s["cross_boresight_rms_arcsec"] == pytest.approx(3.0)
    back = [FrameScore.from_record(sc.to_record()) for sc in scores]
    assert summarise(back, pixel_arcsec=70.0) == pytest.approx(s, nan_ok=True)


def test_scene_carries_its_sensor_and_a_different_one_is_refused():
    from starsmear.sim.render import render
    from starsmear.sim.scene import Scene
    from starsmear.sim.sensor import Sensor

    sensor = Sensor()
    scene = Scene.from_pixels([500.0], [500.0], sensor=sensor, exposure_s=0.05, vmag=4.0)
    assert render(scene, rng=0).sensor is sensor
    noisier = dataclasses.replace(sensor, read_noise_e=sensor.read_noise_e + 1)
    assert render(scene, noisier, rng=0).sensor is noisier  # another detector: fine
    other = dataclasses.replace(sensor, focal_length_mm=40.0)  # another field of view
    with pytest.raises(StarsmearError, match="focal_length_mm differ"):
        render(scene, other, rng=0)
    with pytest.raises(StarsmearError, match="field of view"):
        FrameData(scene=scene, sensor=other)
    assert FrameData(scene=scene).sensor is sensor


def test_window_truth_is_the_renderers_truth_without_drawing():
    # star_truth (what RenderWindows scores against) = the rows of the rendered truth table,
    # bit for bit, with a rolling shutter; only PEAK_SNR (it needs the drawn spot) is left out
    from starsmear.sim.render import render, star_truth

    grid = _grid(sensor={"row_readout_us": 20.0})
    fd = frame_input(grid, grid.conditions()[0], 0)
    fd = st.GuideSelection(max_tracked=20).run(fd)
    full = render(fd.scene, fd.sensor, rng=0).truth
    mine = star_truth(fd.scene, fd.sensor, fd.guide.rows)
    ref = st.truth_rows(full, fd.guide.ids)
    for name in ("HIP", "X", "Y", "X_START", "Y_START", "X_END", "Y_END", "FLUX_E", "LENGTH_PX"):
        assert np.array_equal(mine[name], ref[name]), name
    assert np.all(np.isnan(mine["PEAK_SNR"])) and np.all(ref["PEAK_SNR"] > 0)
