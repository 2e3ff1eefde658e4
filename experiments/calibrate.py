"""The one calibration of the reproduction, re-runnable: Table 5 / simple / 3.1 deg/s / 50 ms.

:func:`calibration_scan` scans the ADC full-scale charge Q (which sets the extraction rate
through the paper's false-star test in grey levels) and then the plate-scale residual of
the scoring camera model (which sets the error floor) on that single cell, and
interpolates the values that give the paper's 0.97 and 10.14".  The chosen values live in
experiments/paper_common.toml; every other cell of the reproduction is a prediction.

This is an experiment, not a benchmark; the command line reaches it as an opt-in section of
``starsmear bench`` (it prints the two scans as Markdown tables)::

    starsmear bench --sections calibrate [--calibrate-frames 40]
        [--calibrate-q 36000,40000,44000,48000,100000] [--calibrate-ppm 0,1700,1850]
        [--calibrate-workers 1]

Every cell is a real sweep (:func:`experiments.sweep.run_sweep`, the grid's pipeline).
"""

from __future__ import annotations

import logging
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["calibration_scan", "CalibrationScan", "PAPER_RATE", "PAPER_ERR_ARCSEC",
           "ADC_LEVELS"]

PAPER_RATE, PAPER_ERR_ARCSEC = 0.97, 10.14
ADC_LEVELS = 4096  # 12 bits: the gain is Q / 4096 e-/DN


def _cell(q: float, ppm: float, frames: int, workers: int) -> dict:
    from .grid import Grid
    from .reproduce import load_tables
    from .results_io import read_rows
    from .sweep import run_sweep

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


def _interp(x, y, target) -> float:
    x, y = np.asarray(x, float), np.asarray(y, float)
    order = np.argsort(y)
    return float(np.interp(target, y[order], x[order]))


@dataclass(frozen=True, kw_only=True)
class CalibrationScan:
    """The two scans and the interpolated values.

    q_rows : (Q e-, gain e-/DN, mean extraction rate, mean error arcsec) with a perfect
        camera model
    q_best : Q (e-) interpolated to the paper's extraction rate :data:`PAPER_RATE`
    q_used : q_best rounded to 1000 e-, the Q of the residual scan
    ppm_rows : (plate-scale residual ppm, mean error arcsec) at ``q_used``
    ppm_best : residual (ppm) interpolated to the paper's error :data:`PAPER_ERR_ARCSEC`
    """

    q_rows: tuple[tuple[float, float, float, float], ...]
    q_best: float
    q_used: float
    ppm_rows: tuple[tuple[float, float], ...]
    ppm_best: float


def calibration_scan(*, frames: int = 40,
                     q_values=(36000.0, 40000.0, 44000.0, 48000.0, 100000.0),
                     ppm_values=(0.0, 1700.0, 1850.0), workers: int = 1) -> CalibrationScan:
    """Scan Q, then the plate-scale residual, on the calibrated cell (see the module docstring)."""
    q_rows = []
    for q in q_values:
        log.info("calibrate: Q = %.0f e-", q)
        r = _cell(float(q), 0.0, frames, workers)
        q_rows.append((float(q), q / ADC_LEVELS, r["rate_mean"], r["err_mean_arcsec"]))
    q_best = _interp([r[0] for r in q_rows], [r[2] for r in q_rows], PAPER_RATE)
    q_used = round(q_best, -3)
    ppm_rows = []
    for ppm in ppm_values:
        log.info("calibrate: residual %.0f ppm", ppm)
        r = _cell(q_used, float(ppm), frames, workers)
        ppm_rows.append((float(ppm), r["err_mean_arcsec"]))
    ppm_best = _interp([r[0] for r in ppm_rows], [r[1] for r in ppm_rows], PAPER_ERR_ARCSEC)
    return CalibrationScan(q_rows=tuple(q_rows), q_best=q_best, q_used=q_used,
                           ppm_rows=tuple(ppm_rows), ppm_best=ppm_best)
