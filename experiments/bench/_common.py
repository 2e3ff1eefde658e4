"""What the bench sections share: the options, the result tables, the timing and the scenes."""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["BenchOptions", "Table", "median_time", "omega", "catalog_scene", "ms", "fs_type"]

#: the rate axis of every benchmark scene: 30 deg from +x towards +y (as the sweeps)
RATE_AXIS_RAD = math.radians(30.0)


@dataclass(frozen=True, kw_only=True)
class BenchOptions:
    """The knobs of a bench run (the CLI's options; defaults are the full run's).

    quick : a reduced run of about a minute (fewer repeats, frames and cells)
    seed : seed of the rendered frames
    repeats : repeats of every timing (None: each section's own, fewer when quick)
    reproduce_frames : frames of the timed ``starsmear reproduce`` (None: 10, quick 2)
    render_window_px : window size N of the renderer's window timings
    sweep_frames : frames per condition of the timed sweeps (several: fit start-up + per frame)
    sweep_repeats : repeats of every sweep configuration (None: 3, quick 1)
    sweep_chunk_frames : frames per task of the timed sweeps
    sweep_methods : methods of the timed sweeps
    calibrate_frames, calibrate_q_e, calibrate_windows, calibrate_workers : the calibration scan
        (:func:`experiments.calibrate.calibration_scan`)
    dataset_frames : sequence lengths of the timed ``render --frames N --workers W``
    frames_repeats : repeats of the fresh-process runs of ``frames`` / ``dataset``
        (None: 3 / 1, quick 1)
    rate_frames : frames (random pointings) per cell of the ``rate`` section
    loop_sequences, loop_frames : sequences and frames per sequence of the ``loop`` section
    lis_pointings, lis_rates : section ``lis``: random pointings per rate (None: 1000,
        quick 20) and the rates (deg/s)
    lis_peer_frames : of those, the first frames given to each peer (None: 100, quick 5)
    tetra3rs_python, cedar_python : the Python of each peer's own virtual environment
        (None: that peer is not run)
    """

    quick: bool = False
    seed: int = 0
    repeats: int | None = None
    reproduce_frames: int | None = None
    render_window_px: int = 20
    sweep_frames: tuple[int, ...] = (50,)
    sweep_repeats: int | None = None
    sweep_chunk_frames: int = 10
    sweep_methods: tuple[str, ...] = ("simple", "traditional", "streak", "mlfit")
    calibrate_frames: int = 40
    calibrate_q_e: tuple[float, ...] = (36000.0, 40000.0, 44000.0, 48000.0, 100000.0)
    calibrate_windows: tuple[int, ...] = (10, 13, 16)
    calibrate_workers: int = 1
    dataset_frames: tuple[int, ...] = (200, 1000, 2000)
    frames_repeats: int | None = None
    rate_frames: int = 100
    loop_sequences: int = 50
    loop_frames: int = 100
    lis_pointings: int | None = None
    lis_rates: tuple[float, ...] = (0.0, 1.0, 3.0, 5.0, 10.0)
    lis_peer_frames: int | None = None
    tetra3rs_python: str | None = None
    cedar_python: str | None = None

    def n_repeats(self, full: int = 9, quick: int = 3) -> int:
        """Repeats of a timing (its median is reported): ``repeats`` if given."""
        if self.repeats is not None:
            return int(self.repeats)
        return quick if self.quick else full


@dataclass(frozen=True, kw_only=True)
class Table:
    """One result table of a section: raw row values, and how each column prints.

    columns : headers
    rows : tuples of raw values (numbers, names), one per row
    formats : per column, a format spec (``".2f"``) or a callable value -> str;
        ``""`` prints ``str(value)``
    align : per column ``"l"`` or ``"r"`` (default: numbers right, the rest left)
    notes : paragraphs printed after the table
    """

    title: str
    columns: tuple[str, ...]
    rows: tuple[tuple, ...]
    formats: tuple = ()
    align: str = ""
    notes: tuple[str, ...] = field(default=())
    level: int = 2

    def cell(self, j: int, value) -> str:
        f = self.formats[j] if j < len(self.formats) else ""
        if callable(f):
            return f(value)
        if value is None or (isinstance(value, float) and math.isnan(value)):
            return "—"
        return format(value, f) if f else str(value)

    def markdown(self) -> str:
        out = []
        if self.title:
            out += ["#" * self.level + " " + self.title, ""]
        if self.columns:
            al = self.align or "".join(
                "r" if self.rows and isinstance(v, int | float | np.number) else "l"
                for v in (self.rows[0] if self.rows else [""] * len(self.columns)))
            out.append("| " + " | ".join(self.columns) + " |")
            out.append("|" + "|".join("---:" if a == "r" else "---" for a in al) + "|")
            out += ["| " + " | ".join(self.cell(j, v) for j, v in enumerate(r)) + " |"
                    for r in self.rows]
            out.append("")
        for n in self.notes:
            out += [n, ""]
        return "\n".join(out)


