"""``starsmear sweep``: a grid of rates x exposures x methods, locally or on Dask."""

from __future__ import annotations

from pathlib import Path

from ..core.errors import StarsmearError

NAME = "sweep"
HELP = ("run a grid of angular rates x exposures x methods (one row per cell), "
        "in parallel on Dask, resumable")


def _floats(name):
    from ..core.validate import numbers_list

    return lambda text: numbers_list(name, text)


def add_arguments(p) -> None:
    p.add_argument("--grid", metavar="GRID.toml",
                   help="grid file (same schema as experiments/table*.toml); options below override it")
    p.add_argument("--rates", metavar="R1,R2,...", help="composite angular rates (deg/s)")
    p.add_argument("--exposures-ms", metavar="E1,E2,...", help="exposures (ms)")
    p.add_argument("--methods", metavar="M1,M2,...", help="extraction methods (see `starsmear extract --help`)")
    p.add_argument("--rate-axis-deg", metavar="A1,A2,...",
                   help="rate directions in the sensor x-y plane, deg from +x towards +y (default 30)")
    p.add_argument("--frames", type=int, default=None, help="frames per condition (default 100)")
    p.add_argument("--seed", type=int, default=None, help="seed of everything (default 0)")
    p.add_argument("--sensor", metavar="NAME|SENSOR.toml",
                   help="a shipped sensor (paper, global-shutter, has2-100ke) or a TOML file")
    p.add_argument("--vary", action="append", default=[], metavar="NAME=V1,V2,...",
                   help="an extra axis over any sensor field (read_noise_e, full_well_e, "
                        "row_readout_us, ...), tracking field (gyro_noise_rad_s, "
                        "attitude_error_rad, ...) or max_tracked / window_px / guide_mag_max / "
                        "model_scale_error_ppm / frame_interval_ms; repeatable (a product); "
                        "results gain one column per axis")
    p.add_argument("--motion", metavar="FILE",
                   help="a maneuver file (as render --motion: CSV or TOML), added to every "
                        "condition's rate; grid key `motion`")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, default=None,
                   help="local worker processes (default: all cores; 1 runs in-process)")
    g.add_argument("--scheduler", metavar="ADDRESS", help="existing Dask scheduler, tcp://host:port")
    p.add_argument("--chunk-frames", type=int, default=10, help="frames per task (default 10)")
    p.add_argument("--loop", choices=("gyro", "gyro_free", "gyro_fail"), default=None,
                   help="run the tracking loop over sequences of full frames (lost in space on "
                        "the first) instead of independent frames; --methods are the tracking "
                        "extractors")
    p.add_argument("--sequence-frames", type=int, default=None, metavar="N",
                   help="frames per sequence of a --loop sweep (default 100; one task each)")
    p.add_argument("--resume", action="store_true", help="continue an interrupted sweep")
    p.add_argument("--overwrite", action="store_true", help="replace an existing results file")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("-o", "--output", required=True, metavar="RESULTS",
                   help="results file (.csv or .parquet); per-task parts go to RESULTS.parts/")


def _value(text: str):
    """A number where the text is one (whole numbers stay whole), else the text."""
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def _vary(text: str) -> tuple[str, list]:
    """``NAME=V1,V2,...`` -> (name, values); the grid checks the name and the values."""
    name, sep, values = text.partition("=")
    vals = [_value(v.strip()) for v in values.split(",") if v.strip()]
    if not sep or not name.strip() or not vals:
        raise StarsmearError(f"--vary needs NAME=V1,V2,..., got {text!r}")
    return name.strip(), vals


def build_grid(args):
    from ..core.tomlfile import read_toml
    from ..experiments.grid import Grid

    data: dict = {}
    if args.grid:
        data = read_toml(args.grid, kind="grid")
        for meta in ("table", "sweep", "paper_exposures_ms"):  # reproduce-only keys
            data.pop(meta, None)
    if args.rates is not None:
        data["rates_deg_s"] = _floats("--rates")(args.rates)
    if args.exposures_ms is not None:
        data["exposures_ms"] = _floats("--exposures-ms")(args.exposures_ms)
    if args.rate_axis_deg is not None:
        data["rate_axis_deg"] = _floats("--rate-axis-deg")(args.rate_axis_deg)
    if args.methods is not None:
        data["methods"] = [m.strip() for m in args.methods.split(",") if m.strip()]
        if not data["methods"]:
            raise StarsmearError("--methods is empty")
    if args.frames is not None:
        data["frames"] = args.frames
    if args.loop is not None:
        data["loop"] = args.loop
    if args.sequence_frames is not None:
        data["sequence_frames"] = args.sequence_frames
    if args.seed is not None:
        data["seed"] = args.seed
    if args.sensor:
        from ..sim.sensor import Sensor, sensor_path

        path = sensor_path(args.sensor)
        Sensor.from_toml(path)  # validate, with the sensor file's messages
        s = read_toml(path, kind="sensor")
        data["sensor"] = {**data.get("sensor", {}), **s.get("sensor", s)}
    if args.motion is not None:
        data["motion"] = args.motion
        data.pop("motion_text", None)
    for text in args.vary:
        name, values = _vary(text)
        data["vary"] = {**data.get("vary", {}), name: values}
    for key, opt in (("rates_deg_s", "--rates"), ("exposures_ms", "--exposures-ms"),
                     ("methods", "--methods")):
        if key not in data:
            raise StarsmearError(f"the grid needs {opt} (or a --grid file that sets {key})")
    return Grid.from_mapping(data, source=args.grid or "sweep")


def _check_options(args) -> None:
    """The sweep's own options, with their names, before the grid or any file."""
    from ..core import validate

    if args.resume and args.overwrite:
        raise StarsmearError("--resume and --overwrite contradict each other: --resume "
                             "continues the run, --overwrite starts it again")
    if args.frames is not None:
        validate.whole("--frames", args.frames, minimum=1, maximum=validate.MAX_FRAMES)
    if args.seed is not None:
        validate.seed("--seed", args.seed)
    if args.workers is not None:
        validate.whole("--workers", args.workers, minimum=1)
    validate.whole("--chunk-frames", args.chunk_frames, minimum=1)


def run(args) -> int:
    from ..experiments.results_io import check_results_path
    from ..experiments.sweep import run_sweep

    _check_options(args)
    grid = build_grid(args)
    check_results_path(args.output)
    out = run_sweep(grid, Path(args.output), workers=args.workers, scheduler=args.scheduler,
                    resume=args.resume, overwrite=args.overwrite, chunk_frames=args.chunk_frames,
                    progress=None if not args.no_progress else False)
    print(out)
    return 0
