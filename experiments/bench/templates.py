"""Section ``templates``: the 7 x 7 templates, ``simple`` (eqs 6-9), ``complex`` (eq 4
closed form) and eq (4) by quadrature (the reference the closed form replaces)."""

from __future__ import annotations

import numpy as np

from ._common import BenchOptions, Table, median_time

__all__ = ["run_section", "bench_templates"]


def bench_templates(sensor, *, repeats: int) -> list[tuple]:
    """Rows ``(label, median s per template, × simple)``."""
    from ...extract.template import (
        complex_template,
        complex_template_quadrature,
        simple_template,
        static_template,
    )

    b = np.array([-6.5, 3.75])  # 3 deg/s, 50 ms streak at 30 deg (7.5 px)
    st = static_template(sensor, flux_e=2e4)
    n = 200

    def many(f):
        return lambda: [f() for _ in range(n)]

    ts = median_time(many(lambda: simple_template(st, b)), repeats) / n
    tc = median_time(many(lambda: complex_template(sensor, b, flux_e=2e4)), repeats) / n
    tq = median_time(lambda: complex_template_quadrature(sensor, b, flux_e=2e4),
                     max(3, repeats // 2))
    return [("simple (eqs 6-9, Bresenham)", ts, 1.0),
            ("complex (eq 4 closed form)", tc, tc / ts),
            ("eq 4 by quadrature (scipy.integrate.quad per pixel)", tq, tq / ts)]


def run_section(opts: BenchOptions, sensor) -> list[Table]:
    rows = bench_templates(sensor, repeats=opts.n_repeats())
    return [Table(title="7 x 7 templates (streak 7.5 px at 30°)",
                  columns=("template", "median µs", "× simple"), rows=tuple(rows),
                  formats=("", lambda t: f"{t * 1e6:.1f}", ".1f"), align="lrr",
                  notes=(f"quadrature / closed form = **{rows[2][1] / rows[1][1]:.0f}×**",))]
