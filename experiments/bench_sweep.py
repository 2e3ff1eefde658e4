"""Benchmark of ``starsmear sweep``: 1 vs 2 local workers, per-frame cost, Dask overhead.

Run by hand (not in CI): ``python -m experiments.bench_sweep [--frames N] [--repeats R]``.
Each configuration is the real command (``starsmear sweep --workers W``) in a fresh
process, so both pay their start-up (imports, catalog, cluster), timed end to end and
interleaved; every process is limited to one BLAS/OpenMP thread (``OMP_NUM_THREADS=1``
etc.), so that "1 worker" means one core, as a Dask worker has.  Prints a Markdown table
of medians and the speed-up, and the measured per-task overhead of the Dask cluster used
to extrapolate to 10^6 frames.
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

_ONE_THREAD = {k: "1" for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}


_RUN = """
import sys
from experiments.grid import Grid
from experiments.sweep import run_sweep
g = Grid(rates_deg_s=(1.0, 3.0), exposures_ms=(50.0, 86.0), methods=tuple(sys.argv[1].split(",")),
         frames=int(sys.argv[2]))
run_sweep(g, sys.argv[5], workers=int(sys.argv[3]), chunk_frames=int(sys.argv[4]),
          progress=False, force_cluster=sys.argv[6] == "1")
"""


def _sweep_time(args, workers: int, cluster: bool) -> float:
    """Wall time of a sweep in a fresh process (imports, catalog, cluster included)."""
    with tempfile.TemporaryDirectory() as d:
        cmd = [sys.executable, "-c", _RUN, args.methods, str(args.frames), str(workers),
               str(args.chunk_frames), str(Path(d) / "r.csv"), "1" if cluster else "0"]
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


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--frames", type=int, default=50, help="frames per condition (4 conditions)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--chunk-frames", type=int, default=10)
    p.add_argument("--methods", default="simple,traditional,streak,mlfit")
    args = p.parse_args(argv)
    n_frames = 4 * args.frames
    t0, t1, t2 = [], [], []
    for _ in range(args.repeats):  # interleaved, so all see the same machine load
        t0.append(_sweep_time(args, 1, cluster=False))
        t1.append(_sweep_time(args, 1, cluster=True))
        t2.append(_sweep_time(args, 2, cluster=True))
    m0, m1, m2 = statistics.median(t0), statistics.median(t1), statistics.median(t2)
    ovh = _task_overhead_s()
    per_frame = m0 / n_frames
    tasks_1e6 = 1e6 / args.chunk_frames
    print(f"| sweep of {n_frames} frames ({args.methods}) | median wall time (s) | per frame (ms) |")
    print("|---|---|---|")
    print(f"| `--workers 1`: in-process, no cluster | {m0:.2f} | {1e3 * m0 / n_frames:.1f} |")
    print(f"| local Dask cluster, 1 worker | {m1:.2f} | {1e3 * m1 / n_frames:.1f} |")
    print(f"| `--workers 2`: local Dask cluster, 2 workers | {m2:.2f} | {1e3 * m2 / n_frames:.1f} |")
    print(f"| speed-up, 2 workers vs 1 worker (Dask scaling) | {m1 / m2:.2f}× | |")
    print(f"| speed-up, 2 workers vs in-process | {m0 / m2:.2f}× | |")
    print()
    print(f"Dask per-task overhead (2-process local cluster, trivial task): {1e3 * ovh:.2f} ms; "
          f"a task of {args.chunk_frames} frames costs {1e3 * per_frame * args.chunk_frames:.0f} ms "
          f"of compute, so overhead is {100 * ovh / (per_frame * args.chunk_frames):.2f} % of it.")
    print(f"10^6 frames = {tasks_1e6:.0f} tasks = {per_frame * 1e6 / 3600:.0f} core-hours "
          f"(+{ovh * tasks_1e6 / 3600:.2f} h of scheduler overhead, serial at the scheduler); on "
          f"100 cores ≈ {per_frame * 1e6 / 100 / 3600:.1f} h.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
