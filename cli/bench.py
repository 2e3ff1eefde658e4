"""``starsmear bench``: benchmarks against peers and accuracy against the Cramér-Rao bound."""

from __future__ import annotations

import sys

NAME = "bench"
HELP = ("benchmark render, templates, extraction and full-frame detection against peers "
        "(naive numpy, GalSim, SEP), every method's error against the Cramér-Rao bound, and "
        "(opt-in) sweep scaling and the calibration scan; prints and writes a Markdown table")

def add_arguments(p) -> None:
    from ..experiments.bench import DEFAULT_SECTIONS, SECTIONS

    p.add_argument("--quick", action="store_true", help="a reduced run of about a minute")
    p.add_argument("-o", "--output", default="bench.md", metavar="FILE",
                   help="Markdown file to write (default bench.md)")
    p.add_argument("--seed", type=int, default=0, help="seed of the rendered frames")
    p.add_argument("--reproduce-frames", type=int, default=None, metavar="N",
                   help="frames of the timed `starsmear reproduce` (default 10; quick 2)")
    p.add_argument("--sections", default=None,
                   help=f"comma-separated subset of {','.join(SECTIONS)} (default "
                        f"{','.join(DEFAULT_SECTIONS)}; sweep and calibrate take minutes)")
    g = p.add_argument_group("section render")
    g.add_argument("--render-window-px", type=int, default=20, metavar="N",
                   help="window size of the window-rendering timings (default 20)")
    g = p.add_argument_group("section sweep (1 vs 2 workers, fresh processes)")
    g.add_argument("--sweep-frames", default="50", metavar="N[,N2,...]",
                   help="frames per condition (4 conditions); several sizes fit start-up + "
                        "per-frame cost to each configuration (default 50)")
    g.add_argument("--sweep-repeats", type=int, default=None, metavar="R",
                   help="repeats of every configuration (default 3; quick 1)")
    g.add_argument("--sweep-chunk-frames", type=int, default=10, metavar="N",
                   help="frames per task (default 10)")
    g.add_argument("--sweep-methods", default="simple,traditional,streak,mlfit",
                   metavar="M1,M2,...", help="methods of the timed sweeps")
    g = p.add_argument_group("sections frames and dataset (render --frames, fresh processes)")
    g.add_argument("--dataset-frames", default="200,1000,2000", metavar="N[,N2,...]",
                   help="sequence lengths of the 1 vs 2 worker runs (default 200,1000,2000)")
    g.add_argument("--frames-repeats", type=int, default=None, metavar="R",
                   help="repeats of every fresh-process run (default: frames 7, dataset 1)")
    g = p.add_argument_group("section calibrate (the reproduction's calibration scan)")
    g.add_argument("--calibrate-frames", type=int, default=40, metavar="N",
                   help="frames of the calibrated cell (default 40)")
    g.add_argument("--calibrate-q", default="36000,40000,44000,48000,100000", metavar="Q1,...",
                   help="ADC full-scale charges to scan (e-)")
    g.add_argument("--calibrate-windows", default="10,13,16", metavar="N1,...",
                   help="window budgets to scan")
    g.add_argument("--calibrate-workers", type=int, default=1, metavar="W",
                   help="workers of the calibration sweeps (default 1: in-process)")
    g = p.add_argument_group("sections rate and loop (the rate from the image, the gyro-free loop)")
    g.add_argument("--rate-frames", type=int, default=100, metavar="N",
                   help="random pointings per cell of the rate section (default 100)")
    g.add_argument("--loop-sequences", type=int, default=50, metavar="N",
                   help="sequences of the loop section at 10 deg/s (default 50)")
    g.add_argument("--loop-frames", type=int, default=100, metavar="N",
                   help="frames per sequence (default 100)")
    g = p.add_argument_group("section lis (lost in space vs rate, peers side by side)")
    g.add_argument("--lis-pointings", type=int, default=None, metavar="N",
                   help="random pointings per rate (default 1000, --quick 20)")
    g.add_argument("--lis-rates", default="0,1,3,5,10", metavar="R1,...",
                   help="rates (deg/s, random three-axis direction); default 0,1,3,5,10")
    g.add_argument("--lis-peer-frames", type=int, default=None, metavar="N",
                   help="of those, frames per rate given to each peer (default 100, quick 5)")
    g.add_argument("--tetra3rs-python", default=None, metavar="PYTHON",
                   help="the python of a virtual environment with tetra3rs (else not run)")
    g.add_argument("--cedar-python", default=None, metavar="PYTHON",
                   help="the python of a virtual environment with cedar-solve (else not run)")


def _list(text: str, kind=float) -> tuple:
    from ..core.errors import StarsmearError

    try:
        return tuple(kind(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise StarsmearError(f"expected a comma-separated list of numbers, got {text!r}") from None


def run(args) -> int:
    from ..core import validate
    from ..core.files import atomic_write, check_output
    from ..experiments.bench import (
        DEFAULT_SECTIONS,
        BenchOptions,
        check_sections,
        run_sections,
        to_markdown,
    )

    sections = (DEFAULT_SECTIONS if args.sections is None
                else check_sections(args.sections.split(",")))
    validate.seed("--seed", args.seed)
    if args.reproduce_frames is not None:
        validate.whole("--reproduce-frames", args.reproduce_frames, minimum=1,
                       maximum=validate.MAX_FRAMES)
    for n in _list(args.dataset_frames, int):
        validate.whole("--dataset-frames", n, minimum=2, maximum=validate.MAX_FRAMES)
    if args.frames_repeats is not None:
        validate.whole("--frames-repeats", args.frames_repeats, minimum=1)
    for name, v in (("--rate-frames", args.rate_frames), ("--loop-sequences", args.loop_sequences),
                    ("--loop-frames", args.loop_frames)):
        validate.whole(name, v, minimum=1, maximum=validate.MAX_FRAMES)
    for name in ("lis_pointings", "lis_peer_frames"):
        if getattr(args, name) is not None:
            validate.whole("--" + name.replace("_", "-"), getattr(args, name), minimum=1,
                           maximum=validate.MAX_FRAMES)
    check_output(args.output)
    opts = BenchOptions(
        quick=args.quick, seed=args.seed, reproduce_frames=args.reproduce_frames,
        render_window_px=args.render_window_px, sweep_frames=_list(args.sweep_frames, int),
        sweep_repeats=args.sweep_repeats, sweep_chunk_frames=args.sweep_chunk_frames,
        sweep_methods=tuple(m for m in args.sweep_methods.split(",") if m),
        calibrate_frames=args.calibrate_frames, calibrate_q_e=_list(args.calibrate_q),
        calibrate_windows=_list(args.calibrate_windows, int), calibrate_workers=args.calibrate_workers,
        dataset_frames=_list(args.dataset_frames, int), frames_repeats=args.frames_repeats,
        rate_frames=args.rate_frames, loop_sequences=args.loop_sequences,
        loop_frames=args.loop_frames,
        lis_pointings=args.lis_pointings, lis_rates=_list(args.lis_rates),
        lis_peer_frames=args.lis_peer_frames, tetra3rs_python=args.tetra3rs_python,
        cedar_python=args.cedar_python)
    text = to_markdown(run_sections(sections, opts), opts)
    with atomic_write(args.output) as tmp:
        tmp.write_text(text)
    sys.stdout.write(text)
    return 0
