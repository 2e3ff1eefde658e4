"""``starsmear render``: render a frame (or a sequence) to FITS, with an optional PNG preview."""

from __future__ import annotations

import contextlib
import logging
from pathlib import Path

import numpy as np

from ..core import validate
from ..core.errors import StarsmearError
from ..core.files import atomic_write, check_free_space
from .common import (
    add_pointing_arguments,
    check_output,
    check_outputs_distinct,
    check_pointing,
    check_seed,
    finite_float,
    load_sensor,
    parse_rate,
)

NAME = "render"
HELP = "render a star-sensor frame (FITS with WCS and a TRUTH table; optional PNG preview)"

log = logging.getLogger(__name__)


def add_arguments(p) -> None:
    add_pointing_arguments(p)
    p.add_argument("--rate", default="0,0,0", metavar="WX,WY,WZ",
                   help="body rate about the sensor x, y, z axes (deg/s; default 0,0,0)")
    p.add_argument("--exposure-ms", type=float, default=50.0, metavar="MS",
                   help="exposure time (ms; default 50)")
    p.add_argument("--seed", type=int, default=0, metavar="N",
                   help="noise seed; the same command and seed write the same bytes (default 0)")
    p.add_argument("--ideal", action="store_true",
                   help="float32 expected electrons: no noise, no quantisation")
    p.add_argument("--frames", type=int, default=1, metavar="K",
                   help="render K frames of one continuous rotation: FRAME_0000.fits ...")
    p.add_argument("--frame-interval-ms", type=float, default=None, metavar="MS",
                   help="time between frame mid-exposures (ms; default: the exposure)")
    p.add_argument("--motion", default=None, metavar="FILE",
                   help="a maneuver: body-rate profile (CSV t_s,wx_deg_s,wy_deg_s,wz_deg_s), "
                        "attitude series (CSV t_s,qw,qx,qy,qz) or "
                        "TOML (segments of constant angular acceleration, a rate series, "
                        "jitter sinusoids or a PSD); t = 0 where frame 0's light starts; "
                        "added to --rate")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, default=None, metavar="W",
                   help="render the frames on W local Dask worker processes (default 1: "
                        "in this process)")
    g.add_argument("--scheduler", metavar="ADDRESS",
                   help="render on an existing Dask cluster, tcp://host:port (a shared folder)")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted --frames run: only the missing frames")
    p.add_argument("--chunk-frames", type=int, default=None, metavar="N",
                   help="frames per task (default: K / (8 workers), within 10-50)")
    p.add_argument("-o", "--output", required=True, metavar="FRAME.fits", help="output FITS file")
    p.add_argument("--png", default=None, metavar="PREVIEW.png",
                   help="also write a PNG preview with the guide stars marked")


def _numbered(path: Path, k: int, frames: int) -> Path:
    from ..experiments.dataset import frame_path

    return frame_path(path, k, frames)


def _streak_px(sensor, rate_rad_s: np.ndarray, exposure_s: float) -> float:
    """Upper bound of a star's smear length: cross-boresight rate at the focal length plus
    the roll rate at the farthest detector corner."""
    wx, wy, wz = (abs(float(v)) for v in rate_rad_s)
    r_corner = float(np.hypot(max(sensor.cx_px, sensor.width_px - 1 - sensor.cx_px),
                              max(sensor.cy_px, sensor.height_px - 1 - sensor.cy_px)))
    return (float(np.hypot(wx, wy)) * sensor.focal_length_px + wz * r_corner) * exposure_s


def _check_space(paths: list[Path], bytes_each: int) -> None:
    parent = paths[0].parent if str(paths[0].parent) else Path(".")
    check_free_space(parent, int(bytes_each * len(paths) * 1.1),
                     what=f"the {'sequence' if len(paths) > 1 else 'frame'}")


def _check(args, sensor, rate, max_rate=None):
    """Every refusal before any work or file: numbers, paths, the size of the job."""
    out = Path(args.output)
    paths = [_numbered(out, k, args.frames) for k in range(args.frames)]
    pngs = [_numbered(Path(args.png), k, args.frames) for k in range(args.frames)] if args.png else []
    for p in paths[:1] + pngs[:1]:
        check_output(p)
    # numbered names of two different bases never meet: comparing the bases is enough
    # (a later name that is a folder is refused by atomic_write, before any file appears)
    check_outputs_distinct(("-o", out), ("--png", args.png))
    if args.frames > 1:
        from ..experiments.dataset import index_path

        check_output(index_path(out), what="index file")
    if max_rate is None:
        streak = _streak_px(sensor, rate, args.exposure_ms * 1e-3)
        what = f"--rate {args.rate}"
    else:  # a maneuver: its fastest rate, about the worst axis
        streak = _streak_px(sensor, np.full(3, max_rate), args.exposure_ms * 1e-3)
        what = f"--motion {args.motion} (up to {np.degrees(max_rate):.3g} deg/s)"
    if streak > validate.MAX_SMEAR_PX:
        raise StarsmearError(
            f"{what} for --exposure-ms {args.exposure_ms:g} smears a star over about "
            f"{streak:.0f} px, more than the {validate.MAX_SMEAR_PX:.0f} px "
            "that render takes (its time grows with the square of the streak); lower the rate "
            "or the exposure")
    bytes_each = sensor.width_px * sensor.height_px * (4 if args.ideal else 2) + 400_000
    _check_space(paths, bytes_each)
    return paths, pngs


