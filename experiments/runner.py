"""One code path from a grid condition to scored frames, used by sweep and reproduce.

A condition is simulated as one continuous turntable-like rotation: the
composite rate |omega| about a fixed axis in the sensor's x-y plane
(``rate_axis_deg`` from +x towards +y, 30 deg by default: neither along a
pixel axis nor the diagonal), frames every ``frame_interval_ms`` (10 Hz by
default), starting from a pointing drawn from the grid seed alone (the same
sky for every condition of a grid).  Every frame is a
:class:`~starsmear.pipeline.frame.FrameData` (:func:`frame_input`) run through
the grid's pipeline (:func:`grid_pipeline`):

1. ``guide``: the guide stars (V <= ``guide_mag_max``) on the detector at
   mid-exposure, the ``max_tracked`` brightest (0 = all);
2. ``track``: the tracking windows (:func:`extract.tracking.plan_windows`:
   predicted from the previous attitude and the gyro, or on the truth);
   windows that leave the detector are not opened, and the guide stars of a
   frame are those whose window was opened;
3. ``render_windows``: the windows rendered with every star of the catalog
   that touches them (statistically identical to cropping a full frame),
   with the renderer's own truth;
4. ``extract``: every method on the same windows, timed (extraction only, as
   the paper);
5. ``score``: against that truth (:mod:`pipeline.scoring`).

Frame k's randomness comes from ``condition_seed(seed, condition, k)``: the
records do not depend on chunking, workers or order.
"""

from __future__ import annotations

import dataclasses
from datetime import datetime, timedelta
from functools import lru_cache

import numpy as np

from ..catalog.load import load_catalog
from ..core.conventions import DEFAULT_EPOCH, DEFAULT_GUIDE_MAG_RANGE
from ..core.units import RAD_TO_ARCSEC
from ..pipeline.frame import FrameData
from ..pipeline.scoring import SUMMARY_COLUMNS, FrameScore, summarise
from ..pipeline.stages import Pipeline
from .grid import Condition, Grid, condition_seed

__all__ = ["run_chunk", "frame_input", "grid_pipeline", "write_results", "RESULT_COLUMNS",
           "start_pointing"]

#: The result file's columns: the condition, then the metrics' summary columns.
RESULT_COLUMNS = ["angular_rate_deg_s", "exposure_ms", "rate_axis_deg", "method",
                  *SUMMARY_COLUMNS]


@lru_cache(maxsize=1)
def _tune_allocator() -> bool:
    """Keep numpy's large temporaries on the heap in Dask workers (glibc only).

    Dask's nanny starts workers with ``MALLOC_TRIM_THRESHOLD_=65536``, which
    also freezes glibc's mmap threshold at 128 KiB: every temporary array above
    it is then mmap-ed and unmapped again, page fault by page fault, and the
    window rendering and extraction run 2.7x slower (measured; see
    ``starsmear bench --sections sweep``).  Raising the mmap threshold (M_MMAP_THRESHOLD
    = -3) to 256 MiB and the trim threshold (M_TRIM_THRESHOLD = -1) to 512 MiB
    restores the speed of a plain process.
    """
    import ctypes
    import ctypes.util
    import sys

    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        return bool(libc.mallopt(-3, 256 * 1024 * 1024) and libc.mallopt(-1, 512 * 1024 * 1024))
    except (OSError, AttributeError):
        return False


@lru_cache(maxsize=8)
def _twin_start(table: tuple, omega: tuple, t_mid_s: float) -> np.ndarray:
    from .twin import twin_attitude

    return twin_attitude(dict(table), np.array(omega), t_mid_s)


def start_pointing(seed: int) -> tuple[float, float, float]:
    """(ra, dec, roll) in radians of frame 0, uniform on the sky, from the seed alone."""
    rng = np.random.default_rng(condition_seed(seed, "pointing"))
    return (float(rng.uniform(0, 2 * np.pi)), float(np.arcsin(rng.uniform(-1, 1))),
            float(rng.uniform(0, 2 * np.pi)))


