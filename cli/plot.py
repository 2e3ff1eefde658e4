"""``starsmear plot``: figures from a sweep results file."""

from __future__ import annotations

from pathlib import Path

NAME = "plot"
HELP = "plot a sweep's results: error and extraction rate vs rate, and a rate x exposure heat map"


def add_arguments(p) -> None:
    p.add_argument("results", metavar="RESULTS", help="results file of `starsmear sweep` (.csv/.parquet)")
    p.add_argument("-o", "--output", default=None, metavar="PLOT.png",
                   help="image file (default RESULTS with .png)")


def run(args) -> int:
    from starsmear.cli.common import atomic_output
    from starsmear.experiments.plots import plot_sweep
    from starsmear.experiments.results_io import read_rows

    rows = read_rows(args.results)
    out = Path(args.output) if args.output else Path(args.results).with_suffix(".png")
    with atomic_output(out, suffix=out.suffix) as tmp:
        plot_sweep(rows, tmp)
    print(out)
    return 0
