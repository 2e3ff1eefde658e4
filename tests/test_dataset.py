"""render --frames as a dataset: the index, resume (after a lost part or kill -9) and
workers change no byte."""

import csv
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from astropy.io import fits
from scipy.spatial.transform import Rotation

from starsmear.cli.main import main

BASE = ["render", "--ra", "80", "--dec", "30", "--rate", "2,0,1", "--exposure-ms", "20",
        "--seed", "4"]


def _files(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def test_index_matches_the_frames(tmp_path):
    out = tmp_path / "F.fits"
    assert main(BASE + ["--frames", "3", "--chunk-frames", "2", "-o", str(out)]) == 0
    with open(tmp_path / "F_frames.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["file"] for r in rows] == ["F_0000.fits", "F_0001.fits", "F_0002.fits"]
    for r in rows:
        with fits.open(tmp_path / r["file"]) as h:
            q = [float(r[f"q_{c}"]) for c in "wxyz"]
            C = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()  # scipy: scalar last
            assert np.abs(C - h["ATTITUDE"].data[1]).max() < 1e-12 and q[0] >= 0
            assert r["epoch"] == h[0].header["DATE-OBS"]
            assert float(r["rate_x_deg_s"]) == 2.0 and float(r["rate_z_deg_s"]) == 1.0
            assert float(r["exposure_ms"]) == pytest.approx(20.0)
            assert int(r["stars"]) == len(h["TRUTH"].data)
            assert int(r["guide_stars"]) == int(h["TRUTH"].data["GUIDE"].sum()) > 0
            assert r["motion_file"] == "" and r["motion_sha256"] == ""


def test_resume_computes_only_what_is_missing(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    args = BASE + ["--frames", "5", "--chunk-frames", "2"]
    assert main(args + ["-o", str(a / "F.fits")]) == 0
    assert main(args + ["-o", str(b / "F.fits")]) == 0
    parts = b / "F_frames.csv.parts"
    (parts / "f0000002-0000004.json").unlink()  # a task that never finished ...
    (b / "F_0003.fits").unlink()  # ... and its frame that never appeared
    (b / "F_frames.csv").unlink()
    kept = os.stat(b / "F_0000.fits").st_mtime_ns
    assert main(args + ["--resume", "-o", str(b / "F.fits")]) == 0
    assert os.stat(b / "F_0000.fits").st_mtime_ns == kept  # not recomputed
    assert _files(a) == _files(b)


def test_resume_of_another_command_is_refused(tmp_path, capsys):
    out = tmp_path / "F.fits"
    assert main(BASE + ["--frames", "2", "-o", str(out)]) == 0
    capsys.readouterr()
    assert main(BASE[:-1] + ["5", "--frames", "2", "--resume", "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "different render command" in err[0]


@pytest.mark.slow
def test_kill_9_then_resume_and_two_workers_write_the_same_bytes(tmp_path):
    ref, killed, dask2 = tmp_path / "ref", tmp_path / "killed", tmp_path / "dask2"
    for d in (ref, killed, dask2):
        d.mkdir()
    args = BASE + ["--frames", "12", "--chunk-frames", "2"]
    assert main(args + ["-o", str(ref / "F.fits")]) == 0
    cmd = [sys.executable, "-m", "starsmear", *args, "-o", str(killed / "F.fits")]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    parts = killed / "F_frames.csv.parts"
    t0 = time.monotonic()
    while len(list(parts.glob("f*.json"))) < 2 and time.monotonic() - t0 < 120:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (killed / "F_frames.csv").exists()
    assert main(args + ["--resume", "-o", str(killed / "F.fits")]) == 0
    assert _files(killed) == _files(ref)
    assert main(args + ["--workers", "2", "-o", str(dask2 / "F.fits")]) == 0
    assert _files(dask2) == _files(ref)


def test_default_chunk_frames():
    from starsmear.experiments.dataset import default_chunk_frames

    assert default_chunk_frames(2000, 2) == 50 and default_chunk_frames(200, 2) == 13
    assert default_chunk_frames(5, 1) == 10 and default_chunk_frames(400, 1) == 50
    assert default_chunk_frames(10 ** 6, 100) == 50 and default_chunk_frames(10 ** 6, None) == 10


def test_index_quaternion_has_scipys_bits():
    """The index's quaternion is scipy's (Rotation.from_matrix(C).as_quat(), scalar moved
    first, w >= 0) to the last bit: 5000 random rotations, and the cases where the choice
    of the largest of the diagonal and the trace ties or flips (the identity, half turns
    about each axis and about diagonals)."""
    from starsmear.experiments.dataset import _quaternion

    mats = list(Rotation.random(5000, random_state=3).as_matrix())
    mats += [np.eye(3)]
    for axis in (np.eye(3).tolist() + [[1, 1, 0], [0, 1, 1], [1, 1, 1]]):
        for angle in (np.pi, np.pi / 2, 1e-9):
            mats.append(Rotation.from_rotvec(np.asarray(axis, float) / np.linalg.norm(axis)
                                             * angle).as_matrix())
    for C in mats:
        x, y, z, w = Rotation.from_matrix(C).as_quat()
        ref = np.array([w, x, y, z])
        ref = -ref if w < 0 else ref
        np.testing.assert_array_equal(_quaternion(C), ref)