def frame_input(grid: Grid, cond: Condition, k: int, *, sensor=None, catalog=None) -> FrameData:
    """Frame ``k`` of ``cond``: its scene (attitude, motion, stars, epoch) and randomness."""
    from ..catalog.stars import DEFAULT_EPOCH_JYEAR_TT, JULIAN_YEAR_S
    from ..sim.attitude import attitude_from_radec_roll, propagate
    from ..sim.field import stars_in_field
    from ..sim.scene import Scene

    sensor = sensor or grid.make_sensor()
    catalog = catalog if catalog is not None else load_catalog()
    motion = grid.frame_motion(cond, sensor)  # constant rate, or with a maneuver file's profile
    if grid.atmosphere:  # a ground test: the pointing of experiments.twin
        from .twin import REFERENCE_FRAME

        C0 = _twin_start(tuple(sorted(grid.atmosphere.items())), tuple(cond.omega_rad_s()),
                         REFERENCE_FRAME * grid.frame_interval_ms * 1e-3)
    else:
        C0 = attitude_from_radec_roll(*start_pointing(grid.seed))
    t_k = k * grid.frame_interval_ms * 1e-3
    C = propagate(C0, motion, t_k)
    if t_k and not motion.is_constant:
        motion = motion.shifted(t_k)
    # the catalog propagation takes the TT Julian year: frame 0's plus the elapsed seconds; the
    # ISO string only labels the scene (the window path does not read it), so it is advanced
    # with datetime, not a per-frame astropy Time
    epoch_jyear = DEFAULT_EPOCH_JYEAR_TT + t_k / JULIAN_YEAR_S
    epoch = (datetime.fromisoformat(DEFAULT_EPOCH) + timedelta(seconds=t_k)).isoformat(
        timespec="microseconds") if t_k else DEFAULT_EPOCH
    exposure_s = cond.exposure_ms * 1e-3
    stars = stars_in_field(catalog, C, sensor, epoch=epoch_jyear, motion=motion,
                           exposure_s=exposure_s)
    scene = Scene(attitude=C, stars=stars, exposure_s=exposure_s, motion=motion, epoch=epoch,
                  guide_mag_range=(DEFAULT_GUIDE_MAG_RANGE[0], grid.guide_mag_max))
    rng = np.random.default_rng(condition_seed(grid.seed, cond.key, k))
    return FrameData(sensor=sensor, rng=rng, index=k, scene=scene,
                     frame_interval_s=grid.frame_interval_ms * 1e-3)


def _scoring_sensor(grid: Grid, sensor):
    if not grid.model_scale_error_ppm:
        return sensor
    return dataclasses.replace(sensor, focal_length_mm=sensor.focal_length_mm
                               * (1.0 + grid.model_scale_error_ppm * 1e-6))


def grid_pipeline(grid: Grid, sensor=None) -> Pipeline:
    """The stages a grid runs on every frame: guide -> track -> render_windows -> extract -> score."""
    from ..pipeline import stages as st
    from .twin import make_atmosphere

    sensor = sensor or grid.make_sensor()
    air = make_atmosphere(grid.atmosphere)
    ground = []
    if air is not None:
        from ..pipeline.ground import AtmosphereStage

        ground = [AtmosphereStage(air)]
    return st.Pipeline([st.GuideSelection(max_tracked=grid.max_tracked),
                        st.Track(grid.tracking_config(), mode=grid.windows), *ground,
                        st.RenderWindows(), st.Extract(grid.methods),
                        st.Score(camera=_scoring_sensor(grid, sensor))])


LIS_METHOD = "lost_in_space"


def lis_pipeline() -> Pipeline:
    """The stages of the grids' lost-in-space mode (method ``lost_in_space``): the whole
    frame rendered, then solved from its pixels alone and scored (:mod:`pipeline.lis`)."""
    from ..pipeline import stages as st
    from ..pipeline.lis import LostInSpace, ScoreLis

    return st.Pipeline([st.RenderFrame(), LostInSpace(), ScoreLis()])


