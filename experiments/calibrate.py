"""The calibration of the reproduction, re-runnable: Table 5 / simple / 3.1 deg/s / 50 ms.

:func:`calibration_scan` scans the ADC full-scale charge Q (which sets the extraction rate
through the paper's false-star test in grey levels) with the twin's window budget, and then
the window budget (N of eq (15)) at the Q interpolated to the paper's 0.97, on that
single cell of the field-test twin, and interpolates the values that give the paper's 0.97
and 10.14".  Q is the calibrated value (sim/sensor.py); the budget scan shows how much the
cell pins the budget (little: experiments/paper_common.toml keeps a documented choice).
Every other cell of the reproduction is a prediction.

This is an experiment, not a benchmark; the command line reaches it as an opt-in section of
``starsmear bench`` (it prints the two scans as Markdown tables)::

    starsmear bench --sections calibrate [--calibrate-frames 40]
        [--calibrate-q 36000,40000,44000,48000,100000] [--calibrate-windows 10,13,16]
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


def _cell(q: float, windows: int, frames: int, workers: int) -> dict:
    from .grid import Grid
    from .reproduce import load_tables
    from .results_io import read_rows
    from .sweep import run_sweep

    t5 = load_tables()[5]
    grid = Grid(rates_deg_s=(3.1,), exposures_ms=(50.0,), methods=("simple",), frames=frames,
                rate_axis_deg=tuple(t5["rate_axis_deg"]),
                frame_interval_ms=t5["frame_interval_ms"],
                sensor={**t5["sensor"], "full_well_e": q},
                tracking={**t5["tracking"], "max_windows": int(windows)},
                atmosphere=t5["atmosphere"], model_scale_error_ppm=t5["model_scale_error_ppm"])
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

    q_rows : (Q e-, gain e-/DN, mean extraction rate, mean error arcsec) at the twin's
        window budget
    q_best : Q (e-) interpolated to the paper's extraction rate :data:`PAPER_RATE`
    q_used : q_best rounded to 1000 e-, the Q of the budget scan
    window_rows : (window budget, mean error arcsec, 3 sigma arcsec) at ``q_used``
    windows_best : budget interpolated to the paper's error :data:`PAPER_ERR_ARCSEC`
    """

    q_rows: tuple[tuple[float, float, float, float], ...]
    q_best: float
    q_used: float
    window_rows: tuple[tuple[float, float, float], ...]
    windows_best: float


def calibration_scan(*, frames: int = 40,
                     q_values=(36000.0, 40000.0, 44000.0, 48000.0, 100000.0),
                     window_values=(10, 13, 16), workers: int = 1) -> CalibrationScan:
    """Scan Q, then the window budget, on the calibrated cell (see the module docstring)."""
    from .reproduce import load_tables

    budget = int(load_tables()[5]["tracking"].get("max_windows", 0))
    q_rows = []
    for q in q_values:
        log.info("calibrate: Q = %.0f e-", q)
        r = _cell(float(q), budget, frames, workers)
        q_rows.append((float(q), q / ADC_LEVELS, r["rate_mean"], r["err_mean_arcsec"]))
    q_best = _interp([r[0] for r in q_rows], [r[2] for r in q_rows], PAPER_RATE)
    q_used = round(q_best, -3)
    window_rows = []
    for n in window_values:
        log.info("calibrate: %d windows", n)
        r = _cell(q_used, int(n), frames, workers)
        window_rows.append((float(n), r["err_mean_arcsec"], r["err_3sigma_arcsec"]))
    windows_best = _interp([r[0] for r in window_rows], [r[1] for r in window_rows],
                           PAPER_ERR_ARCSEC)
    return CalibrationScan(q_rows=tuple(q_rows), q_best=q_best, q_used=q_used,
                           window_rows=tuple(window_rows), windows_best=windows_best)
