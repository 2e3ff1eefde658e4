"""Benchmark of ``starsmear sweep``: 1 vs 2 local workers, per-frame cost, Dask overhead.

Run by hand (not in CI): ``python -m experiments.bench_sweep [--frames N[,N2,...]]
[--repeats R]``.  Each configuration is the real sweep (``run_sweep``, as ``starsmear
sweep --workers W`` runs it) in a fresh process, so all pay their start-up (imports,
catalog, cluster), timed end to end and interleaved; every process is limited to one
BLAS/OpenMP thread (``OMP_NUM_THREADS=1`` etc.), so that "1 worker" means one core, as a
Dask worker has.  The configurations: in-process; a local cluster of 1 and of 2 workers
forked from the warm forkserver (the default, :func:`experiments.sweep.start_warm_forkserver`);
2 workers spawned cold, as Dask starts them by default.  Prints a Markdown table of
medians and speed-ups per sweep size; with several sizes, a straight-line fit of wall time
against frames gives each configuration's fixed start-up and marginal per-frame cost.
Last, the measured per-task overhead of the Dask cluster, used to extrapolate to 10^6
frames.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from starsmear.experiments.sweep import ONE_THREAD_VARS

_ONE_THREAD = {k: "1" for k in ONE_THREAD_VARS}


_RUN = """
import sys
from starsmear.experiments.grid import Grid
from starsmear.experiments.sweep import run_sweep
g = Grid(rates_deg_s=(1.0, 3.0), exposures_ms=(50.0, 86.0), methods=tuple(sys.argv[1].split(",")),
         frames=int(sys.argv[2]))
run_sweep(g, sys.argv[5], workers=int(sys.argv[3]), chunk_frames=int(sys.argv[4]),
          progress=False, force_cluster=sys.argv[6] == "1", warm_workers=sys.argv[7] == "1")
"""


def _sweep_time(args, workers: int, cluster: bool, warm: bool = True) -> float:
    """Wall time of a sweep in a fresh process (imports, catalog, cluster included)."""
    with tempfile.TemporaryDirectory() as d:
        cmd = [sys.executable, "-c", _RUN, args.methods, str(args.frames), str(workers),
               str(args.chunk_frames), str(Path(d) / "r.csv"), "1" if cluster else "0",
               "1" if warm else "0"]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True, env={**os.environ, **_ONE_THREAD})
        return time.perf_counter() - t0


def _task_overhead_s(n: int = 200) -> float:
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


_CONFIGS = (  # (label, workers, local cluster, warm forkserver)
    ("`--workers 1`: in-process, no cluster", 1, False, True),
    ("local Dask cluster, 1 worker", 1, True, True),
    ("`--workers 2`: local Dask cluster, 2 workers", 2, True, True),
    ("2 workers spawned cold (Dask's default start)", 2, True, False),
)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--frames", default="50",
                   help="frames per condition (4 conditions); a comma list runs several sweep "
                        "sizes and fits start-up + per-frame cost to each configuration")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--chunk-frames", type=int, default=10)
    p.add_argument("--methods", default="simple,traditional,streak,mlfit")
    args = p.parse_args(argv)
    sizes = [int(f) for f in args.frames.split(",")]
    med = {}  # (config index, frames per condition) -> median wall time
    for frames in sizes:
        args.frames = frames
        times: list[list[float]] = [[] for _ in _CONFIGS]
        for _ in range(args.repeats):  # interleaved, so all see the same machine load
            for i, (_, w, cluster, warm) in enumerate(_CONFIGS):
                times[i].append(_sweep_time(args, w, cluster=cluster, warm=warm))
        n_frames = 4 * frames
        m = [statistics.median(t) for t in times]
        med.update({(i, frames): v for i, v in enumerate(m)})
        print(f"| sweep of {n_frames} frames ({args.methods}) | median wall time (s) | per frame (ms) |")
        print("|---|---|---|")
        for (label, *_), v in zip(_CONFIGS, m):
            print(f"| {label} | {v:.2f} | {1e3 * v / n_frames:.1f} |")
        print(f"| speed-up, 2 workers vs 1 worker (Dask scaling) | {m[1] / m[2]:.2f}× | |")
        print(f"| speed-up, 2 workers vs in-process | {m[0] / m[2]:.2f}× | |")
        print(f"| warm forkserver vs cold spawn, 2 workers | {m[3] / m[2]:.2f}× | |")
        print()
    fits = []
    if len(sizes) > 1:
        n = [4 * f for f in sizes]
        print("| configuration | start-up (s) | per frame (ms) |")
        print("|---|---|---|")
        for i, (label, *_) in enumerate(_CONFIGS):
            slope, icpt = statistics.linear_regression(n, [med[(i, f)] for f in sizes])
            fits.append((icpt, slope))
            print(f"| {label} | {icpt:.2f} | {1e3 * slope:.1f} |")
        print(f"\nmarginal speed-up of the second worker: {fits[1][1] / fits[2][1]:.2f}×\n")
    ovh = _task_overhead_s()
    per_frame = fits[0][1] if fits else med[(0, sizes[-1])] / (4 * sizes[-1])
    tasks_1e6 = 1e6 / args.chunk_frames
    print(f"Dask per-task overhead (2-process local cluster, trivial task): {1e3 * ovh:.2f} ms; "
          f"a task of {args.chunk_frames} frames costs {1e3 * per_frame * args.chunk_frames:.0f} ms "
          f"of compute, so overhead is {100 * ovh / (per_frame * args.chunk_frames):.2f} % of it.")
    print(f"10^6 frames = {tasks_1e6:.0f} tasks = {per_frame * 1e6 / 3600:.0f} core-hours "
          f"(+{ovh * tasks_1e6 / 3600:.2f} h of scheduler overhead, serial at the scheduler); on "
          f"100 cores ≈ {per_frame * 1e6 / 100 / 3600:.1f} h.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
