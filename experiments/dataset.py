"""Datasets of frames: ``render --frames N`` as resumable tasks, locally or on Dask.

A sequence is cut into tasks of ``chunk_frames`` consecutive frames; each task renders
and writes its FITS files (atomically) and returns the frames' index rows, which the
parent keeps as soon as they arrive (``INDEX.parts/<task>.json``, the machinery of
:mod:`experiments.sweep`).  Frame k depends only on the job and k: its noise comes from
``SeedSequence([seed, k])``, its attitude from :func:`sim.scene.sequence_attitudes`
(computed once by the parent, the same for any cut), its stars and epoch from its own
time.  So any number of workers, any chunking and a resumed run write the same bytes.

Layout beside the frames ``FRAME_0000.fits`` ...:

* ``FRAME_frames.csv`` - the index, one row per frame (:data:`INDEX_COLUMNS`), written
  atomically at the end;
* ``FRAME_frames.csv.parts/`` - ``manifest.json`` (the job and its fingerprint) and one
  JSON part per finished task; ``resume=True`` computes only the missing tasks.

Workers of a remote scheduler write the frames themselves: the output folder must be the
same path on every machine (a shared file system).
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..core.files import atomic_write

__all__ = ["FrameJob", "INDEX_COLUMNS", "render_frames", "render_chunk", "index_path",
           "frame_path", "index_row"]

log = logging.getLogger(__name__)

#: The index's columns: the frame file (name, beside the index), its number, mid-exposure
#: epoch (UTC), the mid-exposure attitude ICRS -> sensor as a unit quaternion (scalar
#: first, q_w >= 0), the body rate at mid-exposure, the exposure, the stars whose spot
#: touches the detector (TRUTH rows) and the guide stars among them, the motion file and
#: the SHA-256 of its bytes (16 hex digits; empty without one).
INDEX_COLUMNS = ("file", "frame", "epoch", "q_w", "q_x", "q_y", "q_z", "rate_x_deg_s",
                 "rate_y_deg_s", "rate_z_deg_s", "exposure_ms", "stars", "guide_stars",
                 "motion_file", "motion_sha256")
MANIFEST_VERSION = 1


@dataclass(frozen=True, kw_only=True)
class FrameJob:
    """Everything that decides the bytes of a sequence (and its output paths)."""

    ra_deg: float
    dec_deg: float
    roll_deg: float = 0.0
    rate_deg_s: tuple = (0.0, 0.0, 0.0)
    exposure_ms: float = 50.0
    interval_ms: float = 50.0
    frames: int = 1
    epoch: str | None = None
    seed: int = 0
    ideal: bool = False
    sensor: dict = field(default_factory=dict)
    output: str = "FRAME.fits"
    png: str | None = None
    motion_name: str = ""
    motion_text: str = ""

    def fingerprint(self) -> str:
        return hashlib.sha256(json.dumps(asdict(self), sort_keys=True, default=str)
                              .encode()).hexdigest()[:16]

    def make_sensor(self):
        from ..sim.sensor import Sensor

        return Sensor.from_mapping(self.sensor)

    def profile(self):
        """The motion file's profile (:class:`sim.motion.MotionProfile`), or None."""
        if not self.motion_name:
            return None
        from ..sim.motion import parse_motion

        return parse_motion(self.motion_text.encode("utf-8"), self.motion_name)

    def motion(self, sensor):
        """Frame 0's motion: the constant rate, plus the profile when there is one."""
        from ..sim.attitude import AngularMotion
        from ..sim.motion import sequence_motion

        rate = np.radians(np.asarray(self.rate_deg_s, dtype=float))
        prof = self.profile()
        if prof is None:
            return AngularMotion.constant(rate)
        return sequence_motion(prof, sensor, self.exposure_ms * 1e-3, rate)


    def attitudes(self, motion) -> np.ndarray:
        """Every frame's mid-exposure attitude (frames, 3, 3) under ``motion``
        (:meth:`motion`): what :func:`render_frames` gives its tasks."""
        from ..sim.scene import sequence_attitudes, sequence_times

        return sequence_attitudes(np.radians(self.ra_deg), np.radians(self.dec_deg),
                                  np.radians(self.roll_deg), motion,
                                  sequence_times(self.frames, self.interval_ms * 1e-3))


