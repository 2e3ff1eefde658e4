"""``starsmear bench``: benchmarks against peers and accuracy against the Cramér-Rao bound."""

from __future__ import annotations

NAME = "bench"
HELP = ("benchmark render, templates, extraction and full-frame detection against peers "
        "(naive numpy, GalSim, SEP) and every method's error against the Cramér-Rao bound; "
        "prints and writes a Markdown table")


def add_arguments(p) -> None:
    from starsmear.experiments.bench import add_arguments as add

    add(p)


def run(args) -> int:
    from starsmear.experiments.bench import run as run_bench

    return run_bench(args)
