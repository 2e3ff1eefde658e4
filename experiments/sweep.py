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

import contextlib
import json
import logging
import math
import os
import shutil
import signal
import time
from contextlib import contextmanager
from dataclasses import asdict
from pathlib import Path

from ..core.errors import Interrupted, StarsmearError
from ..core.files import WriteError, os_error, write_json
from ..core.validate import MAX_RECORDS, MAX_TASKS, whole
from .grid import Grid
from .progress import Progress

__all__ = ["run_sweep", "read_records", "parts_dir", "tasks_of", "check_size", "run_task_list",
           "prepare_parts", "LostCluster"]

log = logging.getLogger(__name__)

MANIFEST_VERSION = 1


def parts_dir(results: Path) -> Path:
    return results.with_name(results.name + ".parts")


def tasks_of(grid: Grid, chunk_frames: int) -> list[tuple[int, int, int]]:
    """(condition index, first frame, stop frame) of every task (of a loop grid: one
    sequence each)."""
    if grid.loop:
        chunk_frames = grid.sequence_frames
    out = []
    for ci in range(len(grid.conditions())):
        for start in range(0, grid.frames, chunk_frames):
            out.append((ci, start, min(start + chunk_frames, grid.frames)))
    return out


def _task_name(task) -> str:
    ci, a, b = task
    return f"c{ci:04d}_f{a:06d}-{b:06d}"


def _part_ok(path: Path) -> bool:
    """A finished part: a readable JSON list (a torn or corrupt file is recomputed)."""
    try:
        return isinstance(json.loads(path.read_text()), list)
    except (OSError, ValueError, UnicodeDecodeError):
        return False


def _prepare(grid: Grid, results: Path, *, resume: bool, overwrite: bool,
             chunk_frames: int) -> tuple[Path, list, bool]:
    """The parts folder, the task list, and whether this call created the folder."""
    manifest = {"version": MANIFEST_VERSION, "fingerprint": grid.fingerprint(),
                "grid": asdict(grid), "chunk_frames": chunk_frames}
    pdir, old, created = prepare_parts(results, manifest, resume=resume, overwrite=overwrite,
                                       what="grid")
    if old is not None:
        chunk_frames = int(old.get("chunk_frames", chunk_frames))
        _check_task_count(grid, chunk_frames)
    return pdir, tasks_of(grid, chunk_frames), created


def prepare_parts(results: Path, manifest: dict, *, resume: bool, overwrite: bool,
                  what: str, resume_opt: str = "`resume`",
                  overwrite_opt: str = "`overwrite`") -> tuple[Path, dict | None, bool]:
    """The parts folder of ``results`` with its manifest: (folder, the manifest resumed
    from or None, whether this call created the folder).

    Resuming needs a manifest of the same ``fingerprint``; a fresh run refuses an existing
    result or unfinished run unless ``overwrite`` (then the old parts are removed; the old
    result stays until the new one replaces it).
    """
    pdir = parts_dir(results)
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
            raise StarsmearError(f"{results} was written by a different {what}; refusing to "
                                 "resume (nothing was changed)")
        # a run killed while it wrote a part leaves that part's temporary file
        # (core.files.atomic_write); the part itself is missing and will be recomputed
        for stale in pdir.glob(".*.tmp"):
            stale.unlink(missing_ok=True)
        return pdir, old, False
    if not overwrite:
        if results.exists():
            raise StarsmearError(f"{results} already exists; use {resume_opt} to continue it or "
                                 f"{overwrite_opt} to start again")
        if pdir.exists():
            raise StarsmearError(f"an unfinished run of {results} is in {pdir}; use {resume_opt} "
                                 f"to continue it or {overwrite_opt} to start again")
    if pdir.exists():
        if not pdir.is_dir():
            raise StarsmearError(f"{pdir} is in the way (not a folder)")
        shutil.rmtree(pdir)
    try:
        pdir.mkdir()
    except OSError as exc:
        raise os_error(exc, pdir, action="create") from None
    try:
        write_json(mpath, manifest)
    except BaseException:
        shutil.rmtree(pdir, ignore_errors=True)
        raise
    return pdir, None, True


def check_size(grid: Grid, chunk_frames: int = 10) -> None:
    """Refuse a sweep whose task list or per-frame records would not fit in memory."""
    records = len(grid.conditions()) * grid.frames * len(grid.methods)
    if records > MAX_RECORDS:
        raise StarsmearError(
            f"the sweep would hold {records} per-frame records ({len(grid.conditions())} "
            f"conditions x {grid.frames} frames x {len(grid.methods)} methods), more than the "
            f"{MAX_RECORDS} that are summarised in memory; use fewer frames or conditions")
    _check_task_count(grid, chunk_frames)


