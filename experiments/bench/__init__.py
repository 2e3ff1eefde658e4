"""Benchmarks against peers, accuracy against the Cramér-Rao bound, and the renderer's and
the sweeps' timings: ``starsmear bench``.

    starsmear bench [--quick] [-o BENCH.md] [--seed 0] [--sections render,extract,...]

Every section composes the pipeline's stages (:mod:`pipeline.stages`) as the sweeps do and
times its part; every row is measured in the same run as its comparison, as the median of
repeated runs (wall time, ``time.perf_counter``); ratios are of medians.  A section is a
module here with ``run_section(options, sensor) -> list[Table]``; the library returns the
tables (and their Markdown, :func:`to_markdown`), the CLI prints and writes them.

Sections (the default list is :data:`DEFAULT_SECTIONS`; ``sweep``, ``dataset``, ``calibrate``,
``rate`` and ``loop`` take minutes and run only when named):

``render``
    the renderer stage by stage: whole frame and windows against their targets, and the
    windows of the sweeps (:mod:`.render`);
``peers``
    a full 1024^2 frame vs a naive numpy renderer and GalSim (:mod:`.peers`);
``templates``
    the 7 x 7 templates: ``simple``, ``complex`` (closed form), eq (4) by quadrature;
``extract``
    every registered method on one frame's tracking windows (:mod:`.extraction`);
``fullframe``
    full-frame detection (:mod:`extract.fullframe`) vs SEP on the same frames;
``crlb``
    every method's rms error / CRLB along and across the streak vs rate and magnitude;
``reproduce``
    the wall time of ``starsmear reproduce --frames N``;
``frames``
    ``render --frames K`` end to end vs LOST's generator and the kernel (:mod:`.frames`);
``sweep`` (opt-in)
    ``starsmear sweep`` with 1 vs 2 local workers in fresh processes (:mod:`.sweep`);
``dataset`` (opt-in)
    ``render --frames N`` with 1 vs 2 local workers, N = 200 ... (:mod:`.dataset`);
``calibrate`` (opt-in, an experiment)
    the reproduction's calibration scan (:mod:`experiments.calibrate`);
``rate`` (opt-in)
    the body rate from one frame against its Cramér-Rao bound (:mod:`.rate`);
``loop`` (opt-in)
    the tracking loop with a gyro, without one, and with a failing gyro (:mod:`.rate`);
``lis`` (opt-in, minutes)
    lost in space from one frame vs rate, with tetra3rs and cedar-solve side by side in
    their own environments (:mod:`.lis`).

GalSim and SEP are bench-only dependencies, imported by their sections.
"""

from __future__ import annotations

import importlib
import logging
import os
from collections.abc import Sequence

from ...core.errors import StarsmearError
from ._common import BenchOptions, Table

log = logging.getLogger(__name__)

__all__ = ["SECTIONS", "DEFAULT_SECTIONS", "BenchOptions", "Table", "run_sections",
           "to_markdown", "run_bench"]

#: section name -> its module (under starsmear.experiments.bench), in report order
SECTIONS: dict[str, str] = {
    "render": "render", "peers": "peers", "templates": "templates", "extract": "extraction",
    "fullframe": "fullframe", "crlb": "crlb", "reproduce": "reproduce", "frames": "frames",
    "sweep": "sweep", "dataset": "dataset", "calibrate": "calibrate", "rate": "rate", "loop": "loop", "lis": "lis",
}
#: what ``starsmear bench`` runs without ``--sections`` (not the long sweep and calibrate)
DEFAULT_SECTIONS: tuple[str, ...] = ("render", "peers", "templates", "extract", "fullframe",
                                     "crlb", "reproduce", "frames")


def check_sections(sections: Sequence[str]) -> tuple[str, ...]:
    """The named sections in report order; an unknown name is a StarsmearError."""
    names = [s.strip() for s in sections if s.strip()]
    unknown = [s for s in names if s not in SECTIONS]
    if unknown or not names:
        raise StarsmearError(f"unknown section(s) {', '.join(map(repr, unknown))}; "
                             f"choose from {','.join(SECTIONS)}" if unknown else
                             f"unknown section(s): none given; choose from {','.join(SECTIONS)}")
    return tuple(s for s in SECTIONS if s in names)


def run_sections(sections: Sequence[str] = DEFAULT_SECTIONS,
                 options: BenchOptions | None = None) -> list[tuple[str, list[Table]]]:
    """Run the named sections; returns ``(section, tables)`` in report order."""
    from ...sim.sensor import Sensor

    opts = options or BenchOptions()
    sensor = Sensor()
    out = []
    for name in check_sections(sections):
        log.info("bench: section %s", name)
        mod = importlib.import_module(f"{__name__}.{SECTIONS[name]}")
        out.append((name, mod.run_section(opts, sensor)))
    return out


def to_markdown(results: Sequence[tuple[str, list[Table]]],
                options: BenchOptions | None = None) -> str:
    """The Markdown report of :func:`run_sections`' results."""
    opts = options or BenchOptions()
    md = [f"# starsmear bench ({'quick' if opts.quick else 'full'}, seed {opts.seed})", "",
          f"Machine: {os.cpu_count()} cores (shared); medians of {opts.n_repeats()} repeats unless "
          "stated; ratios are of medians in this run.", ""]
    for _, tables in results:
        md += [t.markdown() for t in tables]
    return "\n".join(md).rstrip("\n") + "\n"


def run_bench(*, sections: Sequence[str] = DEFAULT_SECTIONS, **options) -> str:
    """Run the named sections with :class:`BenchOptions` ``options``; the Markdown report."""
    opts = BenchOptions(**options)
    return to_markdown(run_sections(sections, opts), opts)
