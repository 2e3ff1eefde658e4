"""The ablation of the field-test twin: each effect switched off, one at a time, on the headline cell.

The headline cell is Table 5 / simple / 3.1 deg/s / 50 ms (the cell of the two
calibrations).  Every variant runs the same frames (same seed, same condition key) through
the grid's pipeline (:func:`experiments.runner.run_chunk`); only the switched effect
differs, so the differences are the effects (plus the noise of the frames that the
effect itself changes).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..core.units import RAD_TO_ARCSEC
from ..pipeline.scoring import FrameScore, summarise
from .grid import Grid
from .runner import run_chunk

__all__ = ["ABLATIONS", "HEADLINE", "run_ablation"]

#: (table, method, rate deg/s, exposure ms) of the headline cell
HEADLINE = (5, "simple", 3.1, 50.0)


def _atm(**kw):
    return lambda g: dataclasses.replace(g, atmosphere={**g.atmosphere, **kw})


def _sensor(**kw):
    return lambda g: dataclasses.replace(g, sensor={**g.sensor, **kw})


def _tracking(**kw):
    return lambda g: dataclasses.replace(g, tracking={**g.tracking, **kw})


#: (label, what is switched off, how)
ABLATIONS = (
    ("the twin (every effect on)", "", lambda g: g),
    ("rolling shutter off", "global shutter (row_readout_us = 0)", _sensor(row_readout_us=0.0)),
    ("window budget off", "every guide star tracked (max_windows = 0)",
     _tracking(max_windows=0)),
    ("atmosphere off", "same pointing, no air", _atm(air=False)),
    ("  refraction off", "no refraction (extinction, scintillation on)", _atm(refraction=False)),
    ("  scintillation off", "no scintillation", _atm(scintillation=False)),
    ("  extinction off", "no extinction", _atm(extinction_mag_per_airmass=0.0)),
    ("quantisation fine", "16-bit ADC on the same full well (0.69 e-/DN, not 11.0)",
     _sensor(adc_bits=16)),
    ("calibration off", "the datasheet's 100 ke- full well (24.4 e-/DN) instead of the "
     "calibrated 45 ke-", _sensor(full_well_e=100_000.0)),
    # not effects switched off: the leverage of two documented choices
    ("(choice) windows spread", "13 windows spread over the field, not the brightest",
     _tracking(window_policy="spread")),
    ("(choice) pointing 45° up", "boresight at 45° elevation, not 30°", _atm(elevation_deg=45.0)),
)


def _run(args: tuple[dict, int]) -> list[dict]:
    gmap, frames = args
    return run_chunk(gmap, 0, 0, frames)


def run_ablation(grid: Grid, *, frames: int, workers: int | None = None) -> list[dict]:
    """One row per :data:`ABLATIONS` entry: label, what, mean / 3 sigma of eq (15) and the
    mean / min extraction rate on the headline cell of ``grid`` (simple only).

    The variants run on ``workers`` processes forked from the sweeps' warm forkserver
    (None: every core; 1: in this process); the records do not depend on it."""
    import os

    _, method, rate, exposure = HEADLINE
    base = dataclasses.replace(grid, rates_deg_s=(rate,), exposures_ms=(exposure,),
                               methods=(method,), frames=frames, vary={},
                               paper_exposures_ms=(), table=None, sweep=None)
    grids = [Grid.from_mapping({f.name: getattr(change(base), f.name)
                                for f in dataclasses.fields(Grid)}, source="ablation")
             for _, _, change in ABLATIONS]
    jobs = [(dataclasses.asdict(g), frames) for g in grids]
    n = min(len(jobs), workers or os.cpu_count() or 1)
    from .sweep import start_warm_forkserver

    if n > 1 and start_warm_forkserver():
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        # an executor, not a Pool: a worker that cannot start is an error, not a hang
        with ProcessPoolExecutor(n, mp_context=multiprocessing.get_context("forkserver")) as ex:
            results = list(ex.map(_run, jobs))
    else:
        results = [_run(j) for j in jobs]
    rows = []
    for (label, what, _), g, recs in zip(ABLATIONS, grids, results):
        pix = g.make_sensor().pixel_angle_rad * RAD_TO_ARCSEC
        s = summarise([FrameScore.from_record(r) for r in recs], pixel_arcsec=pix)
        rows.append(dict(label=label, what=what, err_mean_arcsec=s["err_mean_arcsec"],
                         err_3sigma_arcsec=s["err_3sigma_arcsec"], rate_mean=s["rate_mean"],
                         rate_min=s["rate_min"]))
    ref = rows[0]
    for r in rows:
        for k in ("err_mean_arcsec", "err_3sigma_arcsec"):
            r["d_" + k] = r[k] - ref[k] if np.isfinite(r[k]) else float("nan")
    return rows