def _check_task_count(grid: Grid, chunk_frames: int) -> None:
    if grid.loop:
        chunk_frames = grid.sequence_frames
    n = len(grid.conditions()) * math.ceil(grid.frames / chunk_frames)
    if n > MAX_TASKS:
        raise StarsmearError(f"the sweep would be {n} tasks ({len(grid.conditions())} conditions x "
                             f"{grid.frames} frames / `chunk_frames` {chunk_frames}); at most "
                             f"{MAX_TASKS}: use fewer frames or a larger `chunk_frames`")


_WARM_MODULE = "starsmear.experiments.worker_warmup"
ONE_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")

#: The environment of local worker processes beyond one thread each.  A Dask task runs in
#: the worker's thread pool, and glibc gives that thread its own malloc arena, made of
#: heaps of at most 64 MiB that are unmapped as soon as they are empty: a frame's 8 MiB
#: temporaries were then mapped again page by page, 2,400-6,700 page faults and 10-60 %
#: more CPU per frame than in a plain process (measured with ``getrusage`` around
#: ``render_chunk``, the 2 x 2 runs varying with which arena the thread got).  One arena
#: (the main heap, whose thresholds :func:`experiments.runner._tune_allocator` raises)
#: removes them; glibc reads it when a process starts, so it is set for the forkserver and
#: for spawned workers.
WORKER_ENVIRON = {"MALLOC_ARENA_MAX": "1"}


#: Dask settings of a local cluster (its nannies pass them to their workers).  Each worker
#: runs the task in a thread beside its event loop, which by default wakes every 10 ms for
#: the statistical profiler and every 20 ms for the tick, plus the memory and system
#: monitors: ~220 context switches a second per worker, each taking the GIL from the
#: task.  With these (no profiler: no dashboard shows it; the tick and the monitors
#: 2-5 s and 1 s), 2 workers of ``render --frames 2000`` switched 16-19 times a second,
#: and took 21.7-22.0 s against 23.3-26.1 s (41.3-41.9 CPU-s against 44.4-50.2; three
#: runs each, alternating).  A remote scheduler's workers keep their own settings.
QUIET_LOCAL_CLUSTER = {"distributed.worker.profile.enabled": False,
                       "distributed.admin.tick.interval": "2s",
                       "distributed.admin.system-monitor.interval": "5s",
                       "distributed.worker.memory.monitor-interval": "1s"}