def median_time(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time (s, ``time.perf_counter``) of ``repeats`` calls after one warm-up."""
    fn()  # warm-up (caches, imports, compiled kernels)
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def omega(rate_deg_s: float, axis_rad: float = RATE_AXIS_RAD) -> np.ndarray:
    """Body rate (rad/s) of ``rate_deg_s`` about an axis in the sensor's x-y plane."""
    w = math.radians(rate_deg_s)
    return np.array([w * math.cos(axis_rad), w * math.sin(axis_rad), 0.0])


def catalog_scene(sensor, rate_deg_s: float, exposure_s: float,
                  pointing: Sequence[float] = (1.0, 0.5, 0.2), *, rate_rad_s=None):
    """The catalog's stars around ``pointing`` (ra, dec, roll in rad), moving at the rate."""
    from ...catalog.load import load_catalog
    from ...sim.attitude import AngularMotion
    from ...sim.scene import Scene

    w = omega(rate_deg_s) if rate_rad_s is None else np.asarray(rate_rad_s, dtype=float)
    return Scene.from_pointing(*pointing, sensor=sensor, exposure_s=exposure_s,
                               motion=AngularMotion.constant(w), catalog=load_catalog())


def frame_data(sensor, scene, rng):
    """A :class:`~starsmear.pipeline.frame.FrameData` of a simulated frame."""
    from ...pipeline.frame import FrameData

    return FrameData(sensor=sensor, rng=np.random.default_rng(rng), scene=scene)


def ms(t: float) -> str:
    """Seconds as milliseconds, 3 decimals below 10 ms, 1 above."""
    return f"{t * 1e3:.3f}" if t < 0.01 else f"{t * 1e3:.1f}"


#: formats of a timing table's (label, wall time s or ratio text, per-frame ms) columns
TIMING_FORMATS = ("", lambda v: v if isinstance(v, str) else f"{v:.2f}",
                  lambda v: "" if v is None else f"{v:.1f}")


def timing_rows(configs, medians, n_frames: int, speedups) -> tuple:
    """Rows (label, median s, ms per frame) of each configuration, then one row per
    ``(text, i, j)`` of ``speedups``: the ratio ``medians[i] / medians[j]``."""
    rows = [(label, v, 1e3 * v / n_frames) for (label, *_), v in zip(configs, medians)]
    rows += [(text, f"{medians[i] / medians[j]:.2f}×", None) for text, i, j in speedups]
    return tuple(rows)


def cost_fits(configs, frames, times) -> tuple[list, tuple]:
    """Straight-line fits of each configuration's wall time against the frame counts:
    ([(start-up s, s per frame), ...], rows (label, start-up s, ms per frame)).
    ``times[i]`` are configuration i's times at ``frames``."""
    import statistics

    fits, rows = [], []
    for i, (label, *_) in enumerate(configs):
        slope, icpt = statistics.linear_regression(frames, times[i])
        fits.append((icpt, slope))
        rows.append((label, icpt, 1e3 * slope))
    return fits, tuple(rows)


def fs_type(path: str) -> str:
    """The file system type of ``path`` from /proc/mounts (Linux), or 'unknown'."""
    try:
        mounts = [ln.split()[1:3] for ln in Path("/proc/mounts").read_text().splitlines()]
    except OSError:
        return "unknown"
    real = os.path.realpath(path)
    best = max((m for m in mounts if real == m[0] or real.startswith(m[0].rstrip("/") + "/")),
               key=lambda m: len(m[0]), default=None)
    return best[1] if best else "unknown"