def lis_frame_score(s) -> FrameScore:
    """A lost-in-space score in the sweeps' per-frame schema: one "guide star" per frame,
    extracted = solved, correct = within 3x its stated error, false = wrong; the attitude
    errors of a solved frame (NaN unsolved); the time is the solve's, detection included."""
    return FrameScore(method=LIS_METHOD, n_guide=1, n_extracted=int(s.solved),
                      n_correct=int(s.correct), err_arcsec=float("nan"),
                      err_clean_arcsec=float("nan"), star_err_px=np.zeros(0),
                      cross_boresight_arcsec=s.cross_boresight_arcsec, roll_arcsec=s.roll_arcsec,
                      time_s=s.t_solve_s)


def run_chunk(grid_map: dict, cond_index: int, frame_start: int, frame_stop: int) -> list[dict]:
    """Per-frame, per-method records of frames [start, stop) of one condition.

    The method ``lost_in_space`` renders the whole frame with its own randomness (the
    window methods' records are those of a grid without it) and solves it
    (:func:`lis_pipeline`, :func:`lis_frame_score`).
    """
    _tune_allocator()
    full = Grid(**grid_map)
    cond = full.conditions()[cond_index]
    grid = full.for_condition(cond)  # the condition's sensor and tracking
    if grid.loop:  # a task of a loop grid is one whole sequence
        from .loop_runner import run_sequence

        return run_sequence(grid, cond_index, cond, frame_start, frame_stop)
    sensor = grid.make_sensor()
    window_methods = tuple(m for m in grid.methods if m != LIS_METHOD)
    pipe = grid_pipeline(dataclasses.replace(grid, methods=window_methods), sensor) \
        if window_methods else None
    lis = lis_pipeline() if LIS_METHOD in grid.methods else None
    records = []
    for k in range(frame_start, frame_stop):
        data = frame_input(grid, cond, k, sensor=sensor)
        if pipe is not None:
            out = pipe.run(data)
            records += [{"cond": cond_index, "frame": k, **s.to_record()} for s in out.scores]
        if lis is not None:
            rng = np.random.default_rng(condition_seed(grid.seed, cond.key, k, LIS_METHOD))
            out = lis.run(dataclasses.replace(data, rng=rng))
            records.append({"cond": cond_index, "frame": k,
                            **lis_frame_score(out.scores[0]).to_record()})
    return records


def result_columns(grid: Grid) -> list[str]:
    """The result file's columns: :data:`RESULT_COLUMNS` with one column per extra axis
    (``vary``) after the rate axis; a loop grid's are :func:`loop_runner.loop_result_columns`."""
    if grid.loop:
        from .loop_runner import loop_result_columns

        return loop_result_columns(grid)
    return [*RESULT_COLUMNS[:3], *grid.vary, *RESULT_COLUMNS[3:]]


def summary_rows(grid: Grid, records: list[dict]) -> list[dict]:
    """One row per (condition, method), in grid order."""
    if grid.loop:
        from .loop_runner import loop_summary_rows

        return loop_summary_rows(grid, records)
    rows = []
    for ci, cond in enumerate(grid.conditions()):
        pix = grid.for_condition(cond).make_sensor().pixel_angle_rad * RAD_TO_ARCSEC
        for m in grid.methods:
            recs = sorted((r for r in records if r["cond"] == ci and r["method"] == m),
                          key=lambda r: r["frame"])
            s = summarise([FrameScore.from_record(r) for r in recs], pixel_arcsec=pix)
            rows.append(dict(angular_rate_deg_s=cond.rate_deg_s, exposure_ms=cond.exposure_ms,
                             rate_axis_deg=cond.rate_axis_deg, **dict(cond.params), method=m,
                             **s))
    return rows


def write_results(grid: Grid, records: list[dict], path) -> None:
    from .results_io import write_rows

    write_rows(summary_rows(grid, records), result_columns(grid), path)