def frame_path(output: str | Path, k: int, frames: int) -> Path:
    """The file of frame k: ``output`` itself for one frame, else ``STEM_kkkk.SUFFIX``."""
    path = Path(output)
    if frames == 1:
        return path
    return path.with_name(f"{path.stem}_{k:04d}{path.suffix}")


def index_path(output: str | Path) -> Path:
    """The index of the sequence written to ``output``: ``STEM_frames.csv`` beside it."""
    path = Path(output)
    return path.with_name(f"{path.stem}_frames.csv")


def _quaternion(C: np.ndarray) -> np.ndarray:
    """(w, x, y, z) of the rotation matrix ``C`` (s = C u), w >= 0
    (:func:`sim.attitude.quaternion_from_attitude`, scipy's bits in ~2 us: in the loop of
    :func:`render_chunk` scipy's call ran cache-cold, ~0.2 ms a frame)."""
    from ..sim.attitude import quaternion_from_attitude

    x, y, z, w = quaternion_from_attitude(C)
    out = np.array([w, x, y, z])
    return -out if w < 0 else out


def index_row(frame, k: int, path: Path, prof) -> dict:
    """The index row of a rendered frame (floats as their shortest exact text)."""
    q = _quaternion(frame.attitude_mid)
    rate = np.round(np.degrees(frame.motion.rate_rad_s), 12)
    row = {"file": path.name, "frame": k, "epoch": frame.epoch,
           **{f"q_{c}": repr(float(v)) for c, v in zip("wxyz", q)},
           **{f"rate_{c}_deg_s": repr(float(v) + 0.0) for c, v in zip("xyz", rate)},
           "exposure_ms": repr(float(frame.exposure_s) * 1e3),
           "stars": len(frame.truth), "guide_stars": int(frame.truth["GUIDE"].sum()),
           "motion_file": prof.name if prof is not None else "",
           "motion_sha256": prof.digest if prof is not None else ""}
    return row


def render_chunk(job_map: dict, first: int, stop: int, attitudes) -> list[dict]:
    """Render and write frames [first, stop) of the job; their index rows."""
    from ..catalog.load import load_catalog
    from ..sim.fitsio import write_fits
    from ..sim.render import render
    from ..sim.scene import scene_sequence
    from .runner import _tune_allocator

    _tune_allocator()  # large temporaries stay on the heap (no page faults per frame)
    job = FrameJob(**job_map)
    sensor = job.make_sensor()
    motion = job.motion(sensor)
    prof = job.profile()
    scenes = scene_sequence(np.radians(job.ra_deg), np.radians(job.dec_deg),
                            np.radians(job.roll_deg), sensor=sensor,
                            exposure_s=job.exposure_ms * 1e-3, frames=job.frames,
                            interval_s=job.interval_ms * 1e-3, motion=motion, epoch=job.epoch,
                            catalog=load_catalog(), first=first, stop=stop, attitudes=attitudes)
    rows = []
    for k, scene in zip(range(first, stop), scenes):
        # frame k's noise: SeedSequence([seed, k]) -- independent streams, reproducible
        frame = render(scene, sensor, rng=np.random.default_rng([job.seed, k]), ideal=job.ideal)
        frame = type(frame)(**{**frame.__dict__, "seed": job.seed})
        path = frame_path(job.output, k, job.frames)
        with atomic_write(path, suffix=".fits") as tmp:
            write_fits(frame, tmp)
        if job.png:
            from ..sim.preview import write_png

            with atomic_write(frame_path(job.png, k, job.frames), suffix=".png") as tmp:
                write_png(frame, tmp)
        rows.append(index_row(frame, k, path, prof))
    return rows


