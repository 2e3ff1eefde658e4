"""`starsmear reproduce` end to end in a reduced form: structure, sanity, determinism.

These check the outputs' structure and physical sanity, not the paper's numbers (the full
100-frame comparison is in the README and report.md)."""

from __future__ import annotations

import csv
import math

import pytest

TIME = "time_100_frames_s"  # a wall-time measurement, the one column not fixed by the seed


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    from starsmear.cli.main import main

    a = tmp_path_factory.mktemp("rep_a")
    b = tmp_path_factory.mktemp("rep_b")
    assert main(["reproduce", "-o", str(a), "--frames", "3", "--workers", "1", "--no-progress"]) == 0
    assert main(["reproduce", "-o", str(b), "--frames", "3", "--workers", "1", "--no-progress",
                 "--paper-methods-only"]) == 0
    return a, b


def _read(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_tables_csv_has_the_papers_rows_and_columns(runs):
    from importlib import resources

    a, _ = runs
    ours = _read(a / "tables.csv")
    with resources.files("starsmear.experiments").joinpath("data/paper_tables.csv").open() as fh:
        paper = list(csv.DictReader(fh))
    assert list(ours[0]) == list(paper[0])
    assert len(ours) == 18
    for o, p in zip(ours, paper):
        for k in ("table", "method", "sweep", "angular_rate_deg_s", "exposure_ms"):
            assert float(o[k]) == float(p[k]) if k not in ("method", "sweep") else o[k] == p[k]
        vals = {k: float(o[k]) for k in o if k not in ("method", "sweep")}
        assert all(math.isfinite(v) for v in vals.values()), o
        assert 0 <= vals["rate_min"] <= vals["rate_mean"] <= vals["rate_max"] <= 1
        assert vals["err_mean_arcsec"] > 0 and vals["err_3sigma_arcsec"] >= 0
        assert vals[TIME] > 0


def test_physical_sanity_of_the_reduced_run(runs):
    a, _ = runs
    rows = {(r["table"], r["angular_rate_deg_s"], r["exposure_ms"]): r for r in _read(a / "tables.csv")}
    # at fixed exposure (86 ms) the simple method's error grows from 1 to 3 deg/s (longer streaks)
    assert float(rows[("2", "3", "86")]["err_mean_arcsec"]) > float(rows[("2", "1", "86")]["err_mean_arcsec"])
    # at 3.1 deg/s it shrinks from 86 ms to 50 ms (the 7x7 truncation mechanism)
    assert float(rows[("5", "3.1", "50")]["err_mean_arcsec"]) < float(rows[("5", "3.1", "86")]["err_mean_arcsec"])


def test_outputs_exist_and_are_readable(runs):
    a, _ = runs
    for t in range(2, 8):
        text = (a / f"table{t}.md").read_text()
        assert text.startswith(f"# Table {t}") and text.count("\n|") >= 5
    for f in ("fig6.png", "fig7.png"):
        assert (a / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    report = (a / "report.md").read_text()
    for claim in ("Simple ≈ complex", "Simple beats traditional", "Higher and steadier",
                  "Complex ~500× slower", "ours/paper", "streak", "mlfit"):
        assert claim in report, claim
    assert report.count("reproduced") >= 4
    # the ablation: one row per effect, the first the twin itself (every delta 0)
    from starsmear.experiments.ablation import ABLATIONS

    table = report.split("## Ablation")[1].split("\n## ")[0]
    rows = [r for r in table.splitlines() if r.startswith("| ") and "---" not in r][1:]
    assert [r.split(" | ")[0].lstrip("| ").strip() for r in rows] == [
        a[0].strip() for a in ABLATIONS]
    assert rows[0].split(" | ")[3] == "0.00" and rows[0].split(" | ")[5] == "0.00"


def test_same_seed_same_tables(runs, tmp_path):
    """Two runs with seed 0 give the same tables.csv (all but the wall-time column)."""
    from starsmear.cli.main import main

    _, b = runs
    assert main(["reproduce", "-o", str(tmp_path), "--frames", "3", "--workers", "1",
                 "--no-progress", "--paper-methods-only"]) == 0

    def strip(rows):
        return [{k: v for k, v in r.items() if k != TIME} for r in rows]

    assert strip(_read(b / "tables.csv")) == strip(_read(tmp_path / "tables.csv"))
    # the extra methods run on the same frames: the paper methods' numbers do not change
    a, _ = runs
    assert strip(_read(a / "tables.csv")) == strip(_read(b / "tables.csv"))


def test_bad_reproduce_options(run_cli, tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    code, _, err = run_cli("reproduce", "-o", f, "--frames", 2)
    assert code == 2 and "not a folder" in err
    code, _, err = run_cli("reproduce", "-o", tmp_path / "d", "--frames", 0)
    assert code == 2 and "--frames" in err
