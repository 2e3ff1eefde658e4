"""``starsmear track``: the loop over FITS frames, and the sequences it refuses."""

from __future__ import annotations

import csv

import pytest


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    from starsmear.cli.main import main
    d = tmp_path_factory.mktemp("seq")
    assert main(["render", "--ra", "120", "--dec", "30", "--rate", "2.6,1.5,0.3",
                 "--exposure-ms", "50", "--frames", "5", "--frame-interval-ms", "100",
                 "--seed", "3", "-o", str(d / "F.fits")]) == 0
    return sorted(d.glob("F_*.fits"))


def test_times_must_increase(frames, run_cli, tmp_path):
    code, _, err = run_cli("track", str(frames[1]), str(frames[0]), "-o", str(tmp_path / "t.csv"))
    assert code == 2 and err.startswith("starsmear: error: frame times must increase")
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "t.csv").exists()


def test_frames_of_another_sensor_are_refused(frames, run_cli, tmp_path):
    toml = tmp_path / "s.toml"
    toml.write_text("read_noise_e = 31.0\n")
    other = tmp_path / "O.fits"
    code, _, err = run_cli("render", "--ra", "120", "--dec", "30", "--sensor", str(toml),
                           "--epoch", "2030-01-01T00:00:00", "-o", str(other))
    assert code == 0, err
    code, _, err = run_cli("track", str(frames[0]), str(other), "-o", str(tmp_path / "t.csv"))
    assert code == 2 and "different sensor" in err and len(err.strip().splitlines()) == 1


def test_bad_options_are_one_line_errors(frames, run_cli, tmp_path):
    for argv, msg in (((str(frames[0]), "--method", "nope"), "unknown --method"),
                      ((str(frames[0]), "--max-windows", "0"), "--max-windows"),
                      ((str(tmp_path / "missing.fits"),), "")):
        code, _, err = run_cli("track", *argv, "-o", str(tmp_path / "t.csv"))
        assert code == 2 and err.startswith("starsmear: error:") and msg in err, err


@pytest.mark.slow
def test_track_runs_the_loop_over_rendered_frames(frames, run_cli, tmp_path):
    out = tmp_path / "t.csv"
    code, stdout, err = run_cli("track", *map(str, frames), "-o", str(out), "--png",
                                str(tmp_path / "t.png"))
    assert code == 0, err
    rows = list(csv.DictReader(out.open()))
    # frame 1 is acquired again unless frame 0's rolling shutter gave the rate's sign
    assert rows[0]["mode"] == "lost-in-space" and rows[1]["mode"] in ("lost-in-space", "tracking")
    assert [r["mode"] for r in rows[2:]] == ["tracking"] * 3
    # lost in space alone, then tracked with the sensor's own rate: every frame correct,
    # the rate across the boresight within 0.05 deg/s of the truth once tracked
    assert all(r["correct"] == "1" for r in rows[1:]), [r["cross_err_arcsec"] for r in rows]
    for r in rows[2:]:
        assert abs(float(r["rate_err_x_deg_s"])) < 0.05 and abs(float(r["rate_err_y_deg_s"])) < 0.05
    assert (tmp_path / "t.png").stat().st_size > 10_000


@pytest.mark.slow
def test_solve_reports_the_refined_signed_rate(run_cli, tmp_path):
    # the paper sensor's rolling shutter (2 us/row: the rows span 2 ms, ~1.2 px at 10 deg/s)
    # signs the rate from one frame through the identified stars
    import json

    import numpy as np

    img = tmp_path / "f.fits"
    code, _, err = run_cli("render", "--ra", "200", "--dec", "-20", "--rate", "5.77,5.77,5.77",
                           "--exposure-ms", "50", "--seed", "4", "-o", str(img))
    assert code == 0, err
    code, out, err = run_cli("solve", str(img))
    assert code == 0, err
    d = json.loads(out)
    assert d["rate_sign_resolved"] is True
    w, s = np.array(d["rate_deg_s"]), np.array(d["rate_sigma_deg_s"])
    assert np.all(np.abs(w - 5.77) < 4 * s + 1e-3), (w, s)
    assert s[0] < 0.03 and s[1] < 0.03  # the bound at 10 deg/s three-axis is ~0.014
