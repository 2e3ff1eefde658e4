"""Section ``frames``: end-to-end frame production against LOST's generator and the kernel.

One scene for all three: RA 80, Dec 30, roll 0, 3 deg/s, 50 ms, the default 1024^2 sensor
(20.1 deg field, PSF sigma 0.98 px), shot and read noise.

* ours end to end: ``starsmear render --frames K`` in a fresh process (each FITS frame
  with its WCS, TRUTH and ATTITUDE, and the index), K = 10 and 50; the per-frame *slope*
  (t50 - t10) / 40 cancels the start-up.  It is the difference of two runs of ~2 s, most
  of it start-up, whose run-to-run spread (~0.1-0.3 s) moves it by several ms a frame, so
  K = 250 is run too: the slope (t250 - t10) / 240 spreads 6x less, and the ratio to LOST
  is also given from it;
* the kernel alone: :func:`sim.render.render` of frame 0's scene, in this process (median);
* LOST (UWCubeSat/lost, C++): ``lost pipeline --generate K`` with the same pointing,
  field, resolution, exposure, blur of 3 deg/s in RA, PSF sigma and a fixed seed, K = 10,
  50 and 250, the same slopes.  LOST is not part of this project: build it outside (its own
  README; ``make release``) and point ``STARSMEAR_LOST`` at the ``lost`` binary (it is run
  in the binary's folder, where its ``bright-star-catalog.tsv`` lies), or put ``lost`` on
  PATH.  When it is absent the table says so.

LOST's generator keeps its images in memory (nothing written unless asked to plot); ours
writes every file.  Its catalog is the Yale Bright Star Catalog (~9,000 stars to V 6.5),
ours Hipparcos-2 (118,000 stars, all drawn), so ours draws ~15x more stars a frame.
Every process has one thread (``OMP_NUM_THREADS=1``); the runs are interleaved.
"""

from __future__ import annotations

import logging
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ..sweep import ONE_THREAD_VARS
from ._common import BenchOptions, Table, fs_type, median_time

log = logging.getLogger(__name__)

__all__ = ["run_section", "find_lost", "lost_command", "ours_command", "TARGET_MS",
           "TARGET_VS_LOST"]

TARGET_MS = 25.0
TARGET_VS_LOST = 4.0
RA, DEC, RATE_DEG_S, EXPOSURE_MS = 80.0, 30.0, 3.0, 50.0
SIZES = (10, 50)
LONG = 250  # the longer run of the steadier slope (t250 - t10) / 240
_ONE_THREAD = {k: "1" for k in ONE_THREAD_VARS}


def find_lost() -> Path | None:
    """The LOST binary: ``$STARSMEAR_LOST``, else ``lost`` on PATH, else None."""
    env = os.environ.get("STARSMEAR_LOST")
    if env:
        p = Path(env)
        return p if p.is_file() and os.access(p, os.X_OK) else None
    found = shutil.which("lost")
    return Path(found) if found else None


def lost_command(binary: Path, frames: int, sensor, seed: int) -> list[str]:
    fov = 2 * math.degrees(math.atan(sensor.width_px * sensor.pixel_pitch_um * 1e-3 / 2
                                     / sensor.focal_length_mm))
    return [str(binary), "pipeline", "--generate", str(frames), "--fov", f"{fov:.6f}",
            "--generate-x-resolution", str(sensor.width_px),
            "--generate-y-resolution", str(sensor.height_px),
            "--generate-ra", str(RA), "--generate-de", str(DEC), "--generate-roll", "0",
            "--generate-exposure", str(EXPOSURE_MS * 1e-3),
            "--generate-blur-ra", str(RATE_DEG_S),
            "--generate-spread-stddev", f"{sensor.psf_sigma_px:.6f}",
            "--generate-seed", str(seed), "--generate-time-based-seed", "false"]


