"""One code path from a grid condition to scored frames, used by sweep and reproduce.

A condition is simulated as one continuous turntable-like rotation: the
composite rate |omega| about a fixed axis in the sensor's x-y plane
(``rate_axis_deg`` from +x towards +y, 30 deg by default: neither along a
pixel axis nor the diagonal), frames every ``frame_interval_ms`` (10 Hz by
default), starting from a pointing drawn from the grid seed alone (the same
sky for every condition of a grid).  For every frame:

1. the guide stars (V <= ``guide_mag_max``) on the detector at mid-exposure,
   the ``max_tracked`` brightest (0 = all);
2. the tracking windows (:func:`extract.tracking.plan_windows`: predicted from
   the previous attitude and the gyro, or on the truth); windows that leave
   the detector are not opened, and the guide stars of a frame are those
   whose window was opened;
3. the windows rendered with every star of the catalog that touches them
   (:func:`sim.windows.render_windows`, statistically identical to cropping a
   full frame);
4. every method on the same windows, timed (extraction only, as the paper);
5. scores (:mod:`experiments.scoring`).

Frame k's randomness comes from ``condition_seed(seed, condition, k)``: the
records do not depend on chunking, workers or order.
"""

from __future__ import annotations

import dataclasses
import math
import time
from datetime import datetime, timedelta
from functools import lru_cache

import numpy as np

from starsmear.core.units import RAD_TO_ARCSEC
from starsmear.experiments.grid import Condition, Grid, condition_seed
from starsmear.pipeline.scoring import SUMMARY_COLUMNS, FrameScore, score_frame, summarise

__all__ = ["run_chunk", "simulate_frame", "write_results", "RESULT_COLUMNS", "start_pointing"]

RESULT_COLUMNS = ["angular_rate_deg_s", "exposure_ms", "rate_axis_deg", "method",
                  "err_mean_arcsec", "err_3sigma_arcsec", "rate_mean", "rate_max", "rate_min",
                  "time_100_frames_s", *[c for c in SUMMARY_COLUMNS if c not in (
                      "err_mean_arcsec", "err_3sigma_arcsec", "rate_mean", "rate_max", "rate_min")],
                  "err_clean_mean_arcsec"]


