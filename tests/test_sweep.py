"""`starsmear sweep`: identical results for any worker count, resume after SIGKILL,
a real external Dask cluster, and bad input."""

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

TIME_COLUMNS = {"time_100_frames_s"}  # wall-time measurements: the only non-seeded columns
SMALL = ["--rates", "0.5,3", "--exposures-ms", "50", "--methods", "simple,traditional",
         "--frames", "4", "--seed", "3", "--chunk-frames", "2", "--no-progress"]


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return [{k: v for k, v in r.items() if k not in TIME_COLUMNS} for r in csv.DictReader(fh)]


def _cli(*argv, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "starsmear", *map(str, argv)],
                          capture_output=True, text=True, timeout=kw.pop("timeout", 300), **kw)


def test_same_results_with_one_and_two_workers(tmp_path, run_cli):
    code, _, err = run_cli("sweep", *SMALL, "--workers", 1, "-o", tmp_path / "w1.csv")
    assert code == 0, err
    code, _, err = run_cli("sweep", *SMALL, "--workers", 2, "-o", tmp_path / "w2.csv")
    assert code == 0, err
    a, b = _rows(tmp_path / "w1.csv"), _rows(tmp_path / "w2.csv")
    assert len(a) == 4 and a == b
    assert {r["method"] for r in a} == {"simple", "traditional"}
    # a different seed gives different numbers (the seed really drives the frames)
    code, _, _ = run_cli("sweep", *SMALL[:-5], "--seed", 4, "--chunk-frames", 2, "--no-progress",
                         "--workers", 1, "-o", tmp_path / "s4.csv")
    assert code == 0 and _rows(tmp_path / "s4.csv") != a


def _start_and_kill(args: list, out: Path, *, n_parts: int, group: bool) -> list:
    """Start a sweep, SIGKILL it once ``n_parts`` parts are on disk; its descendants' pids.

    ``group`` kills the whole process group (Ctrl-C-like); otherwise only the main process
    (``kill -9 PID``), whose workers must then notice and exit by themselves.
    """
    import psutil

    parts = out.with_name(out.name + ".parts")
    p = subprocess.Popen([sys.executable, "-m", "starsmear", *args, "-o", str(out)],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if parts.exists() and len(list(parts.glob("c*.json"))) >= n_parts:
            break
        time.sleep(0.02)
    children = psutil.Process(p.pid).children(recursive=True)
    if group:
        os.killpg(p.pid, signal.SIGKILL)
    else:
        os.kill(p.pid, signal.SIGKILL)
    p.wait()
    return children


@pytest.mark.slow
@pytest.mark.parametrize("workers", [1, 2])
def test_resume_after_sigkill_matches_uninterrupted(tmp_path, workers):
    """Kill -9 mid-sweep, resume: the same file as an uninterrupted run.  With 2 local
    workers only the main process is killed: its orphaned workers must exit on their own."""
    import psutil

    # enough work (90 one-frame tasks of the two slowest methods) that the kill lands mid-sweep
    args = ["sweep", "--rates", "1,2,3", "--exposures-ms", "50", "--methods", "streak,mlfit",
            "--frames", "30", "--seed", "1", "--chunk-frames", "1", "--no-progress"]
    ref = tmp_path / "ref.csv"
    assert _cli(*args, "--workers", 1, "-o", ref).returncode == 0
    out = tmp_path / "run.csv"
    parts = tmp_path / "run.csv.parts"
    children = _start_and_kill([*args, "--workers", str(workers)], out, n_parts=5,
                               group=workers == 1)
    done = len(list(parts.glob("c*.json")))
    assert 5 <= done < 90 and not out.exists(), "the kill must land mid-sweep"
    if workers > 1:
        assert len(children) >= workers  # the workers (and the forkserver) were running
        _, alive = psutil.wait_procs(children, timeout=30)
        assert not alive, f"orphaned workers still running: {alive}"
    r = _cli(*args, "--workers", workers, "--resume", "-o", out)
    assert r.returncode == 0, r.stderr
    assert _rows(out) == _rows(ref)
    assert len(list(parts.glob("c*.json"))) == 90
    assert not list(parts.glob(".*.tmp"))  # no half-written part survives


@pytest.mark.slow   # starts local Dask clusters (5-8 s)
def test_local_workers_are_forked_warm(tmp_path):
    """The forkserver behind the local workers has imported and run the extractors, with
    one BLAS/OpenMP thread and one malloc arena, and leaves this process's environment as
    it was."""
    script = tmp_path / "probe.py"
    script.write_text(
        "import multiprocessing, os, sys\n"
        "from starsmear.experiments.sweep import start_warm_forkserver\n\n"
        "def probe(q):\n"
        "    q.put(('starsmear.extract.mlfit' in sys.modules, os.environ.get('OMP_NUM_THREADS'),\n"
        "           os.environ.get('MALLOC_ARENA_MAX'),\n"
        "           sys.modules['starsmear.experiments.worker_warmup'].WARM))\n\n"
        "if __name__ == '__main__':\n"
        "    os.environ['OMP_NUM_THREADS'] = '4'\n"
        "    os.environ.pop('MALLOC_ARENA_MAX', None)\n"
        "    assert start_warm_forkserver()\n"
        "    ctx = multiprocessing.get_context('forkserver')\n"
        "    q = ctx.Queue()\n"
        "    p = ctx.Process(target=probe, args=(q,))\n"
        "    p.start()\n"
        "    print(*q.get(timeout=120), os.environ['OMP_NUM_THREADS'],\n"
        "          os.environ.get('MALLOC_ARENA_MAX', '-'), 'starsmear.extract.mlfit' in sys.modules)\n"
        "    p.join()\n")
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=180,
                       cwd=Path(__file__).resolve().parents[1])
    assert r.returncode == 0, r.stderr
    # child: extractors loaded before its first task, one thread; parent: untouched, not loaded
    assert r.stdout.split() == ["True", "1", "1", "True", "4", "-", "False"]


