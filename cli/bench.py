"""``starsmear bench``: benchmarks against peers and accuracy against the Cramér-Rao bound."""

from __future__ import annotations

import sys

NAME = "bench"
HELP = ("benchmark render, templates, extraction and full-frame detection against peers "
        "(naive numpy, GalSim, SEP) and every method's error against the Cramér-Rao bound; "
        "prints and writes a Markdown table")

SECTIONS = ("render", "templates", "extract", "fullframe", "crlb", "reproduce")


def add_arguments(p) -> None:
    from starsmear.experiments.bench import add_arguments as add

    add(p)


def _sections(text: str | None) -> tuple[str, ...]:
    from starsmear.core.errors import StarsmearError

    if text is None:
        return SECTIONS
    secs = tuple(t.strip() for t in text.split(",") if t.strip())
    unknown = [t for t in secs if t not in SECTIONS]
    if unknown or not secs:
        raise StarsmearError(f"--sections: unknown section(s) {', '.join(unknown) or '(none)'}; "
                             f"known: {', '.join(SECTIONS)}")
    return tuple(dict.fromkeys(secs))


def run(args) -> int:
    from starsmear.core import validate
    from starsmear.core.files import atomic_write, check_output
    from starsmear.experiments.bench import run_bench

    secs = _sections(args.sections)
    validate.seed("--seed", args.seed)
    if args.reproduce_frames is not None:
        validate.whole("--reproduce-frames", args.reproduce_frames, minimum=1,
                       maximum=validate.MAX_FRAMES)
    check_output(args.output)
    text = run_bench(quick=args.quick, seed=args.seed, reproduce_frames=args.reproduce_frames,
                     sections=secs)
    with atomic_write(args.output) as tmp:
        tmp.write_text(text + "\n")
    sys.stdout.write(text + "\n")
    return 0
