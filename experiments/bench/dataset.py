"""Section ``dataset`` (opt-in: minutes): ``render --frames N`` on 1 vs 2 workers.

Each configuration is the real command (``starsmear render --frames N [--workers W]``,
:func:`experiments.dataset.render_frames`) in a fresh process, one thread each, timed end to
end (imports, catalog, cluster start, every FITS file and the index), interleaved:

* ``--workers 1``: in this process, no cluster (the default);
* a local Dask cluster of 1 worker (the same code path as 2: Dask's own scaling);
* ``--workers 2``: a local Dask cluster of 2 workers forked from the warm forkserver;
* the machine's ceiling: the job's two halves of frames rendered by two plain processes
  started together (:data:`_HALF`: the in-process command's tasks, no scheduler, no
  transfer): the most any 2-worker run can get from these 2 cores, which share memory
  bandwidth and caches.

Sizes: :attr:`BenchOptions.dataset_frames` (default 200, 1000, 2000; ``--dataset-frames``),
the scene of the ``frames`` section.  A straight-line fit of wall time against frames gives
each configuration's start-up and per-frame cost; with the Dask per-task overhead of a
trivial task, that makes the 10^6-frame estimate.
"""

from __future__ import annotations

import logging
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ..sweep import ONE_THREAD_VARS
from ._common import TIMING_FORMATS, BenchOptions, Table, cost_fits, fs_type, timing_rows
from .frames import ours_command

log = logging.getLogger(__name__)

__all__ = ["run_section", "CONFIGS"]

_ONE_THREAD = {k: "1" for k in ONE_THREAD_VARS}

_CLUSTER1 = """
import sys
from ..dataset import FrameJob, render_frames
job = FrameJob(ra_deg=80.0, dec_deg=30.0, rate_deg_s=(3.0, 0.0, 0.0), exposure_ms=50.0,
               interval_ms=50.0, frames=int(sys.argv[1]), seed=int(sys.argv[2]),
               output=sys.argv[3])
render_frames(job, workers=1, force_cluster=True, progress=False)
"""

#: One half of the job's frames, [first, stop), rendered in this process as the in-process
#: command renders them (its tasks, render_chunk), without the index: the ceiling's two
#: halves are the job's own frames, the same work as the clusters' (the sky's density, and
#: so a frame's cost, changes along the sequence: both halves of frames 0 .. N/2 would
#: measure another job).
_HALF = """
import sys
from dataclasses import asdict
from ..dataset import FrameJob, default_chunk_frames, render_chunk
n, seed, out, first, stop = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3], int(sys.argv[4]), int(sys.argv[5])
job = FrameJob(ra_deg=80.0, dec_deg=30.0, rate_deg_s=(3.0, 0.0, 0.0), exposure_ms=50.0,
               interval_ms=50.0, frames=n, seed=seed, output=out)
Cs = job.attitudes(job.motion(job.make_sensor()))
step = default_chunk_frames(n, 1)
for a in range(first, stop, step):
    b = min(a + step, stop)
    render_chunk(asdict(job), a, b, Cs[a:b])
"""

CONFIGS = (  # (label, workers, local cluster)
    ("`--workers 1`: in-process, no cluster", 1, False),
    ("local Dask cluster, 1 worker", 1, True),
    ("`--workers 2`: local Dask cluster, 2 workers", 2, True),
    ("the machine's ceiling: the two halves in two plain processes at once", 2, False),
)