def _task_name(task) -> str:
    return f"f{task[0]:07d}-{task[1]:07d}"


def default_chunk_frames(frames: int, workers: int | None) -> int:
    """Frames per task: about 8 tasks per worker, within 10-50 frames (0.15-0.75 s of work).

    Fewer, longer tasks take less of the scheduler's CPU, which shares the 2 cores with the
    workers (bench dataset: 2,000 frames on 2 workers took 19.6-21.0 s in tasks of 40
    frames against 21.7-22.3 s in tasks of 10); 8 per worker keep them evenly loaded.
    The frames' bytes do not depend on it.  ``workers`` None (an external cluster of unknown
    size): 10, the smallest.
    """
    if workers is None:
        return 10
    return max(10, min(50, -(-frames // (8 * max(1, workers)))))


def render_frames(job: FrameJob, *, workers: int | None = 1, scheduler: str | None = None,
                  resume: bool = False, chunk_frames: int | None = None,
                  progress: bool | None = None, force_cluster: bool = False,
                  warm_workers: bool = True) -> Path:
    """Render every frame of ``job`` and write its index; the index's path.

    Without ``resume`` an earlier run's parts are discarded (the frames are rewritten);
    with it, the tasks already finished are kept and only the others run.  ``chunk_frames``:
    frames per task, default :func:`default_chunk_frames`.
    """
    if chunk_frames is None:
        chunk_frames = default_chunk_frames(job.frames, None if scheduler else workers or 1)
    from ..sim.scene import sequence_times
    from .results_io import write_rows
    from .sweep import prepare_parts, resumable, run_task_list

    index = index_path(job.output)
    sensor = job.make_sensor()
    motion = job.motion(sensor)
    t = sequence_times(job.frames, job.interval_ms * 1e-3)
    if hasattr(motion, "check_covers"):  # before any work or file
        from ..sim.scene import span_s

        span = span_s(sensor, job.exposure_ms * 1e-3)
        motion.check_covers(-span / 2, float(t[-1]) + span / 2,
                            what=f"a sequence of {job.frames} frames")
    manifest = {"version": MANIFEST_VERSION, "fingerprint": job.fingerprint(), "job": asdict(job),
                "chunk_frames": chunk_frames}
    pdir, old, created = prepare_parts(index, manifest, resume=resume, overwrite=not resume,
                                       what="render command", resume_opt="--resume",
                                       overwrite_opt="a new run")
    if old is not None:
        chunk_frames = int(old.get("chunk_frames", chunk_frames))
        # a run killed while it wrote a frame leaves that frame's temporary file
        # (core.files.atomic_write, ``.NAME.*``); the frame is rewritten by its task
        for k in range(job.frames):
            p = frame_path(job.output, k, job.frames)
            for stale in p.parent.glob(f".{p.name}.*"):
                stale.unlink(missing_ok=True)
    tasks = [(a, min(a + chunk_frames, job.frames)) for a in range(0, job.frames, chunk_frames)]
    Cs = job.attitudes(motion)
    jmap = asdict(job)
    with resumable(pdir, created, "f*.json", resume_opt="--resume", kept="finished frames"):
        run_task_list(render_chunk, tasks, pdir, args_of=lambda tk: (jmap, tk[0], tk[1],
                                                                      Cs[tk[0]:tk[1]]),
                      name_of=_task_name, key_prefix=f"render-{job.fingerprint()}",
                      workers=workers, scheduler=scheduler, progress=progress, label="render",
                      force_cluster=force_cluster, warm_workers=warm_workers, warm="render")
        rows = []
        for tk in tasks:
            rows.extend(json.loads((pdir / f"{_task_name(tk)}.json").read_text()))
        write_rows(rows, list(INDEX_COLUMNS), index)
    return index
