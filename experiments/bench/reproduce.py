"""Section ``reproduce``: the wall time of ``starsmear reproduce --frames N`` (a fresh process,
imports, catalog and workers included), in a temporary folder."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import tempfile
import time

from ._common import BenchOptions, Table

log = logging.getLogger(__name__)

__all__ = ["run_section", "bench_reproduce"]


def bench_reproduce(frames: int) -> float | None:
    """Wall time (s) of ``starsmear reproduce --frames N``; None if it failed (logged)."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "starsmear", "reproduce", "-o",
               os.path.join(tmp, "out"), "--frames", str(frames), "--no-progress"]
        t0 = time.perf_counter()
        res = subprocess.run(cmd, capture_output=True, text=True)
        dt = time.perf_counter() - t0
    if res.returncode != 0:
        log.warning("reproduce failed: %s", res.stderr.strip().splitlines()[-1:] or res.returncode)
        return None
    return dt


def run_section(opts: BenchOptions, sensor) -> list[Table]:
    nf = opts.reproduce_frames or (2 if opts.quick else 10)
    t = bench_reproduce(nf)
    return [Table(title="Reproduction", columns=("run", "wall s"),
                  rows=((f"`starsmear reproduce --frames {nf}`", t),),
                  formats=("", lambda v: "not measured (failed)" if v is None else f"{v:.1f}"),
                  align="lr")]