def _job(args, sensor, seed: int, exposure_ms: float, interval_ms: float, motion_file):
    from ..experiments.dataset import FrameJob

    return FrameJob(ra_deg=float(args.ra), dec_deg=float(args.dec), roll_deg=float(args.roll),
                    # the degrees as given: np.radians of them is parse_rate's vector, bit for bit
                    rate_deg_s=tuple(validate.numbers_list("--rate", args.rate, count=3)),
                    exposure_ms=exposure_ms, interval_ms=interval_ms, frames=args.frames,
                    epoch=args.epoch, seed=seed, ideal=bool(args.ideal),
                    sensor=sensor.to_mapping(), output=str(Path(args.output).absolute()),
                    png=None if args.png is None else str(Path(args.png).absolute()),
                    motion_name=motion_file[0], motion_text=motion_file[1])


def _motion_file(path: str | None) -> tuple[str, str]:
    """(name, text) of --motion (parsed once here, so a bad file is refused before work)."""
    if path is None:
        return "", ""
    from ..sim.motion import load_motion

    prof = load_motion(path)
    return prof.name, Path(path).read_bytes().decode("utf-8")


def run(args) -> int:
    check_pointing(args)
    exposure_ms = finite_float("--exposure-ms", args.exposure_ms, positive=True,
                               maximum=validate.MAX_EXPOSURE_MS)
    rate = parse_rate(args.rate)
    validate.whole("--frames", args.frames, minimum=1, maximum=100_000)
    interval_ms = exposure_ms if args.frame_interval_ms is None else finite_float(
        "--frame-interval-ms", args.frame_interval_ms, positive=True,
        maximum=validate.MAX_INTERVAL_MS)
    if args.frames > 1 and interval_ms < exposure_ms:
        raise StarsmearError(f"--frame-interval-ms {interval_ms:g} is shorter than the "
                             f"exposure {exposure_ms:g} ms")
    check_seed(args.seed)
    if args.chunk_frames is not None:
        validate.whole("--chunk-frames", args.chunk_frames, minimum=1)
    if args.workers is not None:
        validate.whole("--workers", args.workers, minimum=1)
    if args.frames == 1 and (args.resume or args.workers not in (None, 1) or args.scheduler):
        raise StarsmearError("--workers, --scheduler and --resume go with --frames K > 1")
    if args.frames > 1 and (args.workers or 1) > 1 and not args.scheduler:
        from ..experiments.sweep import start_warm_forkserver

        # now, not when the tasks start: its ~1.9 s warm-up is the local cluster's start-up,
        # and this process has ~0.7 s of its own before it (a server running is kept)
        start_warm_forkserver("render")

    from ..catalog.stars import julian_year_tt

    if args.epoch is not None:
        julian_year_tt(args.epoch)  # a malformed epoch is refused before any work
    sensor = load_sensor(args.sensor)
    seed = int(np.random.SeedSequence().entropy % 2 ** 31) if args.seed is None else args.seed
    motion_file = _motion_file(args.motion)
    job = _job(args, sensor, seed, exposure_ms, interval_ms, motion_file)
    motion = job.motion(sensor)
    max_rate = None
    if motion_file[0]:
        from ..sim.scene import span_s

        span = span_s(sensor, exposure_ms * 1e-3)
        t_last = (args.frames - 1) * interval_ms * 1e-3
        motion.check_covers(-span / 2, t_last + span / 2,
                            what=f"a sequence of {args.frames} frames" if args.frames > 1
                            else "the frame")
        max_rate = motion.max_rate_rad_s(-span / 2, t_last + span / 2)
    paths, pngs = _check(args, sensor, rate, max_rate)

    if args.frames > 1:
        from ..experiments.dataset import render_frames

        index = render_frames(job, workers=args.workers or 1, scheduler=args.scheduler,
                              resume=args.resume, chunk_frames=args.chunk_frames)
        log.info("wrote %d frames and %s", args.frames, index)
        return 0

    from ..sim.fitsio import write_fits
    from ..sim.render import render
    from ..sim.scene import scene_sequence

    scene = scene_sequence(np.radians(args.ra), np.radians(args.dec), np.radians(args.roll),
                           sensor=sensor, exposure_s=exposure_ms * 1e-3, frames=1,
                           interval_s=interval_ms * 1e-3, motion=motion, epoch=args.epoch)[0]
    with contextlib.ExitStack() as stack:  # both files appear only if both succeed
        frame = render(scene, sensor, rng=np.random.default_rng([seed, 0]), ideal=args.ideal)
        frame = type(frame)(**{**frame.__dict__, "seed": seed})
        tmp = stack.enter_context(atomic_write(paths[0], suffix=".fits"))
        write_fits(frame, tmp)
        if pngs:
            from ..sim.preview import write_png
            tmp_png = stack.enter_context(atomic_write(pngs[0], suffix=".png"))
            write_png(frame, tmp_png)
        log.info("wrote %s (%d stars, %d guide)", paths[0], len(frame.truth),
                 int(frame.truth["GUIDE"].sum()))
    return 0