def ours_command(frames: int, out: Path, seed: int) -> list[str]:
    return [sys.executable, "-m", "starsmear", "render", "--ra", str(RA), "--dec", str(DEC),
            "--rate", f"{RATE_DEG_S},0,0", "--exposure-ms", str(EXPOSURE_MS),
            "--frames", str(frames), "--seed", str(seed), "-o", str(out)]


def _wall(cmd: list[str], cwd: Path | None = None) -> tuple[float, float]:
    """Wall time and CPU time (user + system of the child and its children) of ``cmd``."""
    import resource

    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, cwd=cwd,
                   env={**os.environ, **_ONE_THREAD})
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


def _slope(runs: dict[int, list[tuple[float, float]]], j: int,
           sizes: tuple[int, int] = SIZES) -> tuple[float, float, float]:
    """(median at the small size, at the large size, per-frame slope) of wall (j = 0) or CPU
    (j = 1) times."""
    a, b = (statistics.median(r[j] for r in runs[k]) for k in sizes)
    return a, b, (b - a) / (sizes[1] - sizes[0])


def _pair_span(runs: dict[int, list[tuple[float, float]]], sizes: tuple[int, int]) -> str:
    """The spread of the slopes of each repeat's own pair of runs (wall, ms a frame)."""
    p = sorted((b[0] - a[0]) / (sizes[1] - sizes[0]) for a, b in zip(runs[sizes[0]],
                                                                    runs[sizes[1]]))
    return f"{1e3 * p[0]:.1f} to {1e3 * p[-1]:.1f}"


def _kernel_s(sensor, seed: int, repeats: int) -> tuple[float, int]:
    from ...catalog.load import load_catalog
    from ...sim.attitude import AngularMotion
    from ...sim.render import render
    from ...sim.scene import scene_sequence

    scene = scene_sequence(math.radians(RA), math.radians(DEC), sensor=sensor,
                           exposure_s=EXPOSURE_MS * 1e-3, frames=1, interval_s=EXPOSURE_MS * 1e-3,
                           motion=AngularMotion.constant(np.radians([RATE_DEG_S, 0, 0])),
                           catalog=load_catalog())[0]
    n = len(render(scene, sensor, rng=seed).truth)
    wall = median_time(lambda: render(scene, sensor, rng=seed), repeats)
    cpu = []
    for _ in range(repeats):
        t0 = time.process_time()
        render(scene, sensor, rng=seed)
        cpu.append(time.process_time() - t0)
    return wall, statistics.median(cpu), n


