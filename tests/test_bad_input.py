"""The bad-input matrix: every command refuses what it cannot do with one line and nothing left.

Each case runs ``python -m starsmear ...`` as a real subprocess in an empty folder of its own
(plus what the case puts there first) and must exit 2 with exactly one stderr line starting
``starsmear: error:``, no traceback, and leave the folder as it found it.  The cases run
concurrently (a thread pool of subprocesses: ~1 s of start-up each); a sample stays in the
fast tier, the whole matrix is ``slow``.
"""

from __future__ import annotations

import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

P = ["--ra", "83.8", "--dec", "-5.4"]
S = ["--rates", "1", "--exposures-ms", "50", "--methods", "simple", "--frames", "2",
     "--no-progress"]
GRID = 'rates_deg_s = [1]\nexposures_ms = [50]\nmethods = ["simple"]\nframes = 2\n'

# (id, argv, what must be in the message, what the case puts in its folder first)
# argv may name {inputs}: the shared folder of input files (read only by the cases).
CASES: list[tuple[str, list[str], str, dict]] = [
    # ---- catalog
    ("cat-mag-contradict", ["catalog", *P, "--mag-limit", "1", "--mag-bright", "5"], "fainter", {}),
    ("cat-dec-91", ["catalog", "--ra", "0", "--dec", "91"], "--dec must be at most 90", {}),
    ("cat-ra-nan", ["catalog", "--ra", "nan", "--dec", "0"], "--ra must be a finite", {}),
    ("cat-roll-inf", ["catalog", *P, "--roll", "inf"], "--roll must be a finite", {}),
    ("cat-ra-1e308", ["catalog", "--ra", "1e308", "--dec", "0"], "--ra must be at most 360", {}),
    ("cat-maglimit-nan", ["catalog", *P, "--mag-limit", "nan"], "--mag-limit", {}),
    ("cat-o-folder", ["catalog", *P, "-o", "d"], "is a folder", {"d/": None}),
    ("cat-o-sys", ["catalog", *P, "-o", "/sys/c.csv"], "/sys/c.csv", {}),
    ("cat-o-proc", ["catalog", *P, "-o", "/proc/c.csv"], "/proc/c.csv", {}),
    ("cat-o-nodir", ["catalog", *P, "-o", "nodir/c.csv"], "does not exist", {}),
    ("cat-missing-catalog", ["catalog", *P, "--catalog", "none.csv"], "not found", {}),
    ("cat-dup-ids", ["catalog", *P, "--catalog", "{inputs}/dup.csv"], "repeated", {}),
    ("cat-huge-id", ["catalog", *P, "--catalog", "{inputs}/bigid.csv"], "64-bit", {}),
    ("cat-float-id", ["catalog", *P, "--catalog", "{inputs}/floatid.csv"], "integers", {}),
    ("cat-bad-epoch-meta", ["catalog", *P, "--catalog", "{inputs}/epoch.ecsv"], "Julian year", {}),
    ("cat-no-vmag", ["catalog", *P, "--catalog", "{inputs}/novmag.csv"], "missing column", {}),
    ("cat-empty-catalog", ["catalog", *P, "--catalog", "{inputs}/empty.csv"], "no stars", {}),
    ("cat-dec-95-row", ["catalog", *P, "--catalog", "{inputs}/dec95.csv"], "outside", {}),
    ("cat-text-vmag", ["catalog", *P, "--catalog", "{inputs}/textvmag.csv"], "not a number", {}),
    ("cat-epoch-abc", ["catalog", *P, "--epoch", "abc"], "ISO-8601", {}),
    ("cat-sensor-missing", ["catalog", *P, "--sensor", "none.toml"], "not found", {}),
    ("cat-sensor-bad-toml", ["catalog", *P, "--sensor", "{inputs}/bad.toml"], "not valid TOML", {}),
    ("cat-sensor-bad-value", ["catalog", *P, "--sensor", "{inputs}/negwidth.toml"], "width_px", {}),
    ("cat-abbrev", ["catalog", *P, "--mag-lim", "5"], "unrecognized", {}),
    ("cat-no-dec", ["catalog", "--ra", "83.8"], "--dec", {}),
    ("cat-ra-text", ["catalog", "--ra", "east", "--dec", "0"], "--ra", {}),
    # ---- render
    ("ren-rate-1e308", ["render", *P, "--rate", "1e308,0,0", "-o", "f.fits"], "faster than", {}),
    ("ren-exposure-1e300", ["render", *P, "--exposure-ms", "1e300", "-o", "f.fits"], "at most", {}),
    ("ren-long-streak", ["render", *P, "--exposure-ms", "10000", "--rate", "3,0,0", "-o", "f.fits"],
     "smears a star", {}),
    ("ren-png-is-fits", ["render", *P, "-o", "f.fits", "--png", "f.fits"], "same file", {}),
    ("ren-png-is-fits-seq", ["render", *P, "--frames", "2", "-o", "f.fits", "--png", "f.fits"],
     "same file", {}),
    ("ren-seed-neg", ["render", *P, "--seed", "-1", "-o", "f.fits"], "--seed", {}),
    ("ren-seed-huge", ["render", *P, "--seed", "99999999999999999999", "-o", "f.fits"], "--seed", {}),
    ("ren-abbrev", ["render", *P, "--exposure", "50", "-o", "f.fits"], "unrecognized", {}),
    ("ren-rate-two", ["render", *P, "--rate", "1,2", "-o", "f.fits"], "needs 3", {}),
    ("ren-rate-text", ["render", *P, "--rate", "a,b,c", "-o", "f.fits"], "numbers", {}),
    ("ren-rate-nan", ["render", *P, "--rate", "nan,0,0", "-o", "f.fits"], "finite", {}),
    ("ren-exposure-0", ["render", *P, "--exposure-ms", "0", "-o", "f.fits"], "positive", {}),
    ("ren-exposure-neg", ["render", *P, "--exposure-ms", "-5", "-o", "f.fits"], "positive", {}),
    ("ren-frames-0", ["render", *P, "--frames", "0", "-o", "f.fits"], "--frames", {}),
    ("ren-frames-huge", ["render", *P, "--frames", "1000000", "-o", "f.fits"], "--frames", {}),
    ("ren-interval-short", ["render", *P, "--frames", "3", "--frame-interval-ms", "10", "-o",
                            "f.fits"], "shorter than the exposure", {}),
    ("ren-interval-inf", ["render", *P, "--frames", "2", "--frame-interval-ms", "inf", "-o",
                          "f.fits"], "--frame-interval-ms", {}),
    ("ren-o-folder", ["render", *P, "-o", "d"], "is a folder", {"d/": None}),
    ("ren-o-nodir", ["render", *P, "-o", "nodir/f.fits"], "does not exist", {}),
    ("ren-o-proc", ["render", *P, "-o", "/proc/f.fits"], "/proc/f.fits", {}),
    ("ren-png-nodir", ["render", *P, "-o", "f.fits", "--png", "nodir/p.png"], "does not exist", {}),
    ("ren-motion-missing", ["render", *P, "--motion", "m.toml", "-o", "f.fits"], "not found", {}),
    ("ren-motion-suffix", ["render", *P, "--motion", "m.txt", "-o", "f.fits"], ".csv or .toml",
     {"m.txt": "t_s\n"}),
    ("ren-motion-bad-toml", ["render", *P, "--motion", "{inputs}/bad.toml", "-o", "f.fits"],
     "not valid TOML", {}),
    ("ren-motion-fast", ["render", *P, "--motion", "m.csv", "-o", "f.fits"], "smears a star",
     {"m.csv": "t_s,wx_deg_s,wy_deg_s,wz_deg_s\n0,0,0,0\n1,3000,0,0\n"}),
    ("ren-workers-0", ["render", *P, "--frames", "2", "--workers", "0", "-o", "f.fits"],
     "--workers", {}),
    ("ren-workers-one-frame", ["render", *P, "--workers", "2", "-o", "f.fits"], "--frames", {}),
    ("ren-resume-nothing", ["render", *P, "--frames", "2", "--resume", "-o", "f.fits"],
     "nothing to resume", {}),
    ("ren-chunk-0", ["render", *P, "--frames", "2", "--chunk-frames", "0", "-o", "f.fits"],
     "--chunk-frames", {}),
    ("swp-motion-nan", ["sweep", *S, "--motion", "m.csv", "-o", "r.csv"], "finite",
     {"m.csv": "t_s,wx_deg_s,wy_deg_s,wz_deg_s\n0,0,0,0\n1,nan,0,0\n"}),
    ("ben-dataset-frames-1", ["bench", "--sections", "dataset", "--dataset-frames", "1"],
     "--dataset-frames", {}),
    ("ren-epoch-bad", ["render", *P, "--epoch", "2021-13-45", "-o", "f.fits"], "ISO-8601", {}),
    ("ren-dec-neg91", ["render", "--ra", "0", "--dec", "-91", "-o", "f.fits"], "--dec", {}),
    ("ren-sensor-bad", ["render", *P, "--sensor", "{inputs}/negwidth.toml", "-o", "f.fits"],
     "width_px", {}),
    ("ren-roll-inf", ["render", *P, "--roll", "inf", "-o", "f.fits"], "--roll", {}),
    # ---- extract
    ("ext-seed-neg", ["extract", "{inputs}/frame.fits", "--method", "simple", "--seed", "-1", "-o",
                      "d.csv"], "--seed", {}),
    ("ext-interval-1e308", ["extract", "{inputs}/frame.fits", "--method", "simple",
                            "--frame-interval-ms", "1e308", "-o", "d.csv"], "at most", {}),
    ("ext-interval-0", ["extract", "{inputs}/frame.fits", "--method", "simple",
                        "--frame-interval-ms", "0", "-o", "d.csv"], "positive", {}),
    ("ext-window-5000", ["extract", "{inputs}/frame.fits", "--method", "simple", "--window-px",
                         "5000", "-o", "d.csv"], "larger than the frame", {}),
    ("ext-window-2", ["extract", "{inputs}/frame.fits", "--method", "simple", "--window-px", "2",
                      "-o", "d.csv"], "at least 3", {}),
    ("ext-method-bogus", ["extract", "{inputs}/frame.fits", "--method", "nosuch", "-o", "d.csv"],
     "invalid choice", {}),
    ("ext-truncated", ["extract", "{inputs}/truncated.fits", "--method", "simple", "-o", "d.csv"],
     "truncated", {}),
    ("ext-missing-frame", ["extract", "none.fits", "--method", "simple", "-o", "d.csv"],
     "not found", {}),
    ("ext-not-fits", ["extract", "{inputs}/notfits.fits", "--method", "simple", "-o", "d.csv"],
     "not a starsmear frame", {}),
    ("ext-frame-folder", ["extract", "d", "--method", "simple", "-o", "x.csv"], "folder",
     {"d/": None}),
    ("ext-ideal", ["extract", "{inputs}/ideal.fits", "--method", "simple", "-o", "d.csv"],
     "--ideal", {}),
    ("ext-o-proc", ["extract", "{inputs}/frame.fits", "--method", "simple", "-o", "/proc/d.csv"],
     "/proc/d.csv", {}),
    ("ext-o-folder", ["extract", "{inputs}/frame.fits", "--method", "simple", "-o", "d"],
     "is a folder", {"d/": None}),
    ("ext-o-nodir", ["extract", "{inputs}/frame.fits", "--method", "simple", "-o", "no/d.csv"],
     "does not exist", {}),
    ("ext-windows-bogus", ["extract", "{inputs}/frame.fits", "--method", "simple", "--windows",
                           "both", "-o", "d.csv"], "invalid choice", {}),
    # ---- sweep
    ("swp-seed-neg", ["sweep", *S, "--seed", "-1", "-o", "r.csv"], "--seed", {}),
    ("swp-frames-1e10", ["sweep", *S, "--frames", "10000000000", "--workers", "1", "-o", "r.csv"],
     "--frames", {}),
    ("swp-records", ["sweep", *S, "--rates", "1,2", "--frames", "1000000", "-o", "r.csv"],
     "records", {}),
    ("swp-resume-overwrite", ["sweep", *S, "--resume", "--overwrite", "-o", "r.csv"],
     "contradict", {}),
    ("swp-workers-0", ["sweep", *S, "--workers", "0", "-o", "r.csv"], "--workers", {}),
    ("swp-chunk-0", ["sweep", *S, "--chunk-frames", "0", "-o", "r.csv"], "--chunk-frames", {}),
    ("swp-o-txt", ["sweep", *S, "-o", "r.txt"], ".csv or .parquet", {}),
    ("swp-o-proc", ["sweep", *S, "-o", "/proc/r.csv"], "/proc/r.csv", {}),
    ("swp-o-folder", ["sweep", *S, "--overwrite", "-o", "r.csv"], "is a folder", {"r.csv/": None}),
    ("swp-o-nodir", ["sweep", *S, "-o", "nodir/r.csv"], "does not exist", {}),
    ("swp-grid-inf", ["sweep", "--grid", "{inputs}/inf.toml", "-o", "r.csv"], "finite", {}),
    ("swp-grid-nan", ["sweep", "--grid", "{inputs}/nan.toml", "-o", "r.csv"], "finite", {}),
    ("swp-grid-bright", ["sweep", "--grid", "{inputs}/bright.toml", "-o", "r.csv"],
     "guide_mag_max", {}),
    ("swp-grid-seed", ["sweep", "--grid", "{inputs}/negseed.toml", "-o", "r.csv"], "seed", {}),
    ("swp-grid-frames-text", ["sweep", "--grid", "{inputs}/textframes.toml", "-o", "r.csv"],
     "frames", {}),
    ("swp-grid-invalid", ["sweep", "--grid", "{inputs}/bad.toml", "-o", "r.csv"], "TOML", {}),
    ("swp-grid-unknown", ["sweep", "--grid", "{inputs}/unknown.toml", "-o", "r.csv"],
     "unknown key", {}),
    ("swp-grid-missing", ["sweep", "--grid", "none.toml", "-o", "r.csv"], "not found", {}),
    ("swp-rates-repeated", ["sweep", *S, "--rates", "1,1", "-o", "r.csv"], "repeated", {}),
    ("swp-rates-text", ["sweep", *S, "--rates", "x", "-o", "r.csv"], "numbers", {}),
    ("swp-rates-inf", ["sweep", *S, "--rates", "inf", "-o", "r.csv"], "finite", {}),
    ("swp-methods-bogus", ["sweep", *S, "--methods", "nosuch", "-o", "r.csv"], "unknown method",
     {}),
    ("swp-smear", ["sweep", *S, "--rates", "100", "--exposures-ms", "100", "-o", "r.csv"],
     "smears", {}),
    ("swp-resume-nothing", ["sweep", *S, "--resume", "-o", "r.csv"], "nothing to resume", {}),
    ("swp-exists", ["sweep", *S, "-o", "r.csv"], "already exists", {"r.csv": "x\n"}),
    ("swp-sensor-bad", ["sweep", *S, "--sensor", "{inputs}/negwidth.toml", "-o", "r.csv"],
     "width_px", {}),
    # ---- reproduce
    ("rep-seed-neg", ["reproduce", "--seed", "-1", "-o", "out"], "--seed", {}),
    ("rep-frames-1e9", ["reproduce", "--frames", "1000000000", "-o", "out"], "--frames", {}),
    ("rep-frames-0", ["reproduce", "--frames", "0", "-o", "out"], "--frames", {}),
    ("rep-records", ["reproduce", "--frames", "300000", "-o", "out"], "records", {}),
    ("rep-workers-0", ["reproduce", "--workers", "0", "-o", "out"], "--workers", {}),
    ("rep-o-file", ["reproduce", "-o", "x"], "not a folder", {"x": "text\n"}),
    ("rep-o-nodir", ["reproduce", "-o", "nodir/out"], "does not exist", {}),
    ("rep-o-proc", ["reproduce", "-o", "/proc/out"], "/proc/out", {}),
    # ---- bench
    ("ben-sections-bogus", ["bench", "--sections", "bogus"], "unknown section", {}),
    ("ben-sections-empty", ["bench", "--sections", ","], "unknown section", {}),
    ("ben-repro-0", ["bench", "--reproduce-frames", "0"], "--reproduce-frames", {}),
    ("ben-repro-neg", ["bench", "--reproduce-frames", "-3"], "--reproduce-frames", {}),
    ("ben-seed-neg", ["bench", "--sections", "extract", "--seed", "-1"], "--seed", {}),
    ("ben-o-nodir", ["bench", "--sections", "extract", "-o", "nodir/b.md"], "does not exist", {}),
    ("ben-o-folder", ["bench", "--sections", "extract", "-o", "d"], "is a folder", {"d/": None}),
    # ---- plot and the command line itself
    ("plt-missing", ["plot", "none.csv"], "not found", {}),
    ("plt-o-nodir", ["plot", "{inputs}/results.csv", "-o", "nodir/p.png"], "does not exist", {}),
    ("plt-o-jpg", ["plot", "{inputs}/results.csv", "-o", "p.jpg"], ".png", {}),
    ("plt-not-results", ["plot", "{inputs}/dup.csv", "-o", "p.png"], "", {}),
    ("cli-bogus-command", ["frobnicate"], "invalid choice", {}),
]

