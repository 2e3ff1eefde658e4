"""The benchmark sections: tiny runs of the cheap ones, the pipeline compositions they time,
and the command line.  The sweep section (minutes of fresh processes) is run by hand only;
the calibration scan runs on two frames."""

from __future__ import annotations

import math

import numpy as np
import pytest

from starsmear.experiments.bench import (
    DEFAULT_SECTIONS,
    SECTIONS,
    BenchOptions,
    check_sections,
    run_bench,
    to_markdown,
)
from starsmear.sim.sensor import Sensor


def test_bench_templates_section_runs():
    text = run_bench(quick=True, sections=("templates",))
    assert "quadrature / closed form" in text
    assert text.count("\n| ") >= 4   # header + 3 template rows


def test_sections_are_checked_and_ordered():
    from starsmear.core.errors import StarsmearError

    assert check_sections(["extract", "render"]) == ("render", "extract")
    assert set(DEFAULT_SECTIONS) <= set(SECTIONS)
    assert "sweep" not in DEFAULT_SECTIONS and "calibrate" not in DEFAULT_SECTIONS
    with pytest.raises(StarsmearError, match="unknown section"):
        check_sections(["render", "nope"])


def test_render_section_times_the_pipeline_stages():
    from starsmear.experiments.bench import render

    tables = render.run_section(BenchOptions(quick=True, repeats=1, render_window_px=16), Sensor())
    head, frame_stages, window_stages, runner = tables
    (_, full_ms, _), (_, ideal_ms, _), (label, win_ms, _), (_, bare_ms, _) = head.rows
    assert all(math.isfinite(v) and v > 0 for v in (full_ms, ideal_ms, win_ms, bare_ms))
    assert "windows of 16²" in label
    assert len(frame_stages.rows) == 8 and len(window_stages.rows) == 5
    stage_row, bare_row = runner.rows
    assert "render_windows" in stage_row[0] and stage_row[1] > 0 and bare_row[1] > 0
    md = to_markdown([("render", tables)], BenchOptions(quick=True))
    assert "## Render, stage by stage" in md and "### Windows of the sweeps" in md


def test_extraction_section_runs_through_the_pipeline():
    from starsmear.experiments.bench.extraction import bench_extraction

    # a global shutter: a truth-centred window is centred on the star's mid-exposure pixel
    rows, data = bench_extraction(Sensor.load("global-shutter"), repeats=1, seed=0,
                                  n_windows=12, methods=("simple", "mlfit"))
    # the frame's life as the stages filled it: truth-centred windows cut from the full frame
    assert data.frame is not None and len(data.guide) == 12
    w = data.windows
    assert 0 < len(w) <= 12 and w.pixels.shape[1:] == (w.window_px, w.window_px)
    centre = w.origins + (w.window_px - 1) / 2
    assert np.all(np.abs(centre - np.stack([w.truth["X"], w.truth["Y"]], 1)) <= 0.5 + 1e-9)
    assert [r[0] for r in rows] == ["simple", "mlfit"]
    assert all(r[1] > 0 for r in rows) and rows[0][2] == 1.0
    assert rows[1][3] > 0.8  # mlfit finds the bright guide stars of this field


def test_crlb_windows_are_centred_on_the_given_pixels():
    from starsmear.experiments.bench._common import frame_data, omega
    from starsmear.experiments.bench.crlb import EXPOSURE_S, bench_crlb, crlb_pipeline
    from starsmear.sim.attitude import AngularMotion
    from starsmear.sim.scene import Scene

    sensor = Sensor.load("global-shutter")  # the truth at mid-exposure for every row
    xy = np.array([[100.3, 200.7], [500.0, 500.49], [900.6, 120.2]])
    sc = Scene.from_pixels(xy[:, 0], xy[:, 1], sensor=sensor, exposure_s=EXPOSURE_S,
                           vmag=np.full(3, 4.0), motion=AngularMotion.constant(omega(3.0)))
    data = crlb_pipeline(("simple",)).run(frame_data(sensor, sc, 0))
    w = data.windows
    N = w.window_px
    assert np.array_equal(w.origins, np.floor(xy - (N - 1) / 2 + 0.5).astype(np.int64))
    assert np.allclose(np.stack([w.truth["X"], w.truth["Y"]], 1), xy, atol=1e-6)
    # the exact gyro: the extractors' streak is the rendered one
    blur = np.stack([w.truth["X_END"] - w.truth["X_START"],
                     w.truth["Y_END"] - w.truth["Y_START"]], 1)
    assert np.allclose(w.ctx.blur_px, blur, atol=1e-6)
    rows = bench_crlb(sensor, rates=(3.0,), vmags=(3.0,), n_stars=9, seed=0,
                      methods=("mlfit",))
    (_, _, name, found, ra, rc, ca, cc, qa, qc), = rows
    assert name == "mlfit" and found == 1.0 and 0.5 < qa < 2.0 and 0.5 < qc < 2.0


