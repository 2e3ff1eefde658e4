"""``starsmear track``: the tracking loop over a sequence of frames, without a gyro by default."""

from __future__ import annotations

import csv
import math

NAME = "track"
HELP = ("run the tracking loop over a sequence of FITS frames (lost in space on the first, "
        "then tracking with the sensor's own rate); one CSV row per frame")

MODES = ("gyro_free", "gyro", "gyro_fail")


def add_arguments(p) -> None:
    p.description = HELP + (".  Columns: frame, file, ra_deg, dec_deg, roll_deg, the rate and "
                            "its sigma (deg/s), mode (lost-in-space / tracking / lost), "
                            "stars_matched, and, where the frames have a TRUTH table, the "
                            "attitude and rate errors.")
    p.add_argument("frames", nargs="+", metavar="FRAME.fits",
                   help="frames written by `starsmear render --frames`, in time order")
    p.add_argument("--sensor", metavar="SENSOR.toml", default=None,
                   help="the camera model (default: the one recorded in the frames)")
    p.add_argument("--method", default="mlfit", metavar="NAME",
                   help="extractor of the tracking windows (default mlfit)")
    p.add_argument("--mode", choices=MODES, default="gyro_free",
                   help="gyro_free (default); gyro: a simulated gyro (the frames' recorded rate "
                        "plus the tracking defaults' bias and noise); gyro_fail: the gyro until "
                        "--gyro-fail-frame")
    p.add_argument("--gyro-fail-frame", type=int, default=None, metavar="K",
                   help="first frame without the gyro (gyro_fail; default: half the sequence)")
    p.add_argument("--max-windows", type=int, default=16, metavar="N",
                   help="tracking windows per frame, brightest guide stars (default 16)")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated gyro (default 0)")
    p.add_argument("-o", "--output", required=True, metavar="TRACK.csv")
    p.add_argument("--png", default=None, metavar="PLOT.png",
                   help="also plot the attitude error and the rate per frame")


COLUMNS = ["frame", "file", "t_s", "ra_deg", "dec_deg", "roll_deg", "rate_x_deg_s",
           "rate_y_deg_s", "rate_z_deg_s", "rate_sigma_x_deg_s", "rate_sigma_y_deg_s",
           "rate_sigma_z_deg_s", "mode", "reacquired", "stars_matched", "sigma_arcsec",
           "cross_err_arcsec", "roll_err_arcsec", "rate_err_x_deg_s", "rate_err_y_deg_s",
           "rate_err_z_deg_s", "correct", "time_ms"]


def _read(paths, sensor_path):
    from ..catalog.stars import utc_time
    from ..core.errors import StarsmearError
    from ..sim.fitsio import read_frame
    from .common import load_sensor

    frames = [read_frame(p) for p in paths]
    sensor = load_sensor(sensor_path) if sensor_path else None
    ref = frames[0].sensor
    for p, f in zip(paths, frames, strict=True):
        if f.ideal:
            raise StarsmearError(f"{p} is an --ideal frame (expected electrons); the loop "
                                 "works on quantised frames")
        if sensor is None and f.sensor != ref:
            raise StarsmearError(f"{p} was recorded by a different sensor than {paths[0]}; "
                                 "a sequence comes from one sensor")
        if sensor is not None and (f.pixels.shape != (sensor.height_px, sensor.width_px)):
            raise StarsmearError(f"{p} is {f.pixels.shape[1]} x {f.pixels.shape[0]} px, the "
                                 f"sensor {sensor.width_px} x {sensor.height_px}")
    t = [utc_time(f.epoch) for f in frames]
    dt = [float((b - a).sec) for a, b in zip(t[:-1], t[1:], strict=True)]
    for k, d in enumerate(dt):
        if not d > 0:
            raise StarsmearError(f"frame times must increase: {paths[k + 1]} (DATE-OBS "
                                 f"{frames[k + 1].epoch}) is not after {paths[k]} "
                                 f"({frames[k].epoch})")
    return frames, [0.0] + dt, sensor or ref


def _fmt(v):
    if isinstance(v, bool):
        return int(v)
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    return v


def _plot(records, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..core.files import atomic_write

    k = [r.frame for r in records]
    fig, ax = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    ax[0].semilogy(k, [r.cross_err_arcsec for r in records], "o-", ms=3, label="cross-boresight")
    ax[0].semilogy(k, [r.sigma_arcsec for r in records], "--", label="stated 1 sigma")
    acq = [r.frame for r in records if r.mode != "tracking"]
    for a in acq:
        ax[0].axvline(a, color="0.8", lw=0.8)
    ax[0].set_ylabel("attitude error (arcsec)")
    ax[0].legend(fontsize=8)
    for i, name in enumerate("xyz"):
        ax[1].plot(k, [r.rate_deg_s[i] for r in records], "o-", ms=3, label=f"omega_{name}")
    ax[1].set_ylabel("rate (deg/s)")
    ax[1].set_xlabel("frame (grey lines: lost in space)")
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    with atomic_write(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)


def run(args) -> int:
    import dataclasses

    import numpy as np

    from ..catalog.load import load_catalog
    from ..core.errors import StarsmearError
    from ..core.files import atomic_write
    from ..extract.registry import METHODS
    from ..pipeline.frame import FrameData
    from ..pipeline.loop import LoopConfig, Tracker, lis_acquisition
    from .common import check_output, check_outputs_distinct, check_seed

    if args.method not in METHODS:
        raise StarsmearError(f"unknown --method {args.method!r}; one of {', '.join(METHODS)}")
    if not 1 <= args.max_windows <= 1000:
        raise StarsmearError("--max-windows must be between 1 and 1000")
    check_seed(args.seed)
    check_output(args.output)
    if args.png:
        check_output(args.png)
        check_outputs_distinct(("-o", args.output), ("--png", args.png))
    frames, dts, sensor = _read(args.frames, args.sensor)
    n = len(frames)
    fail = args.gyro_fail_frame if args.gyro_fail_frame is not None else n // 2
    if args.mode == "gyro_fail" and not 0 <= fail <= n:
        raise StarsmearError(f"--gyro-fail-frame must be between 0 and {n}")
    cfg = LoopConfig(max_windows=args.max_windows, gyro_fail_frame=max(fail, 0))
    catalog = load_catalog()
    rng = np.random.default_rng(args.seed)
    inputs = [FrameData(sensor=sensor, rng=rng, index=k, frame=dataclasses.replace(f, sensor=sensor),
                        frame_interval_s=dts[k] if k else 0.1) for k, f in enumerate(frames)]
    tracker = Tracker(acquire=lis_acquisition(catalog=catalog), catalog=catalog,
                      method=args.method, mode=args.mode, config=cfg)
    records = tracker.run(inputs)
    with atomic_write(args.output) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(COLUMNS)
        for r, path in zip(records, args.frames, strict=True):
            w.writerow([_fmt(v) for v in (
                r.frame, path, r.t_s, r.ra_deg, r.dec_deg, r.roll_deg, *r.rate_deg_s,
                *r.rate_sigma_deg_s, r.mode, r.reacquired, r.stars_matched, r.sigma_arcsec,
                r.cross_err_arcsec, r.roll_err_arcsec, *r.rate_err_deg_s,
                None if r.correct is None else bool(r.correct), round(r.time_ms, 3))])
    if args.png:
        _plot(records, args.png)
    solved = sum(r.solved for r in records)
    print(f"starsmear track: {solved}/{n} frames solved, "
          f"{sum(r.mode == 'lost-in-space' for r in records)} lost-in-space, "
          f"{sum(r.reacquired for r in records)} re-acquisitions -> {args.output}")
    return 0
