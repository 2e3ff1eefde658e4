"""Section ``calibrate`` (opt-in, an experiment: minutes): the calibration scan of the
reproduction (:func:`experiments.calibrate.calibration_scan`) as two tables."""

from __future__ import annotations

from ._common import BenchOptions, Table

__all__ = ["run_section"]


def run_section(opts: BenchOptions, sensor=None) -> list[Table]:
    from ..calibrate import PAPER_ERR_ARCSEC, PAPER_RATE, calibration_scan

    scan = calibration_scan(frames=opts.calibrate_frames, q_values=opts.calibrate_q_e,
                            window_values=opts.calibrate_windows, workers=opts.calibrate_workers)
    return [
        Table(title=f"Calibration: Table 5 / simple / 3.1 °/s / 50 ms ({opts.calibrate_frames} "
                    "frames per cell)",
              columns=("Q (e-)", "gain (e-/DN)", "γ mean", "Δθ mean (″)"),
              rows=scan.q_rows, formats=(".0f", ".2f", ".3f", ".2f"), align="rrrr",
              notes=(f"γ = {PAPER_RATE} at Q ≈ {scan.q_best:.0f} e-",)),
        Table(title="", columns=("window budget", "Δθ mean (″)", "Δθ 3σ (″)"),
              rows=scan.window_rows, formats=(".0f", ".2f", ".2f"), align="rrr",
              notes=(f"Δθ = {PAPER_ERR_ARCSEC}″ at ≈ {scan.windows_best:.1f} windows "
                     f"(Q = {scan.q_used:.0f})",)),
    ]