def test_cli_bench_prints_and_writes(tmp_path, run_cli):
    out = tmp_path / "b.md"
    code, stdout, err = run_cli("bench", "--quick", "--sections", "templates", "-o", out)
    assert code == 0, err
    assert "quadrature / closed form" in stdout and out.read_text() == stdout
    code, _, err = run_cli("bench", "--sections", "nope", "-o", out)
    assert code == 2 and "unknown section" in err


def test_calibration_scan_returns_its_rows():
    from starsmear.experiments.calibrate import calibration_scan

    scan = calibration_scan(frames=2, q_values=(40000.0, 48000.0), window_values=(8, 13))
    assert [r[0] for r in scan.q_rows] == [40000.0, 48000.0]
    assert all(0 <= r[2] <= 1 for r in scan.q_rows)
    assert [r[0] for r in scan.window_rows] == [8.0, 13.0]
    assert scan.q_used == round(scan.q_best, -3) and math.isfinite(scan.windows_best)


def test_frames_section_finds_lost_by_env_or_says_absent(tmp_path, monkeypatch):
    import math

    from starsmear.experiments.bench.frames import find_lost, lost_command
    from starsmear.sim.sensor import Sensor

    monkeypatch.setenv("STARSMEAR_LOST", str(tmp_path / "nope"))
    assert find_lost() is None
    exe = tmp_path / "lost"
    exe.write_text("#!/bin/sh\n")
    exe.chmod(0o755)
    monkeypatch.setenv("STARSMEAR_LOST", str(exe))
    assert find_lost() == exe
    cmd = lost_command(exe, 10, Sensor(), 0)
    fov = float(cmd[cmd.index("--fov") + 1])
    # the same field as ours: the detector's full width through the pinhole
    s = Sensor()
    assert math.radians(fov) == pytest.approx(
        2 * math.atan(s.width_px / 2 / s.focal_length_px), rel=1e-6)
    assert cmd[cmd.index("--generate") + 1] == "10"


def test_frames_slopes_recover_a_known_cost_per_frame():
    """The bench's slopes on synthetic run times t = start-up + K c: both the 40-frame and
    the 240-frame slope give c, and the spread of single pairs shows the start-up's noise
    divided by the frames between the two sizes."""
    from starsmear.experiments.bench.frames import LONG, SIZES, _pair_span, _slope

    c, start = 0.012, 2.0
    jitter = [0.0, 0.2, -0.1]  # start-up noise of each repeat's runs (s)
    runs = {k: [(start + j + k * c, start + j + k * c) for j in jitter] for k in (*SIZES, LONG)}
    for sizes in (SIZES, (SIZES[0], LONG)):
        for j in (0, 1):
            assert _slope(runs, j, sizes)[2] == pytest.approx(c, rel=1e-12)
    # each repeat's pair shares its start-up here: every pair gives c exactly
    assert _pair_span(runs, SIZES) == "12.0 to 12.0"
    # a start-up that differs by 0.2 s between the two runs of one pair moves its slope by
    # 0.2 / 40 s a frame over 10 -> 50 frames and 0.2 / 240 over 10 -> 250
    runs[SIZES[1]][0] = (runs[SIZES[1]][0][0] + 0.2,) * 2
    runs[LONG][0] = (runs[LONG][0][0] + 0.2,) * 2
    assert _pair_span(runs, SIZES) == f"12.0 to {1e3 * (c + 0.2 / 40):.1f}"
    assert _pair_span(runs, (SIZES[0], LONG)) == f"12.0 to {1e3 * (c + 0.2 / 240):.1f}"
    # the slopes are of the medians: the first repeat's 50- and 250-frame runs are now 0.2 s
    # later, so their medians are (start-up noise 0.2, 0.2, -0.1), the 10-frame runs' not
    assert _slope(runs, 0)[2] == pytest.approx(c + 0.2 / 40, rel=1e-9)
    assert _slope(runs, 0, (SIZES[0], LONG))[2] == pytest.approx(c + 0.2 / 240, rel=1e-9)