@pytest.mark.slow   # starts local Dask clusters (5-8 s)
def test_render_workers_warm_only_the_renderer():
    """render --frames forks its workers from a forkserver warmed with the renderer alone
    (start_warm_forkserver(warm="render")): the renderer and the FITS writer are loaded,
    the extractors are not."""
    code = ("import sys, starsmear.experiments.worker_warmup as w\n"
            "print(w.WARM, 'starsmear.extract.mlfit' in sys.modules,\n"
            "      'starsmear.sim.render' in sys.modules, 'starsmear.sim.fitsio' in sys.modules)\n")
    out = []
    for what in ("render", "all"):
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           timeout=180, env={**os.environ, "STARSMEAR_WARM": what})
        assert r.returncode == 0, r.stderr
        out.append(r.stdout.split())
    assert out == [["True", "False", "True", "True"], ["True", "True", "True", "True"]]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_external_dask_cluster(tmp_path, run_cli):
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    sched = subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1",
                              "--port", str(port), "--no-dashboard"], stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL, start_new_session=True, cwd=tmp_path)
    worker = subprocess.Popen([sys.executable, "-m", "dask", "worker", addr, "--nworkers", "1",
                               "--nthreads", "1", "--no-dashboard"], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, start_new_session=True, cwd=tmp_path)
    try:
        code, _, err = run_cli("sweep", *SMALL, "--scheduler", addr, "-o", tmp_path / "ext.csv")
        assert code == 0, err
        code, _, err = run_cli("sweep", *SMALL, "--workers", 1, "-o", tmp_path / "local.csv")
        assert code == 0, err
        assert _rows(tmp_path / "ext.csv") == _rows(tmp_path / "local.csv")
    finally:
        for proc in (worker, sched):
            os.killpg(proc.pid, signal.SIGTERM)
        for proc in (worker, sched):
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)


