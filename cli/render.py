"""``starsmear render``: render a frame (or a sequence) to FITS, with an optional PNG preview."""

from __future__ import annotations

import contextlib
import logging
import shutil
from pathlib import Path

import numpy as np

from starsmear.cli.common import (
    add_pointing_arguments,
    atomic_output,
    finite_float,
    load_sensor,
    parse_rate,
)
from starsmear.core.errors import StarsmearError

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


def _check_space(paths: list[Path], bytes_each: int) -> None:
    parent = paths[0].parent if str(paths[0].parent) else Path(".")
    if not parent.is_dir():
        raise StarsmearError(f"output folder does not exist: {parent}")
    need = bytes_each * len(paths)
    free = shutil.disk_usage(parent).free
    if need * 1.1 + 16 * 2 ** 20 > free:
        raise StarsmearError(f"the sequence needs about {need / 2**20:.0f} MiB but only "
                             f"{free / 2**20:.0f} MiB are free in {parent}")


def run(args) -> int:
    from starsmear.sim.attitude import AngularMotion
    from starsmear.sim.fitsio import write_fits
    from starsmear.sim.render import render
    from starsmear.sim.scene import scene_sequence

    for name in ("ra", "dec", "roll"):
        finite_float(f"--{name}", getattr(args, name))
    exposure_ms = finite_float("--exposure-ms", args.exposure_ms, positive=True)
    rate = parse_rate(args.rate)
    if args.frames < 1:
        raise StarsmearError(f"--frames must be at least 1, got {args.frames}")
    if args.frames > 100_000:
        raise StarsmearError(f"--frames {args.frames} is too many (at most 100000)")
    interval_ms = exposure_ms if args.frame_interval_ms is None else finite_float(
        "--frame-interval-ms", args.frame_interval_ms, positive=True)
    if args.seed is not None and args.seed < 0:
        raise StarsmearError(f"--seed must not be negative, got {args.seed}")
    sensor = load_sensor(args.sensor)
    seed = int(np.random.SeedSequence().entropy % 2 ** 31) if args.seed is None else args.seed
    out = Path(args.output)
    paths = [_numbered(out, k, args.frames) for k in range(args.frames)]
    pngs = [_numbered(Path(args.png), k, args.frames) for k in range(args.frames)] if args.png else []
    bytes_each = sensor.width_px * sensor.height_px * (4 if args.ideal else 2) + 400_000
    _check_space(paths, bytes_each)
    scenes = scene_sequence(np.radians(args.ra), np.radians(args.dec), np.radians(args.roll),
                            sensor=sensor, exposure_s=exposure_ms * 1e-3, frames=args.frames,
                            interval_s=interval_ms * 1e-3,
                            motion=AngularMotion.constant(rate), epoch=args.epoch)
    with contextlib.ExitStack() as stack:  # every file appears only if all succeed
        for k, scene in enumerate(scenes):
            # frame k's noise: SeedSequence([seed, k]) -- independent streams, reproducible
            rng = np.random.default_rng([seed, k])
            frame = render(scene, sensor, rng=rng, ideal=args.ideal)
            frame = type(frame)(**{**frame.__dict__, "seed": seed})
            tmp = stack.enter_context(atomic_output(paths[k], suffix=".fits"))
            write_fits(frame, tmp)
            if pngs:
                from starsmear.sim.preview import write_png
                tmp_png = stack.enter_context(atomic_output(pngs[k], suffix=".png"))
                write_png(frame, tmp_png)
            log.info("wrote %s (%d stars, %d guide)", paths[k], len(frame.truth),
                     int(frame.truth["GUIDE"].sum()))
    return 0
