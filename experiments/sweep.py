"""Run a grid: tasks of (condition, frame chunk), locally or on Dask, resumable.

Layout of a results path ``R`` (``.csv`` or ``.parquet``):

* ``R`` - one row per (condition, method), written atomically at the end;
* ``R.parts/manifest.json`` - the grid, its fingerprint and the task list;
* ``R.parts/<task>.json`` - the per-frame records of one finished task,
  written (atomically) as soon as the task finishes.

Every frame's randomness is derived from the grid seed, the condition and the
frame index (:func:`experiments.grid.condition_seed`), so a result does not
depend on the number of workers, the chunking or the order of completion.
``resume=True`` reuses the finished parts and computes only the missing
tasks; the final file then equals that of an uninterrupted run (all columns
but the wall-time measurement ``time_100_frames_s``).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

from starsmear.core.errors import StarsmearError
from starsmear.experiments.grid import Grid
from starsmear.experiments.progress import Progress

__all__ = ["run_sweep", "read_records", "parts_dir", "tasks_of"]

log = logging.getLogger(__name__)

MANIFEST_VERSION = 1


def parts_dir(results: Path) -> Path:
    return results.with_name(results.name + ".parts")


def tasks_of(grid: Grid, chunk_frames: int) -> list[tuple[int, int, int]]:
    """(condition index, first frame, stop frame) of every task."""
    out = []
    for ci in range(len(grid.conditions())):
        for start in range(0, grid.frames, chunk_frames):
            out.append((ci, start, min(start + chunk_frames, grid.frames)))
    return out


def _task_name(task) -> str:
    ci, a, b = task
    return f"c{ci:04d}_f{a:06d}-{b:06d}"


def _write_json_atomic(path: Path, obj) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(obj, fh, sort_keys=True)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _prepare(grid: Grid, results: Path, *, resume: bool, overwrite: bool,
             chunk_frames: int) -> tuple[Path, list]:
    pdir = parts_dir(results)
    manifest = {"version": MANIFEST_VERSION, "fingerprint": grid.fingerprint(),
                "grid": asdict(grid), "chunk_frames": chunk_frames}
    mpath = pdir / "manifest.json"
    if resume:
        if not mpath.exists():
            if results.exists():
                raise StarsmearError(f"{results} has no {pdir.name}/manifest.json to resume from")
            raise StarsmearError(f"nothing to resume: {pdir} does not exist")
        try:
            old = json.loads(mpath.read_text())
        except (OSError, ValueError):
            raise StarsmearError(f"{mpath} is unreadable; cannot resume") from None
        if old.get("fingerprint") != manifest["fingerprint"]:
            raise StarsmearError(f"{results} was written by a different grid; refusing to resume "
                                 "(nothing was changed)")
        chunk_frames = int(old.get("chunk_frames", chunk_frames))
    else:
        if (results.exists() or pdir.exists()) and not overwrite:
            raise StarsmearError(f"{results} already exists; use --resume to continue it or "
                                 "--overwrite to start again")
        if pdir.exists():
            shutil.rmtree(pdir)
        results.unlink(missing_ok=True)
        pdir.mkdir(parents=True)
        manifest["chunk_frames"] = chunk_frames
        _write_json_atomic(mpath, manifest)
    tasks = tasks_of(grid, chunk_frames)
    return pdir, tasks


_WARM_MODULE = "starsmear.experiments.worker_warmup"
ONE_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


def start_warm_forkserver() -> bool:
    """Start the forkserver that the local workers are forked from, warm.

    The server imports :mod:`experiments.worker_warmup` (everything a task
    needs, plus one frame through every method) while this process goes on
    with its own start-up; every local worker is then forked from it ready to
    work.  It gets one BLAS/OpenMP/numba thread, as Dask gives a spawned
    worker.  Returns False where the platform has no forkserver (the workers
    are then spawned, as Dask does by default).  A server that is already
    running is kept.
    """
    import multiprocessing
    from multiprocessing import forkserver

    if "forkserver" not in multiprocessing.get_all_start_methods():
        return False
    multiprocessing.get_context("forkserver").set_forkserver_preload([_WARM_MODULE])
    saved = {k: os.environ.get(k) for k in ONE_THREAD_VARS}
    os.environ.update({k: "1" for k in ONE_THREAD_VARS})
    try:
        forkserver.ensure_running()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return True


def _client(workers: int | None, scheduler: str | None):
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:  # pragma: no cover - a dependency
        raise StarsmearError("dask[distributed] is not installed") from None
    # distributed sets its loggers to INFO on import; keep the CLI quiet unless -v
    level = logging.getLogger().getEffectiveLevel()
    for name in ("distributed", "distributed.scheduler", "distributed.worker", "distributed.nanny"):
        logging.getLogger(name).setLevel(max(level, logging.WARNING))
    if scheduler:
        try:
            return Client(scheduler, timeout="5s"), None
        except (OSError, TimeoutError) as exc:
            raise StarsmearError(f"cannot reach the Dask scheduler at {scheduler}: "
                                 f"{str(exc).splitlines()[0]}") from None
        except ValueError as exc:
            raise StarsmearError(f"bad scheduler address {scheduler!r}: {exc}") from None
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           dashboard_address=None, worker_dashboard_address=None,
                           silence_logs=max(level, logging.WARNING))
    return Client(cluster), cluster


def run_sweep(grid: Grid, results: str | os.PathLike, *, workers: int | None = None,
              scheduler: str | None = None, resume: bool = False, overwrite: bool = False,
              chunk_frames: int = 10, progress: bool | None = None, label: str = "sweep",
              force_cluster: bool = False, warm_workers: bool = True) -> Path:
    """Run every task of ``grid`` and write the results file.

    Parameters
    ----------
    workers : int, optional
        Local worker processes (default: the machine's cores).  ``1`` runs in
        this process without a cluster.
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://host:port``).
    resume : bool
        Continue an interrupted run of the same grid.
    chunk_frames : int
        Frames per task.
    force_cluster : bool
        Use a local Dask cluster even for one worker (benchmarks of the scaling).
    warm_workers : bool
        Fork the local workers from a warm forkserver (:func:`start_warm_forkserver`);
        False spawns them as Dask does by default (benchmarks of what that costs).
    """
    results = Path(results)
    if results.suffix.lower() not in (".csv", ".parquet"):
        raise StarsmearError(f"results file must end in .csv or .parquet, got {results.name}")
    if not results.parent.exists():
        raise StarsmearError(f"output folder does not exist: {results.parent}")
    if workers is not None and workers < 1:
        raise StarsmearError("--workers must be at least 1")
    pdir, tasks = _prepare(grid, results, resume=resume, overwrite=overwrite,
                           chunk_frames=chunk_frames)
    missing = [t for t in tasks if not (pdir / f"{_task_name(t)}.json").exists()]
    log.info("%d tasks, %d to run", len(tasks), len(missing))
    in_process = not force_cluster and scheduler is None and (workers or os.cpu_count() or 1) == 1
    # local workers are forked from a warm forkserver, started now so that its imports
    # overlap ours (experiments/worker_warmup.py); Dask's default is to spawn them cold
    start_method = "spawn"
    if missing and warm_workers and not in_process and scheduler is None and start_warm_forkserver():
        start_method = "forkserver"
    from starsmear.experiments.runner import run_chunk, write_results

    gmap = asdict(grid)
    bar = Progress(len(tasks), label, done=len(tasks) - len(missing),
                   force=bool(progress))
    if progress is False:
        bar.enabled = False
    t0 = time.monotonic()
    with bar:
        if missing and in_process:
            for t in missing:
                records = run_chunk(gmap, *t)
                _write_json_atomic(pdir / f"{_task_name(t)}.json", records)
                bar.advance()
        elif missing:
            _run_on_dask(grid, gmap, missing, pdir, bar, workers=workers, scheduler=scheduler,
                         start_method=start_method)
    log.info("tasks finished in %.1f s", time.monotonic() - t0)
    write_results(grid, read_records(results), results)
    return results


def _run_on_dask(grid: Grid, gmap: dict, missing: list, pdir: Path, bar: Progress, *,
                 workers: int | None, scheduler: str | None, start_method: str) -> None:
    import dask
    from dask.distributed import as_completed

    from starsmear.experiments.runner import run_chunk

    # the method is read whenever a nanny starts a worker process, also when it restarts a lost one
    with dask.config.set({"distributed.worker.multiprocessing-method": start_method}):
        client, cluster = _client(workers, scheduler)
        # heaviest first (the longest streaks: rate x exposure), so the last tasks
        # to finish are short ones and the workers stay busy; results do not depend on it
        conds = grid.conditions()
        missing = sorted(missing, key=lambda t: -conds[t[0]].rate_deg_s * conds[t[0]].exposure_ms)
        try:
            futures = {client.submit(run_chunk, gmap, *t, key=f"{grid.fingerprint()}-{_task_name(t)}",
                                     retries=2, pure=False): t for t in missing}
            for fut in as_completed(futures):
                t = futures[fut]
                _write_json_atomic(pdir / f"{_task_name(t)}.json", fut.result())
                bar.advance()
        finally:
            client.close()
            if cluster is not None:
                cluster.close()


def read_records(results: str | os.PathLike) -> list[dict]:
    """The per-frame records of a finished sweep, in task order (from ``RESULTS.parts/``)."""
    pdir = parts_dir(Path(results))
    manifest = json.loads((pdir / "manifest.json").read_text())
    grid = Grid(**manifest["grid"])
    records = []
    for t in tasks_of(grid, int(manifest["chunk_frames"])):
        records.extend(json.loads((pdir / f"{_task_name(t)}.json").read_text()))
    return records
