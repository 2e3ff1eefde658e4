"""``starsmear plot``: figures from a sweep results file."""

from __future__ import annotations

from pathlib import Path

from ..core.errors import StarsmearError

NAME = "plot"
HELP = "plot a sweep's results: error and extraction rate vs rate, and a rate x exposure heat map"


def add_arguments(p) -> None:
    p.add_argument("results", metavar="RESULTS", help="results file of `starsmear sweep` (.csv/.parquet)")
    p.add_argument("-o", "--output", default=None, metavar="PLOT.png",
                   help="image file (default RESULTS with .png)")


def run(args) -> int:
    from ..experiments.plots import plot_sweep
    from ..experiments.results_io import read_rows
    from .common import check_output

    out = Path(args.output) if args.output else Path(args.results).with_suffix(".png")
    if out.suffix.lower() != ".png":
        raise StarsmearError(f"the plot is a PNG image: {out} must end in .png")
    if out.resolve() == Path(args.results).resolve():
        raise StarsmearError(f"-o {out} would overwrite the results file")
    check_output(out)
    rows = read_rows(args.results)
    plot_sweep(rows, out)  # written atomically
    print(out)
    return 0