@pytest.mark.parametrize("argv,match", [
    (["--rates", "", "--exposures-ms", "50", "--methods", "simple"], "empty"),
    (["--rates", "1,1", "--exposures-ms", "50", "--methods", "simple"], "repeated"),
    (["--rates", "1", "--exposures-ms", "150", "--methods", "simple"], "longer than the frame interval"),
    (["--rates", "-1", "--exposures-ms", "50", "--methods", "simple"], "must not be negative"),
    (["--rates", "1", "--exposures-ms", "50", "--methods", "nosuch"], "unknown method"),
    (["--exposures-ms", "50", "--methods", "simple"], "needs --rates"),
])
def test_bad_grids(tmp_path, run_cli, argv, match):
    out = tmp_path / "r.csv"
    code, _, err = run_cli("sweep", *argv, "-o", out)
    assert code == 2 and err.startswith("starsmear: error: ") and match in err, err
    assert not out.exists() and not (tmp_path / "r.csv.parts").exists()


@pytest.mark.slow
def test_unreachable_scheduler_fails_fast(tmp_path, run_cli):
    t0 = time.monotonic()
    code, _, err = run_cli("sweep", *SMALL, "--scheduler", f"tcp://127.0.0.1:{_free_port()}",
                           "-o", tmp_path / "r.csv")
    assert code == 2 and "cannot reach the Dask scheduler" in err
    assert time.monotonic() - t0 < 15


def test_resume_refuses_a_different_grid(tmp_path, run_cli):
    out = tmp_path / "r.csv"
    assert run_cli("sweep", *SMALL, "--workers", 1, "-o", out)[0] == 0
    before = out.read_bytes()
    parts_before = sorted(p.name for p in (tmp_path / "r.csv.parts").iterdir())
    other = [a if a != "0.5,3" else "0.5,4" for a in SMALL]
    code, _, err = run_cli("sweep", *other, "--workers", 1, "--resume", "-o", out)
    assert code == 2 and "different grid" in err
    assert out.read_bytes() == before
    assert sorted(p.name for p in (tmp_path / "r.csv.parts").iterdir()) == parts_before
    # and a plain re-run without --resume/--overwrite does not clobber it either
    code, _, err = run_cli("sweep", *SMALL, "--workers", 1, "-o", out)
    assert code == 2 and "already exists" in err and out.read_bytes() == before


def test_plot_from_results(tmp_path, run_cli):
    out = tmp_path / "r.csv"
    assert run_cli("sweep", *SMALL, "--workers", 1, "-o", out)[0] == 0
    code, _, err = run_cli("plot", out, "-o", tmp_path / "p.png")
    assert code == 0, err
    assert (tmp_path / "p.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    code, _, err = run_cli("plot", tmp_path / "missing.csv")
    assert code == 2 and "not found" in err


def test_grid_file_and_parquet_output(tmp_path, run_cli):
    """A paper-table TOML drives a sweep (one schema); command-line options override it."""
    from importlib import resources

    import pyarrow.parquet as pq

    grid = resources.files("starsmear.experiments").joinpath("table2.toml")
    out = tmp_path / "g.parquet"
    code, _, err = run_cli("sweep", "--grid", grid, "--frames", 2, "--rates", "1,3", "--workers", 1,
                           "--no-progress", "-o", out)
    assert code == 0, err
    t = pq.read_table(out).to_pylist()
    assert [(r["angular_rate_deg_s"], r["exposure_ms"], r["method"]) for r in t] == \
        [(1.0, 86.0, "simple"), (3.0, 86.0, "simple")]
    code, _, err = run_cli("sweep", "--grid", tmp_path / "none.toml", "-o", tmp_path / "x.csv")
    assert code == 2 and "grid file not found" in err
    bad = tmp_path / "bad.toml"
    bad.write_text("rates_deg_s = [1]\nexposures_ms = [50]\nmethods = ['simple']\nwindowz = 3\n")
    code, _, err = run_cli("sweep", "--grid", bad, "-o", tmp_path / "x.csv")
    assert code == 2 and "unknown key" in err and not (tmp_path / "x.csv").exists()
