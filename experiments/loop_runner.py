"""Sweeps of the tracking loop: a grid with ``loop = "gyro" | "gyro_free" | "gyro_fail"``.

In a loop grid a condition's ``frames`` are sequences of ``sequence_frames`` consecutive
full frames (one task each: a loop cannot start in the middle), every sequence from its
own random pointing, rendered whole (the lost-in-space solver needs the full frame) and run
through :class:`pipeline.loop.Tracker` with the lost-in-space acquisition, once per method
(the tracking windows' extractor) on the same frames.  Per frame: the loop's record
(:class:`pipeline.loop.LoopRecord`); per (condition, method): :data:`LOOP_COLUMNS`.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .grid import Condition, Grid, condition_seed

__all__ = ["LOOP_SUMMARY", "loop_result_columns", "run_sequence", "loop_summary_rows",
           "sequence_input"]

#: summary columns of a loop grid's results, after the condition and the method
LOOP_SUMMARY = ["frames", "correct_frac", "wrong_frac", "lost_frac", "reacquisitions",
                "acquisitions", "cross_err_median_arcsec", "roll_err_median_arcsec",
                "rate_err_rms_x_deg_s", "rate_err_rms_y_deg_s", "rate_err_rms_z_deg_s",
                "time_ms_median_tracking", "time_ms_median_acquisition"]


def loop_result_columns(grid: Grid) -> list[str]:
    return ["angular_rate_deg_s", "exposure_ms", "rate_axis_deg", *grid.vary, "loop", "method",
            *LOOP_SUMMARY]


def sequence_input(grid: Grid, cond: Condition, start: int, stop: int, *, sensor, catalog):
    """Frames [start, stop) of a condition: one sequence from its own pointing."""
    from ..pipeline.frame import FrameData
    from ..sim.attitude import AngularMotion
    from ..sim.render import render
    from ..sim.scene import scene_sequence

    prng = np.random.default_rng(condition_seed(grid.seed, cond.key, "sequence", start))
    ra, dec, roll = (float(prng.uniform(0, 2 * np.pi)), float(np.arcsin(prng.uniform(-1, 1))),
                     float(prng.uniform(0, 2 * np.pi)))
    interval = grid.frame_interval_ms * 1e-3
    scenes = scene_sequence(ra, dec, roll, sensor=sensor, exposure_s=cond.exposure_ms * 1e-3,
                            frames=stop - start, interval_s=interval,
                            motion=AngularMotion.constant(cond.omega_rad_s()), catalog=catalog)
    rng = np.random.default_rng(condition_seed(grid.seed, cond.key, start))
    return [FrameData(sensor=sensor, rng=rng, index=start + k, scene=s,
                      frame=render(s, sensor, rng=rng), frame_interval_s=interval)
            for k, s in enumerate(scenes)]


def _plain(v):
    if isinstance(v, tuple):
        return [float(x) for x in v]
    if isinstance(v, np.bool_ | bool):
        return bool(v)
    if isinstance(v, np.floating | np.integer):
        return v.item()
    return v


def run_sequence(grid: Grid, cond_index: int, cond: Condition, start: int, stop: int) -> list:
    """Per-frame, per-method loop records of one sequence (JSON-ready dicts)."""
    from ..catalog.load import load_catalog
    from ..pipeline.loop import LoopConfig, Tracker, lis_acquisition

    sensor = grid.make_sensor()
    catalog = load_catalog()
    frames = sequence_input(grid, cond, start, stop, sensor=sensor, catalog=catalog)
    n = stop - start
    fail = grid.gyro_fail_frame if grid.gyro_fail_frame >= 0 else n // 2
    cfg = LoopConfig(max_windows=grid.max_tracked or LoopConfig().max_windows,
                     gyro_fail_frame=fail, guide_mag_max=grid.guide_mag_max)
    acquire = lis_acquisition(catalog=catalog)
    out = []
    for m in grid.methods:
        tr = Tracker(acquire=acquire, catalog=catalog, method=m, mode=grid.loop, config=cfg,
                     gyro=grid.tracking_config())
        for r in tr.run(frames):
            rec = {k: _plain(v) for k, v in dataclasses.asdict(r).items()}
            rec.update(cond=cond_index, method=m, frame=start + r.frame)
            out.append(rec)
    return out


def _summary(recs: list[dict]) -> dict:
    n = len(recs)
    scored = [r for r in recs if r["correct"] is not None]
    ns = len(scored)

    def med(key, rows):
        v = [r[key] for r in rows if r[key] is not None and not math.isnan(r[key])]
        return float(np.median(v)) if v else math.nan

    err = np.array([r["rate_err_deg_s"] for r in scored if r["solved"]], float).reshape(-1, 3)
    rms = np.sqrt(np.nanmean(err ** 2, axis=0)) if len(err) else np.full(3, np.nan)
    return {
        "frames": n,
        "correct_frac": sum(bool(r["correct"]) for r in scored) / ns if ns else math.nan,
        "wrong_frac": sum(r["solved"] and not r["correct"] for r in scored) / ns if ns else math.nan,
        "lost_frac": sum(not r["solved"] for r in recs) / n if n else math.nan,
        "reacquisitions": sum(bool(r["reacquired"]) for r in recs),
        "acquisitions": sum(r["mode"] == "lost-in-space" for r in recs),
        "cross_err_median_arcsec": med("cross_err_arcsec", scored),
        "roll_err_median_arcsec": med("roll_err_arcsec", scored),
        "rate_err_rms_x_deg_s": float(rms[0]), "rate_err_rms_y_deg_s": float(rms[1]),
        "rate_err_rms_z_deg_s": float(rms[2]),
        "time_ms_median_tracking": med("time_ms", [r for r in recs if r["mode"] == "tracking"]),
        "time_ms_median_acquisition": med("time_ms", [r for r in recs
                                                      if r["mode"] == "lost-in-space"]),
    }


def loop_summary_rows(grid: Grid, records: list[dict]) -> list[dict]:
    """One row per (condition, method), in grid order."""
    rows = []
    for ci, cond in enumerate(grid.conditions()):
        for m in grid.methods:
            recs = sorted((r for r in records if r["cond"] == ci and r["method"] == m),
                          key=lambda r: r["frame"])
            rows.append(dict(angular_rate_deg_s=cond.rate_deg_s, exposure_ms=cond.exposure_ms,
                             rate_axis_deg=cond.rate_axis_deg, **dict(cond.params),
                             loop=grid.loop, method=m, **_summary(recs)))
    return rows