@lru_cache(maxsize=1)
def _tune_allocator() -> bool:
    """Keep numpy's large temporaries on the heap in Dask workers (glibc only).

    Dask's nanny starts workers with ``MALLOC_TRIM_THRESHOLD_=65536``, which
    also freezes glibc's mmap threshold at 128 KiB: every temporary array above
    it is then mmap-ed and unmapped again, page fault by page fault, and the
    window rendering and extraction run 2.7x slower (measured; see
    experiments/bench_sweep.py).  Raising the mmap threshold (M_MMAP_THRESHOLD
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


@lru_cache(maxsize=2)
def _catalog():
    from starsmear.catalog.load import load_catalog

    return load_catalog()


def start_pointing(seed: int) -> tuple[float, float, float]:
    """(ra, dec, roll) in radians of frame 0, uniform on the sky, from the seed alone."""
    rng = np.random.default_rng(condition_seed(seed, "pointing"))
    return (float(rng.uniform(0, 2 * np.pi)), float(np.arcsin(rng.uniform(-1, 1))),
            float(rng.uniform(0, 2 * np.pi)))


def _tracking_config(grid: Grid):
    from starsmear.extract.tracking import TrackingConfig

    kw = dict(grid.tracking)
    if grid.window_px:
        kw["window_px"] = grid.window_px
    try:
        return TrackingConfig(**kw)
    except TypeError as exc:
        from starsmear.core.errors import StarsmearError

        raise StarsmearError(f"grid [tracking]: {exc}") from None


def simulate_frame(grid: Grid, cond: Condition, k: int, *, sensor=None, catalog=None):
    """Render the tracking windows of frame ``k`` of ``cond``.

    Returns a dict with windows, origins, the FrameContext, true positions,
    the guide stars' catalog vectors and the true attitude.
    """
    from starsmear.extract.context import FrameContext
    from starsmear.extract.tracking import plan_windows
    from starsmear.sim.attitude import AngularMotion, attitude_from_radec_roll, propagate
    from starsmear.sim.camera import project
    from starsmear.sim.scene import Scene
    from starsmear.sim.windows import render_windows

    sensor = sensor or grid.make_sensor()
    catalog = catalog if catalog is not None else _catalog()
    from starsmear.catalog.stars import DEFAULT_EPOCH_JYEAR_TT, JULIAN_YEAR_S
    from starsmear.core.conventions import DEFAULT_EPOCH
    from starsmear.sim.field import stars_in_field

    omega = cond.omega_rad_s()
    motion = AngularMotion.constant(omega)
    ra, dec, roll = start_pointing(grid.seed)
    C0 = attitude_from_radec_roll(ra, dec, roll)
    t_k = k * grid.frame_interval_ms * 1e-3
    C = propagate(C0, motion, t_k)
    # the catalog propagation takes the TT Julian year: frame 0's plus the elapsed seconds; the ISO string only labels the scene (the window
    # path does not read it), so it is advanced with datetime, not a per-frame astropy Time
    epoch_jyear = DEFAULT_EPOCH_JYEAR_TT + t_k / JULIAN_YEAR_S
    epoch = (datetime.fromisoformat(DEFAULT_EPOCH) + timedelta(seconds=t_k)).isoformat(
        timespec="microseconds") if t_k else DEFAULT_EPOCH
    exposure_s = cond.exposure_ms * 1e-3
    stars = stars_in_field(catalog, C, sensor, epoch=epoch_jyear, motion=motion,
                           exposure_s=exposure_s)
    x, y = project(sensor, stars.u_icrs @ C.T)
    guide = np.flatnonzero((stars.vmag >= -0.62) & (stars.vmag <= grid.guide_mag_max)
                           & (x >= -0.5) & (x < sensor.width_px - 0.5)
                           & (y >= -0.5) & (y < sensor.height_px - 0.5))
    guide = guide[np.argsort(stars.vmag[guide], kind="stable")]
    if grid.max_tracked:
        guide = guide[:grid.max_tracked]
    rng = np.random.default_rng(condition_seed(grid.seed, cond.key, k))
    tw = plan_windows(C, stars.u_icrs[guide], sensor, omega_rad_s=omega, exposure_s=exposure_s,
                      frame_interval_s=grid.frame_interval_ms * 1e-3,
                      config=_tracking_config(grid), mode=grid.windows, rng=rng)
    scene = Scene(attitude=C, stars=stars, exposure_s=exposure_s, motion=motion, epoch=epoch)
    # window centres that put each window exactly on the tracker's origin
    centres = tw.origins + (tw.window_px - 1) / 2.0
    stack = render_windows(scene, sensor, centres, tw.window_px, rng=rng)
    if len(stack.index) != len(tw.origins):  # both drop windows off the detector: never here
        raise RuntimeError("renderer and tracker disagree on the windows")
    windows, origins = stack.pixels, stack.origins_xy
    ctx = FrameContext(sensor=sensor, exposure_s=exposure_s, blur_px=tw.blur_px,
                       omega_rad_s=tw.omega_gyro_rad_s)
    return {"windows": windows, "origins": origins, "ctx": ctx, "true_px": tw.true_px,
            "u_catalog": stars.u_icrs[guide][tw.star_index], "C": C, "sensor": sensor,
            "window_px": tw.window_px}


def _scoring_sensor(grid: Grid, sensor):
    if not grid.model_scale_error_ppm:
        return sensor
    return dataclasses.replace(sensor, focal_length_mm=sensor.focal_length_mm
                               * (1.0 + grid.model_scale_error_ppm * 1e-6))


def run_chunk(grid_map: dict, cond_index: int, frame_start: int, frame_stop: int) -> list[dict]:
    """Per-frame, per-method records of frames [start, stop) of one condition."""
    from starsmear.extract.registry import get_method
    from starsmear.pipeline.scoring import angular_distance_error
    from starsmear.sim.camera import unproject

    _tune_allocator()
    grid = Grid(**grid_map)
    cond = grid.conditions()[cond_index]
    sensor = grid.make_sensor()
    model = _scoring_sensor(grid, sensor)
    methods = {m: get_method(m) for m in grid.methods}
    records = []
    for k in range(frame_start, frame_stop):
        f = simulate_frame(grid, cond, k, sensor=sensor)
        for name, method in methods.items():
            t0 = time.perf_counter()
            det = method.extract(f["windows"], f["origins"], f["ctx"])
            dt = time.perf_counter() - t0
            s = score_frame(ok=det["ok"], x=det["x"], y=det["y"], x_true=f["true_px"][:, 0],
                            y_true=f["true_px"][:, 1], u_catalog=f["u_catalog"], C_true=f["C"],
                            sensor=sensor, camera_sensor=model)
            clean = s.err_arcsec
            if model is not sensor:  # the same detections through a perfect camera model
                ok = det["ok"]
                clean = angular_distance_error(
                    f["u_catalog"][ok], unproject(sensor, det["x"][ok], det["y"][ok])) * RAD_TO_ARCSEC
            records.append({"cond": cond_index, "frame": k, "method": name,
                            "n_guide": s.n_guide, "n_extracted": s.n_extracted,
                            "n_correct": s.n_correct, "err_arcsec": _num(s.err_arcsec),
                            "err_clean_arcsec": _num(clean),
                            "star_err_px": [round(float(e), 6) for e in s.star_err_px],
                            "cross_boresight_arcsec": _num(s.cross_boresight_arcsec),
                            "roll_arcsec": _num(s.roll_arcsec), "time_s": dt,
                            "window_px": f["window_px"]})
    return records


def _num(v: float):
    return None if not math.isfinite(v) else round(float(v), 9)


def _score_of(r: dict) -> FrameScore:
    nan = float("nan")
    return FrameScore(n_guide=r["n_guide"], n_extracted=r["n_extracted"], n_correct=r["n_correct"],
                      err_arcsec=nan if r["err_arcsec"] is None else r["err_arcsec"],
                      star_err_px=np.asarray(r["star_err_px"], dtype=float),
                      cross_boresight_arcsec=nan if r["cross_boresight_arcsec"] is None
                      else r["cross_boresight_arcsec"],
                      roll_arcsec=nan if r["roll_arcsec"] is None else r["roll_arcsec"])


def summary_rows(grid: Grid, records: list[dict]) -> list[dict]:
    """One row per (condition, method), in grid order."""
    sensor = grid.make_sensor()
    pix = sensor.pixel_angle_rad * RAD_TO_ARCSEC
    rows = []
    for ci, cond in enumerate(grid.conditions()):
        for m in grid.methods:
            recs = sorted((r for r in records if r["cond"] == ci and r["method"] == m),
                          key=lambda r: r["frame"])
            s = summarise([_score_of(r) for r in recs], pixel_arcsec=pix)
            clean = np.array([np.nan if r.get("err_clean_arcsec") is None else r["err_clean_arcsec"]
                              for r in recs], dtype=float)
            s["err_clean_mean_arcsec"] = (float(np.mean(clean[np.isfinite(clean)]))
                                          if np.isfinite(clean).any() else float("nan"))
            s.update(angular_rate_deg_s=cond.rate_deg_s, exposure_ms=cond.exposure_ms,
                     rate_axis_deg=cond.rate_axis_deg, method=m,
                     time_100_frames_s=100.0 * float(np.sum([r["time_s"] for r in recs]))
                     / max(len(recs), 1))
            rows.append(s)
    return rows


def write_results(grid: Grid, records: list[dict], path) -> None:
    from starsmear.experiments.results_io import write_rows

    write_rows(summary_rows(grid, records), RESULT_COLUMNS, path)