def start_warm_forkserver(warm: str = "all") -> bool:
    """Start the forkserver that the local workers are forked from, warm.

    The server imports :mod:`experiments.worker_warmup` (everything a task
    needs, plus one frame through every method; ``warm="render"``: the whole-frame
    renderer only, for ``render --frames``) while this process goes on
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
    saved = {k: os.environ.get(k) for k in (*ONE_THREAD_VARS, *WORKER_ENVIRON, "STARSMEAR_WARM")}
    os.environ.update({k: "1" for k in ONE_THREAD_VARS})
    os.environ.update(WORKER_ENVIRON)
    os.environ["STARSMEAR_WARM"] = warm
    try:
        with _sigint_ignored():  # the server, and every worker forked from it, ignores Ctrl-C
            forkserver.ensure_running()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return True


@contextmanager
def _sigint_ignored():
    """Start child processes with SIGINT ignored (Python keeps an inherited SIG_IGN).

    Ctrl-C reaches the whole process group; the workers must not die of it with a page of
    tracebacks each: this process catches it and closes the cluster, which stops them.
    (A Ctrl-C within this short window is lost.)
    """
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def dask_log_level() -> int:
    """Dask's own loggers: shown with ``-v`` (INFO on the root logger), silent otherwise.

    Dask logs a lost worker, a closing scheduler or a heartbeat after shutdown as
    ERROR with tracebacks; what the user needs is the one line the CLI prints.
    """
    return logging.INFO if logging.getLogger().getEffectiveLevel() <= logging.INFO \
        else logging.CRITICAL + 10


_DASK_LOGGERS = ("distributed", "distributed.scheduler", "distributed.worker",
                 "distributed.nanny", "distributed.client", "distributed.core",
                 "distributed.comm", "distributed.batched", "tornado", "asyncio")


def _quiet_dask() -> int:
    level = dask_log_level()
    for name in _DASK_LOGGERS:
        logging.getLogger(name).setLevel(level)
    return level


def _client(workers: int | None, scheduler: str | None, *, spawned: bool = True):
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:  # pragma: no cover - a dependency
        raise StarsmearError("dask[distributed] is not installed") from None
    level = _quiet_dask()  # distributed sets its loggers to INFO on import
    if scheduler:
        try:
            return Client(scheduler, timeout="5s"), None
        except (OSError, TimeoutError) as exc:
            raise StarsmearError(f"cannot reach the Dask scheduler at {scheduler}: "
                                 f"{str(exc).splitlines()[0]}") from None
        except ValueError as exc:
            raise StarsmearError(f"bad scheduler address {scheduler!r}: {exc}") from None
    # spawned workers inherit an ignored SIGINT; forked ones have it from the forkserver
    with _sigint_ignored() if spawned else contextlib.nullcontext():
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None, worker_dashboard_address=None,
                               silence_logs=level)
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
    from .results_io import check_results_path

    results = Path(results)
    if resume and overwrite:
        raise StarsmearError("`resume` and `overwrite` contradict each other: `resume` "
                             "continues the run, `overwrite` starts it again")
    check_results_path(results)
    if workers is not None:
        whole("`workers`", workers, minimum=1)
    whole("`chunk_frames`", chunk_frames, minimum=1)
    check_size(grid, chunk_frames)
    pdir, tasks, created = _prepare(grid, results, resume=resume, overwrite=overwrite,
                                    chunk_frames=chunk_frames)
    with resumable(pdir, created, "c*.json", resume_opt="`resume`", kept="finished tasks"):
        _run_tasks(grid, results, pdir, tasks, workers=workers, scheduler=scheduler,
                   progress=progress, label=label, force_cluster=force_cluster,
                   warm_workers=warm_workers)
        write_results_file(grid, results)
    return results


@contextmanager
def resumable(pdir: Path, created: bool, parts_glob: str, *, resume_opt: str, kept: str):
    """Around a run of tasks whose parts go to ``pdir``: on any failure, a ``pdir`` this run
    created and that holds no finished part (``parts_glob``) is removed (nothing to resume:
    nothing left behind); with parts kept, Ctrl-C and a lost cluster or a failed write end
    in one line that says to rerun with ``resume_opt``."""
    try:
        yield
    except BaseException as exc:
        has_parts = any(pdir.glob(parts_glob))
        if created and not has_parts:
            shutil.rmtree(pdir, ignore_errors=True)
        if isinstance(exc, KeyboardInterrupt) and has_parts:
            raise Interrupted(f"rerun with {resume_opt} to continue ({pdir.name}/ keeps the "
                              f"{kept})") from None
        if isinstance(exc, LostCluster | WriteError) and has_parts:
            raise StarsmearError(f"{exc}; rerun with {resume_opt} to continue") from None
        raise


class LostCluster(StarsmearError):
    """The Dask scheduler or its workers went away mid-sweep."""


def write_results_file(grid: Grid, results: Path) -> None:
    from .runner import write_results

    write_results(grid, read_records(results), results)


def _run_tasks(grid: Grid, results: Path, pdir: Path, tasks: list, *, workers, scheduler,
               progress, label, force_cluster, warm_workers) -> None:
    from .runner import run_chunk

    gmap = asdict(grid)
    conds = grid.conditions()
    # heaviest first (the longest streaks: rate x exposure), so the last tasks
    # to finish are short ones and the workers stay busy; results do not depend on it
    run_task_list(run_chunk, tasks, pdir, args_of=lambda t: (gmap, *t), name_of=_task_name,
                  key_prefix=grid.fingerprint(),
                  weight=lambda t: conds[t[0]].rate_deg_s * conds[t[0]].exposure_ms,
                  workers=workers, scheduler=scheduler, progress=progress, label=label,
                  force_cluster=force_cluster, warm_workers=warm_workers)


def run_task_list(func, tasks: list, pdir: Path, *, args_of, name_of, key_prefix: str,
                  weight=None, workers: int | None, scheduler: str | None, progress, label: str,
                  force_cluster: bool = False, warm_workers: bool = True,
                  warm: str = "all") -> None:
    """Run ``func(*args_of(task))`` for every task without a finished part, locally or on
    Dask, writing each result (a JSON list) atomically to ``pdir/<name_of(task)>.json`` as
    soon as it arrives (the resumable machinery of sweeps, shared with ``render --frames``).

    ``weight(task)`` orders the Dask submissions (heaviest first); one worker (and no
    ``force_cluster`` or scheduler) runs in this process.
    """
    missing = []
    for t in tasks:
        part = pdir / f"{name_of(t)}.json"
        if part.exists() and not _part_ok(part):
            log.warning("part %s is corrupt; recomputing it", part)
            part.unlink()
        if not part.exists():
            missing.append(t)
    log.info("%d tasks, %d to run", len(tasks), len(missing))
    in_process = not force_cluster and scheduler is None and (workers or os.cpu_count() or 1) == 1
    # local workers are forked from a warm forkserver, started now so that its imports
    # overlap ours (experiments/worker_warmup.py); Dask's default is to spawn them cold
    start_method = "spawn"
    if (missing and warm_workers and not in_process and scheduler is None
            and start_warm_forkserver(warm)):
        start_method = "forkserver"
    bar = Progress(len(tasks), label, done=len(tasks) - len(missing),
                   force=bool(progress))
    if progress is False:
        bar.enabled = False
    t0 = time.monotonic()
    with bar:
        if missing and in_process:
            for t in missing:
                records = func(*args_of(t))
                write_json(pdir / f"{name_of(t)}.json", records)
                bar.advance()
        elif missing:
            if weight is not None:
                missing = sorted(missing, key=lambda t: -weight(t))
            _run_on_dask(func, missing, pdir, bar, args_of=args_of, name_of=name_of,
                         key_prefix=key_prefix, workers=workers, scheduler=scheduler,
                         start_method=start_method)
    log.info("tasks finished in %.1f s", time.monotonic() - t0)


def _run_on_dask(func, missing: list, pdir: Path, bar: Progress, *, args_of, name_of,
                 key_prefix: str, workers: int | None, scheduler: str | None,
                 start_method: str) -> None:
    import dask
    from dask.distributed import as_completed

    # the method is read whenever a nanny starts a worker process, also when it restarts a lost one
    with dask.config.set({"distributed.worker.multiprocessing-method": start_method,
                          **{f"distributed.nanny.pre-spawn-environ.{k}": v
                             for k, v in WORKER_ENVIRON.items()},
                          **(QUIET_LOCAL_CLUSTER if scheduler is None else {})}):
        client, cluster = _client(workers, scheduler, spawned=start_method == "spawn")
        try:
            futures = {client.submit(func, *args_of(t), key=f"{key_prefix}-{name_of(t)}",
                                     retries=2, pure=False): t for t in missing}
            for fut in as_completed(futures):
                t = futures[fut]
                try:
                    records = fut.result()
                except _lost_errors() as exc:
                    raise LostCluster(_lost_message(exc, scheduler)) from None
                write_json(pdir / f"{name_of(t)}.json", records)
                bar.advance()
        except _lost_errors() as exc:
            raise LostCluster(_lost_message(exc, scheduler)) from None
        finally:
            _close_quietly(client, cluster)


def _lost_errors() -> tuple:
    from concurrent.futures import CancelledError

    from distributed import KilledWorker
    from distributed.comm.core import CommClosedError

    return (CancelledError, KilledWorker, CommClosedError, OSError, TimeoutError)


def _lost_message(exc: BaseException, scheduler: str | None) -> str:
    from distributed import KilledWorker

    if isinstance(exc, KilledWorker):
        return "a task killed its Dask workers three times (out of memory?)"
    where = f"the Dask scheduler at {scheduler}" if scheduler else "the local Dask cluster"
    return f"lost {where} mid-sweep"


def _close_quietly(client, cluster) -> None:
    """Close the client and the local cluster; a scheduler already gone is no error."""
    for obj in (client, cluster):
        if obj is None:
            continue
        try:
            obj.close(timeout=10) if obj is client else obj.close()
        except Exception as exc:  # noqa: BLE001 - closing what is already lost
            log.info("closing %s: %s", type(obj).__name__, exc)


def read_records(results: str | os.PathLike) -> list[dict]:
    """The per-frame records of a finished sweep, in task order (from ``RESULTS.parts/``)."""
    pdir = parts_dir(Path(results))
    manifest = json.loads((pdir / "manifest.json").read_text())
    grid = Grid(**manifest["grid"])
    records = []
    for t in tasks_of(grid, int(manifest["chunk_frames"])):
        records.extend(json.loads((pdir / f"{_task_name(t)}.json").read_text()))
    return records
