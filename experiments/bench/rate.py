"""Sections ``rate`` and ``loop``: the body rate from the image, and the gyro-free tracking loop.

``rate``: random pointings per cell, one full frame each (default sensor, 50 ms), solved
lost in space (:func:`extract.lis.solve_image`: blind streak field, detection,
identification); the rate is refined from the streaks around the brightest detections
(:func:`extract.rate.rate_from_image`) and compared with the truth and with its Cramér-Rao
bound (:func:`extract.rate.rate_crlb`: the Fisher information of the same pixelated streak
model for the brightest on-detector stars of the truth table, as many as the fit used).  A
global-shutter frame gives the rate up to its sign, so the error is taken with the sign
nearest the truth (the loop takes the sign from two attitudes); under a rolling shutter the
sign comes from the identified stars (:func:`extract.rate.rolling_shutter_sign`) and the
column ``sign right`` counts it.

``loop``: sequences of full frames at 10 Hz through :class:`pipeline.loop.Tracker` with the
lost-in-space acquisition, in three modes on the same frames -- gyro (the tracking of the
sweeps), gyro-free, and a gyro failing half-way -- and a slew accelerating from 0 to
10 deg/s in 2 s; per mode the fraction of frames with a correct attitude (within 3x its
stated sigma, or 10"), re-acquisitions, the rate error and the median per-frame time
while tracking.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ._common import BenchOptions, Table

__all__ = ["run_section", "run_loop_section", "bench_rate", "bench_loop"]

DEG = math.pi / 180
EXPOSURE_S = 0.05


def _pointing(rng):
    return (float(rng.uniform(0, 2 * np.pi)), float(np.arcsin(rng.uniform(-1, 1))),
            float(rng.uniform(0, 2 * np.pi)))


def _bound(frame, sensor, omega, n_stars):
    from ...extract.rate import marginal_blur_information, rate_crlb
    from ...extract.streakfit import streak_fisher_information

    tr = frame.truth
    on = ((tr["X"] > 20) & (tr["X"] < sensor.width_px - 20) & (tr["Y"] > 20)
          & (tr["Y"] < sensor.height_px - 20))
    tr = tr[on][np.argsort(-tr["FLUX_E"][on], kind="stable")][:n_stars]
    b = np.stack([tr["X_END"] - tr["X_START"], tr["Y_END"] - tr["Y_START"]], 1)
    N = int(math.ceil(float(np.max(np.hypot(*b.T), initial=0)) + 6 * sensor.psf_sigma_px + 6))
    c = (N - 1) / 2 + (tr["X"] % 1.0), (N - 1) / 2 + (tr["Y"] % 1.0)
    bkg = (sensor.background_e_per_px_per_s + sensor.dark_current_e_per_s) * EXPOSURE_S
    I6 = streak_fisher_information(tr["FLUX_E"], bkg, c[0], c[1], b, shape=(N, N), sensor=sensor)
    cov = rate_crlb(sensor, np.stack([tr["X"], tr["Y"]], 1), omega, EXPOSURE_S,
                    marginal_blur_information(I6))
    return np.sqrt(np.diag(cov))


def bench_rate(sensor, *, cells, frames: int, seed: int, max_stars: int = 100) -> list[tuple]:
    """Rows (cell, frames, solved, sign right, rms err x/y/z, bound x/y/z, err/bound across,
    median ms) in deg/s."""
    from ...catalog.load import load_catalog
    from ...extract.lis import sensor_fov_deg, solve_image
    from ...extract.patterns import pattern_database
    from ...extract.rate import rate_from_image, rate_from_solution
    from ...sim.attitude import AngularMotion, attitude_from_radec_roll
    from ...sim.field import stars_in_field
    from ...sim.render import render
    from ...sim.scene import Scene

    catalog = load_catalog()
    db = pattern_database(sensor_fov_deg(sensor))
    rng = np.random.default_rng(seed)
    rows = []
    for label, w_deg in cells:
        w = np.asarray(w_deg, dtype=float) * DEG
        errs, bounds, times, signs, solved = [], [], [], 0, 0
        for _ in range(frames):
            C = attitude_from_radec_roll(*_pointing(rng))
            motion = AngularMotion.constant(w)
            stars = stars_in_field(catalog, C, sensor, epoch=2026.0, motion=motion,
                                   exposure_s=EXPOSURE_S)
            scene = Scene(attitude=C, stars=stars, exposure_s=EXPOSURE_S, motion=motion,
                          sensor=sensor)
            frame = render(scene, sensor, rng=rng)
            t0 = time.perf_counter()
            sol = solve_image(frame.pixels, sensor, exposure_s=EXPOSURE_S, db=db)
            det = sol.detections
            if not sol.solved or len(det) < 3:
                continue
            u = catalog.unit_vectors_at(2026.0, catalog.rows_of(sol.ident.ids))
            est, _ = rate_from_solution(frame.pixels, sol, sensor, EXPOSURE_S, u_matched=u,
                                        max_stars=max_stars)
            if est is None or est.source == "streak field":  # the streak fits failed
                continue
            times.append(time.perf_counter() - t0)
            solved += 1
            e = est.omega_rad_s
            if est.sign_resolved and np.dot(e, w) > 0:
                signs += 1
            if np.dot(e, w) < 0:
                e = -e
                if sensor.row_readout_us > 0:  # refit with the right sign's stretch
                    bright = np.argsort(-np.asarray(det["flux"], float), kind="stable")
                    e = rate_from_image(frame.pixels,
                                        np.stack([det["x"], det["y"]], 1)[bright], sensor,
                                        EXPOSURE_S, omega_hint=e, max_stars=max_stars,
                                        sign_reference=e).omega_rad_s
            errs.append(e - w)
            bounds.append(_bound(frame, sensor, w, est.n_stars))
        errs = np.array(errs).reshape(-1, 3) / DEG
        bnd = np.array(bounds).reshape(-1, 3).mean(axis=0) / DEG if bounds else np.full(3, np.nan)
        rms = np.sqrt((errs ** 2).mean(axis=0)) if len(errs) else np.full(3, np.nan)
        across = float(np.hypot(*rms[:2]) / np.hypot(*bnd[:2]))
        rows.append((label, frames, solved, signs, *rms, *bnd, across,
                     float(np.median(times)) * 1e3 if times else math.nan))
    return rows


def run_section(opts: BenchOptions, sensor) -> list[Table]:
    frames = 12 if opts.quick else opts.rate_frames
    cells = [("3 deg/s across (2.6, 1.5, 0)", (2.598, 1.5, 0.0)),
             ("3 deg/s, roll 0.5", (2.598, 1.5, 0.5)),
             ("10 deg/s three-axis", (5.774, 5.774, 5.774))]
    rows = bench_rate(sensor, cells=cells, frames=frames, seed=opts.seed)
    f4 = ".4f"
    return [Table(
        title="Rate from one frame (50 ms, default sensor): rms error vs the Cramér-Rao bound",
        columns=("cell", "frames", "solved", "sign right", "rms x", "rms y", "rms z",
                 "bound x", "bound y", "bound z", "across / bound", "median ms"),
        rows=tuple(rows), formats=("", "d", "d", "d", f4, f4, f4, f4, f4, f4, ".2f", ".1f"),
        notes=("deg/s.  Targets: across the boresight <= 0.01 deg/s 1 sigma and within 1.5x "
               "of the bound at 3 deg/s; about the boresight <= 0.05 deg/s at 3 deg/s; "
               "<= 0.03 deg/s across at 10 deg/s three-axis.  'sign right': frames whose sign "
               "the frame itself resolved correctly (only a rolling shutter can); the errors "
               "take the sign nearest the truth.  Time: solve + rate, one core.",))]


def _sequence(sensor, catalog, rng, motion, frames):
    from ...pipeline.frame import FrameData
    from ...sim.render import render
    from ...sim.scene import scene_sequence

    ra, dec, roll = _pointing(rng)
    scenes = scene_sequence(ra, dec, roll, sensor=sensor, exposure_s=EXPOSURE_S, frames=frames,
                            interval_s=0.1, motion=motion, catalog=catalog)
    return [FrameData(sensor=sensor, rng=rng, index=k, scene=s, frame=render(s, sensor, rng=rng),
                      frame_interval_s=0.1) for k, s in enumerate(scenes)]


def bench_loop(sensor, *, sequences: int, frames: int, seed: int, method: str = "mlfit"):
    """Rows (case, mode, frames, correct %, re-acquisitions, acquisitions, median cross err,
    rms rate err x/y/z, median ms while tracking)."""
    from ...catalog.load import load_catalog
    from ...pipeline.loop import LoopConfig, Tracker, lis_acquisition, loop_summary
    from ...sim.attitude import AngularMotion

    catalog = load_catalog()
    acquire = lis_acquisition(catalog=catalog)
    rng = np.random.default_rng(seed)
    cases = [("10 deg/s three-axis", AngularMotion.constant(np.full(3, 5.774 * DEG)),
              sequences, frames),
             ("slew 0 -> 10 deg/s in 2 s", AngularMotion(accel_rad_s2=np.array([4.33, 2.5, 0.0])
                                                         * DEG), max(2, sequences // 5), 21)]
    rows = []
    for label, motion, n_seq, n_frames in cases:
        per_mode: dict[str, list] = {m: [] for m in ("gyro", "gyro_free", "gyro_fail")}
        for _ in range(n_seq):
            seq = _sequence(sensor, catalog, rng, motion, n_frames)
            for mode in per_mode:
                tr = Tracker(acquire=acquire, catalog=catalog, method=method, mode=mode,
                             config=LoopConfig(gyro_fail_frame=n_frames // 2))
                per_mode[mode].extend(tr.run(seq))
        for mode, recs in per_mode.items():
            s = loop_summary(recs)
            rows.append((label, mode, s["frames"], 100 * s["correct_frac"], s["reacquisitions"],
                         s["acquisitions"], s["cross_err_median_arcsec"],
                         *s["rate_err_rms_deg_s"], s["time_ms_median_tracking"]))
    return rows


def run_loop_section(opts: BenchOptions, sensor) -> list[Table]:
    n_seq, n_frames = (3, 20) if opts.quick else (opts.loop_sequences, opts.loop_frames)
    rows = bench_loop(sensor, sequences=n_seq, frames=n_frames, seed=opts.seed)
    f4 = ".4f"
    return [Table(
        title=f"Tracking loop: {n_seq} sequences of {n_frames} frames (10 Hz, 50 ms), "
              "lost in space on the first frame",
        columns=("case", "mode", "frames", "correct %", "re-acq", "acq", "median err \"",
                 "rate rms x", "rate rms y", "rate rms z", "ms/frame tracking"),
        rows=tuple(rows), formats=("", "", "d", ".2f", "d", "d", ".1f", f4, f4, f4, ".2f"),
        notes=("correct: cross-boresight error within 3x the stated sigma (or 10\").  "
               "Targets: gyro-free >= 99 % correct at 10 deg/s; the slew tracked throughout; "
               "per-frame cost while tracking <= the gyro mode's + 1 ms (same frames, same "
               "run).  The gyro-free loop acquires twice at the start: one global-shutter "
               "frame gives the rate only up to its sign.",))]