#: the fast tier's sample: one or more per command and per class of the issue
FAST = {"cat-mag-contradict", "cat-o-folder", "cat-huge-id", "cat-o-sys",
        "ren-rate-1e308", "ren-long-streak", "ren-png-is-fits", "ren-abbrev",
        "ren-motion-suffix", "ren-resume-nothing",
        "ext-window-5000", "ext-truncated", "swp-seed-neg", "swp-frames-1e10",
        "swp-resume-overwrite", "swp-grid-inf", "rep-workers-0", "ben-sections-bogus",
        "ben-repro-neg", "ben-o-nodir"}


def _write_inputs(d: Path) -> None:
    hdr = "ra,dec,vmag,id\n"
    (d / "dup.csv").write_text(hdr + "83.8,-5.4,3.0,7\n84.0,-5.0,4.0,7\n")
    (d / "bigid.csv").write_text(hdr + "83.8,-5.4,3.0,1e30\n")
    (d / "floatid.csv").write_text(hdr + "83.8,-5.4,3.0,1.5\n")
    (d / "novmag.csv").write_text("ra,dec\n83.8,-5.4\n")
    (d / "empty.csv").write_text("ra,dec,vmag\n")
    (d / "dec95.csv").write_text("ra,dec,vmag\n83.8,95,3.0\n")
    (d / "textvmag.csv").write_text("ra,dec,vmag\n83.8,-5.4,bright\n")
    (d / "epoch.ecsv").write_text(
        "# %ECSV 1.0\n# ---\n# datatype:\n# - {name: ra, datatype: float64}\n"
        "# - {name: dec, datatype: float64}\n# - {name: vmag, datatype: float64}\n"
        "# meta: {epoch: abc}\n# schema: astropy-2.0\nra dec vmag\n83.8 -5.4 3.0\n")
    (d / "bad.toml").write_text("this is = = not toml\n")
    (d / "negwidth.toml").write_text("width_px = -1\n")
    (d / "inf.toml").write_text(GRID + "frame_interval_ms = inf\n")
    (d / "nan.toml").write_text(GRID + "frame_interval_ms = nan\n")
    (d / "bright.toml").write_text(GRID + 'guide_mag_max = "bright"\n')
    (d / "negseed.toml").write_text(GRID + "seed = -1\n")
    (d / "textframes.toml").write_text(GRID.replace("frames = 2", 'frames = "ten"'))
    (d / "unknown.toml").write_text(GRID + "windowz = 3\n")
    (d / "notfits.fits").write_text("hello\n")
    (d / "results.csv").write_text("angular_rate_deg_s,exposure_ms,method,err_mean_arcsec,"
                                   "rate_mean\n1,50,simple,3.0,1.0\n")


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    from starsmear.cli.main import main

    d = tmp_path_factory.mktemp("bad-inputs")
    _write_inputs(d)
    assert main(["render", *P, "-o", str(d / "frame.fits")]) == 0
    assert main(["render", *P, "--ideal", "-o", str(d / "ideal.fits")]) == 0
    data = (d / "frame.fits").read_bytes()
    (d / "truncated.fits").write_bytes(data[: len(data) // 2])
    return d


def _listing(d: Path) -> list[tuple[str, int]]:
    return sorted((str(p.relative_to(d)), p.stat().st_mode) for p in d.rglob("*"))


def run_case(case, inputs: Path, root: Path) -> str | None:
    """Run one case; None if it behaved, else what went wrong."""
    name, argv, match, setup = case
    cwd = root / name
    cwd.mkdir()
    for rel, text in setup.items():
        if rel.endswith("/"):
            (cwd / rel).mkdir()
        else:
            (cwd / rel).write_text(text)
    before = _listing(cwd)
    argv = [a.replace("{inputs}", str(inputs)) for a in argv]
    try:
        r = subprocess.run([sys.executable, "-m", "starsmear", *argv], cwd=cwd,
                           capture_output=True, text=True, timeout=120,
                           env={**os.environ, "PYTHONWARNINGS": "default"})
    except subprocess.TimeoutExpired:
        return f"{name} {argv}: still running after 120 s"
    lines = r.stderr.splitlines()
    problems = []
    if r.returncode != 2:
        problems.append(f"exit {r.returncode}")
    if len(lines) != 1 or not lines[0].startswith("starsmear: error: "):
        problems.append(f"stderr is not one error line: {lines[:6]}")
    if "Traceback" in r.stderr:
        problems.append("traceback")
    if lines and match not in lines[0]:
        problems.append(f"message lacks {match!r}")
    after = _listing(cwd)
    if after != before:
        problems.append(f"files changed: {sorted(set(after) ^ set(before))}")
    return f"{name} {argv}: {'; '.join(problems)}\n  stderr: {r.stderr[-400:]!r}" if problems \
        else None


def _run_all(cases, inputs, root) -> list[str]:
    with ThreadPoolExecutor(max_workers=4) as pool:
        return [p for p in pool.map(lambda c: run_case(c, inputs, root), cases) if p]


def test_matrix_is_large_and_unique():
    names = [c[0] for c in CASES]
    assert len(names) == len(set(names)) and len(CASES) >= 80
    assert FAST <= set(names)


def test_bad_input_sample(inputs, tmp_path):
    problems = _run_all([c for c in CASES if c[0] in FAST], inputs, tmp_path)
    assert not problems, "\n".join(problems)


@pytest.mark.slow
def test_bad_input_matrix(inputs, tmp_path):
    problems = _run_all([c for c in CASES if c[0] not in FAST], inputs, tmp_path)
    assert not problems, f"{len(problems)} of {len(CASES) - len(FAST)} cases:\n" + "\n".join(problems)
