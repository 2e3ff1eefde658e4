"""core.files and core.validate: the one atomic write, file modes, full disks, and sweeps
that fail cleanly (nothing left behind, nothing blocking the corrected command)."""

from __future__ import annotations

import errno
import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from starsmear.core import validate
from starsmear.core.errors import StarsmearError
from starsmear.core.files import atomic_write, check_output, new_file_mode, os_error, write_text

P = ["--ra", 83.8, "--dec", -5.4]
S = ["--rates", "1", "--exposures-ms", "50", "--methods", "simple", "--frames", "2",
     "--no-progress", "--workers", "1"]


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "a.txt"
    with pytest.raises(RuntimeError), atomic_write(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(StarsmearError, match="no space left"), atomic_write(target) as tmp:
        raise OSError(errno.ENOSPC, "No space left on device")
    assert list(tmp_path.iterdir()) == []


def test_modes_follow_the_umask_and_the_replaced_file(tmp_path):
    old = os.umask(0o022)
    try:
        assert new_file_mode() == 0o644
        write_text(tmp_path / "new.txt", "x")
        assert stat.S_IMODE((tmp_path / "new.txt").stat().st_mode) == 0o644
        os.chmod(tmp_path / "new.txt", 0o640)
        write_text(tmp_path / "new.txt", "y")  # overwriting keeps the file's mode
        assert stat.S_IMODE((tmp_path / "new.txt").stat().st_mode) == 0o640
        os.umask(0o077)
        write_text(tmp_path / "private.txt", "x")
        assert stat.S_IMODE((tmp_path / "private.txt").stat().st_mode) == 0o600
    finally:
        os.umask(old)


def test_cli_outputs_honour_the_umask(tmp_path, run_cli):
    out = tmp_path / "c.csv"
    old = os.umask(0o022)
    try:
        code, _, err = run_cli("catalog", *P, "-o", out)
    finally:
        os.umask(old)
    assert code == 0, err
    assert stat.S_IMODE(out.stat().st_mode) == 0o644


def test_output_checks(tmp_path):
    with pytest.raises(StarsmearError, match="is a folder"):
        check_output(tmp_path)
    with pytest.raises(StarsmearError, match="does not exist"):
        check_output(tmp_path / "no" / "x.csv")
    assert "permission denied" in str(os_error(OSError(errno.EACCES, "x"), tmp_path / "f"))
    assert list(tmp_path.iterdir()) == []  # the writability probe leaves nothing


@pytest.mark.parametrize("call,match", [
    (lambda: validate.number("x", float("inf")), "finite"),
    (lambda: validate.number("x", "3"), "must be a number"),
    (lambda: validate.number("x", True), "must be a number"),
    (lambda: validate.number("x", 5, maximum=4), "at most 4"),
    (lambda: validate.whole("n", 2.5), "whole number"),
    (lambda: validate.whole("n", 0, minimum=1), "at least 1"),
    (lambda: validate.seed("seed", -1), "must not be negative"),
    (lambda: validate.seed("seed", 2 ** 64), "2\\*\\*63"),
    (lambda: validate.numbers_list("--rate", "1,2", count=3), "three|3"),
])
def test_validate_refusals(call, match):
    with pytest.raises(StarsmearError, match=match):
        call()


def test_library_errors_name_parameters_not_options():
    from starsmear.sim.scene import scene_sequence
    from starsmear.sim.sensor import Sensor

    with pytest.raises(StarsmearError) as exc:
        scene_sequence(0.0, 0.0, sensor=Sensor(), exposure_s=0.05, frames=0, interval_s=0.1)
    assert "frames" in str(exc.value) and "--" not in str(exc.value)
    from starsmear.experiments.grid import Grid
    from starsmear.experiments.sweep import run_sweep

    grid = Grid(rates_deg_s=[1], exposures_ms=[50], methods=["simple"], frames=2)
    with pytest.raises(StarsmearError) as exc:
        run_sweep(grid, "r.csv", workers=0)
    assert "workers" in str(exc.value) and "--" not in str(exc.value)


def _tree(d: Path) -> list[str]:
    return sorted(str(p.relative_to(d)) for p in d.rglob("*"))


@pytest.mark.slow  # the unreachable scheduler takes its 5 s timeout
def test_failed_sweep_leaves_nothing_and_does_not_block(tmp_path, run_cli):
    out = tmp_path / "r.csv"
    code, _, err = run_cli("sweep", *S[:-2], "--scheduler", "tcp://127.0.0.1:1", "-o", out)
    assert code == 2 and "cannot reach" in err
    assert _tree(tmp_path) == []
    code, _, err = run_cli("sweep", *S, "-o", out)  # the corrected command is not refused
    assert code == 0, err


def test_parquet_without_pyarrow_fails_before_any_work(tmp_path, run_cli, monkeypatch):
    monkeypatch.setitem(sys.modules, "pyarrow", None)
    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)
    code, _, err = run_cli("sweep", *S, "-o", tmp_path / "r.parquet")
    assert code == 2 and "pyarrow" in err and _tree(tmp_path) == []


