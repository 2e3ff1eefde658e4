"""The one calibration of the reproduction, re-runnable: Table 5 / simple / 3.1 deg/s / 50 ms.

``python -m experiments.calibrate [--frames 40] [--q 36000,40000,44000,48000,100000]
[--ppm 0,1700,1850]`` scans the ADC full-scale charge Q (which sets the extraction rate
through the paper's false-star test in grey levels) and then the plate-scale residual of the
scoring camera model (which sets the error floor) on that single cell, prints both scans and
the values interpolated to the paper's 0.97 and 10.14".  The chosen values live in
experiments/paper_common.toml; every other cell of the reproduction is a prediction.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

PAPER_RATE, PAPER_ERR = 0.97, 10.14


def _cell(q: float, ppm: float, frames: int, workers: int) -> dict:
    from starsmear.experiments.grid import Grid
    from starsmear.experiments.reproduce import load_tables
    from starsmear.experiments.results_io import read_rows
    from starsmear.experiments.sweep import run_sweep

    t5 = load_tables()[5]
    grid = Grid(rates_deg_s=(3.1,), exposures_ms=(50.0,), methods=("simple",), frames=frames,
                rate_axis_deg=tuple(t5["rate_axis_deg"]),
                frame_interval_ms=t5["frame_interval_ms"],
                sensor={**t5["sensor"], "full_well_e": q}, tracking=t5["tracking"],
                model_scale_error_ppm=ppm)
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "c.csv"
        run_sweep(grid, out, workers=workers, progress=False)
        return read_rows(out)[0]


def _interp(x, y, target):
    x, y = np.asarray(x, float), np.asarray(y, float)
    order = np.argsort(y)
    return float(np.interp(target, y[order], x[order]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=40)
    p.add_argument("--q", default="36000,40000,44000,48000,100000")
    p.add_argument("--ppm", default="0,1700,1850")
    p.add_argument("--workers", type=int, default=1)
    a = p.parse_args(argv)
    qs = [float(v) for v in a.q.split(",")]
    rates = []
    print("| Q (e-) | gain (e-/DN) | γ mean | Δθ mean, perfect calibration (″) |\n|---|---|---|---|")
    for q in qs:
        r = _cell(q, 0.0, a.frames, a.workers)
        rates.append(r["rate_mean"])
        print(f"| {q:.0f} | {q / 4096:.2f} | {r['rate_mean']:.3f} | {r['err_mean_arcsec']:.2f} |")
    q_best = _interp(qs, rates, PAPER_RATE)
    print(f"\nγ = {PAPER_RATE} at Q ≈ {q_best:.0f} e-\n")
    ppms = [float(v) for v in a.ppm.split(",")]
    errs = []
    print("| plate-scale residual (ppm) | Δθ mean (″) |\n|---|---|")
    for ppm in ppms:
        r = _cell(round(q_best, -3), ppm, a.frames, a.workers)
        errs.append(r["err_mean_arcsec"])
        print(f"| {ppm:.0f} | {r['err_mean_arcsec']:.2f} |")
    print(f"\nΔθ = {PAPER_ERR}″ at ≈ {_interp(ppms, errs, PAPER_ERR):.0f} ppm (Q = {round(q_best, -3):.0f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
