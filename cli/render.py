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
    p.add_argument("-o", "--output", required=True, metavar="FRAME.fits", help="output FITS file")
    p.add_argument("--png", default=None, metavar="PREVIEW.png",
                   help="also write a PNG preview with the guide stars marked")


def _numbered(path: Path, k: int, frames: int) -> Path:
    if frames == 1:
        return path
    return path.with_name(f"{path.stem}_{k:04d}{path.suffix}")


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


def _check(args, sensor, rate):
    """Every refusal before any work or file: numbers, paths, the size of the job."""
    out = Path(args.output)
    paths = [_numbered(out, k, args.frames) for k in range(args.frames)]
    pngs = [_numbered(Path(args.png), k, args.frames) for k in range(args.frames)] if args.png else []
    for p in paths[:1] + pngs[:1]:
        check_output(p)
    # numbered names of two different bases never meet: comparing the bases is enough
    # (a later name that is a folder is refused by atomic_write, before any file appears)
    check_outputs_distinct(("-o", out), ("--png", args.png))
    streak = _streak_px(sensor, rate, args.exposure_ms * 1e-3)
    if streak > validate.MAX_SMEAR_PX:
        raise StarsmearError(
            f"--rate {args.rate} for --exposure-ms {args.exposure_ms:g} smears a star over about "
            f"{streak:.0f} px, more than the {validate.MAX_SMEAR_PX:.0f} px "
            "that render takes (its time grows with the square of the streak); lower the rate "
            "or the exposure")
    bytes_each = sensor.width_px * sensor.height_px * (4 if args.ideal else 2) + 400_000
    _check_space(paths, bytes_each)
    return paths, pngs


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

    from ..catalog.stars import julian_year_tt

    if args.epoch is not None:
        julian_year_tt(args.epoch)  # a malformed epoch is refused before any work
    sensor = load_sensor(args.sensor)
    seed = int(np.random.SeedSequence().entropy % 2 ** 31) if args.seed is None else args.seed
    paths, pngs = _check(args, sensor, rate)

    from ..experiments.progress import Progress
    from ..sim.attitude import AngularMotion
    from ..sim.fitsio import write_fits
    from ..sim.render import render
    from ..sim.scene import scene_sequence

    scenes = scene_sequence(np.radians(args.ra), np.radians(args.dec), np.radians(args.roll),
                            sensor=sensor, exposure_s=exposure_ms * 1e-3, frames=args.frames,
                            interval_s=interval_ms * 1e-3,
                            motion=AngularMotion.constant(rate), epoch=args.epoch)
    with contextlib.ExitStack() as stack, Progress(len(scenes), "render") as bar:
        # every file appears only if all succeed
        bar.enabled = bar.enabled and len(scenes) > 1
        for k, scene in enumerate(scenes):
            # frame k's noise: SeedSequence([seed, k]) -- independent streams, reproducible
            rng = np.random.default_rng([seed, k])
            frame = render(scene, sensor, rng=rng, ideal=args.ideal)
            frame = type(frame)(**{**frame.__dict__, "seed": seed})
            tmp = stack.enter_context(atomic_write(paths[k], suffix=".fits"))
            write_fits(frame, tmp)
            if pngs:
                from ..sim.preview import write_png
                tmp_png = stack.enter_context(atomic_write(pngs[k], suffix=".png"))
                write_png(frame, tmp_png)
            log.info("wrote %s (%d stars, %d guide)", paths[k], len(frame.truth),
                     int(frame.truth["GUIDE"].sum()))
            bar.advance()
    return 0