def test_reproduce_failure_leaves_no_folder(tmp_path, run_cli):
    code, _, err = run_cli("reproduce", "--workers", 0, "-o", tmp_path / "out")
    assert code == 2 and _tree(tmp_path) == []


def test_corrupt_part_is_recomputed_on_resume(tmp_path, run_cli, caplog):
    out = tmp_path / "r.csv"
    args = [*S, "--chunk-frames", "1"]
    assert run_cli("sweep", *args, "-o", out)[0] == 0
    ref = out.read_text().splitlines()
    part = sorted((tmp_path / "r.csv.parts").glob("c*.json"))[0]
    good = json.loads(part.read_text())
    part.write_text('[{"cond": 0, "fra')  # torn by a crash
    out.unlink()
    code, _, err = run_cli("sweep", *args, "--resume", "-o", out)
    assert code == 0, err
    # said so (a warning on stderr from the CLI; in-process, pytest holds the log)
    assert "corrupt" in caplog.text and part.name in caplog.text
    def seeded(records):  # time_s is the extraction's wall time
        return [{k: v for k, v in r.items() if k != "time_s"} for r in records]

    assert seeded(json.loads(part.read_text())) == seeded(good)
    strip = [",".join(c for i, c in enumerate(r.split(",")) if i != 9) for r in ref]
    new = [",".join(c for i, c in enumerate(r.split(",")) if i != 9)
           for r in out.read_text().splitlines()]
    assert new == strip  # time_100_frames_s (column 10) is wall time


def _tiny_full_tmpfs(path: Path) -> bool:
    path.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(path)],
                       capture_output=True)
    if r.returncode != 0:
        return False
    try:  # fill it
        with open(path / "filler", "wb") as fh:
            while True:
                fh.write(b"\0" * 4096)
                fh.flush()
    except OSError:
        pass
    return True


@pytest.mark.slow
def test_full_disk(tmp_path, run_cli, hipparcos):
    """ENOSPC is one line: always on /dev/full (a device that is always full, written in
    place), and, where a tiny tmpfs can be mounted (root, as in CI), on a full folder that
    must be left as it was."""
    frame = tmp_path / "f.fits"
    assert run_cli("render", *P, "-o", frame)[0] == 0

    def commands(where):
        return (["catalog", *P, "-o", where("c.csv")],
                ["extract", frame, "--method", "simple", "-o", where("d.csv")],
                ["sweep", *S, "-o", where("r.csv")],
                ["render", *P, "-o", where("g.fits")])

    def refused(argv):
        code, _, err = run_cli(*argv)
        assert code == 2 and err.count("\n") == 1, (argv, err)
        assert "no space left" in err or "free" in err, err

    for argv in commands(lambda name: "/dev/full"):
        if argv[0] != "sweep":  # a sweep's parts folder cannot live beside a device
            refused(argv)
    disk = tmp_path / "disk"
    if _tiny_full_tmpfs(disk):
        try:
            for argv in commands(lambda name: disk / name):
                refused(argv)
                assert sorted(p.name for p in disk.iterdir()) == ["filler"], argv
        finally:
            subprocess.run(["umount", str(disk)], check=False)


def test_devices_are_written_in_place_never_replaced():
    """`-o /dev/null` (as root, replacing it would break the machine) writes through it."""
    check_output("/dev/null")
    with atomic_write("/dev/null") as tmp, open(tmp, "w") as fh:
        fh.write("discarded\n")
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)
