"""`starsmear extract` on a frame rendered by `starsmear render` (the contract's columns)."""

from __future__ import annotations

import csv

import numpy as np
import pytest


@pytest.fixture(scope="module")
def frame(tmp_path_factory):
    from starsmear.cli.main import main

    d = tmp_path_factory.mktemp("frame")
    path = d / "f.fits"
    # 1 deg/s about x for 50 ms: 2.5 px trails, every method should work on bright stars
    assert main(["render", "--ra", "83.8", "--dec", "-5.4", "--rate", "1,0,0", "--exposure-ms",
                 "50", "--seed", "4", "-o", str(path)]) == 0
    return path


@pytest.mark.parametrize("method", ["traditional", "simple", "complex", "streak", "mlfit"])
@pytest.mark.parametrize("windows", ["truth", "predicted"])
def test_extract_columns_and_accuracy(run_cli, frame, tmp_path, method, windows):
    from starsmear.sim.fitsio import read_frame

    out = tmp_path / "det.csv"
    code, _, err = run_cli("extract", frame, "--method", method, "--windows", windows, "-o", out)
    assert code == 0, err
    with open(out, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0])[:4] == ["hip", "x", "y", "ok"]
    guide = read_frame(frame).guide
    assert len(rows) == len(guide)  # one row per guide star
    opened = [r for r in rows if r["window_opened"] == "1"]
    ok = [r for r in opened if r["ok"] == "1"]
    assert all(r["x"] == "" for r in rows if r["ok"] == "0")
    assert len(opened) >= 0.9 * len(rows)
    # bright guide stars (V <= 5) are found by every method; fainter ones may be rejected by
    # the paper's false-star test at the default ADC gain (24 e-/DN; see README)
    vmag = {int(g["HIP"]): float(g["VMAG"]) for g in guide}
    bright = [r for r in opened if vmag[int(r["hip"])] <= 5.0]
    assert len(bright) > 20
    assert sum(r["ok"] == "1" for r in bright) >= 0.9 * len(bright)
    err_px = np.hypot([float(r["x"]) - float(r["x_true"]) for r in ok],
                      [float(r["y"]) - float(r["y_true"]) for r in ok])
    assert np.median(err_px) < 0.3


def test_extract_bad_input(run_cli, tmp_path, frame):
    code, _, err = run_cli("extract", tmp_path / "none.fits", "--method", "simple", "-o", tmp_path / "d.csv")
    assert code == 2 and err.startswith("starsmear: error: ")
    code, _, err = run_cli("extract", frame, "--method", "nosuch", "-o", tmp_path / "d.csv")
    assert code == 2 and "nosuch" in err
    code, _, err = run_cli("extract", frame, "--method", "simple", "--window-px", "2",
                           "-o", tmp_path / "d.csv")
    assert code == 2 and "--window-px" in err
    assert not (tmp_path / "d.csv").exists()
    junk = tmp_path / "junk.fits"
    junk.write_bytes(b"not a fits file")
    code, _, err = run_cli("extract", junk, "--method", "simple", "-o", tmp_path / "d.csv")
    assert code == 2 and err.count("\n") == 1


def test_extract_help_lists_every_method(run_cli):
    from starsmear.extract.registry import METHODS

    code, out, _ = run_cli("extract", "--help")
    assert code == 0 and all(m in out for m in METHODS)
