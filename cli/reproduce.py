"""``starsmear reproduce``: the paper's Tables 2-7 and Figures 6-7, side by side with ours."""

from __future__ import annotations

NAME = "reproduce"
HELP = ("reproduce the paper's Tables 2-7 and Figures 6-7: writes tables.csv, table2-7.md, "
        "fig6.png, fig7.png and report.md")


def add_arguments(p) -> None:
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="output folder")
    p.add_argument("--frames", type=int, default=100, help="frames per condition (default 100)")
    p.add_argument("--seed", type=int, default=0, help="seed of everything (default 0)")
    p.add_argument("--workers", type=int, default=None,
                   help="local worker processes (default: all cores; 1 runs in-process)")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run in DIR")
    p.add_argument("--paper-methods-only", action="store_true",
                   help="skip our stronger methods (streak, mlfit)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args) -> int:
    from ..core import validate
    from ..core.files import check_output_folder
    from ..experiments.reproduce import run_reproduce

    validate.whole("--frames", args.frames, minimum=1, maximum=validate.MAX_FRAMES)
    validate.seed("--seed", args.seed)
    if args.workers is not None:
        validate.whole("--workers", args.workers, minimum=1)
    check_output_folder(args.output)
    out = run_reproduce(args.output, frames=args.frames, seed=args.seed, workers=args.workers,
                        resume=args.resume, progress=False if args.no_progress else None,
                        extra_methods=not args.paper_methods_only)
    print(f"wrote {out}/tables.csv, table2-7.md, fig6.png, fig7.png, report.md")
    return 0