def run_section(opts: BenchOptions, sensor) -> list[Table]:
    # 7 repeats: the slope is a difference of two start-up-dominated runs (start-up varies
    # by ~0.1 s, i.e. ~2.5 ms a frame over 40 frames), so fewer repeats swing by ~3 ms
    repeats = opts.frames_repeats or (1 if opts.quick else 7)
    sizes = SIZES if opts.quick else (*SIZES, LONG)
    lost = find_lost()
    ours: dict[int, list[tuple[float, float]]] = {k: [] for k in sizes}
    theirs: dict[int, list[tuple[float, float]]] = {k: [] for k in sizes}
    with tempfile.TemporaryDirectory() as d:
        for r in range(repeats):  # interleaved: all see the same machine load
            for k in sizes:
                log.info("frames: repeat %d, %d frames", r + 1, k)
                out = Path(d) / f"r{r}k{k}" / "F.fits"
                out.parent.mkdir()
                ours[k].append(_wall(ours_command(k, out, opts.seed)))
                shutil.rmtree(out.parent)
                if lost is not None:
                    theirs[k].append(_wall(lost_command(lost, k, sensor, opts.seed),
                                           cwd=lost.parent))
    t_kernel, c_kernel, n_stars = _kernel_s(sensor, opts.seed, opts.n_repeats())
    w10, w50, slope = _slope(ours, 0)
    c10, c50, cslope = _slope(ours, 1)
    long_ = (sizes[0], LONG) if LONG in sizes else None
    wl = _slope(ours, 0, long_)[2] if long_ else None
    cl = _slope(ours, 1, long_)[2] if long_ else None
    ms = lambda v: None if v is None else 1e3 * v  # noqa: E731
    rows = [(f"ours: `starsmear render --frames K` end to end ({n_stars} stars a frame)",
             w10, w50, 1e3 * slope, 1e3 * cslope, 1.0, ms(wl), ms(cl), 1.0 if long_ else None),
            ("ours: the kernel alone (`sim.render.render`, in-process median)", None, None,
             1e3 * t_kernel, 1e3 * c_kernel, t_kernel / slope, None, None,
             t_kernel / wl if long_ else None)]
    notes = [f"Target: end to end ≤ {TARGET_MS:g} ms a frame on one core and ≥ "
             f"{TARGET_VS_LOST:g}× faster than LOST's generator. Slope = (t{SIZES[1]} - "
             f"t{SIZES[0]}) / {SIZES[1] - SIZES[0]} of the medians of {repeats} fresh "
             "processes each, in wall time and in CPU time (user + system of the process: "
             "what one core spends, whatever else the machine runs). Load average at the "
             f"end: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores.",
             f"Our frames are written under {tempfile.gettempdir()} "
             f"({fs_type(tempfile.gettempdir())}, TMPDIR's folder; LOST keeps its images in "
             "memory): on a disk the file system's CPU time counts in ours."]
    if repeats > 1:
        span = f"Run to run: the slope of each repeat's own pair of runs spans from " \
               f"{_pair_span(ours, SIZES)} ms a frame (ours, wall)"
        if long_:
            span += f"; over {long_[0]} → {LONG} frames {_pair_span(ours, long_)}"
        notes.append(span + ".")
    if long_:
        notes.append(f"Columns {sizes[0]} → {LONG}: the same slope over {LONG - sizes[0]} frames, "
                     f"(t{LONG} - t{sizes[0]}) / {LONG - sizes[0]} (wall; its start-up "
                     f"noise is spread over {(LONG - sizes[0]) // (SIZES[1] - SIZES[0])}× "
                     "more frames).")
    if lost is not None:
        l10, l50, ls = _slope(theirs, 0)
        _, _, lcs = _slope(theirs, 1)
        ll = _slope(theirs, 0, long_)[2] if long_ else None
        lcl = _slope(theirs, 1, long_)[2] if long_ else None
        rows.append((f"LOST `pipeline --generate K` ({lost})", l10, l50, 1e3 * ls, 1e3 * lcs,
                     ls / slope, ms(ll), ms(lcl), ll / wl if long_ else None))
        note = (f"Per frame, ours end to end is {ls / slope:.2f}× faster than LOST's "
                f"generator in wall time, {lcs / cslope:.2f}× in CPU time; the kernel "
                f"alone {ls / t_kernel:.2f}× (wall), {lcs / c_kernel:.2f}× (CPU).")
        if long_:
            note += (f" Over {long_[0]} → {LONG} frames: {ll / wl:.2f}× (wall), "
                     f"{lcl / cl:.2f}× (CPU).")
        notes.append(note)
    else:
        rows.append(("LOST: not found (set STARSMEAR_LOST to its `lost` binary, built outside "
                     "the project per its README)", None, None, None, None, None, None, None,
                     None))
    opt = lambda f: (lambda v: "—" if v is None else format(v, f))  # noqa: E731
    return [Table(title="Frames end to end vs LOST's generator and the kernel (one core)",
                  columns=("generator", f"{SIZES[0]} frames (s)", f"{SIZES[1]} frames (s)",
                           "per frame (ms)", "CPU per frame (ms)", "× ours end to end",
                           f"per frame {sizes[0]} → {LONG} (ms)",
                           f"CPU per frame {sizes[0]} → {LONG} (ms)",
                           f"× ours {sizes[0]} → {LONG}"),
                  rows=tuple(rows),
                  formats=("", opt(".2f"), opt(".2f"), opt(".1f"), opt(".1f"), opt(".2f"),
                           opt(".1f"), opt(".1f"), opt(".2f")),
                  align="lrrrrrrrr", notes=tuple(notes))]