def _run(frames: int, workers: int, cluster: bool, out: Path, seed: int) -> float:
    env = {**os.environ, **_ONE_THREAD}
    if workers == 2 and not cluster:  # no scheduler at all: what 2 cores give this work
        code = _HALF.replace("from ..", "from starsmear.experiments.")
        halves = [(0, frames // 2), (frames // 2, frames)]
        t0 = time.perf_counter()
        procs = [subprocess.Popen([sys.executable, "-c", code, str(frames), str(seed), str(out),
                                   str(a), str(b)], stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL, env=env) for a, b in halves]
        if any(p.wait() for p in procs):
            raise RuntimeError("a render of the ceiling configuration failed")
        return time.perf_counter() - t0
    if cluster and workers == 1:
        cmd = [sys.executable, "-c", _CLUSTER1.replace("from ..", "from starsmear.experiments."),
               str(frames), str(seed), str(out)]
    else:
        cmd = ours_command(frames, out, seed) + (["--workers", str(workers)] if workers > 1
                                                 else [])
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, env=env)
    return time.perf_counter() - t0  # wall time: the worker processes' CPU is not the point


def run_section(opts: BenchOptions, sensor=None) -> list[Table]:
    from .sweep import task_overhead_s

    sizes = list(opts.dataset_frames)
    repeats = opts.frames_repeats or 1
    med: dict = {}
    tables = []
    with tempfile.TemporaryDirectory() as d:
        for n in sizes:
            times: list[list[float]] = [[] for _ in CONFIGS]
            for r in range(repeats):
                for i, (label, w, cluster) in enumerate(CONFIGS):
                    log.info("dataset: %d frames, repeat %d, %s", n, r + 1, label)
                    out = Path(d) / f"n{n}r{r}c{i}" / "F.fits"
                    out.parent.mkdir()
                    times[i].append(_run(n, w, cluster, out, opts.seed))
                    shutil.rmtree(out.parent)
            m = [statistics.median(t) for t in times]
            med.update({(i, n): v for i, v in enumerate(m)})
            rows = timing_rows(CONFIGS, m, n, [("speed-up, 2 workers vs in-process", 0, 2),
                                              ("speed-up, 2 workers vs 1-worker cluster", 1, 2),
                                              ("the machine's ceiling vs in-process", 0, 3)])
            tables.append(Table(
                title=f"{n} frames (median of {repeats})",
                columns=(f"render --frames {n}", "wall time (s)", "per frame (ms)"),
                rows=rows, formats=TIMING_FORMATS, align="lrr", level=3))
    fits = []
    if len(sizes) > 1:
        fits, rows = cost_fits(CONFIGS, sizes, [[med[(i, n)] for n in sizes]
                                                for i in range(len(CONFIGS))])
        tables.append(Table(
            title="Start-up and per-frame cost (straight-line fit over the sizes)",
            columns=("configuration", "start-up (s)", "per frame (ms)"), rows=rows,
            formats=("", ".2f", ".1f"), align="lrr", level=3,
            notes=(f"marginal speed-up of 2 workers: {fits[0][1] / fits[2][1]:.2f}× against "
                   f"in-process, {fits[1][1] / fits[2][1]:.2f}× against the 1-worker cluster; "
                   f"the machine's own ceiling (two plain processes): "
                   f"{fits[0][1] / fits[3][1]:.2f}×",)))
    log.info("dataset: Dask per-task overhead")
    ovh = task_overhead_s()
    per_frame = fits[0][1] if fits else med[(0, sizes[-1])] / sizes[-1]
    from ..dataset import default_chunk_frames

    chunk = default_chunk_frames(10 ** 6, 100)
    tasks = 1e6 / chunk
    tables.append(Table(title="Overheads and 10^6 frames", columns=(), rows=(), level=3, notes=(
        f"Per frame (one core, end to end): {1e3 * per_frame:.1f} ms. Dask per-task overhead "
        f"(2-process local cluster, trivial task): {1e3 * ovh:.2f} ms, "
        f"{100 * ovh / (per_frame * chunk):.2f} % of a {chunk}-frame task.",
        f"10^6 frames = {tasks:.0f} tasks = {per_frame * 1e6 / 3600:.1f} core-hours "
        f"(+{ovh * tasks / 3600:.2f} h of scheduler time, serial), 2.1 TB of FITS; on 100 "
        f"cores ≈ {per_frame * 1e6 / 100 / 3600:.2f} h if the shared file system keeps up "
        f"({2.1 * 100 / per_frame:.0f} MB/s at 100 cores).")))
    tables.insert(0, Table(title="Datasets: render --frames N on 1 vs 2 workers (fresh "
                                 "processes)", columns=(), rows=(), notes=(
        f"Load average at the end: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (other "
        "work on the machine takes from the second worker first).",
        f"Frames written under {tempfile.gettempdir()} ({fs_type(tempfile.gettempdir())}; "
        "the folder is TMPDIR's): 2,000 frames are ~4 GB of FITS per configuration, and on "
        "a disk the run can be bound by its writes, not by the CPU (TMPDIR=/dev/shm "
        "measures the CPU scaling).",)))
    return tables
