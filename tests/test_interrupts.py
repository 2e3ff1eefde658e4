"""Ctrl-C, a killed worker and a killed scheduler during sweeps: one line, then --resume.

Each sweep runs as a real subprocess in its own session (so a signal to its process group
is what a terminal's Ctrl-C sends); its stderr must be a single line, and resuming must give
the file of an uninterrupted run.  All slow: they start Dask clusters.
"""

from __future__ import annotations

import csv
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

TIME_COLUMNS = {"time_100_frames_s"}  # wall time: the one column that is not seeded
# 60 one-frame tasks of the slowest method, so that a kill lands mid-sweep
ARGS = ["sweep", "--rates", "1,2,3", "--exposures-ms", "50", "--methods", "streak,mlfit",
        "--frames", "20", "--seed", "5", "--chunk-frames", "1", "--no-progress"]
N_TASKS = 60


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return [{k: v for k, v in r.items() if k not in TIME_COLUMNS} for r in csv.DictReader(fh)]


def _cli(*argv, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "starsmear", *map(str, argv)],
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> list[dict]:
    out = tmp_path_factory.mktemp("ref") / "ref.csv"
    r = _cli(*ARGS, "--workers", 1, "-o", out)
    assert r.returncode == 0, r.stderr
    return _rows(out)


def _start(args: list, out: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "starsmear", *map(str, args), "-o", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)


def _wait_parts(out: Path, n: int, proc: subprocess.Popen, timeout=180) -> None:
    parts = out.with_name(out.name + ".parts")
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if parts.exists() and len(list(parts.glob("c*.json"))) >= n:
            return
        time.sleep(0.02)
    raise AssertionError(f"the sweep did not reach {n} parts (exit {proc.poll()})")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Cluster:
    """A `dask scheduler` and two `dask worker` processes on the loopback interface."""

    def __init__(self, cwd: Path) -> None:
        self.port = _free_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL,
                 "start_new_session": True, "cwd": cwd}
        self.scheduler = subprocess.Popen(
            [sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port",
             str(self.port), "--no-dashboard"], **quiet)
        self.workers = [subprocess.Popen(
            [sys.executable, "-m", "dask", "worker", self.address, "--nworkers", "1",
             "--nthreads", "1", "--no-dashboard"], **quiet) for _ in range(2)]

    def close(self) -> None:
        for proc in (*self.workers, self.scheduler):
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait(timeout=30)


def _one_line(stderr: str) -> str:
    lines = stderr.splitlines()
    assert len(lines) == 1 and "Traceback" not in stderr, stderr[-3000:]
    return lines[0]


def test_ctrl_c_during_a_two_worker_sweep(tmp_path, reference):
    import psutil

    out = tmp_path / "r.csv"
    p = _start([*ARGS, "--workers", 2], out)
    _wait_parts(out, 5, p)
    children = psutil.Process(p.pid).children(recursive=True)
    os.killpg(p.pid, signal.SIGINT)  # what the terminal sends on Ctrl-C
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130
    line = _one_line(err)
    assert line.startswith("starsmear: interrupted") and "--resume" in line
    _, alive = psutil.wait_procs(children, timeout=30)
    assert not alive, f"workers left running: {alive}"
    assert not out.exists()
    r = _cli(*ARGS, "--workers", 2, "--resume", "-o", out)
    assert r.returncode == 0 and r.stderr == "", r.stderr
    assert _rows(out) == reference


def test_killed_worker_during_a_scheduler_sweep(tmp_path, reference):
    """A worker killed with -9 mid-sweep: Dask reruns its task elsewhere, the result is the
    same, and the user sees nothing of it."""
    import psutil

    cluster = _Cluster(tmp_path)
    try:
        out = tmp_path / "r.csv"
        p = _start([*ARGS, "--scheduler", cluster.address], out)
        _wait_parts(out, 5, p)
        for proc in psutil.Process(cluster.workers[0].pid).children(recursive=True):
            proc.kill()  # the worker process under the first `dask worker` nanny
        stdout, err = p.communicate(timeout=240)
        assert p.returncode == 0 and err == "", err[-3000:]
        assert stdout.strip() == str(out)
        assert _rows(out) == reference
    finally:
        cluster.close()


def test_killed_scheduler_during_a_scheduler_sweep(tmp_path, reference):
    cluster = _Cluster(tmp_path)
    out = tmp_path / "r.csv"
    try:
        p = _start([*ARGS, "--scheduler", cluster.address], out)
        _wait_parts(out, 5, p)
        t0 = time.monotonic()
        os.killpg(cluster.scheduler.pid, signal.SIGKILL)
        _, err = p.communicate(timeout=120)
        assert time.monotonic() - t0 < 60
        assert p.returncode == 2
        line = _one_line(err)
        assert line.startswith("starsmear: error: lost the Dask scheduler") and "--resume" in line
        assert not out.exists()
    finally:
        cluster.close()
    cluster = _Cluster(tmp_path)  # a new cluster finishes the run
    try:
        r = _cli(*ARGS, "--scheduler", cluster.address, "--resume", "-o", out)
        assert r.returncode == 0 and r.stderr == "", r.stderr[-3000:]
        assert _rows(out) == reference
        assert len(list(tmp_path.glob("r.csv.parts/c*.json"))) == N_TASKS
    finally:
        cluster.close()
