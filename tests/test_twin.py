"""The field-test twin's pieces: the window budget and its policies, the extraction rate over
the guide stars in the field, the shipped sensors by name."""

from __future__ import annotations

import numpy as np
import pytest

from starsmear.core.errors import StarsmearError
from starsmear.extract.tracking import TrackingConfig, budget_select
from starsmear.pipeline.scoring import score_frame
from starsmear.sim.sensor import SENSOR_NAMES, Sensor, sensor_path


def test_budget_brightest_takes_the_first():
    xy = np.random.default_rng(0).uniform(0, 1024, (40, 2))
    assert budget_select(xy, 13, "brightest", 1024, 1024).tolist() == list(range(13))
    assert budget_select(xy, 0, "brightest", 1024, 1024).tolist() == list(range(40))
    assert budget_select(xy[:5], 13, "spread", 1024, 1024).tolist() == list(range(5))


def test_budget_spread_covers_the_cells():
    """Nine stars per 3 x 3 cell, the brightest all in one corner cell: 'brightest' takes that
    cell's nine; 'spread' (9 windows) one per cell, each cell's brightest."""
    rng = np.random.default_rng(1)
    corner = rng.uniform(0, 300, (9, 2))
    cells = [rng.uniform(0, 300, (1, 2)) + [341 * (k % 3), 341 * (k // 3)] for k in range(1, 9)]
    xy = np.vstack([corner, *cells, *cells])  # brightest first
    b = budget_select(xy, 9, "brightest", 1024, 1024)
    assert b.tolist() == list(range(9))
    s = budget_select(xy, 9, "spread", 1024, 1024)
    assert s.tolist() == [0, *range(9, 17)]
    got = {(int(x // 341.34), int(y // 341.34)) for x, y in xy[s]}
    assert len(got) == 9


def test_tracking_config_checks_the_budget():
    with pytest.raises(StarsmearError, match="max_windows"):
        TrackingConfig(max_windows=-1)
    with pytest.raises(StarsmearError, match="window_policy"):
        TrackingConfig(window_policy="random")


def test_extraction_rate_counts_guide_stars_in_the_field():
    """8 of 10 windows found, 12 guide stars in the field: gamma = 8/12, over the windows 8/10."""
    from starsmear.extract.detections import DETECTION_DTYPE
    from starsmear.sim.frame import empty_truth

    sensor = Sensor()
    det = np.zeros(10, dtype=DETECTION_DTYPE)
    det["ok"][:8] = True
    det["x"], det["y"] = np.linspace(100, 900, 10), np.linspace(200, 800, 10)
    truth = empty_truth(10)
    truth["X"], truth["Y"] = det["x"], det["y"]
    from starsmear.sim.camera import unproject

    u = unproject(sensor, det["x"], det["y"])
    s = score_frame(det, truth=truth, u_catalog=u, C_true=np.eye(3), sensor=sensor, n_guide=12)
    assert (s.n_guide, s.n_windows, s.n_extracted) == (12, 10, 8)
    assert s.rate == pytest.approx(8 / 12) and s.window_rate == pytest.approx(0.8)
    assert s.err_arcsec == pytest.approx(0.0, abs=1e-6)  # exact centroids, exact camera
    with pytest.raises(ValueError):
        score_frame(det, truth=truth, u_catalog=u, C_true=np.eye(3), sensor=sensor, n_guide=9)


def test_pipeline_budget_and_denominator():
    """A twin frame with a 5-window budget: 5 windows, denominator min(5, guide stars)."""
    from starsmear.experiments.grid import Grid
    from starsmear.experiments.runner import frame_input, grid_pipeline

    g = Grid(rates_deg_s=(1.0,), exposures_ms=(50.0,), methods=("simple",), frames=2,
             tracking={"max_windows": 5})
    out = grid_pipeline(g).run(frame_input(g, g.conditions()[0], 0))
    assert len(out.guide) > 5 and len(out.windows) == 5 and out.scores[0].n_guide == 5
    g0 = Grid(rates_deg_s=(1.0,), exposures_ms=(50.0,), methods=("simple",), frames=2)
    out0 = grid_pipeline(g0).run(frame_input(g0, g0.conditions()[0], 0))
    assert out0.scores[0].n_guide == len(out0.guide) >= out0.scores[0].n_windows


def test_shipped_sensors_by_name(tmp_path):
    assert Sensor.load("paper") == Sensor()  # the default sensor is the paper's
    assert Sensor.load(None) == Sensor()
    assert Sensor.load("global-shutter").row_readout_us == 0.0
    assert Sensor.load("has2-100ke").adc_gain_e_per_dn == pytest.approx(100_000 / 4096)
    assert set(SENSOR_NAMES) == {"paper", "global-shutter", "has2-100ke"}
    f = tmp_path / "mine.toml"
    f.write_text("read_noise_e = 12.0\n")
    assert Sensor.load(str(f)).read_noise_e == 12.0
    with pytest.raises(StarsmearError, match="did you mean 'paper'"):
        sensor_path("papre")


def test_cli_render_takes_a_sensor_name(tmp_path, run_cli):
    out = tmp_path / "f.fits"
    code, _, err = run_cli("render", "--ra", "10", "--dec", "20", "--sensor", "global-shutter",
                           "-o", out)
    assert code == 0, err
    code, _, err = run_cli("render", "--ra", "10", "--dec", "20", "--sensor", "nope", "-o",
                           tmp_path / "g.fits")
    assert code == 2 and err.startswith("starsmear: error: unknown sensor 'nope'")
    assert not (tmp_path / "g.fits").exists()


def test_twin_frame_k_does_not_depend_on_the_run_length():
    """The ground pointing holds at a fixed frame: frame 7 of a 30-frame run is frame 7 of a
    100-frame run (same attitude, same stars)."""
    from starsmear.experiments.grid import Grid
    from starsmear.experiments.runner import frame_input

    kw = dict(rates_deg_s=(3.1,), exposures_ms=(50.0,), methods=("simple",),
              atmosphere={"elevation_deg": 30.0})
    a, b = Grid(frames=30, **kw), Grid(frames=100, **kw)
    fa, fb = frame_input(a, a.conditions()[0], 7), frame_input(b, b.conditions()[0], 7)
    assert np.array_equal(fa.scene.attitude, fb.scene.attitude)
    assert np.array_equal(fa.scene.stars.ids, fb.scene.stars.ids)
