"""Section ``sweep`` (opt-in: minutes): ``starsmear sweep`` with 1 vs 2 local workers.

Each configuration is the real sweep (:func:`experiments.sweep.run_sweep`, as ``starsmear
sweep --workers W`` runs it, which runs every frame through
:func:`experiments.runner.grid_pipeline`) in a fresh process, so all pay their start-up
(imports, catalog, cluster), timed end to end and interleaved; every process is limited to
one BLAS/OpenMP thread (``OMP_NUM_THREADS=1`` etc.), so that "1 worker" means one core, as
a Dask worker has.  The configurations: in-process; a local cluster of 1 and of 2 workers
forked from the warm forkserver (the default,
:func:`experiments.sweep.start_warm_forkserver`); 2 workers spawned cold, as Dask starts
them by default.  A table of medians and speed-ups per sweep size (4 conditions: 1 and
3 deg/s x 50 and 86 ms); with several sizes, a straight-line fit of wall time against
frames gives each configuration's fixed start-up and marginal per-frame cost.  Last, the
measured per-task overhead of the Dask cluster, used to extrapolate to 10^6 frames.
"""

from __future__ import annotations

import logging
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ..sweep import ONE_THREAD_VARS
from ._common import TIMING_FORMATS, BenchOptions, Table, cost_fits, timing_rows

log = logging.getLogger(__name__)

__all__ = ["run_section", "sweep_time", "task_overhead_s", "CONFIGS"]

_ONE_THREAD = {k: "1" for k in ONE_THREAD_VARS}
N_CONDITIONS = 4

_RUN = """
import sys
from ..grid import Grid
from ..sweep import run_sweep
g = Grid(rates_deg_s=(1.0, 3.0), exposures_ms=(50.0, 86.0), methods=tuple(sys.argv[1].split(",")),
         frames=int(sys.argv[2]))
run_sweep(g, sys.argv[5], workers=int(sys.argv[3]), chunk_frames=int(sys.argv[4]),
          progress=False, force_cluster=sys.argv[6] == "1", warm_workers=sys.argv[7] == "1")
"""

CONFIGS = (  # (label, workers, local cluster, warm forkserver)
    ("`--workers 1`: in-process, no cluster", 1, False, True),
    ("local Dask cluster, 1 worker", 1, True, True),
    ("`--workers 2`: local Dask cluster, 2 workers", 2, True, True),
    ("2 workers spawned cold (Dask's default start)", 2, True, False),
)


def sweep_time(*, methods, frames: int, workers: int, chunk_frames: int, cluster: bool,
               warm: bool = True) -> float:
    """Wall time (s) of a sweep in a fresh process (imports, catalog, cluster included)."""
    with tempfile.TemporaryDirectory() as d:
        cmd = [sys.executable, "-c", _RUN, ",".join(methods), str(frames), str(workers),
               str(chunk_frames), str(Path(d) / "r.csv"), "1" if cluster else "0",
               "1" if warm else "0"]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True, env={**os.environ, **_ONE_THREAD})
        return time.perf_counter() - t0


def task_overhead_s(n: int = 200) -> float:
    """Round-trip time of a trivial task on a 2-process local cluster (median of batches)."""
    from dask.distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                           dashboard_address=None, worker_dashboard_address=None,
                           silence_logs=40)
    client = Client(cluster)
    try:
        client.submit(sum, [1], pure=False).result()  # warm up
        times = []
        for _ in range(3):
            t0 = time.perf_counter()
            futs = [client.submit(sum, [i], pure=False) for i in range(n)]
            client.gather(futs)
            times.append((time.perf_counter() - t0) / n)
        return statistics.median(times)
    finally:
        client.close()
        cluster.close()


def run_section(opts: BenchOptions, sensor=None) -> list[Table]:
    sizes = list(opts.sweep_frames)
    repeats = opts.sweep_repeats or (1 if opts.quick else 3)
    methods, chunk = tuple(opts.sweep_methods), int(opts.sweep_chunk_frames)
    med = {}  # (config index, frames per condition) -> median wall time
    tables = []
    for frames in sizes:
        times: list[list[float]] = [[] for _ in CONFIGS]
        for r in range(repeats):  # interleaved, so all see the same machine load
            for i, (label, w, cluster, warm) in enumerate(CONFIGS):
                log.info("sweep: %d frames, repeat %d, %s", frames, r + 1, label)
                times[i].append(sweep_time(methods=methods, frames=frames, workers=w,
                                           chunk_frames=chunk, cluster=cluster, warm=warm))
        n_frames = N_CONDITIONS * frames
        m = [statistics.median(t) for t in times]
        med.update({(i, frames): v for i, v in enumerate(m)})
        rows = timing_rows(CONFIGS, m, n_frames,
                           [("speed-up, 2 workers vs 1 worker (Dask scaling)", 1, 2),
                            ("speed-up, 2 workers vs in-process", 0, 2),
                            ("warm forkserver vs cold spawn, 2 workers", 3, 2)])
        tables.append(Table(
            title=f"Sweep of {n_frames} frames ({','.join(methods)}; median of {repeats})",
            columns=(f"sweep of {n_frames} frames", "median wall time (s)", "per frame (ms)"),
            rows=rows, formats=TIMING_FORMATS, align="lrr", level=3))
    fits = []
    if len(sizes) > 1:
        n = [N_CONDITIONS * f for f in sizes]
        fits, rows = cost_fits(CONFIGS, n, [[med[(i, f)] for f in sizes]
                                            for i in range(len(CONFIGS))])
        tables.append(Table(
            title="Start-up and per-frame cost (straight-line fit over the sweep sizes)",
            columns=("configuration", "start-up (s)", "per frame (ms)"), rows=rows,
            formats=("", ".2f", ".1f"), align="lrr", level=3,
            notes=(f"marginal speed-up of the second worker: {fits[1][1] / fits[2][1]:.2f}×",)))
    log.info("sweep: Dask per-task overhead")
    ovh = task_overhead_s()
    per_frame = fits[0][1] if fits else med[(0, sizes[-1])] / (N_CONDITIONS * sizes[-1])
    tasks_1e6 = 1e6 / chunk
    tables.append(Table(title="Dask overhead", columns=(), rows=(), level=3, notes=(
        f"Dask per-task overhead (2-process local cluster, trivial task): {1e3 * ovh:.2f} ms; "
        f"a task of {chunk} frames costs {1e3 * per_frame * chunk:.0f} ms of compute, so "
        f"overhead is {100 * ovh / (per_frame * chunk):.2f} % of it.",
        f"10^6 frames = {tasks_1e6:.0f} tasks = {per_frame * 1e6 / 3600:.0f} core-hours "
        f"(+{ovh * tasks_1e6 / 3600:.2f} h of scheduler overhead, serial at the scheduler); on "
        f"100 cores ≈ {per_frame * 1e6 / 100 / 3600:.1f} h.")))
    tables.insert(0, Table(title="Sweep scaling: 1 vs 2 local workers (fresh processes)",
                           columns=(), rows=()))
    return tables
